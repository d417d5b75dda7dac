//! Criterion benchmark of a full batched step (dynamics, collisions, observations, rewards,
//! resets) for 64 episodes of 3 policy vessels; `sacmrl bench sim` prints the same figure as
//! vessel-steps per second.

use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sacmrl_sim::{BatchEnv, EnvConfig, FixedScenario, fixtures::ring_crossing};

fn bench_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("batch_env_step");
    for (envs, vessels) in [(64usize, 3usize), (16, 8)] {
        let scenario = Arc::new(ring_crossing(vessels, 3000.0));
        let mut env = BatchEnv::new(EnvConfig::default(), envs, vessels, scenario.clone()).unwrap();
        let mut source = FixedScenario(scenario);
        let mut out = env.new_output();
        let actions: Vec<u8> = (0..envs * vessels).map(|i| (i * 7 % 5) as u8).collect();
        group.throughput(Throughput::Elements((envs * vessels) as u64));
        group.bench_function(format!("{envs}x{vessels}"), |b| {
            b.iter(|| env.step(&actions, &mut out, Some(&mut source)).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
