//! Pure-Rust inference of the SACMRL policy network, and the policy-weights file format.
//!
//! # Why this crate exists
//!
//! Rollout workers step many environments and must choose every vessel's rudder command each
//! step. Linking libtorch into them would make every worker image gigabytes larger and tie them
//! to one libtorch build. So the learner (tch, `sacmrl-learner`) exports its weights as a
//! [`PolicyWeights`] snapshot, and workers run the same network here on plain `f32` with
//! nalgebra. A parity test (`crates/sacmrl-learner/tests/parity.rs`) keeps the two
//! implementations equal to 1e-5 over chained recurrent steps.
//!
//! # Design decisions
//!
//! - One forward step at a time ([`Policy::forward_step`]): workers are step-driven, and the
//!   recurrent state `h` is theirs to carry (reset only at the start of a meta-rollout).
//! - Batched over all `N = B·V` vessel slots: each layer is one matrix-matrix product on an
//!   `F × N` column-major matrix, which is byte-for-byte the row-major `[B, V, F]` layout the
//!   caller uses, so inputs and outputs need no transposes. Attention, the only part that mixes
//!   slots, runs per environment (V×V).
//! - No allocation in the hot path: [`StepOutputs`] owns the outputs and the scratch buffers
//!   and is reused; it is resized only when the batch shape changes.
//! - Weights are validated completely on load (every tensor name and shape against the
//!   [`ModelConfig`] in the file's header), so a forward step cannot fail on weights, only on
//!   caller inputs of the wrong length.
//! - The weights format is versioned (magic `SACMRLW\0`, `u32` version, JSON header, raw
//!   little-endian `f32`), self-describing and strict: one valid encoding per snapshot.
//! - Sampling is deterministic for a seeded RNG (`rand_chacha::ChaCha8Rng` in the workers).
//!
//! # Non-goals
//!
//! - Training, gradients, or the learner-only outputs (the counterfactual values that label
//!   the initiation gate): those live in the tch model.
//! - GPUs, SIMD intrinsics or threads: a worker runs one `Policy` per thread and parallelises
//!   over threads itself.
//! - Reading other formats (safetensors, PyTorch pickles) or older weight versions: there are
//!   none yet.
//! - Async or IO beyond reading and atomically writing one weights file.

mod config;
mod error;
mod noise;
mod policy;
mod sampling;
mod weights;

pub use config::{ModelConfig, tensor_names};
pub use error::InferError;
pub use noise::{ActorNoise, actor_noise};
pub use policy::{Policy, StepInputs, StepOutputs};
pub use sampling::{greedy_action, log_softmax, sample_action};
pub use weights::{FORMAT_VERSION, MAGIC, PolicyWeights, WeightTensor};
