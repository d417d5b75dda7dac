//! Every file in configs/ parses with the parser of its kind, and a deliberately wrong fixture
//! fails with a message naming the bad key and its line.

use sacmrl_config::TrainConfig;
use sacmrl_sim::{EnvConfig, Scenario};
use sacmrl_tests::{files_with_extension, repo_root};

#[test]
fn every_scenario_file_parses_and_validates() {
    let dir = repo_root().join("configs/scenarios");
    let files = files_with_extension(&dir, "toml");
    assert!(!files.is_empty(), "no scenario files in {}", dir.display());
    let env = EnvConfig::default();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        Scenario::from_toml_str(&text, &f.display().to_string(), &env)
            .unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn every_env_config_parses() {
    let dir = repo_root().join("configs/env");
    let files = files_with_extension(&dir, "toml");
    assert!(!files.is_empty(), "no env configs in {}", dir.display());
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        EnvConfig::from_toml_str(&text, &f.display().to_string()).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn a_wrong_scenario_fixture_names_the_bad_field_and_line() {
    let f = repo_root().join("tests/fixtures/bad-scenario.toml");
    let text = std::fs::read_to_string(&f).unwrap();
    let err = Scenario::from_toml_str(&text, &f.display().to_string(), &EnvConfig::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("bad-scenario.toml"), "{err}");
    assert!(err.contains("speed_knots"), "{err}");
    let line = text
        .lines()
        .position(|l| l.starts_with("speed_knots"))
        .unwrap()
        + 1;
    assert!(err.contains(&format!("line {line}")), "{err}");
}

#[test]
fn the_written_out_default_env_config_equals_the_built_in_defaults() {
    let f = repo_root().join("configs/env/default.toml");
    let text = std::fs::read_to_string(&f).unwrap();
    assert_eq!(
        EnvConfig::from_toml_str(&text, "default.toml").unwrap(),
        EnvConfig::default()
    );
}

#[test]
fn every_training_config_and_preset_parses() {
    let root = repo_root();
    let mut files = vec![root.join("configs/train.toml")];
    files.extend(files_with_extension(&root.join("configs/presets"), "toml"));
    assert!(files.len() >= 4, "{files:?}");
    for f in files {
        TrainConfig::load(&f).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn a_wrong_training_config_names_the_bad_key() {
    let text = "[task]\ngenerator = \"water-area-a\"\n[learner]\nlearning_rate = 0.1\n";
    let err = TrainConfig::from_toml_str(text, "bad-train.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad-train.toml") && err.contains("learning_rate"),
        "{err}"
    );
    let err = TrainConfig::from_toml_str(
        "[task]\ngenerator = \"nowhere\"\n[run]\nupdates = 0\n",
        "x.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("run.updates"), "{err}");
}
