//! Learning happens: the embedded default config (one policy vessel crossing a keep-course
//! target on a collision course) trained for its budget reaches ≥ 90% success on 100 unseen
//! seeds and clearly beats the scripted goal-seeking controller on the same maps.

use std::path::Path;

use sacmrl_config::TrainConfig;
use sacmrl_sim::Controller;
use sacmrl_train::trainer::checkpoint_weights;
use sacmrl_train::{EvalController, evaluate, generate_maps, train};

fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/<name> lives two levels down")
}

#[test]
fn default_config_learns_to_avoid_a_crossing_vessel() {
    let config = TrainConfig::load(&repo_root().join("configs/train.toml"))
        .expect("configs/train.toml loads");
    let out = tempfile::tempdir().unwrap();
    let mut updates = 0;
    let outcome = train(
        &config,
        out.path(),
        None,
        &mut |_: &sacmrl_train::Progress| updates += 1,
    )
    .unwrap();
    assert_eq!(updates, config.run.updates);
    assert!(out.path().join("training.csv").exists() && out.path().join("training.png").exists());

    let maps = generate_maps(
        &config.task.generator,
        &config.task.fixed_z,
        100,
        config.eval.seed,
        &config.env,
    )
    .unwrap();
    let weights = checkpoint_weights(&outcome.checkpoint_dir).unwrap();
    let policy = EvalController::Policy {
        weights: Box::new(weights),
        comm_range_m: config.worker.comm_range_m,
        selection: config.eval.action_selection,
    };
    let (learned, _) = evaluate(&config.env, &maps, &policy, config.eval.seed).unwrap();
    let (scripted, _) = evaluate(
        &config.env,
        &maps,
        &EvalController::Scripted(Controller::GoalSeeking),
        config.eval.seed,
    )
    .unwrap();
    eprintln!("learned: {learned:?}\nscripted: {scripted:?}");
    assert!(
        learned.success_rate >= 0.9,
        "policy success {} < 0.9",
        learned.success_rate
    );
    assert!(
        learned.success_rate >= scripted.success_rate + 0.5,
        "policy {} vs goal-seeking {}",
        learned.success_rate,
        scripted.success_rate
    );
    assert!(learned.vessel_collisions * 5 < scripted.vessel_collisions.max(1));
}

#[test]
fn untrained_policy_does_not_pass_the_same_bar() {
    // The bar above must be able to fail: the initial (near-uniform) policy does not reach it.
    let config = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    let learner = sacmrl_learner::learner::Learner::new(
        config.model_config(),
        config.learner.clone(),
        config.seed,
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
        weights: Box::new(learner.weights().unwrap()),
        comm_range_m: 2000.0,
        selection: config.eval.action_selection,
    };
    let (untrained, _) = evaluate(&config.env, &maps, &policy, config.eval.seed).unwrap();
    assert!(
        untrained.success_rate < 0.9,
        "untrained success {}",
        untrained.success_rate
    );
}

#[test]
fn resume_continues_from_the_checkpoint() {
    let mut config = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    config.run.updates = 2;
    config.learner.meta_rollouts_per_update = 4;
    config.worker.n_envs = 4;
    let out = tempfile::tempdir().unwrap();
    let first = train(
        &config,
        out.path(),
        None,
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap();
    assert_eq!(first.final_progress.policy_version, 2);
    let saved = checkpoint_weights(&first.checkpoint_dir).unwrap();
    assert_eq!(saved.policy_version, 2);
    config.run.updates = 4;
    let second = train(
        &config,
        out.path(),
        Some(out.path()),
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap();
    assert_eq!(second.history.len(), 2, "two more updates");
    assert_eq!(second.final_progress.policy_version, 4);
    let csv = std::fs::read_to_string(out.path().join("training.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 4,
        "header + four updates across both runs"
    );
    // A different config is refused.
    config.learner.gamma = 0.5;
    let err = train(
        &config,
        out.path(),
        Some(out.path()),
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("different config"), "{err}");
    // Training into a directory that already holds a run, without resuming, is refused.
    let err = train(
        &config,
        out.path(),
        None,
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("already holds a run"), "{err}");
}

#[test]
fn presets_load_and_differ_as_documented() {
    let root = repo_root();
    let sacmrl = TrainConfig::load(&root.join("configs/presets/sacmrl.toml")).unwrap();
    let ts = TrainConfig::load(&root.join("configs/presets/sacmrl-ts.toml")).unwrap();
    let paper = TrainConfig::load(&root.join("configs/presets/paper.toml")).unwrap();
    assert!(sacmrl.learner.outer.uses_sgmra());
    assert!(!ts.learner.outer.uses_sgmra());
    assert_eq!(
        ts.sampler.get("mode").and_then(|v| v.as_str()),
        Some("uniform")
    );
    assert_eq!(
        sacmrl.sampler.get("mode").and_then(|v| v.as_str()),
        Some("cem")
    );
    assert!(sacmrl.task.fixed_z.is_empty());
    assert_eq!(
        (
            paper.learner.lr_policy,
            paper.learner.gamma,
            paper.learner.actor_lr,
            paper.learner.critic_lr,
            paper.learner.classifier_lr
        ),
        (0.002, 0.95, 0.01, 0.05, 0.005)
    );
    assert_eq!(paper.learner.epochs, 4);
    let mut a = sacmrl.clone();
    let mut b = ts.clone();
    a.name.clear();
    b.name.clear();
    a.sampler = b.sampler.clone();
    a.learner.outer = b.learner.outer;
    assert_eq!(
        a, b,
        "sacmrl-ts differs from sacmrl only in sampling and objective"
    );
}

#[test]
fn worker_threads_deliver_through_the_bounded_channel() {
    let mut config = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    config.run.updates = 3;
    config.run.workers = 2;
    config.run.queue_capacity = 2;
    config.learner.meta_rollouts_per_update = 4;
    config.worker.n_envs = 2;
    let out = tempfile::tempdir().unwrap();
    let outcome = train(
        &config,
        out.path(),
        None,
        &mut |_: &sacmrl_train::Progress| {},
    )
    .unwrap();
    assert_eq!(outcome.final_progress.policy_version, 3);
    assert!(outcome.final_progress.episodes >= 12);
    assert!(
        checkpoint_weights(&outcome.checkpoint_dir)
            .unwrap()
            .policy_version
            == 3
    );
}
