//! The `sacmrl` binary end to end: simulate, scenario sample, eval, bench, errors.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("services/sacmrl lives two levels down")
        .to_path_buf()
}

fn sacmrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sacmrl"))
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("sacmrl runs")
}

#[test]
fn simulate_water_area_b_writes_trajectory_summary_and_diagrams() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("wab");
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "configs/scenarios/water-area-b.toml",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["trajectory.csv", "summary.json", "path.png", "path.svg"] {
        let meta = std::fs::metadata(dir.join(f)).unwrap_or_else(|_| panic!("{f} missing"));
        assert!(meta.len() > 100, "{f} is too small");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let vessels = summary["vessels"].as_array().unwrap();
    assert_eq!(vessels.len(), 3);
    for v in vessels {
        for key in ["name", "outcome", "min_separation_m", "episode_return"] {
            assert!(v.get(key).is_some(), "vessel lacks {key}: {v}");
        }
    }
    // The scripted goal-seeking vessels meet: the encounter is real.
    assert!(
        vessels.iter().any(|v| v["outcome"] == "vessel-collision"),
        "{summary}"
    );
    assert_eq!(summary["encounters"].as_array().unwrap().len(), 3);
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert!(csv.starts_with("step,t_s,vessel,x_m,y_m,heading_deg"));
    let svg = std::fs::read_to_string(dir.join("path.svg")).unwrap();
    assert!(svg.contains("DR") && svg.contains("DG") && svg.contains("DW"));
}

#[test]
fn sampled_scenarios_simulate() {
    let out = tempfile::tempdir().unwrap();
    for generator in ["water-area-a", "high-risk"] {
        let file = out.path().join(format!("{generator}.toml"));
        let o = sacmrl(&[
            "scenario",
            "sample",
            "--generator",
            generator,
            "--seed",
            "5",
            "--out",
            file.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let sim = out.path().join(generator);
        let o = sacmrl(&[
            "simulate",
            "--scenario",
            file.to_str().unwrap(),
            "--out",
            sim.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(sim.join("path.png").exists());
    }
    let o = sacmrl(&[
        "scenario",
        "sample",
        "--generator",
        "water-area-a",
        "--z",
        "0.5,0.5",
        "--out",
        out.path().join("x.toml").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("z has 2 entries"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn a_bad_scenario_file_fails_naming_file_line_and_field() {
    let out = tempfile::tempdir().unwrap();
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "tests/fixtures/bad-scenario.toml",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad-scenario.toml") && err.contains("speed_knots") && err.contains("line 16"),
        "{err}"
    );
}

#[test]
fn eval_of_a_scripted_controller_prints_the_documented_json() {
    let o = sacmrl(&[
        "eval",
        "--controller",
        "goal-seeking",
        "--generator",
        "high-risk",
        "--maps",
        "10",
        "--seed",
        "3",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "maps",
        "success_rate",
        "vessel_collisions",
        "obstacle_collisions",
        "mean_return",
        "min_separation_m",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["maps"], 10);
}

/// The `vo` controller from the command line: `eval` on random narrows maps and `simulate` on
/// Water Area B, where the three `vo` vessels avoid each other (the goal-seeking ones collide,
/// see above).
#[test]
fn eval_and_simulate_run_the_vo_controller() {
    let o = sacmrl(&[
        "eval",
        "--controller",
        "vo",
        "--generator",
        "high-risk",
        "--maps",
        "5",
        "--seed",
        "3",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["controller"], "vo", "{v}");
    assert_eq!(v["maps"], 5);
    assert!(v["success_rate"].as_f64().is_some(), "{v}");

    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("wab-vo");
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "configs/scenarios/water-area-b.toml",
        "--controller",
        "vo",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["controller"], "vo", "{summary}");
    let vessels = summary["vessels"].as_array().unwrap();
    assert_eq!(vessels.len(), 3);
    assert!(
        vessels
            .iter()
            .all(|v| v["outcome"] == "goal" && v["controller"] == "vo"),
        "{summary}"
    );
    assert!(dir.join("path.png").exists());
}

#[test]
fn bench_sim_prints_one_json_object() {
    let o = sacmrl(&[
        "bench",
        "sim",
        "--envs",
        "4",
        "--seconds",
        "0.2",
        "--repeats",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["vessel_steps_per_sec"].as_f64().unwrap() > 0.0);
}
