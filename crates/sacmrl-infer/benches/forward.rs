//! Benchmark of one policy forward step for 192 vessel slots (32 environments × 6 vessels) at
//! the paper's sizes: 52 observation values, 64-wide encoder, thought and GRU.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sacmrl_infer::{ModelConfig, Policy, PolicyWeights, StepInputs, StepOutputs};

fn forward_step(c: &mut Criterion) {
    let (n_envs, n_vessels) = (32, 6);
    let n_slots = n_envs * n_vessels;
    let config = ModelConfig::with_defaults(52);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let weights = PolicyWeights::random_uniform(config.clone(), 0, 0.2, &mut rng).unwrap();
    let policy = Policy::new(&weights).unwrap();

    let obs: Vec<f32> = (0..n_slots * config.obs_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let prev_action: Vec<i64> = (0..n_slots).map(|_| rng.random_range(-1..5)).collect();
    let prev_reward: Vec<f32> = (0..n_slots).map(|_| rng.random_range(-1.0..0.0)).collect();
    let prev_done = vec![0.0; n_slots];
    // Everyone hears everyone else in its environment: the most attention work.
    let comm_mask: Vec<f32> = (0..n_slots * n_vessels)
        .map(|i| {
            let (receiver, sender) = ((i / n_vessels) % n_vessels, i % n_vessels);
            if receiver == sender { 0.0 } else { 1.0 }
        })
        .collect();
    let inputs = StepInputs {
        n_envs,
        n_vessels,
        obs: &obs,
        prev_action: &prev_action,
        prev_reward: &prev_reward,
        prev_done: &prev_done,
        comm_mask: &comm_mask,
    };
    let mut h: Vec<f32> = (0..n_slots * config.gru_hidden)
        .map(|_| rng.random_range(-0.5..0.5))
        .collect();
    let mut out = StepOutputs::new();

    c.bench_function("forward_step 192 slots obs 52 hidden 64", |b| {
        b.iter(|| {
            policy.forward_step(&inputs, &h, &mut out).unwrap();
            h.copy_from_slice(out.h_next());
        })
    });
}

criterion_group!(benches, forward_step);
criterion_main!(benches);
