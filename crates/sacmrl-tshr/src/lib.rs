//! TSHR, the paper's Algorithm 1 ("task sampling method for high-risk encounter scenarios"): the
//! cross-entropy method over a bounded scenario vector z ∈ [0, 1]^d. Synchronous, no IO,
//! deterministic for a seed. The scheduler service hosts a [`TshrSampler`]; scenario generators
//! turn z into scenarios elsewhere. This crate only knows z vectors, task ids and scores.
//!
//! # Algorithm
//!
//! - **Family.** Each dimension is a mean-parameterised Beta(κφ_d, κ(1−φ_d)), κ fixed
//!   (`concentration`, default 2: φ = 0.5 is uniform), φ_d clipped to [phi_min, phi_max]
//!   = [0.02, 0.98]. φ0 (default all 0.5) is the nominal distribution.
//! - **Draw.** [`TshrSampler::draw_task`] draws from the mixture
//!   q = ns·p_φ0 + (1−ns)·p_φ, ns = `nominal_share` (default 0.2): a coin picks the component,
//!   then z is drawn from it and clipped to [1e-6, 1−1e-6] so log densities are finite. The
//!   importance weight w = p_φ0(z) / q(z) is computed in log space and fixed then. Weighting by the
//!   *mixture* rather than by the component that happened to be used keeps every draw, nominal
//!   ones included, an unbiased draw for nominal expectations (E_q(w f) = E_φ0(f)), and bounds
//!   every weight by 1/ns because q ≥ ns·p_φ0.
//! - **Report.** [`TshrSampler::report`] stores a task's score (the meta-rollout return: low score
//!   = high risk) under its id.
//! - **Refit.** Once `batch_size` (N, default 64) scores have arrived since the last refit, from
//!   whichever rounds their tasks were drawn in: the elite threshold is the importance-weighted
//!   `elite_quantile` (default 0.2) of those scores ([`weighted_quantile`]); each φ_d is refitted
//!   by weighted maximum likelihood over the elites with κ fixed, i.e. the root of
//!   Σ w_i [logit z_i − ψ(κφ) + ψ(κ(1−φ))] = 0, monotone in φ and solved by bisection; then
//!   φ ← s·φ_old + (1−s)·φ_new with s = `smoothing` (default 0.5), clipped; the round counter
//!   increments.
//! - **Ablation.** [`TshrMode::Uniform`] is SACMRL/TS: φ stays φ0, every weight is exactly 1,
//!   reports are still accepted and rounds counted.
//!
//! What φ converges to: with the weighted threshold and weighted refit, the large-N fixed point
//! is the Beta fit of the *nominal* low-score tail p_φ0(z | score ≤ q_α), not the single
//! lowest-score z. With κ = 2 every Beta(2φ, 2−2φ) other than the uniform is a monotone density,
//! so φ leans towards the high-risk end of each dimension but cannot form a bump at an interior
//! point; a larger κ gives a sharper family (and, with φ0 = 0.5, a non-uniform nominal).
//!
//! # Pitfalls this crate guards against
//!
//! - **Double risk-aversion.** A CVaR objective on top of a CEM sampler oversamples the tail and
//!   then filters it again. Every task carries w = p_φ0/q so the learner's q̂_α and loss can be
//!   computed under the nominal distribution; a nominal share of every batch keeps the whole
//!   nominal support sampled and the weights bounded.
//! - **Scores keyed by task id, never by arrival order.** Workers finish out of order. Pending
//!   scores live in a map ordered by id, so a round's refit is bit-identical whatever order its
//!   scores arrived in. Unknown ids, duplicate reports and non-finite scores are errors that
//!   change nothing.
//! - **Weights fixed at draw time.** A task drawn before φ changed keeps the weight of the
//!   proposal it was actually drawn from; that is what makes it an unbiased sample.
//!
//! # Persistence
//!
//! [`TshrState`] holds everything, including outstanding tasks and the scores of the round in
//! progress. Each task draws from its own ChaCha8 stream (seed, stream = task id), so the seed
//! and the next task id reproduce the random stream; a restored sampler continues bit-identically.
//!
//! # Non-goals
//!
//! - No IO, no async, no clocks: leases, deadlines, re-issuing expired leases and bounding the
//!   number of outstanding tasks belong to the scheduler service ([`TshrSampler::forget`] drops a
//!   task whose lease was abandoned for good).
//! - The soft-risk α schedule (α from 1 down to α_target) and the CVaR loss belong to the learner;
//!   it reuses [`weighted_quantile`] for q̂_α.
//! - Mapping z to scenarios belongs to the scenario generators.

mod beta;
mod config;
mod error;
mod quantile;
mod sampler;
mod special;

pub use config::{TshrConfig, TshrMode};
pub use error::TshrError;
pub use quantile::weighted_quantile;
pub use sampler::{
    ReportOutcome, RoundSummary, ScoredTaskRecord, Task, TaskId, TaskRecord, TshrSampler,
    TshrState, TshrStats,
};
