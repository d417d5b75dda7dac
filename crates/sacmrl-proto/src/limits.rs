//! The plausible ranges of every number in a pushed meta-rollout, in one place.
//!
//! [`crate::meta_rollout_from_proto`] holds each header field and each tensor element to these
//! bounds (besides being finite), so that no value a client sends can make the learner's
//! update overflow. They are deliberately generous — orders of magnitude above anything the
//! built-in simulator, reward presets and network produce — and tight enough that the
//! learner's arithmetic (squared value errors, `exp` of log-probability differences in `f32`,
//! weighted sums in `f64`) stays finite. The learner's own non-finite guard
//! (`sacmrl_learner::learner::Learner::update`) catches what gets through anyway.
//!
//! Exact rules that are not bounds (checked in the same gate): masks (`active`, `comm_mask`,
//! `prev_done`, `done`) are 0 or 1; `action` is in `0..N_ACTIONS`, `prev_action` in
//! `-1..N_ACTIONS`; `behaviour_log_prob` ≤ 0; every chunk has the run's vessel count
//! (`Expect::n_vessels`); `z` has the generator's length (`Expect::z_dim`) with every element
//! in [0, 1]; `meta_return` equals the sum over episodes of the mean policy-vessel return.

/// Largest |reward| of one vessel-step (`reward`, `prev_reward`). The built-in presets give at
/// most a collision penalty of 10 per step; 1e4 leaves room for configs with larger terms while
/// a return of `max_steps` such rewards (≤ 1e7 for 1,000 steps) squared stays far inside `f32`.
pub const MAX_ABS_STEP_REWARD: f32 = 1e4;

/// Largest |behaviour value| (the critic's estimate the worker recorded,
/// `behaviour_value`): a discounted sum of at most [`MAX_ABS_STEP_REWARD`] per step, with
/// γ ≤ 0.99 that is ≤ 1e6.
pub const MAX_ABS_VALUE: f32 = 1e6;

/// Smallest behaviour log-probability (`behaviour_log_prob`, which is ≤ 0). A sampled action of
/// probability below e^−50 ≈ 2e−22 does not happen in practice, and the PPO ratio
/// exp(log π − log μ) of anything lower can overflow `f32` (e^88.7 = `f32::MAX`).
pub const MIN_BEHAVIOUR_LOG_PROB: f32 = -50.0;

/// Largest |element| of the recurrent state at a chunk start (`h0`). A GRU's state is a convex
/// combination of tanh outputs, so it lies in [−1, 1]; the slack absorbs rounding.
pub const MAX_ABS_HIDDEN: f32 = 1.0 + 1e-3;

/// Largest |observation feature| (`obs`). The features are normalised (distances over ranges,
/// angles in radians, speeds over maximum speeds); 1e6 is far above any of them.
pub const MAX_ABS_OBS: f32 = 1e6;

/// Largest |return| of one vessel's episode (`episode_return`) and of a whole meta-rollout
/// (`meta_return`): K episodes of up to [`MAX_ABS_STEP_REWARD`] per step.
pub const MAX_ABS_RETURN: f64 = 1e9;

/// Largest importance weight p_φ0(z)/p_φ(z) of a task (`importance_weight`, which is > 0). The
/// learner sums weights of a batch in `f64`; 1e12 keeps those sums and the weighted quantile
/// exact enough.
pub const MAX_IMPORTANCE_WEIGHT: f64 = 1e12;

/// Largest episode duration (`duration_s`): 1e7 s is 115 days of simulated time.
pub const MAX_DURATION_S: f64 = 1e7;

/// Largest path length of one vessel's episode (`path_length_m`).
pub const MAX_PATH_LENGTH_M: f64 = 1e9;

/// Relative tolerance of the `meta_return` consistency check (worker and learner sum the same
/// `f64` values; other clients may sum in another order).
pub const META_RETURN_REL_TOLERANCE: f64 = 1e-6;
