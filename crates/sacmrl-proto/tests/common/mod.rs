//! A real rollout worker over an in-process scheduler, run until a few meta-rollouts finish.

#![allow(dead_code)]

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use sacmrl_infer::{ModelConfig, PolicyWeights};
use sacmrl_proto::Expect;
use sacmrl_rollout::{MetaRollout, RolloutError, RolloutWorker, TaskSupplier, WorkerConfig};
use sacmrl_scheduler::{Scheduler, TaskConfig, TaskSpec};
use sacmrl_sim::EnvConfig;

/// Chunk length of the fixture's worker.
pub const CHUNK_STEPS: usize = 16;
/// Policy version of the fixture's weights.
pub const POLICY_VERSION: u64 = 5;

/// Hands out the in-process scheduler's tasks.
pub struct Sched(pub Scheduler);

impl TaskSupplier for Sched {
    fn next_task(&mut self) -> Result<TaskSpec, RolloutError> {
        Ok(self.0.lease(0)?)
    }
}

/// The scheduler of the fixture (water-area-a, K = 2, seed 1).
pub fn scheduler(env: &EnvConfig) -> Scheduler {
    let config = TaskConfig {
        generator: "water-area-a".into(),
        episodes_per_task: 2,
        fixed_z: Default::default(),
        scripted_controller: None,
    };
    Scheduler::new(config, &toml::Table::new(), env.clone(), 1).unwrap()
}

/// Random weights for `env` at [`POLICY_VERSION`].
pub fn weights(env: &EnvConfig) -> PolicyWeights {
    let model = ModelConfig::with_defaults(env.obs_dim());
    PolicyWeights::random_uniform(
        model,
        POLICY_VERSION,
        0.1,
        &mut ChaCha8Rng::seed_from_u64(3),
    )
    .unwrap()
}

/// Meta-rollouts of a real worker, with what a learner would expect of them.
pub struct Fixture {
    pub rollouts: Vec<MetaRollout>,
    pub expect: Expect,
}

/// Steps a worker (4 environments, chunks of 16 steps) until `n` meta-rollouts finished.
pub fn run_worker(n: usize) -> Fixture {
    let env = EnvConfig::default();
    let sched = scheduler(&env);
    let max_vessels = sched.max_vessels();
    let mut sched = Sched(sched);
    let weights = weights(&env);
    let cfg = WorkerConfig {
        n_envs: 4,
        chunk_steps: CHUNK_STEPS,
        ..WorkerConfig::default()
    };
    let expect = Expect {
        obs_dim: env.obs_dim(),
        hidden: weights.config.gru_hidden,
        n_vessels: max_vessels,
        z_dim: sacmrl_sim::generators::by_name("water-area-a")
            .unwrap()
            .dims()
            .len(),
        max_episodes: 2,
        max_chunks: 1000,
        max_chunk_steps: CHUNK_STEPS,
    };
    let mut worker = RolloutWorker::new(cfg, env, max_vessels, &weights, 9, &mut sched).unwrap();
    let mut rollouts = Vec::new();
    for _ in 0..5000 {
        rollouts.extend(worker.step(&mut sched).unwrap());
        if rollouts.len() >= n {
            break;
        }
    }
    assert!(rollouts.len() >= n, "only {} meta-rollouts", rollouts.len());
    Fixture { rollouts, expect }
}

/// The meta-rollout as the wire gives it back: episodes' `env_index` (not on the wire) is 0.
pub fn without_env_index(m: &MetaRollout) -> MetaRollout {
    let mut m = m.clone();
    for e in &mut m.episodes {
        e.env_index = 0;
    }
    m
}
