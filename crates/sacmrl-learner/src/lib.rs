//! The learner: the SACMRL policy network in tch (libtorch), its losses and its updates.
//!
//! tch lives in this crate only: rollout workers run the exported weights through
//! `sacmrl-infer` (pure Rust) and never link libtorch.

pub mod learner;
pub mod model;
pub mod objectives;

use std::sync::Mutex;

/// Held while libtorch's random generator is seeded and drawn from.
static TORCH_RNG: Mutex<()> = Mutex::new(());

/// Runs `f` with libtorch's random generator seeded with `seed`, while no other caller of
/// this function in the process draws from it.
///
/// libtorch's CPU generator is one per process: two threads that each seed it and then
/// initialise a network interleave their draws, and neither gets the weights its seed
/// promises. Every seeded initialisation in this crate (the learner's, the tests') goes
/// through here, so a seed gives the same weights however many run at once.
pub fn with_seeded_torch_rng<T>(seed: i64, f: impl FnOnce() -> T) -> T {
    // A panic elsewhere under the lock leaves nothing to repair: the generator is re-seeded.
    let _held = TORCH_RNG
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    tch::manual_seed(seed);
    f()
}

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_links_and_runs() {
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let s: f64 = t.sum(tch::Kind::Float).double_value(&[]);
        assert_eq!(s, 6.0);
    }
}
