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
    for generator in ["water-area-a", "high-risk", "water-area-b"] {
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
fn scenario_generators_lists_every_generator_with_its_ranges() {
    let o = sacmrl(&["scenario", "generators"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for name in [
        "water-area-a",
        "high-risk",
        "long-range",
        "mixed",
        "water-area-b",
    ] {
        assert!(text.contains(&format!("{name} (max ")), "{name}: {text}");
    }
    // Bounds keep the decimals they need.
    let speed = text
        .lines()
        .find(|l| l.contains("r_speed_factor"))
        .expect("water-area-b lists its speed factors");
    assert!(speed.contains("0.85 .. 1.15"), "{speed}");
    assert!(text.contains("-1500.0 .. 1500.0"), "{text}");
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

/// `sacmrl eval suite` with two scripted controllers side by side: a quick run writes
/// suite.json (every family for both columns), suite.md (the table it also prints) and, per
/// column and family, maps.json and the path diagrams.
#[test]
fn eval_suite_compares_two_controllers_side_by_side() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("suite");
    let o = sacmrl(&[
        "eval",
        "suite",
        "--controller",
        "vo",
        "--controller",
        "goal-seeking",
        "--quick",
        "--diagrams",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("| family | metric | vo | goal-seeking |"),
        "{stdout}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("suite.json")).unwrap()).unwrap();
    assert_eq!(json["quick"], true);
    let families = [
        "high-risk",
        "water-area-a",
        "water-area-b",
        "crossing",
        "canonical",
        "empty-sea",
    ];
    for f in families {
        for c in ["vo", "goal-seeking"] {
            let m = &json["results"][f][c];
            assert!(m["success_rate"].as_f64().is_some(), "{f} {c}: {json}");
            assert!(dir.join(c).join(f).join("maps.json").exists());
            assert!(dir.join(c).join(f).join("map-000.png").exists());
        }
    }
    let md = std::fs::read_to_string(dir.join("suite.md")).unwrap();
    assert_eq!(md, stdout);
    // The training crossing task: goal-seeking steers into the target every time.
    assert_eq!(
        json["results"]["crossing"]["goal-seeking"]["success_rate"],
        0.0
    );

    // Usage errors: no column, or a flag of plain `eval` mixed in.
    let o = sacmrl(&["eval", "suite", "--quick"]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = sacmrl(&[
        "eval",
        "--generator",
        "high-risk",
        "suite",
        "--controller",
        "vo",
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A tiny training run (one update, an observation of 2 neighbours instead of 3 and a
/// 3 km sensor range) gives a checkpoint that `simulate --controller policy`, `eval` with a
/// partial env file and `eval suite` all run; a full env file with the default observation
/// is refused with a message instead of feeding the network the wrong features.
#[test]
fn a_trained_policy_runs_in_simulate_eval_and_the_suite() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("tiny.toml");
    std::fs::write(
        &config,
        r#"name = "tiny"
seed = 3
[run]
updates = 1
checkpoint_every_updates = 1
[env]
max_steps = 40
[env.observation]
nearest_vessels = 2
sensor_range_m = 3000.0
[task]
generator = "water-area-a"
episodes_per_task = 1
[task.fixed_z]
vessels = 0.0
obstacles = 0.0
[model]
encoder_hidden = 8
thought_dim = 8
gru_hidden = 8
attention_dim = 4
[worker]
n_envs = 2
chunk_steps = 8
[learner]
meta_rollouts_per_update = 2
epochs = 1
minibatch_chunks = 4
torch_threads = 1
"#,
    )
    .unwrap();
    let run = tmp.path().join("run");
    let o = sacmrl(&[
        "train",
        "--in-process",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--no-eval",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // simulate: the scenario's policy vessels steered by the policy, seeded draws.
    let sim = tmp.path().join("sim");
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "configs/scenarios/water-area-b.toml",
        "--controller",
        "policy",
        "--checkpoint",
        run.to_str().unwrap(),
        "--seed",
        "4",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["controller"], "policy v1", "{summary}");
    assert_eq!(summary["action_selection"], "sample");
    // The checkpoint's env (max_steps = 40) is the one simulated.
    assert_eq!(summary["steps"], 40, "{summary}");
    for f in ["trajectory.csv", "path.png", "path.svg"] {
        assert!(sim.join(f).exists(), "{f}");
    }
    // The same with the policy file alone (no config: default env, 400 steps at most).
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "configs/scenarios/water-area-b.toml",
        "--checkpoint",
        run.join("checkpoint/policy.sacmrlw").to_str().unwrap(),
        "--greedy",
        "--env-config",
        tmp.path().join("obs.toml").to_str().unwrap(),
        "--out",
        tmp.path().join("sim2").to_str().unwrap(),
    ]);
    // obs.toml does not exist yet: the error names it.
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("obs.toml"));
    std::fs::write(
        tmp.path().join("obs.toml"),
        "[observation]\nnearest_vessels = 2\n",
    )
    .unwrap();
    let o = sacmrl(&[
        "simulate",
        "--scenario",
        "configs/scenarios/water-area-b.toml",
        "--checkpoint",
        run.join("checkpoint/policy.sacmrlw").to_str().unwrap(),
        "--greedy",
        "--env-config",
        tmp.path().join("obs.toml").to_str().unwrap(),
        "--out",
        tmp.path().join("sim2").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // eval with a partial env file: only max_steps changes, the observation stays the
    // checkpoint's; --trajectories writes every map's trajectory.csv.
    let partial = tmp.path().join("partial.toml");
    std::fs::write(&partial, "max_steps = 20\n").unwrap();
    let ev = tmp.path().join("eval");
    let o = sacmrl(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--generator",
        "high-risk",
        "--maps",
        "2",
        "--seed",
        "3",
        "--env-config",
        partial.to_str().unwrap(),
        "--out",
        ev.to_str().unwrap(),
        "--trajectories",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for k in ["000", "001"] {
        let csv = std::fs::read_to_string(ev.join("maps").join(k).join("trajectory.csv")).unwrap();
        assert!(csv.starts_with("step,t_s,vessel,x_m,y_m"));
        // 20 steps at most: the initial frame and 20 more per vessel.
        let last_step: u32 = csv
            .lines()
            .last()
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(last_step <= 20, "{last_step}");
    }
    // A full env file with the default observation (3 neighbours) does not fit the policy.
    let o = sacmrl(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--generator",
        "high-risk",
        "--maps",
        "1",
        "--env-config",
        "configs/env/default.toml",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("observation features"), "{err}");

    // The suite with the policy next to a scripted controller.
    let o = sacmrl(&[
        "eval",
        "suite",
        "--checkpoint",
        run.to_str().unwrap(),
        "--controller",
        "goal-seeking",
        "--quick",
        "--families",
        "canonical,empty-sea",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let canonical = json["results"]["canonical"].as_object().unwrap();
    assert!(canonical.contains_key("policy v1 (run)"), "{json}");
    assert!(canonical.contains_key("goal-seeking"), "{json}");
    assert_eq!(
        json["controllers"][0]["env"]["observation"]["nearest_vessels"],
        2
    );
}

/// `sacmrl finetune` from the shipped crossing policy on its own task: the episodes set the
/// updates, the run's config records where it started, and it starts where that policy is
/// (every vessel home from the first update, where a fresh network of the same seed reaches
/// none: `docs/training.md`, "Fine-tuning (meta-testing)").
#[test]
fn finetune_starts_from_the_given_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ft");
    let o = sacmrl(&[
        "finetune",
        "--checkpoint",
        "policies/default",
        "--config",
        "configs/train.toml",
        "--episodes",
        "20",
        "--out",
        out.to_str().unwrap(),
        "--in-process",
        "--no-eval",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("training.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    // 20 episodes at 16 meta-rollouts × K = 1 per update: 2 updates (rounded up).
    assert_eq!(rows.len(), 1 + 2, "{csv}");
    let success = rows[0].iter().position(|c| *c == "success_rate").unwrap();
    let first: f64 = rows[1][success].parse().unwrap();
    assert!(first >= 0.9, "success {first} at the first update: {csv}");
    let resolved = std::fs::read_to_string(out.join("config.resolved.toml")).unwrap();
    let source = repo_root().join("policies/default").canonicalize().unwrap();
    assert!(
        resolved.contains(&format!("init_from = \"{}\"", source.display())),
        "{resolved}"
    );
    // --checkpoint and --resume together are refused; a source of another network too.
    let o = sacmrl(&[
        "finetune",
        "--checkpoint",
        "policies/default",
        "--resume",
        out.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--in-process",
    ]);
    assert!(!o.status.success());
    let o = sacmrl(&[
        "finetune",
        "--checkpoint",
        "policies/sacmrl",
        "--config",
        "configs/train.toml",
        "--out",
        tmp.path().join("bad").to_str().unwrap(),
        "--in-process",
        "--no-eval",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("run.init_from"), "{err}");
}

/// `sacmrl experiment paper` at the small budget: every arm × 2 seeds trained, evaluated,
/// fine-tuned and reported; a training that was interrupted is resumed, and a second run does
/// only what is missing.
#[test]
fn experiment_paper_small_budget_runs_every_arm_resumes_and_reports() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("paper");
    let presets = repo_root().join("configs/presets");
    // Run from the temporary directory with a relative --out, as a user would.
    let run = |extra: &[&str]| {
        let mut args = vec![
            "experiment",
            "paper",
            "--budget",
            "small",
            "--seeds",
            "2",
            "--jobs",
            "2",
            "--out",
            "paper",
            "--presets",
            presets.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_sacmrl"))
            .args(&args)
            .current_dir(out.path())
            .output()
            .expect("sacmrl runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    // An interrupted training: SACMRL seed 1 stopped after 1 of its 3 updates. The experiment
    // writes the same config, so a training of it is what the experiment would have left.
    let arms = ["sacmrl", "sacmrl-ts", "msccadrl", "trpo", "mappo", "ma2cl"];
    let first = run(&["--arms", "sacmrl", "--report-only"]);
    assert!(first.contains("report:"), "{first}");
    let seed1 = dir.join("arms/sacmrl/seed-1");
    std::fs::create_dir_all(&seed1).unwrap();
    let train_toml = seed1.join("train.toml");
    std::fs::write(
        &train_toml,
        format!(
            "base = {:?}\nname = \"sacmrl\"\n[task]\ngenerator = \"water-area-a\"\n[learner]\n\
             torch_threads = 1\nmeta_rollouts_per_update = 4\nepochs = 1\nminibatch_chunks = 8\n\
             [worker]\nn_envs = 4\n[run]\nupdates = 1\ncheckpoint_every_updates = 1\n",
            repo_root()
                .join("configs/presets/sacmrl.toml")
                .display()
                .to_string()
        ),
    )
    .unwrap();
    let o = sacmrl(&[
        "train",
        "--config",
        train_toml.to_str().unwrap(),
        "--seed",
        "1",
        "--out",
        seed1.join("train").to_str().unwrap(),
        "--in-process",
        "--no-eval",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let log = run(&[]);
    for arm in arms {
        for seed in [1, 2] {
            for stage in ["train", "eval-high-risk", "eval-a", "finetune", "eval-b"] {
                assert!(
                    log.contains(&format!("{arm} seed {seed}: {stage} done")),
                    "{arm} {seed} {stage}: {log}"
                );
            }
        }
    }
    // The interrupted training went on to the budget's 3 updates from its checkpoint.
    let csv = std::fs::read_to_string(seed1.join("train/training.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    let train_log = std::fs::read_to_string(seed1.join("train.log")).unwrap();
    let command = train_log.lines().next().unwrap();
    assert!(
        command.starts_with("$ sacmrl train --resume") && command.contains("--updates 3"),
        "{train_log}"
    );

    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    for needle in [
        "## The paper's claims",
        "Table 2: SACMRL has the highest",
        "## Table 2",
        "## Table 3",
        "| MSCCADRL |",
        "| MA2CL |",
        "-240.75",
        "figures/fig4-meta-training.png",
        "figures/fig6-high-risk-collisions.png",
        "figures/fig8-ablation-collisions.png",
        "figures/fig7-trpo.png",
        "| SACMRL | 2 of 2 |",
    ] {
        assert!(report.contains(needle), "report lacks {needle}:\n{report}");
    }
    for fig in [
        "fig4-meta-training",
        "fig5-meta-testing",
        "fig6-high-risk-collisions",
        "fig8-ablation-collisions",
        "fig7-sacmrl",
        "fig7-ma2cl",
    ] {
        for ext in ["png", "svg"] {
            let f = dir.join("figures").join(format!("{fig}.{ext}"));
            assert!(
                std::fs::metadata(&f)
                    .map(|m| m.len() > 1000)
                    .unwrap_or(false),
                "{}",
                f.display()
            );
        }
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.as_array().unwrap().len(), arms.len());
    assert!(summary[0]["table2"]["mean"].is_number(), "{summary}");

    // Run again: nothing is left to do but the one evaluation whose result was removed.
    std::fs::remove_file(dir.join("arms/trpo/seed-2/eval-a.done")).unwrap();
    let again = run(&[]);
    assert_eq!(again.matches(" done in ").count(), 1, "{again}");
    assert!(again.contains("trpo seed 2: eval-a done"), "{again}");

    // The report to check in: SVG figures only, linked as such, the directory named as given.
    for f in std::fs::read_dir(dir.join("figures")).unwrap() {
        std::fs::remove_file(f.unwrap().path()).unwrap();
    }
    run(&["--report-only", "--figures", "svg"]);
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("from `paper`"), "{report}");
    assert!(!report.contains(".png"), "{report}");
    for needle in [
        "figures/fig4-meta-training.svg)",
        "figures/fig8-ablation-collisions.svg)",
        "figures/fig7-trpo.svg)",
    ] {
        assert!(report.contains(needle), "report lacks {needle}:\n{report}");
    }
    let written: Vec<String> = std::fs::read_dir(dir.join("figures"))
        .unwrap()
        .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(written.iter().all(|f| f.ends_with(".svg")), "{written:?}");
    assert!(written.len() >= 4 + arms.len(), "{written:?}");
}
