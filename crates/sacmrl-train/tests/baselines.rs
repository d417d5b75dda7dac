//! Each baseline of the paper's comparisons is checked on its own terms: trained like the
//! embedded default (the crossing task, its budget), it learns the task (≥ 80% success on 100
//! unseen seeds), so a weak baseline in the paper's experiment is not a broken one.

use std::path::Path;

use sacmrl_config::PolicyUpdate;
use sacmrl_config::objectives::OuterCombination;
use sacmrl_train::trainer::checkpoint_weights;
use sacmrl_train::{EvalController, TrainConfig, evaluate, generate_maps, train};

fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/<name> lives two levels down")
}

/// The crossing task of `configs/train.toml` with uniform tasks and the mean objective (no
/// meta-learning), as the baselines run.
fn crossing_without_meta_learning() -> TrainConfig {
    let mut config = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    config
        .sampler
        .insert("mode".into(), toml::Value::String("uniform".into()));
    config.learner.outer = OuterCombination::InnerOnly;
    config
}

/// Trains `config` and returns the success rate on 100 maps of its task, sampled actions.
fn crossing_success(config: &TrainConfig) -> f64 {
    config.validate().unwrap();
    let out = tempfile::tempdir().unwrap();
    let outcome = train(
        config,
        out.path(),
        None,
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap();
    let maps = generate_maps(
        &config.task.generator,
        &config.task.fixed_z,
        100,
        config.eval.seed,
        &config.env,
    )
    .unwrap();
    let policy = EvalController::Policy {
        weights: Box::new(checkpoint_weights(&outcome.checkpoint_dir).unwrap()),
        comm_range_m: config.worker.comm_range_m,
        selection: config.eval.action_selection,
    };
    let (result, _) = evaluate(&config.env, &maps, &policy, config.eval.seed).unwrap();
    eprintln!("{}: {result:?}", config.name);
    result.success_rate
}

#[test]
fn trpo_learns_the_crossing_task() {
    let mut config = crossing_without_meta_learning();
    config.name = "trpo-crossing".into();
    // The settings of `configs/presets/trpo.toml`.
    let preset = TrainConfig::load(&repo_root().join("configs/presets/trpo.toml")).unwrap();
    assert!(matches!(
        preset.learner.policy_update,
        PolicyUpdate::Trpo { .. }
    ));
    config.learner.policy_update = preset.learner.policy_update;
    let success = crossing_success(&config);
    assert!(success >= 0.8, "TRPO success {success} < 0.8");
}
