//! A fixed amount of simulator work (2000 batched steps of 64 episodes × 3 policy vessels) for
//! instruction-count profiling, which is repeatable on a noisy machine where timings are not:
//! `valgrind --tool=callgrind target/release/examples/profile_step` and divide the instructions
//! of `BatchEnv::step` by 2000 × 192 vessel-steps.

use std::sync::Arc;

use sacmrl_sim::{BatchEnv, EnvConfig, FixedScenario, fixtures::ring_crossing};

fn main() {
    let scenario = Arc::new(ring_crossing(3, 3000.0));
    let mut env =
        BatchEnv::new(EnvConfig::default(), 64, 3, scenario.clone()).expect("valid bench scenario");
    let mut source = FixedScenario(scenario);
    let mut out = env.new_output();
    let mut finished = 0;
    for step in 0..2000usize {
        let actions: Vec<u8> = (0..192).map(|i| ((i * 7 + step * 3) % 5) as u8).collect();
        env.step(&actions, &mut out, Some(&mut source))
            .expect("valid actions");
        finished += out.finished.len();
    }
    println!("{} vessel-steps, {finished} episodes finished", 2000 * 192);
}
