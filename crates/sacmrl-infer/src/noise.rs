//! NoisyNet's factorised Gaussian noise for the actor head (`ModelConfig::noisy_actor`).
//!
//! The noise of a vessel is a pure function of the task and the vessel slot, so that the
//! rollout worker that acts with it and the learner that recomputes the same logits draw the
//! same values without sending them: one draw per meta-rollout and vessel (NoisyNet-A3C
//! samples once per rollout segment), from a ChaCha8 stream of its own.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Keeps the noise streams apart from any other use of a task id as a seed.
const NOISE_STREAM_BASE: u64 = 0x4E01_5E00_0000_0000;

/// `f(ε)` of the factorised noise of one vessel: `input` `[H]`, `output` `[A]`, with
/// `f(x) = sgn(x)·√|x|` applied.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorNoise {
    pub input: Vec<f32>,
    pub output: Vec<f32>,
}

/// The noise of the vessel in `slot` during the meta-rollout of task `task_id`, for a head
/// of `hidden` inputs and `n_actions` outputs.
pub fn actor_noise(task_id: u64, slot: usize, hidden: usize, n_actions: usize) -> ActorNoise {
    let mut rng = ChaCha8Rng::seed_from_u64(task_id);
    rng.set_stream(NOISE_STREAM_BASE + slot as u64);
    let mut draw = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                let x: f32 = rng.sample(StandardNormal);
                x.signum() * x.abs().sqrt()
            })
            .collect()
    };
    let input = draw(hidden);
    let output = draw(n_actions);
    ActorNoise { input, output }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_a_function_of_task_and_slot() {
        let a = actor_noise(7, 1, 64, 5);
        assert_eq!(a, actor_noise(7, 1, 64, 5));
        assert_ne!(a, actor_noise(7, 2, 64, 5));
        assert_ne!(a, actor_noise(8, 1, 64, 5));
        assert_eq!((a.input.len(), a.output.len()), (64, 5));
        // f(ε) of standard normals: E[f(ε)²] = E|ε| = √(2/π) ≈ 0.80.
        let many: Vec<f32> = (0..200)
            .flat_map(|t| actor_noise(t, 0, 64, 5).input)
            .collect();
        let second = many.iter().map(|x| x * x).sum::<f32>() / many.len() as f32;
        assert!((second - 0.798).abs() < 0.03, "{second}");
    }
}
