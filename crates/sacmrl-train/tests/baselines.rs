//! Each baseline of the paper's comparisons is checked on its own terms: trained like the
//! embedded default (the crossing task, its budget), it learns the task (≥ 80% success on 100
//! unseen seeds), so a weak baseline in the paper's experiment is not a broken one.

use std::path::Path;

use sacmrl_config::TrainConfig;
use sacmrl_config::objectives::OuterCombination;
use sacmrl_config::{Critic, PolicyUpdate};
use sacmrl_train::trainer::checkpoint_weights;
use sacmrl_train::{EvalController, evaluate, generate_maps, train};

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

/// The crossing task with the centralised critic, MA2CL and the communication range of
/// `preset` (`mappo.toml` or `ma2cl.toml`).
fn crossing_as(preset: &str) -> TrainConfig {
    let mut config = crossing_without_meta_learning();
    config.name = format!("{preset}-crossing");
    let preset =
        TrainConfig::load(&repo_root().join(format!("configs/presets/{preset}.toml"))).unwrap();
    assert!(matches!(preset.learner.critic, Critic::Centralised { .. }));
    config.learner.critic = preset.learner.critic;
    config.learner.ma2cl = preset.learner.ma2cl;
    config.worker.comm_range_m = preset.worker.comm_range_m;
    config
}

#[test]
fn mappo_learns_the_crossing_task() {
    let config = crossing_as("mappo");
    assert!(config.learner.ma2cl.is_none());
    let success = crossing_success(&config);
    assert!(success >= 0.8, "MAPPO success {success} < 0.8");
}

#[test]
fn ma2cl_learns_the_crossing_task() {
    let config = crossing_as("ma2cl");
    assert!(config.learner.ma2cl.is_some());
    let success = crossing_success(&config);
    assert!(success >= 0.8, "MA2CL success {success} < 0.8");
}

#[test]
fn msccadrl_learns_the_crossing_task() {
    let mut config = crossing_without_meta_learning();
    config.name = "msccadrl-crossing".into();
    let preset = TrainConfig::load(&repo_root().join("configs/presets/msccadrl.toml")).unwrap();
    assert!(preset.model.noisy_actor && preset.model.attention_heads > 1);
    config.model.attention_heads = preset.model.attention_heads;
    config.model.noisy_actor = preset.model.noisy_actor;
    config.learner.inner = preset.learner.inner.clone();
    let success = crossing_success(&config);
    assert!(success >= 0.8, "MSCCADRL success {success} < 0.8");
}
