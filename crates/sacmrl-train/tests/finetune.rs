//! `run.init_from`, what `sacmrl finetune` sets: a run that starts from another run's policy
//! (meta-testing), with its own optimiser, counters and sampler, and that resumes as its own run.

mod common;

use sacmrl_config::TrainConfig;
use sacmrl_train::checkpoint::{self, Resume};
use sacmrl_train::{Progress, train};

use common::{serial, small_config};

fn tensors(w: &sacmrl_infer::PolicyWeights) -> Vec<(String, Vec<f32>)> {
    w.tensors
        .iter()
        .map(|(name, t)| (name.clone(), t.data.clone()))
        .collect()
}

#[test]
fn a_finetuning_starts_from_the_source_policy_and_resumes_as_its_own_run() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let (source_dir, tuned_dir) = (dir.path().join("source"), dir.path().join("tuned"));

    // The source: two updates of the small default run (the crossing task).
    let source_config = small_config(2, 1);
    train(&source_config, &source_dir, None, &mut |_: &Progress| {}).unwrap();
    let source = checkpoint::read_weights(&source_dir).unwrap();
    assert_eq!(source.policy_version, 2);

    // The fine-tuning: another task family and seed, the same network and observation.
    let mut config: TrainConfig = small_config(2, 1);
    config.seed = 99;
    config.task.generator = "water-area-a".into();
    let fresh = checkpoint::restore(&config, &tuned_dir, Resume::Never).unwrap();
    assert_ne!(
        tensors(&fresh.learner.weights().unwrap()),
        tensors(&source),
        "a fresh learner of this seed already holds the source's weights: the test proves nothing"
    );
    config.run.init_from = Some(source_dir.clone());
    let restored = checkpoint::restore(&config, &tuned_dir, Resume::Never).unwrap();
    assert!(restored.resumed_from.is_none());
    assert_eq!(restored.learner.policy_version(), 0, "a run of its own");
    assert_eq!(restored.manifest, checkpoint::Manifest::fresh(99));
    assert_eq!(
        tensors(&restored.learner.weights().unwrap()),
        tensors(&source)
    );
    // A policy file works as well, and so does a checkpoint directory.
    for path in [
        source_dir.join("checkpoint"),
        source_dir.join("checkpoint").join(checkpoint::POLICY),
    ] {
        config.run.init_from = Some(path);
        let r = checkpoint::restore(&config, &tuned_dir, Resume::Never).unwrap();
        assert_eq!(tensors(&r.learner.weights().unwrap()), tensors(&source));
    }
    config.run.init_from = Some(source_dir.clone());

    // Trained: the run learns from there and records where it started.
    let outcome = train(&config, &tuned_dir, None, &mut |_: &Progress| {}).unwrap();
    assert_eq!(outcome.final_progress.update, 2);
    let tuned = checkpoint::read_weights(&tuned_dir).unwrap();
    assert_eq!(tuned.policy_version, 2);
    assert_ne!(
        tensors(&tuned),
        tensors(&source),
        "two updates changed nothing"
    );
    let saved = checkpoint::read_config(&tuned_dir).unwrap();
    assert_eq!(saved.run.init_from.as_deref(), Some(source_dir.as_path()));

    // Resumed: from its own checkpoint (version 2 onwards), not from the source again.
    config.run.updates = 3;
    let restored = checkpoint::restore(&config, &tuned_dir, Resume::From(&tuned_dir)).unwrap();
    assert_eq!(restored.learner.policy_version(), 2);
    assert_eq!(
        tensors(&restored.learner.weights().unwrap()),
        tensors(&tuned)
    );
}

#[test]
fn a_source_with_another_network_or_observation_is_refused() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let source_dir = dir.path().join("source");
    let source_config = small_config(1, 1);
    train(&source_config, &source_dir, None, &mut |_: &Progress| {}).unwrap();

    let mut wider = small_config(1, 1);
    wider.model.gru_hidden += 8;
    let mut more_rays = small_config(1, 1);
    more_rays.env.observation.land_rays += 4;
    for (mut config, section) in [(wider, "[model]"), (more_rays, "[env.observation]")] {
        config.validate().unwrap();
        config.run.init_from = Some(source_dir.clone());
        let err = checkpoint::restore(&config, &dir.path().join("tuned"), Resume::Never)
            .unwrap_err()
            .to_string();
        assert!(err.contains(section), "{err}");
    }
    // A path without a policy says so.
    let mut config = small_config(1, 1);
    config.run.init_from = Some(dir.path().join("nothing-here"));
    let err = checkpoint::restore(&config, &dir.path().join("tuned"), Resume::Never)
        .unwrap_err()
        .to_string();
    assert!(err.contains("run.init_from"), "{err}");
}

/// Meta-testing as documented: the Water Area B preset continues the shipped `sacmrl` policy
/// (its network and observation are that preset's) on the perturbed `water-area-b` tasks, all
/// three vessels acting, made small here (one update of 4 meta-rollouts).
#[test]
fn the_water_area_b_preset_finetunes_the_shipped_sacmrl_policy() {
    let _g = serial();
    let root = common::repo_root();
    let mut config =
        TrainConfig::load(&root.join("configs/presets/sacmrl-finetune-water-area-b.toml")).unwrap();
    assert_eq!(config.task.generator, "water-area-b");
    config.run.updates = 1;
    config.learner.meta_rollouts_per_update = 4;
    config.learner.epochs = 1;
    config.worker.n_envs = 4;
    config
        .sampler
        .insert("batch_size".into(), toml::Value::Integer(4));
    config.run.init_from = Some(root.join("policies/sacmrl"));
    let dir = tempfile::tempdir().unwrap();
    let source = checkpoint::read_weights(&root.join("policies/sacmrl")).unwrap();
    let outcome = train(&config, dir.path(), None, &mut |_: &Progress| {}).unwrap();
    let last = outcome.history.last().unwrap();
    assert_eq!(last.episodes, 4 * u64::from(config.task.episodes_per_task));
    // All three vessels are policy vessels: every vessel-step is an agent step.
    assert_eq!(last.agent_steps, last.vessel_steps);
    assert!(
        last.success_rate > 0.5,
        "the meta-trained policy starts competent: {last:?}"
    );
    let tuned = checkpoint::read_weights(dir.path()).unwrap();
    assert_ne!(
        tensors(&tuned),
        tensors(&source),
        "one update changed nothing"
    );
}
