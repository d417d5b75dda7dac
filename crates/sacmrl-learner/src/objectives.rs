//! The learner's objectives on plain tensors: GAE, the inner-loop actor-critic loss, the SGMRA
//! CVaR policy gradient (paper Eq. 10), the soft-risk schedule and how the two losses combine.
//!
//! Nothing here knows the network: the model produces log-probabilities, values and entropies
//! as tensors and these functions turn them into scalar losses whose autograd gradients are the
//! ones written below. All losses are *minimised*.
//!
//! # Inner loop (paper §3.1, DESIGN §3): recurrent PPO-style actor-critic
//!
//! Per valid agent step `j` (shapes `[N]`, `N` = flattened steps × agents), with
//! `r_j = exp(log π_θ(a_j|s̃_j) − log μ(a_j|s̃_j))` the ratio to the behaviour policy `μ` that
//! collected the data, `Â_j` the (optionally normalised) GAE advantage, `m_j ∈ {0, 1}` the mask
//! and `u_j ≥ 0` the optional sample weight (1 when absent), `n = Σ_j m_j`:
//!
//! ```text
//! L_policy  = −(1/n) Σ_j m_j u_j · min(r_j Â_j, clip(r_j, 1−ε, 1+ε) Â_j)
//! L_value   =  (1/n) Σ_j m_j u_j · ½ (V_θ(s̃_j) − G_j)²            (or the clipped form below)
//! H         =  (1/n) Σ_j m_j u_j · H[π_θ(·|s̃_j)]
//! L_inner   =  L_policy + c_v L_value − c_H H
//! ```
//!
//! With `value_clip = Some(δ)` the value term is `½ max((V − G)², (V_old + clip(V − V_old, −δ, δ) − G)²)`.
//! The denominator is the number of valid steps, not `Σ m u`: weights with mean 1 over the whole
//! batch (as [`tail_sample_weights`] returns) then keep the loss on the scale of the unweighted
//! one, and a minibatch that happens to hold no weighted step contributes zero instead of 0/0.
//!
//! GAE ([`gae`]) gives `δ_t = r_t + γ V(s_{t+1})(1 − d_t) − V(s_t)`,
//! `Â_t = δ_t + γλ(1 − d_t) Â_{t+1}`, `G_t = Â_t + V(s_t)`; `d_t` = the episode ended at step
//! `t`. Value targets never bootstrap across an episode boundary even though, RL²-style, the
//! recurrent state carries on into the next episode of the same meta-rollout.
//!
//! # Outer loop: SGMRA (paper §3.4, Eq. 10), the CVaR policy gradient on meta-rollouts
//!
//! For `N` tasks, `M` meta-rollouts each of `K` episodes of at most `T` steps:
//!
//! ```text
//! ∇_θ J_α ≈ 1/(α N) Σ_{i=1..N} 1[R_i ≤ q̂_α] Σ_{m=1..M} g_{i,m}
//! g_{i,m} = (R_{i,m} − b) Σ_{k=1..K} Σ_{t=1..T} ∇_θ log π_θ(a_{i,m,k,t} | s̃_{i,m,k,t})
//! ```
//!
//! `R_{i,m}` is the return of meta-rollout `m` of task `i` summed over its `K` episodes,
//! `R_i = (1/M) Σ_m R_{i,m}` the task return. Tasks drawn by the TSHR sampler from `D_φ` carry
//! importance weights `w_i = p_φ0(z_i)/p_φ(z_i)` so that the estimator targets the CVaR of the
//! *nominal* task distribution instead of being risk-averse twice (oversampled tail, then filtered
//! again). The weighted estimator, with `W = Σ_i w_i`, is
//!
//! ```text
//! q̂_α      = weighted α-quantile of {R_i} with weights {w_i}   (sacmrl_tshr::weighted_quantile)
//! L_sgmra  = −1/(α W) Σ_i w_i 1[R_i ≤ q̂_α] Σ_m (R_{i,m} − b) · ℓ_{i,m}
//! ℓ_{i,m}  = Σ_k Σ_t log π_θ(a_{i,m,k,t} | s̃_{i,m,k,t})        (log_prob_sums, [N, M])
//! ```
//!
//! so `−∇_θ L_sgmra` is Eq. 10 exactly (with all `w_i = 1`, `W = N`). `q̂_α`, the tail indicator and
//! the baseline are computed on the host from detached returns: they are constants for autograd,
//! as Eq. 10 requires (`b` independent of θ). The gradient scales with `M` (Eq. 10 sums, it does
//! not average, over meta-rollouts) and with the number of steps in `ℓ`; the combination
//! coefficient absorbs that.
//!
//! Baselines ([`Baseline`]): `Quantile` (`b = q̂_α`, the CVaR policy-gradient choice of Tamar et
//! al.: tail returns below the quantile are pushed down hardest; default), `TailMean` (`b` = the
//! weighted mean of the tail task returns, i.e. the CVaR estimate), `Zero`, `Fixed(b)`.
//!
//! The soft-risk schedule ([`soft_risk_alpha`]) anneals `α` from 1 (the plain mean objective) to
//! `α_target` over the first part of training, so that early on, while the policy is poor
//! everywhere, all tasks contribute gradient.
//!
//! # Combining the loops ([`OuterCombination`])
//!
//! - `Sum { sgmra_coef }` (default): `L = L_inner + sgmra_coef · L_sgmra`. The inner actor-critic
//!   loss keeps the dense, low-variance per-step learning signal of the critic on *all* tasks; the
//!   SGMRA term adds the risk-sensitive outer gradient on the tail tasks, as the paper's two loops
//!   both update the one policy. Eq. 10 alone is a REINFORCE estimator on whole meta-rollouts
//!   (variance grows with `K·T`) and discards `1 − α` of the data, so it learns slowly on its own.
//!   The default coefficient (0.01) compensates for `L_sgmra` summing log-probabilities over the
//!   `M·K·T` steps of a task while `L_inner` averages over steps; tune it from the logged
//!   gradient norms of the two terms.
//! - `TailWeightedInner` (CeSoR-style): no separate SGMRA term; the inner loss gets per-step weights
//!   `w_i 1[R_i ≤ q̂_α] / (α · mean_j w_j)` from the step's task ([`tail_sample_weights`]), so only
//!   tail tasks drive the update, through the critic's advantages. Lower variance than Eq. 10,
//!   but it is not the paper's estimator; pick it when the SGMRA gradient is too noisy.
//! - `InnerOnly`: the `sacmrl-ts` ablation (uniform tasks, mean objective, no SGMRA).

use tch::{Device, Kind, Tensor};
use thiserror::Error;

pub use sacmrl_config::objectives::{
    Baseline, DEFAULT_SGMRA_COEF, InnerLossConfig, InvalidParameter, OuterCombination,
};

/// Errors of the objective functions: bad shapes, kinds or parameters, named with their values.
#[derive(Debug, Error)]
pub enum ObjectiveError {
    #[error("`{argument}` has length {actual}, expected {expected}")]
    LengthMismatch {
        argument: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("`{argument}` has shape {actual:?}, expected {expected}")]
    ShapeMismatch {
        argument: &'static str,
        expected: String,
        actual: Vec<i64>,
    },
    #[error("`{argument}` is empty")]
    Empty { argument: &'static str },
    #[error("`{argument}` has kind {kind:?}, expected {expected}")]
    UnsupportedKind {
        argument: &'static str,
        kind: Kind,
        expected: &'static str,
    },
    #[error("`{argument}` is on device {device:?}, expected {expected:?}")]
    DeviceMismatch {
        argument: &'static str,
        device: Device,
        expected: Device,
    },
    #[error("`{argument}`[{index}] = {value} is not finite")]
    NonFinite {
        argument: &'static str,
        index: usize,
        value: f64,
    },
    #[error("`{argument}`[{index}] = {value} is negative")]
    NegativeWeight {
        argument: &'static str,
        index: usize,
        value: f64,
    },
    #[error("`{argument}` sums to {sum}, expected a positive sum")]
    NonPositiveWeightSum { argument: &'static str, sum: f64 },
    #[error("risk level `alpha` = {alpha} is outside (0, 1]")]
    AlphaOutOfRange { alpha: f64 },
    #[error("`{name}` = {value} is invalid, expected {expected}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("`mask` holds a value other than 0 or 1")]
    MaskNotBinary,
    #[error("`mask` marks no valid entry among {len}")]
    NoValidEntries { len: usize },
    #[error("`actions` holds {action}, expected an action in 0..{n_actions}")]
    ActionOutOfRange { action: i64, n_actions: i64 },
    #[error("outer combination `{combination}` {problem}")]
    CombinationMismatch {
        combination: &'static str,
        problem: &'static str,
    },
    #[error("weighted quantile of the task returns failed")]
    Quantile(#[from] sacmrl_tshr::TshrError),
    #[error("libtorch operation failed")]
    Torch(#[from] tch::TchError),
}

/// A config hyperparameter outside its range (checked in `sacmrl-config`).
impl From<InvalidParameter> for ObjectiveError {
    fn from(e: InvalidParameter) -> Self {
        Self::InvalidParameter {
            name: e.name,
            value: e.value,
            expected: e.expected,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GAE
// ---------------------------------------------------------------------------------------------

/// Generalised advantage estimation for one sequence of `S` steps.
///
/// `values[t]` = V(s_t), `bootstrap_value` = V(s_S) after the last step (used only when the last
/// step did not end an episode), `dones[t]` = the episode ended at step `t`. Returns
/// `(advantages, returns)`, both `[S]`, with `returns = advantages + values` (the λ-return).
/// An episode that ends by the step limit is treated as terminal too: the state after it is not
/// in the sequence (the next episode of the meta-rollout starts there), so there is nothing to
/// bootstrap from.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    bootstrap_value: f32,
    dones: &[bool],
    gamma: f32,
    lambda: f32,
) -> Result<(Vec<f32>, Vec<f32>), ObjectiveError> {
    gae_batched(rewards, values, &[bootstrap_value], dones, gamma, lambda)
}

/// GAE over `B` sequences stored row-major as `[S, B]` (index `t * B + b`), `B` =
/// `bootstrap_values.len()`. Each column is an independent sequence, exactly as [`gae`].
pub fn gae_batched(
    rewards: &[f32],
    values: &[f32],
    bootstrap_values: &[f32],
    dones: &[bool],
    gamma: f32,
    lambda: f32,
) -> Result<(Vec<f32>, Vec<f32>), ObjectiveError> {
    check_unit_interval("gamma", f64::from(gamma))?;
    check_unit_interval("lambda", f64::from(lambda))?;
    let n_envs = bootstrap_values.len();
    if n_envs == 0 {
        return Err(ObjectiveError::Empty {
            argument: "bootstrap_values",
        });
    }
    if !rewards.len().is_multiple_of(n_envs) {
        return Err(ObjectiveError::LengthMismatch {
            argument: "rewards",
            expected: rewards.len().div_ceil(n_envs) * n_envs,
            actual: rewards.len(),
        });
    }
    check_len("values", values.len(), rewards.len())?;
    check_len("dones", dones.len(), rewards.len())?;
    check_finite_f32("rewards", rewards)?;
    check_finite_f32("values", values)?;
    check_finite_f32("bootstrap_values", bootstrap_values)?;

    let n_steps = rewards.len() / n_envs;
    let gamma = f64::from(gamma);
    let gamma_lambda = gamma * f64::from(lambda);
    let mut advantages = vec![0.0f32; rewards.len()];
    let mut returns = vec![0.0f32; rewards.len()];
    for (env, &bootstrap_value) in bootstrap_values.iter().enumerate() {
        // Accumulate in f64: long sequences with γλ close to 1 lose precision in f32.
        let mut next_value = f64::from(bootstrap_value);
        let mut next_advantage = 0.0f64;
        for step in (0..n_steps).rev() {
            let index = step * n_envs + env;
            let continues = if dones[index] { 0.0 } else { 1.0 };
            let value = f64::from(values[index]);
            let delta = f64::from(rewards[index]) + gamma * next_value * continues - value;
            let advantage = delta + gamma_lambda * continues * next_advantage;
            advantages[index] = advantage as f32;
            returns[index] = (advantage + value) as f32;
            next_value = value;
            next_advantage = advantage;
        }
    }
    Ok((advantages, returns))
}

/// Off-policy targets for one sequence of `S` steps collected by a behaviour policy μ and
/// evaluated under the learner's current (proximal) policy π and critic V: V-trace value
/// targets (Espeholt et al. 2018) and the matching λ-advantages.
///
/// `weights[t]` = π(a_t|s_t)/μ(a_t|s_t) (untruncated), `values[t]` = V(s_t) of the current
/// critic, `dones` and the bootstrap as in [`gae`] (nothing bootstraps across an episode end).
/// With `ρ_t = min(ρ̄, w_t)`, `c_t = min(c̄, w_t)`, `δ_t = r_t + γ V_{t+1}(1 − d_t) − V_t`:
///
/// ```text
/// D_t  = ρ_t δ_t + γλ (1 − d_t) c_t D_{t+1}      value target  v_t = V_t + D_t
/// Â_t  = δ_t + γλ (1 − d_t) D_{t+1}              advantage of a_t under π
/// ```
///
/// `Â_t` estimates `Q^π(s_t, a_t) − V^π(s_t)` from `r_t + γ v_{t+1}` with GAE's λ weighting;
/// the action's own importance weight is the loss's (PPO's ratio against μ), not here.
/// With every `w_t = 1` (data of the current policy) both are exactly [`gae`]'s. Returns
/// `(advantages, value_targets)`.
#[allow(clippy::too_many_arguments)]
pub fn vtrace_gae(
    rewards: &[f32],
    values: &[f32],
    bootstrap_value: f32,
    dones: &[bool],
    weights: &[f32],
    gamma: f32,
    lambda: f32,
    truncation: VtraceTruncation,
) -> Result<(Vec<f32>, Vec<f32>), ObjectiveError> {
    check_unit_interval("gamma", f64::from(gamma))?;
    check_unit_interval("lambda", f64::from(lambda))?;
    check_len("values", values.len(), rewards.len())?;
    check_len("dones", dones.len(), rewards.len())?;
    check_len("weights", weights.len(), rewards.len())?;
    check_finite_f32("rewards", rewards)?;
    check_finite_f32("values", values)?;
    check_finite_f32("bootstrap_value", &[bootstrap_value])?;
    check_finite_f32("weights", weights)?;
    if weights.iter().any(|&w| w < 0.0) {
        return Err(ObjectiveError::InvalidParameter {
            name: "weights",
            value: weights.iter().copied().fold(f32::INFINITY, f32::min).into(),
            expected: "importance weights ≥ 0",
        });
    }
    let (rho_bar, c_bar) = (truncation.rho_bar, truncation.c_bar);
    let gamma = f64::from(gamma);
    let gamma_lambda = gamma * f64::from(lambda);
    let mut advantages = vec![0.0f32; rewards.len()];
    let mut targets = vec![0.0f32; rewards.len()];
    // Accumulate in f64, as gae does.
    let mut next_value = f64::from(bootstrap_value);
    let mut next_correction = 0.0f64; // D_{t+1}
    for t in (0..rewards.len()).rev() {
        let continues = if dones[t] { 0.0 } else { 1.0 };
        let value = f64::from(values[t]);
        let weight = f64::from(weights[t]);
        let delta = f64::from(rewards[t]) + gamma * next_value * continues - value;
        let trace = gamma_lambda * continues;
        let advantage = delta + trace * next_correction;
        let correction = weight.min(rho_bar) * delta + trace * weight.min(c_bar) * next_correction;
        advantages[t] = advantage as f32;
        targets[t] = (correction + value) as f32;
        next_value = value;
        next_correction = correction;
    }
    Ok((advantages, targets))
}

/// V-trace's truncation levels ρ̄ (a step's own weight) and c̄ (the trace), both > 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VtraceTruncation {
    pub rho_bar: f64,
    pub c_bar: f64,
}

// ---------------------------------------------------------------------------------------------
// Inner-loop loss
// ---------------------------------------------------------------------------------------------

// `InnerLossConfig` (the hyperparameters of the inner-loop loss) is re-exported at the top.

/// The inner-loop loss and its parts. The tensors are scalars attached to the graph (`policy`,
/// `value` and `entropy` separately so that the actor and the critic may have their own
/// optimisers); the diagnostics are detached numbers.
#[derive(Debug)]
pub struct InnerLoss {
    /// `policy + value_coef · value − entropy_coef · entropy`.
    pub total: Tensor,
    /// The clipped surrogate, negated (minimised).
    pub policy: Tensor,
    /// The (optionally clipped) half squared value error.
    pub value: Tensor,
    /// The mean entropy (a bonus: it enters `total` with a minus sign).
    pub entropy: Tensor,
    /// `mean(r − 1 − log r)` over valid entries, the non-negative unbiased KL(μ‖π) estimator.
    pub approx_kl: f64,
    /// Share of valid entries with `|r − 1| > ε`.
    pub clip_fraction: f64,
}

/// The inner-loop actor-critic loss of the module docs. All tensors are `[N]`; `mask` is bool or
/// float 0/1 (1 = a valid agent step); `sample_weight`, when given, is a non-negative `[N]` weight
/// (see [`tail_sample_weights`]). `behaviour_log_prob`, `advantages`, `old_value` and `returns`
/// are targets and are detached here; gradients flow through `new_log_prob`, `new_value` and
/// `entropy` only. Everything is computed in the kind of `new_log_prob`. Masked-out entries
/// are multiplied by 0, so their padding must be finite (0 is fine; NaN would poison the sums).
#[allow(clippy::too_many_arguments)]
pub fn inner_loss(
    config: &InnerLossConfig,
    new_log_prob: &Tensor,
    behaviour_log_prob: &Tensor,
    advantages: &Tensor,
    new_value: &Tensor,
    old_value: &Tensor,
    returns: &Tensor,
    entropy: &Tensor,
    mask: &Tensor,
    sample_weight: Option<&Tensor>,
) -> Result<InnerLoss, ObjectiveError> {
    config.validate()?;
    let kind = new_log_prob.kind();
    let device = new_log_prob.device();
    check_float("new_log_prob", new_log_prob)?;
    let len = match new_log_prob.size().as_slice() {
        [len] if *len > 0 => *len,
        [_] => {
            return Err(ObjectiveError::Empty {
                argument: "new_log_prob",
            });
        }
        other => {
            return Err(ObjectiveError::ShapeMismatch {
                argument: "new_log_prob",
                expected: "[N]".to_owned(),
                actual: other.to_vec(),
            });
        }
    };
    let float_inputs = [
        ("behaviour_log_prob", behaviour_log_prob),
        ("advantages", advantages),
        ("new_value", new_value),
        ("old_value", old_value),
        ("returns", returns),
        ("entropy", entropy),
    ];
    for (argument, tensor) in float_inputs {
        check_float(argument, tensor)?;
        check_vector(argument, tensor, len, device)?;
    }
    check_vector("mask", mask, len, device)?;
    let mask = mask.to_kind(kind); // [N]
    let n_valid = mask.sum(Kind::Double).double_value(&[]);
    let n_nonbinary = (mask.ne(0.0) * mask.ne(1.0))
        .sum(Kind::Int64)
        .int64_value(&[]);
    if n_nonbinary > 0 {
        return Err(ObjectiveError::MaskNotBinary);
    }
    if n_valid < 0.5 {
        return Err(ObjectiveError::NoValidEntries { len: len as usize });
    }
    let step_weight = match sample_weight {
        Some(weight) => {
            check_float("sample_weight", weight)?;
            check_vector("sample_weight", weight, len, device)?;
            let weight = weight.detach().to_kind(kind);
            check_weight_tensor("sample_weight", &weight)?;
            &mask * weight
        }
        None => mask.shallow_clone(),
    }; // [N]

    let behaviour_log_prob = behaviour_log_prob.detach().to_kind(kind);
    let mut advantages = advantages.detach().to_kind(kind);
    if config.normalize_advantages {
        let mean = (&advantages * &mask).sum(kind) / n_valid;
        let centred = &advantages - &mean;
        let variance = (centred.square() * &mask).sum(kind) / n_valid;
        advantages = centred / (variance.sqrt() + 1e-8);
    }

    let log_ratio = new_log_prob - &behaviour_log_prob; // [N]
    let ratio = log_ratio.exp();
    let epsilon = config.clip_epsilon;
    let unclipped = &ratio * &advantages;
    let clipped = ratio.clamp(1.0 - epsilon, 1.0 + epsilon) * &advantages;
    let surrogate = unclipped.minimum(&clipped);
    let policy = -(surrogate * &step_weight).sum(kind) / n_valid;

    let new_value = new_value.to_kind(kind);
    let returns = returns.detach().to_kind(kind);
    let squared_error = (&new_value - &returns).square();
    let value_error = match config.value_clip {
        Some(delta) => {
            let old_value = old_value.detach().to_kind(kind);
            let clipped_value = &old_value + (&new_value - &old_value).clamp(-delta, delta);
            squared_error.maximum(&(clipped_value - &returns).square())
        }
        None => squared_error,
    };
    let value = 0.5 * (value_error * &step_weight).sum(kind) / n_valid;

    let entropy = (entropy.to_kind(kind) * &step_weight).sum(kind) / n_valid;
    let total = &policy + config.value_coef * &value - config.entropy_coef * &entropy;

    let (approx_kl, clip_fraction) = tch::no_grad(|| {
        let log_ratio = log_ratio.detach();
        let ratio = log_ratio.exp();
        let kl = ((&ratio - 1.0 - &log_ratio) * &mask).sum(Kind::Double) / n_valid;
        let outside = (&ratio - 1.0).abs().gt(epsilon).to_kind(kind);
        let clip = (outside * &mask).sum(Kind::Double) / n_valid;
        (kl.double_value(&[]), clip.double_value(&[]))
    });

    Ok(InnerLoss {
        total,
        policy,
        value,
        entropy,
        approx_kl,
        clip_fraction,
    })
}

// ---------------------------------------------------------------------------------------------
// SGMRA (Eq. 10)
// ---------------------------------------------------------------------------------------------

// `Baseline` (the baseline `b` of Eq. 10, always a constant for autograd) is re-exported at the
// top.

/// The tail of the task-return distribution at risk level `α`.
#[derive(Debug, Clone, PartialEq)]
pub struct TailSummary {
    /// `q̂_α`, the importance-weighted α-quantile of the task returns.
    pub quantile: f64,
    /// `in_tail[i] = w_i > 0 ∧ R_i ≤ q̂_α`.
    pub in_tail: Vec<bool>,
    /// Number of tasks in the tail.
    pub tail_count: usize,
    /// `Σ_tail w_i / Σ_i w_i`; ≥ α, above it by the weight of ties and of the quantile task.
    pub tail_weight_share: f64,
    /// `Σ_tail w_i R_i / Σ_tail w_i`, the CVaR_α estimate of the task return.
    pub cvar_estimate: f64,
}

/// The α-tail of task returns `R_i` under importance weights `w_i` (both `[N]`; weights finite,
/// ≥ 0, with a positive sum). `q̂_α` is `sacmrl_tshr::weighted_quantile`, the lower weighted
/// quantile: the smallest `R_j` whose tasks at or below it hold at least `α` of the weight.
pub fn cvar_tail(
    task_returns: &[f64],
    importance_weights: &[f64],
    alpha: f64,
) -> Result<TailSummary, ObjectiveError> {
    check_alpha(alpha)?;
    if task_returns.is_empty() {
        return Err(ObjectiveError::Empty {
            argument: "task_returns",
        });
    }
    check_len(
        "importance_weights",
        importance_weights.len(),
        task_returns.len(),
    )?;
    check_finite_f64("task_returns", task_returns)?;
    let weight_sum = check_weights("importance_weights", importance_weights)?;
    // A zero-weight task carries no probability mass under the nominal distribution: it neither
    // moves the quantile nor belongs to the tail (weighted_quantile wants weights > 0).
    let (massive_returns, massive_weights): (Vec<f64>, Vec<f64>) = task_returns
        .iter()
        .zip(importance_weights)
        .filter(|(_, w)| **w > 0.0)
        .unzip();
    let quantile = sacmrl_tshr::weighted_quantile(&massive_returns, &massive_weights, alpha)?;
    let in_tail: Vec<bool> = task_returns
        .iter()
        .zip(importance_weights)
        .map(|(&r, &w)| w > 0.0 && r <= quantile)
        .collect();
    let (mut tail_weight, mut tail_weighted_return) = (0.0, 0.0);
    for ((&r, &w), _) in task_returns
        .iter()
        .zip(importance_weights)
        .zip(&in_tail)
        .filter(|(_, in_tail)| **in_tail)
    {
        tail_weight += w;
        tail_weighted_return += w * r;
    }
    Ok(TailSummary {
        quantile,
        tail_count: in_tail.iter().filter(|&&t| t).count(),
        in_tail,
        tail_weight_share: tail_weight / weight_sum,
        cvar_estimate: tail_weighted_return / tail_weight,
    })
}

/// The SGMRA loss and what it saw.
#[derive(Debug)]
pub struct SgmraOutput {
    /// `L_sgmra` (scalar, attached to the graph of `log_prob_sums`); `−∇L` is Eq. 10.
    pub loss: Tensor,
    /// `q̂_α`.
    pub quantile: f64,
    /// `in_tail[i] = w_i > 0 ∧ R_i ≤ q̂_α`, `[N]`.
    pub in_tail: Vec<bool>,
    /// Number of tasks in the tail.
    pub tail_count: usize,
    /// `Σ_tail w_i / Σ_i w_i`.
    pub tail_weight_share: f64,
    /// Weighted mean of the tail task returns.
    pub cvar_estimate: f64,
    /// The `b` used.
    pub baseline_value: f64,
}

/// SGMRA, Eq. 10, as a surrogate loss: `returns` `[N, M]` are the meta-rollout returns
/// `R_{i,m}`, `importance_weights` `[N]` the task weights `w_i`, `log_prob_sums` `[N, M]` the
/// summed log-probabilities `ℓ_{i,m}` of the actions taken (attached to the policy's graph).
/// `returns` and `importance_weights` are read to the host (detached); the loss is in the kind and
/// on the device of `log_prob_sums`.
pub fn sgmra_surrogate(
    returns: &Tensor,
    importance_weights: &Tensor,
    log_prob_sums: &Tensor,
    alpha: f64,
    baseline: Baseline,
) -> Result<SgmraOutput, ObjectiveError> {
    check_alpha(alpha)?;
    check_float("returns", returns)?;
    check_float("importance_weights", importance_weights)?;
    check_float("log_prob_sums", log_prob_sums)?;
    let (n_tasks, n_rollouts) = match returns.size().as_slice() {
        [n, m] if *n > 0 && *m > 0 => (*n, *m),
        [_, _] => {
            return Err(ObjectiveError::Empty {
                argument: "returns",
            });
        }
        other => {
            return Err(ObjectiveError::ShapeMismatch {
                argument: "returns",
                expected: "[N, M]".to_owned(),
                actual: other.to_vec(),
            });
        }
    };
    if log_prob_sums.size() != [n_tasks, n_rollouts] {
        return Err(ObjectiveError::ShapeMismatch {
            argument: "log_prob_sums",
            expected: format!("[{n_tasks}, {n_rollouts}] like `returns`"),
            actual: log_prob_sums.size(),
        });
    }
    if importance_weights.size() != [n_tasks] {
        return Err(ObjectiveError::ShapeMismatch {
            argument: "importance_weights",
            expected: format!("[{n_tasks}]"),
            actual: importance_weights.size(),
        });
    }
    let rollout_returns = to_host_f64(returns)?; // [N * M], row-major
    check_finite_f64("returns", &rollout_returns)?;
    let weights = to_host_f64(importance_weights)?; // [N]
    let weight_sum = check_weights("importance_weights", &weights)?;
    let n_rollouts = n_rollouts as usize;
    let task_returns: Vec<f64> = rollout_returns
        .chunks_exact(n_rollouts)
        .map(|row| row.iter().sum::<f64>() / n_rollouts as f64)
        .collect();
    let tail = cvar_tail(&task_returns, &weights, alpha)?;
    let baseline_value = match baseline {
        Baseline::Quantile => tail.quantile,
        Baseline::TailMean => tail.cvar_estimate,
        Baseline::Zero => 0.0,
        Baseline::Fixed(b) => {
            if !b.is_finite() {
                return Err(ObjectiveError::InvalidParameter {
                    name: "baseline",
                    value: b,
                    expected: "a finite number",
                });
            }
            b
        }
    };

    // coefficients[i, m] = w_i 1[R_i ≤ q̂] (R_{i,m} − b) / (α W): the constant factor of ℓ_{i,m}.
    let scale = 1.0 / (alpha * weight_sum);
    let coefficients: Vec<f64> = rollout_returns
        .iter()
        .enumerate()
        .map(|(index, &r)| {
            let task = index / n_rollouts;
            if tail.in_tail[task] {
                weights[task] * (r - baseline_value) * scale
            } else {
                0.0
            }
        })
        .collect();
    let coefficients = Tensor::from_slice(&coefficients)
        .reshape([n_tasks, n_rollouts as i64])
        .to_kind(log_prob_sums.kind())
        .to_device(log_prob_sums.device()); // [N, M]
    let loss = -(coefficients * log_prob_sums).sum(log_prob_sums.kind());

    Ok(SgmraOutput {
        loss,
        quantile: tail.quantile,
        tail_count: tail.tail_count,
        in_tail: tail.in_tail,
        tail_weight_share: tail.tail_weight_share,
        cvar_estimate: tail.cvar_estimate,
        baseline_value,
    })
}

// ---------------------------------------------------------------------------------------------
// Soft risk and combination
// ---------------------------------------------------------------------------------------------

/// The soft-risk schedule: `α(p) = 1 − (1 − α_target) · min(p / soft_fraction, 1)` for training
/// progress `p ∈ [0, 1]`, i.e. linear from 1 at `p = 0` to `α_target` at `p = soft_fraction`, then
/// constant (`soft_fraction = 0` gives `α_target` throughout). DESIGN suggests `soft_fraction` 0.8.
pub fn soft_risk_alpha(
    progress: f64,
    alpha_target: f64,
    soft_fraction: f64,
) -> Result<f64, ObjectiveError> {
    check_unit_interval("progress", progress)?;
    check_alpha(alpha_target)?;
    check_unit_interval("soft_fraction", soft_fraction)?;
    if soft_fraction == 0.0 {
        return Ok(alpha_target);
    }
    let annealed = (progress / soft_fraction).min(1.0);
    Ok(1.0 - (1.0 - alpha_target) * annealed)
}

/// Per-task weights for [`OuterCombination::TailWeightedInner`]:
/// `u_i = w_i 1[R_i ≤ q̂_α] / (α · mean_j w_j)`, `[N]`. This is the CVaR estimator's own
/// normalisation (`mean_i u_i x_i = 1/(α W) Σ_tail w_i x_i`), so the weights average
/// `tail_weight_share / α ≈ 1` and the weighted inner loss stays on the unweighted scale. The
/// learner gives every step of task `i`'s meta-rollouts the weight `u_i`.
pub fn tail_sample_weights(
    task_returns: &[f64],
    importance_weights: &[f64],
    alpha: f64,
) -> Result<Vec<f32>, ObjectiveError> {
    let tail = cvar_tail(task_returns, importance_weights, alpha)?;
    let mean_weight = importance_weights.iter().sum::<f64>() / importance_weights.len() as f64;
    Ok(importance_weights
        .iter()
        .zip(&tail.in_tail)
        .map(|(&w, &in_tail)| {
            if in_tail {
                (w / (alpha * mean_weight)) as f32
            } else {
                0.0
            }
        })
        .collect())
}

/// Combining the two losses on tensors: the part of [`OuterCombination`] (defined with the config
/// in `sacmrl-config`, which links no libtorch) that needs tch.
pub trait CombineLosses {
    /// The total loss: `inner_total` plus, for `Sum`, `sgmra_coef · sgmra_loss`. `sgmra_loss` must
    /// be given exactly when [`OuterCombination::uses_sgmra`]: a mismatch means the learner is
    /// miswired.
    fn combine(
        &self,
        inner_total: &Tensor,
        sgmra_loss: Option<&Tensor>,
    ) -> Result<Tensor, ObjectiveError>;
}

impl CombineLosses for OuterCombination {
    fn combine(
        &self,
        inner_total: &Tensor,
        sgmra_loss: Option<&Tensor>,
    ) -> Result<Tensor, ObjectiveError> {
        self.validate()?;
        match (self, sgmra_loss) {
            (Self::Sum { sgmra_coef }, Some(sgmra_loss)) => {
                Ok(inner_total + *sgmra_coef * sgmra_loss)
            }
            (Self::Sum { .. }, None) => Err(ObjectiveError::CombinationMismatch {
                combination: self.name(),
                problem: "needs the sgmra loss, none was given",
            }),
            (Self::TailWeightedInner | Self::InnerOnly, None) => Ok(inner_total.shallow_clone()),
            (Self::TailWeightedInner | Self::InnerOnly, Some(_)) => {
                Err(ObjectiveError::CombinationMismatch {
                    combination: self.name(),
                    problem: "has no sgmra term, but an sgmra loss was given",
                })
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Categorical helpers
// ---------------------------------------------------------------------------------------------

/// Log-probability of `actions` `[N]` (Int64) and entropy under the categorical distributions of
/// `logits` `[N, A]`; returns `(log_prob [N], entropy [N])`, differentiable in `logits`.
pub fn log_prob_and_entropy(
    logits: &Tensor,
    actions: &Tensor,
) -> Result<(Tensor, Tensor), ObjectiveError> {
    check_float("logits", logits)?;
    let (n_rows, n_actions) = match logits.size().as_slice() {
        [n, a] if *n > 0 && *a > 0 => (*n, *a),
        [_, _] => return Err(ObjectiveError::Empty { argument: "logits" }),
        other => {
            return Err(ObjectiveError::ShapeMismatch {
                argument: "logits",
                expected: "[N, A]".to_owned(),
                actual: other.to_vec(),
            });
        }
    };
    if actions.kind() != Kind::Int64 {
        return Err(ObjectiveError::UnsupportedKind {
            argument: "actions",
            kind: actions.kind(),
            expected: "Int64",
        });
    }
    check_vector("actions", actions, n_rows, logits.device())?;
    let lowest = actions.min().int64_value(&[]);
    let highest = actions.max().int64_value(&[]);
    for action in [lowest, highest] {
        if !(0..n_actions).contains(&action) {
            return Err(ObjectiveError::ActionOutOfRange { action, n_actions });
        }
    }
    let log_probs = logits.log_softmax(-1, logits.kind()); // [N, A]
    let log_prob = log_probs
        .gather(1, &actions.unsqueeze(1), false)
        .squeeze_dim(1); // [N]
    let entropy = -(log_probs.exp() * &log_probs).sum_dim_intlist(-1, false, logits.kind()); // [N]
    Ok((log_prob, entropy))
}

// ---------------------------------------------------------------------------------------------
// Checks
// ---------------------------------------------------------------------------------------------

fn check_len(argument: &'static str, actual: usize, expected: usize) -> Result<(), ObjectiveError> {
    if actual == expected {
        Ok(())
    } else {
        Err(ObjectiveError::LengthMismatch {
            argument,
            expected,
            actual,
        })
    }
}

fn check_alpha(alpha: f64) -> Result<(), ObjectiveError> {
    if alpha > 0.0 && alpha <= 1.0 {
        Ok(())
    } else {
        Err(ObjectiveError::AlphaOutOfRange { alpha })
    }
}

fn check_unit_interval(name: &'static str, value: f64) -> Result<(), ObjectiveError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ObjectiveError::InvalidParameter {
            name,
            value,
            expected: "a number in [0, 1]",
        })
    }
}

fn check_finite_f32(argument: &'static str, values: &[f32]) -> Result<(), ObjectiveError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ObjectiveError::NonFinite {
            argument,
            index,
            value: f64::from(values[index]),
        }),
        None => Ok(()),
    }
}

fn check_finite_f64(argument: &'static str, values: &[f64]) -> Result<(), ObjectiveError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ObjectiveError::NonFinite {
            argument,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Finite, non-negative weights with a positive sum; returns the sum.
fn check_weights(argument: &'static str, weights: &[f64]) -> Result<f64, ObjectiveError> {
    check_finite_f64(argument, weights)?;
    if let Some(index) = weights.iter().position(|&w| w < 0.0) {
        return Err(ObjectiveError::NegativeWeight {
            argument,
            index,
            value: weights[index],
        });
    }
    let sum: f64 = weights.iter().sum();
    if sum > 0.0 {
        Ok(sum)
    } else {
        Err(ObjectiveError::NonPositiveWeightSum { argument, sum })
    }
}

fn check_weight_tensor(argument: &'static str, weight: &Tensor) -> Result<(), ObjectiveError> {
    let host = to_host_f64(weight)?;
    check_finite_f64(argument, &host)?;
    match host.iter().position(|&w| w < 0.0) {
        Some(index) => Err(ObjectiveError::NegativeWeight {
            argument,
            index,
            value: host[index],
        }),
        None => Ok(()),
    }
}

fn check_float(argument: &'static str, tensor: &Tensor) -> Result<(), ObjectiveError> {
    if tensor.is_floating_point() {
        Ok(())
    } else {
        Err(ObjectiveError::UnsupportedKind {
            argument,
            kind: tensor.kind(),
            expected: "a floating-point kind",
        })
    }
}

fn check_vector(
    argument: &'static str,
    tensor: &Tensor,
    len: i64,
    device: Device,
) -> Result<(), ObjectiveError> {
    if tensor.size() != [len] {
        return Err(ObjectiveError::ShapeMismatch {
            argument,
            expected: format!("[{len}]"),
            actual: tensor.size(),
        });
    }
    if tensor.device() != device {
        return Err(ObjectiveError::DeviceMismatch {
            argument,
            device: tensor.device(),
            expected: device,
        });
    }
    Ok(())
}

/// All elements of `tensor`, flattened row-major, as f64 on the host.
fn to_host_f64(tensor: &Tensor) -> Result<Vec<f64>, ObjectiveError> {
    let flat = tensor
        .detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Double)
        .reshape([-1]);
    Ok(Vec::<f64>::try_from(&flat)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOLERANCE: f64 = 1e-6;

    fn doubles(values: &[f64]) -> Tensor {
        Tensor::from_slice(values)
    }

    fn host(tensor: &Tensor) -> Vec<f64> {
        to_host_f64(tensor).expect("tensor reads back")
    }

    fn assert_close(actual: &[f64], expected: &[f64], tolerance: f64) {
        assert_eq!(actual.len(), expected.len(), "{actual:?} vs {expected:?}");
        for (index, (a, e)) in actual.iter().zip(expected).enumerate() {
            assert!(
                (a - e).abs() <= tolerance,
                "element {index}: {a} vs expected {e} (all: {actual:?} vs {expected:?})"
            );
        }
    }

    fn scalar(tensor: &Tensor) -> f64 {
        tensor.double_value(&[])
    }

    // --- GAE ----------------------------------------------------------------------------------

    #[test]
    fn gae_matches_hand_computation_with_a_done_in_the_middle() {
        // γ = λ = 0.5 (γλ = 0.25), bootstrap V(s_4) = 4, episode ends at step 1.
        // t=3: δ = 4 + 0.5·4 − 2 = 4;            A = 4
        // t=2: δ = 3 + 0.5·2 − 1.5 = 2.5;        A = 2.5 + 0.25·4 = 3.5
        // t=1: done, δ = 2 − 1 = 1;              A = 1 (nothing from t=2 leaks back)
        // t=0: δ = 1 + 0.5·1 − 0.5 = 1;          A = 1 + 0.25·1 = 1.25
        // returns = A + V = [1.75, 2, 5, 6]
        let (advantages, returns) = gae(
            &[1.0, 2.0, 3.0, 4.0],
            &[0.5, 1.0, 1.5, 2.0],
            4.0,
            &[false, true, false, false],
            0.5,
            0.5,
        )
        .unwrap();
        let to_f64 = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
        assert_close(&to_f64(advantages), &[1.25, 1.0, 3.5, 4.0], 1e-6);
        assert_close(&to_f64(returns), &[1.75, 2.0, 5.0, 6.0], 1e-6);
    }

    #[test]
    fn gae_ignores_bootstrap_after_a_final_done() {
        // γ = 0.9, λ = 1: plain discounted returns of [1, 1] = [1.9, 1]; V = 0.
        let (advantages, returns) =
            gae(&[1.0, 1.0], &[0.0, 0.0], 100.0, &[false, true], 0.9, 1.0).unwrap();
        assert_close(
            &advantages.iter().map(|&a| f64::from(a)).collect::<Vec<_>>(),
            &[1.9, 1.0],
            1e-6,
        );
        assert_eq!(advantages, returns);
    }

    #[test]
    fn gae_batched_equals_gae_per_column() {
        // [S = 3, B = 2] row-major.
        let rewards = [1.0, -1.0, 0.5, 2.0, 0.0, 1.0];
        let values = [0.2, 0.1, 0.3, -0.4, 0.5, 0.6];
        let dones = [false, false, true, false, false, true];
        let bootstrap = [0.7, 9.0];
        let (advantages, returns) =
            gae_batched(&rewards, &values, &bootstrap, &dones, 0.9, 0.8).unwrap();
        for env in 0..2 {
            let column = |s: &[f32]| (0..3).map(|t| s[t * 2 + env]).collect::<Vec<_>>();
            let dones_column: Vec<bool> = (0..3).map(|t| dones[t * 2 + env]).collect();
            let (a, r) = gae(
                &column(&rewards),
                &column(&values),
                bootstrap[env],
                &dones_column,
                0.9,
                0.8,
            )
            .unwrap();
            assert_eq!(column(&advantages), a);
            assert_eq!(column(&returns), r);
        }
    }

    #[test]
    fn gae_rejects_bad_input() {
        assert!(matches!(
            gae(&[1.0], &[0.0, 0.0], 0.0, &[false], 0.9, 0.9),
            Err(ObjectiveError::LengthMismatch {
                argument: "values",
                expected: 1,
                actual: 2
            })
        ));
        assert!(matches!(
            gae(&[1.0], &[0.0], 0.0, &[false], 1.5, 0.9),
            Err(ObjectiveError::InvalidParameter { name: "gamma", .. })
        ));
        assert!(matches!(
            gae(&[f32::NAN], &[0.0], 0.0, &[false], 0.9, 0.9),
            Err(ObjectiveError::NonFinite {
                argument: "rewards",
                index: 0,
                ..
            })
        ));
        assert!(matches!(
            gae_batched(
                &[1.0, 2.0, 3.0],
                &[0.0; 3],
                &[0.0, 0.0],
                &[false; 3],
                0.9,
                0.9
            ),
            Err(ObjectiveError::LengthMismatch {
                argument: "rewards",
                ..
            })
        ));
    }

    // --- inner loss ---------------------------------------------------------------------------

    struct InnerExample {
        new_log_prob: Tensor,
        behaviour_log_prob: Tensor,
        advantages: Tensor,
        new_value: Tensor,
        old_value: Tensor,
        returns: Tensor,
        entropy: Tensor,
    }

    /// Ratios r = [1, 1.5, 0.5, 1.5], advantages A = [1, 2, −1, −1], ε = 0.2:
    /// surrogates min(rA, clip(r)A) = [1 (r in range), 2.4 (clipped, 1.2·2), −0.8 (clipped,
    /// 0.8·−1), −1.5 (r outside but rA is the pessimistic side: not clipped)].
    fn inner_example() -> InnerExample {
        let behaviour = [-1.0, -1.0, -1.0, -1.0];
        let ratios = [1.0f64, 1.5, 0.5, 1.5];
        let new: Vec<f64> = behaviour
            .iter()
            .zip(ratios)
            .map(|(b, r)| b + r.ln())
            .collect();
        InnerExample {
            new_log_prob: doubles(&new).set_requires_grad(true),
            behaviour_log_prob: doubles(&behaviour),
            advantages: doubles(&[1.0, 2.0, -1.0, -1.0]),
            new_value: doubles(&[0.5, 1.0, 2.0, 0.0]).set_requires_grad(true),
            old_value: doubles(&[0.5, 1.5, 1.0, 0.5]),
            returns: doubles(&[1.0, 1.0, 0.0, 1.0]),
            entropy: doubles(&[0.5, 1.0, 1.5, 1.0]).set_requires_grad(true),
        }
    }

    fn raw_config() -> InnerLossConfig {
        InnerLossConfig {
            clip_epsilon: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            entropy_coef_final: None,
            value_clip: None,
            normalize_advantages: false,
        }
    }

    fn run_inner(
        config: &InnerLossConfig,
        example: &InnerExample,
        mask: &Tensor,
        weight: Option<&Tensor>,
    ) -> InnerLoss {
        inner_loss(
            config,
            &example.new_log_prob,
            &example.behaviour_log_prob,
            &example.advantages,
            &example.new_value,
            &example.old_value,
            &example.returns,
            &example.entropy,
            mask,
            weight,
        )
        .unwrap()
    }

    #[test]
    fn inner_loss_matches_hand_computation() {
        let example = inner_example();
        let loss = run_inner(&raw_config(), &example, &doubles(&[1.0; 4]), None);
        // policy = −(1 + 2.4 − 0.8 − 1.5)/4 = −0.275
        assert!((scalar(&loss.policy) + 0.275).abs() < TOLERANCE);
        // value = ½ mean((V − G)²) = ½ (0.25 + 0 + 4 + 1)/4 = 0.65625
        assert!((scalar(&loss.value) - 0.65625).abs() < TOLERANCE);
        // entropy = mean([0.5, 1, 1.5, 1]) = 1
        assert!((scalar(&loss.entropy) - 1.0).abs() < TOLERANCE);
        // total = −0.275 + 0.5·0.65625 − 0.01·1 = 0.043125
        assert!((scalar(&loss.total) - 0.043125).abs() < TOLERANCE);
        // |r − 1| > 0.2 for elements 1, 2, 3.
        assert!((loss.clip_fraction - 0.75).abs() < TOLERANCE);
        // k3 = mean(r − 1 − ln r) = (0 + (0.5 − ln 1.5) + (−0.5 + ln 2) + (0.5 − ln 1.5))/4
        let kl = (2.0 * (0.5 - 1.5f64.ln()) + (-0.5 + 2.0f64.ln())) / 4.0;
        assert!((loss.approx_kl - kl).abs() < TOLERANCE);
    }

    #[test]
    fn inner_policy_gradient_is_zero_where_clipped() {
        let example = inner_example();
        let loss = run_inner(&raw_config(), &example, &doubles(&[1.0; 4]), None);
        loss.policy.backward();
        // d(−rA/4)/d log π = −rA/4 where unclipped: [−0.25, 0, 0, −(1.5·−1)/4 = 0.375].
        assert_close(
            &host(&example.new_log_prob.grad()),
            &[-0.25, 0.0, 0.0, 0.375],
            TOLERANCE,
        );
    }

    #[test]
    fn inner_value_clip_matches_hand_computation() {
        let example = inner_example();
        let config = InnerLossConfig {
            value_clip: Some(0.2),
            ..raw_config()
        };
        let loss = run_inner(&config, &example, &doubles(&[1.0; 4]), None);
        // V_clip = V_old + clip(V − V_old, ±0.2) = [0.5, 1.3, 1.2, 0.3]
        // max((V − G)², (V_clip − G)²) = [max(.25,.25), max(0,.09), max(4,1.44), max(1,.49)]
        // value = ½ (0.25 + 0.09 + 4 + 1)/4 = 0.6675
        assert!((scalar(&loss.value) - 0.6675).abs() < TOLERANCE);
        loss.value.backward();
        // d/dV of ½ (V_clip − G)²/4 is 0 where V_clip is clamped (element 1), (V − G)/4 elsewhere.
        assert_close(
            &host(&example.new_value.grad()),
            &[-0.125, 0.0, 0.5, -0.25],
            TOLERANCE,
        );
    }

    #[test]
    fn inner_loss_averages_over_valid_entries_with_sample_weights() {
        let example = inner_example();
        let mask = Tensor::from_slice(&[true, true, true, false]);
        let weight = doubles(&[2.0, 0.0, 1.0, 5.0]);
        let loss = run_inner(&raw_config(), &example, &mask, Some(&weight));
        // policy = −(2·1 + 0·2.4 + 1·−0.8 + 0)/3 = −0.4 (element 3 masked despite weight 5)
        assert!((scalar(&loss.policy) + 0.4).abs() < TOLERANCE);
        // value = ½ (2·0.25 + 0 + 1·4)/3 = 0.75
        assert!((scalar(&loss.value) - 0.75).abs() < TOLERANCE);
        // entropy = (2·0.5 + 0 + 1.5)/3
        assert!((scalar(&loss.entropy) - 2.5 / 3.0).abs() < TOLERANCE);
        // diagnostics ignore weights: elements 1 and 2 of the 3 valid are outside the clip range.
        assert!((loss.clip_fraction - 2.0 / 3.0).abs() < TOLERANCE);
        loss.entropy.backward();
        assert_close(
            &host(&example.entropy.grad()),
            &[2.0 / 3.0, 0.0, 1.0 / 3.0, 0.0],
            TOLERANCE,
        );
    }

    #[test]
    fn inner_loss_normalises_advantages_over_valid_entries() {
        // Ratio 1 everywhere: the policy gradient is −Â_j/n on valid entries.
        // Valid A = [1, 2, 3]: mean 2, population std √(2/3), Â = [−1.2247, 0, 1.2247].
        let example = InnerExample {
            new_log_prob: doubles(&[-1.0; 4]).set_requires_grad(true),
            behaviour_log_prob: doubles(&[-1.0; 4]),
            advantages: doubles(&[1.0, 2.0, 3.0, 100.0]),
            ..inner_example()
        };
        let config = InnerLossConfig {
            normalize_advantages: true,
            ..raw_config()
        };
        let loss = run_inner(&config, &example, &doubles(&[1.0, 1.0, 1.0, 0.0]), None);
        loss.policy.backward();
        let z = 1.0 / (2.0f64 / 3.0).sqrt();
        assert_close(
            &host(&example.new_log_prob.grad()),
            &[z / 3.0, 0.0, -z / 3.0, 0.0],
            1e-6,
        );
    }

    #[test]
    fn inner_loss_rejects_bad_input() {
        let example = inner_example();
        let call = |mask: &Tensor, weight: Option<&Tensor>, config: &InnerLossConfig| {
            inner_loss(
                config,
                &example.new_log_prob,
                &example.behaviour_log_prob,
                &example.advantages,
                &example.new_value,
                &example.old_value,
                &example.returns,
                &example.entropy,
                mask,
                weight,
            )
        };
        assert!(matches!(
            call(&doubles(&[0.0; 4]), None, &raw_config()),
            Err(ObjectiveError::NoValidEntries { len: 4 })
        ));
        assert!(matches!(
            call(&doubles(&[1.0, 0.5, 1.0, 1.0]), None, &raw_config()),
            Err(ObjectiveError::MaskNotBinary)
        ));
        assert!(matches!(
            call(&doubles(&[1.0; 3]), None, &raw_config()),
            Err(ObjectiveError::ShapeMismatch {
                argument: "mask",
                ..
            })
        ));
        assert!(matches!(
            call(
                &doubles(&[1.0; 4]),
                Some(&doubles(&[1.0, -1.0, 1.0, 1.0])),
                &raw_config()
            ),
            Err(ObjectiveError::NegativeWeight {
                argument: "sample_weight",
                index: 1,
                ..
            })
        ));
        let bad = InnerLossConfig {
            clip_epsilon: 0.0,
            ..raw_config()
        };
        assert!(matches!(
            call(&doubles(&[1.0; 4]), None, &bad),
            Err(ObjectiveError::InvalidParameter {
                name: "clip_epsilon",
                ..
            })
        ));
    }

    // --- SGMRA --------------------------------------------------------------------------------

    /// θ = [0, ln 3] → p = softmax(θ) = [1/4, 3/4]; ℓ_{i,m} = n0 log p0 + n1 log p1 for action
    /// counts (n0, n1), so ∇θ ℓ = (n0, n1) − (n0 + n1) p.
    fn tiny_policy() -> (Tensor, Tensor) {
        let theta = doubles(&[0.0, 3.0f64.ln()]).set_requires_grad(true);
        let log_p = theta.log_softmax(0, Kind::Double); // [2]
        // Action counts (n0, n1) per (task, meta-rollout), [N = 4, M = 2, 2].
        let counts = Tensor::from_slice(&[
            2.0, 1.0, 0.0, 3.0, // task 0
            1.0, 2.0, 2.0, 2.0, // task 1
            1.0, 1.0, 3.0, 0.0, // task 2
            0.0, 1.0, 1.0, 0.0, // task 3
        ])
        .reshape([4, 2, 2]);
        let log_prob_sums = (counts * &log_p).sum_dim_intlist(-1, false, Kind::Double); // [4, 2]
        (theta, log_prob_sums)
    }

    /// R_{i,m}: task returns R_i = [2, 5, −1, 8]; at α = 0.5 with equal weights the tail is
    /// tasks 0 and 2 (R ≤ q̂ for any quantile definition between 2 and 5).
    fn tiny_returns() -> Tensor {
        doubles(&[1.0, 3.0, 4.0, 6.0, -2.0, 0.0, 7.0, 9.0]).reshape([4, 2])
    }

    #[test]
    fn sgmra_gradient_matches_hand_derived_eq_10() {
        // ∇ℓ for the tail rollouts, p = [1/4, 3/4]:
        //   task 0, m 0: (2, 1), T = 3 → (2 − 0.75, 1 − 2.25) = ( 1.25, −1.25), R = 1
        //   task 0, m 1: (0, 3), T = 3 → (   −0.75,    0.75)  = (−0.75,  0.75), R = 3
        //   task 2, m 0: (1, 1), T = 2 → ( 1 − 0.5, 1 − 1.5)  = ( 0.5,  −0.5 ), R = −2
        //   task 2, m 1: (3, 0), T = 3 → (    2.25,   −2.25)  = ( 2.25, −2.25), R = 0
        // b = 1: Σ (R − b)∇ℓ = 0·(1.25, −1.25) + 2·(−0.75, 0.75) − 3·(0.5, −0.5) − 1·(2.25, −2.25)
        //                    = (−5.25, 5.25);  ∇J = 1/(αN) · that = (−2.625, 2.625);
        // the loss is −J, so ∇θ loss = (2.625, −2.625).
        let (theta, log_prob_sums) = tiny_policy();
        let output = sgmra_surrogate(
            &tiny_returns(),
            &doubles(&[1.0; 4]),
            &log_prob_sums,
            0.5,
            Baseline::Fixed(1.0),
        )
        .unwrap();
        assert_eq!(output.in_tail, vec![true, false, true, false]);
        assert_eq!(output.tail_count, 2);
        assert!((output.tail_weight_share - 0.5).abs() < TOLERANCE);
        assert!((output.cvar_estimate - 0.5).abs() < TOLERANCE);
        assert_eq!(output.baseline_value, 1.0);
        // loss = −(1/2)[0·ℓ00 + 2·ℓ01 − 3·ℓ20 − 1·ℓ21] with ℓ01 = 3 ln¾, ℓ20 = ln¼ + ln¾,
        // ℓ21 = 3 ln¼.
        let (l1, l3) = (0.25f64.ln(), 0.75f64.ln());
        let expected_loss = -0.5 * (2.0 * 3.0 * l3 - 3.0 * (l1 + l3) - 3.0 * l1);
        assert!((scalar(&output.loss) - expected_loss).abs() < TOLERANCE);
        output.loss.backward();
        assert_close(&host(&theta.grad()), &[2.625, -2.625], TOLERANCE);
    }

    #[test]
    fn sgmra_tail_mean_baseline_matches_hand_derivation() {
        // b = CVaR estimate = mean(2, −1) = 0.5:
        // Σ (R − b)∇ℓ = 0.5·(1.25, −1.25) + 2.5·(−0.75, 0.75) − 2.5·(0.5, −0.5) − 0.5·(2.25, −2.25)
        //             = (0.625 − 1.875 − 1.25 − 1.125, ·) = (−3.625, 3.625); /(αN = 2) and negated:
        let (theta, log_prob_sums) = tiny_policy();
        let output = sgmra_surrogate(
            &tiny_returns(),
            &doubles(&[1.0; 4]),
            &log_prob_sums,
            0.5,
            Baseline::TailMean,
        )
        .unwrap();
        assert!((output.baseline_value - 0.5).abs() < TOLERANCE);
        output.loss.backward();
        assert_close(&host(&theta.grad()), &[1.8125, -1.8125], TOLERANCE);
    }

    #[test]
    fn sgmra_quantile_baseline_uses_the_reported_quantile() {
        // b = q̂: the gradient must equal the Fixed(q̂) one, whatever quantile definition tshr uses.
        let run = |baseline| {
            let (theta, log_prob_sums) = tiny_policy();
            let output = sgmra_surrogate(
                &tiny_returns(),
                &doubles(&[1.0; 4]),
                &log_prob_sums,
                0.5,
                baseline,
            )
            .unwrap();
            output.loss.backward();
            (output.quantile, output.baseline_value, host(&theta.grad()))
        };
        let (quantile, baseline_value, gradient) = run(Baseline::Quantile);
        // Lower quantile of [−1, 2, 5, 8] at α = 0.5: the 2nd order statistic.
        assert_eq!(quantile, 2.0);
        assert_eq!(baseline_value, quantile);
        let (_, _, fixed_gradient) = run(Baseline::Fixed(quantile));
        assert_close(&gradient, &fixed_gradient, 1e-12);
        // Σ (R − q̂)∇ℓ with Σ∇ℓ over the tail = (1.25 − 0.75 + 0.5 + 2.25, ·) = (3.25, −3.25):
        // the b = 0 sum is (1.25·1 − 0.75·3 − 2·0.5 + 0, ·) = (−2, 2); so ∇loss = −(−2 − 3.25 q̂)/2.
        // With q̂ = 2: (2 + 6.5)/2 = 4.25.
        assert_close(&gradient, &[4.25, -4.25], TOLERANCE);
    }

    #[test]
    fn sgmra_at_alpha_one_with_zero_baseline_is_mean_reinforce() {
        // α = 1: q̂ = max R_i, every task is in the tail, 1/(αN) = 1/N:
        // ∇J = (1/N) Σ_i Σ_m R_{i,m} ((n0, n1) − T p).
        let (theta, log_prob_sums) = tiny_policy();
        let output = sgmra_surrogate(
            &tiny_returns(),
            &doubles(&[1.0; 4]),
            &log_prob_sums,
            1.0,
            Baseline::Zero,
        )
        .unwrap();
        assert_eq!(output.tail_count, 4);
        assert!((output.quantile - 8.0).abs() < TOLERANCE);
        assert!((output.cvar_estimate - 3.5).abs() < TOLERANCE);
        output.loss.backward();
        let counts = [
            [2.0, 1.0, 0.0, 3.0],
            [1.0, 2.0, 2.0, 2.0],
            [1.0, 1.0, 3.0, 0.0],
            [0.0, 1.0, 1.0, 0.0],
        ];
        let returns = [[1.0, 3.0], [4.0, 6.0], [-2.0, 0.0], [7.0, 9.0]];
        let p = [0.25, 0.75];
        let mut reinforce = [0.0f64; 2];
        for (task_counts, task_returns) in counts.iter().zip(returns) {
            for (rollout, return_value) in task_returns.iter().enumerate() {
                let (n0, n1) = (task_counts[2 * rollout], task_counts[2 * rollout + 1]);
                let steps = n0 + n1;
                reinforce[0] += return_value * (n0 - steps * p[0]) / 4.0;
                reinforce[1] += return_value * (n1 - steps * p[1]) / 4.0;
            }
        }
        assert_close(
            &host(&theta.grad()),
            &[-reinforce[0], -reinforce[1]],
            TOLERANCE,
        );
    }

    #[test]
    fn importance_weights_move_the_tail_and_normalise_the_loss() {
        // Task returns [1, 2, 3, 4] (M = 1), α = 0.5. Equal weights: the tail is {1, 2}.
        // Weights [5, 0.1, 0.1, 0.1]: task 0 alone holds 94% of the mass, so q̂ = 1, tail = {1}.
        let returns = doubles(&[1.0, 2.0, 3.0, 4.0]).reshape([4, 1]);
        let log_prob_sums = doubles(&[0.0; 4]).reshape([4, 1]).set_requires_grad(true);
        let uniform = sgmra_surrogate(
            &returns,
            &doubles(&[1.0; 4]),
            &log_prob_sums,
            0.5,
            Baseline::Zero,
        )
        .unwrap();
        assert_eq!(uniform.in_tail, vec![true, true, false, false]);

        let weights = [5.0, 0.1, 0.1, 0.1];
        let weighted = sgmra_surrogate(
            &returns,
            &doubles(&weights),
            &log_prob_sums,
            0.5,
            Baseline::Zero,
        )
        .unwrap();
        assert_eq!(weighted.in_tail, vec![true, false, false, false]);
        assert!((weighted.quantile - 1.0).abs() < TOLERANCE);
        assert!((weighted.tail_weight_share - 5.0 / 5.3).abs() < TOLERANCE);
        assert!((weighted.cvar_estimate - 1.0).abs() < TOLERANCE);
        // ∂loss/∂ℓ_{i,m} = −w_i 1_i (R − b)/(α W) = −5·1/(0.5·5.3) for task 0, 0 elsewhere.
        weighted.loss.backward();
        assert_close(
            &host(&log_prob_sums.grad()),
            &[-5.0 / (0.5 * 5.3), 0.0, 0.0, 0.0],
            TOLERANCE,
        );
    }

    #[test]
    fn sgmra_rejects_bad_input() {
        let returns = tiny_returns();
        let (_, log_prob_sums) = tiny_policy();
        let ones = doubles(&[1.0; 4]);
        let call = |returns: &Tensor, weights: &Tensor, lps: &Tensor, alpha: f64| {
            sgmra_surrogate(returns, weights, lps, alpha, Baseline::Quantile)
        };
        assert!(matches!(
            call(&returns, &ones, &log_prob_sums, 0.0),
            Err(ObjectiveError::AlphaOutOfRange { alpha }) if alpha == 0.0
        ));
        assert!(matches!(
            call(&returns, &ones, &log_prob_sums, 1.5),
            Err(ObjectiveError::AlphaOutOfRange { .. })
        ));
        assert!(matches!(
            call(&returns, &ones, &log_prob_sums.reshape([8]), 0.5),
            Err(ObjectiveError::ShapeMismatch {
                argument: "log_prob_sums",
                ..
            })
        ));
        assert!(matches!(
            call(&returns, &doubles(&[1.0; 3]), &log_prob_sums, 0.5),
            Err(ObjectiveError::ShapeMismatch {
                argument: "importance_weights",
                ..
            })
        ));
        assert!(matches!(
            call(&returns, &doubles(&[0.0; 4]), &log_prob_sums, 0.5),
            Err(ObjectiveError::NonPositiveWeightSum { argument: "importance_weights", sum })
                if sum == 0.0
        ));
        let nan_returns = doubles(&[1.0, f64::NAN, 4.0, 6.0, -2.0, 0.0, 7.0, 9.0]).reshape([4, 2]);
        assert!(matches!(
            call(&nan_returns, &ones, &log_prob_sums, 0.5),
            Err(ObjectiveError::NonFinite {
                argument: "returns",
                index: 1,
                ..
            })
        ));
        let message = call(&returns, &ones, &log_prob_sums, 1.5)
            .unwrap_err()
            .to_string();
        assert_eq!(message, "risk level `alpha` = 1.5 is outside (0, 1]");
    }

    #[test]
    fn zero_weight_tasks_neither_move_the_quantile_nor_join_the_tail() {
        // Task 1 has the lowest return but no mass. Over the others ([1, 2, 3], equal weights) the
        // lower quantile at α = 0.4 is the 2nd order statistic, 2 (1/3 < 0.4 ≤ 2/3).
        let tail = cvar_tail(&[1.0, 0.5, 2.0, 3.0], &[1.0, 0.0, 1.0, 1.0], 0.4).unwrap();
        assert_eq!(tail.quantile, 2.0);
        assert_eq!(tail.in_tail, vec![true, false, true, false]);
        assert_eq!(tail.tail_count, 2);
        assert!((tail.tail_weight_share - 2.0 / 3.0).abs() < TOLERANCE);
        assert!((tail.cvar_estimate - 1.5).abs() < TOLERANCE);
        assert!(matches!(
            cvar_tail(&[1.0, 2.0], &[1.0, -0.5], 0.4),
            Err(ObjectiveError::NegativeWeight {
                argument: "importance_weights",
                index: 1,
                ..
            })
        ));
    }

    // --- soft risk, tail weights, combination -------------------------------------------------

    #[test]
    fn soft_risk_alpha_is_linear_then_flat() {
        let alpha = |p| soft_risk_alpha(p, 0.2, 0.8).unwrap();
        assert!((alpha(0.0) - 1.0).abs() < 1e-12);
        // halfway through the soft phase: 1 − 0.8·0.5 = 0.6
        assert!((alpha(0.4) - 0.6).abs() < 1e-12);
        assert!((alpha(0.8) - 0.2).abs() < 1e-12);
        assert!((alpha(0.9) - 0.2).abs() < 1e-12);
        assert!((alpha(1.0) - 0.2).abs() < 1e-12);
        assert_eq!(soft_risk_alpha(0.0, 0.3, 0.0).unwrap(), 0.3);
        assert!(matches!(
            soft_risk_alpha(1.2, 0.2, 0.8),
            Err(ObjectiveError::InvalidParameter {
                name: "progress",
                ..
            })
        ));
        assert!(matches!(
            soft_risk_alpha(0.5, 0.0, 0.8),
            Err(ObjectiveError::AlphaOutOfRange { .. })
        ));
    }

    #[test]
    fn tail_sample_weights_follow_the_cvar_normalisation() {
        // R = [1, 2, 3, 4], w = [1, 1, 2, 0]... mean w = 1; α = 0.5; tail {1, 2} (weight share
        // 2/4 = α exactly); u = w 1[tail]/(α · mean w) = [2, 2, 0, 0].
        let weights =
            tail_sample_weights(&[1.0, 2.0, 3.0, 4.0], &[1.0, 1.0, 2.0, 0.0], 0.5).unwrap();
        assert_eq!(weights, vec![2.0, 2.0, 0.0, 0.0]);
        // α = 1: everyone, u = w / mean w.
        let weights =
            tail_sample_weights(&[1.0, 2.0, 3.0, 4.0], &[1.0, 1.0, 2.0, 0.0], 1.0).unwrap();
        assert_eq!(weights, vec![1.0, 1.0, 2.0, 0.0]);
    }

    #[test]
    fn outer_combination_combines() {
        let sum = OuterCombination::Sum { sgmra_coef: 0.5 };
        let inner = doubles(&[2.0]).reshape([]);
        let sgmra = doubles(&[3.0]).reshape([]);
        let total = sum.combine(&inner, Some(&sgmra)).unwrap();
        assert!((scalar(&total) - 3.5).abs() < 1e-12);
        let only = OuterCombination::InnerOnly.combine(&inner, None).unwrap();
        assert_eq!(scalar(&only), 2.0);
        assert!(matches!(
            sum.combine(&inner, None),
            Err(ObjectiveError::CombinationMismatch {
                combination: "sum",
                ..
            })
        ));
        assert!(matches!(
            OuterCombination::InnerOnly.combine(&inner, Some(&sgmra)),
            Err(ObjectiveError::CombinationMismatch { .. })
        ));
        assert!(matches!(
            OuterCombination::Sum { sgmra_coef: -1.0 }.combine(&inner, Some(&sgmra)),
            Err(ObjectiveError::InvalidParameter {
                name: "sgmra_coef",
                ..
            })
        ));
    }

    // --- categorical --------------------------------------------------------------------------

    #[test]
    fn log_prob_and_entropy_match_hand_computation() {
        // Row 0: logits [0, ln 3, ln 4] → p = [1/8, 3/8, 1/2]; action 1 → ln(3/8);
        //   H = ⅛ ln 8 + ⅜ ln(8/3) + ½ ln 2.
        // Row 1: uniform over 3 → action 2 → ln(1/3); H = ln 3.
        let logits = doubles(&[0.0, 3.0f64.ln(), 4.0f64.ln(), 1.0, 1.0, 1.0]).reshape([2, 3]);
        let actions = Tensor::from_slice(&[1i64, 2]);
        let (log_prob, entropy) = log_prob_and_entropy(&logits, &actions).unwrap();
        assert_close(
            &host(&log_prob),
            &[(3.0f64 / 8.0).ln(), (1.0f64 / 3.0).ln()],
            1e-12,
        );
        let h0 = 8.0f64.ln() / 8.0 + 3.0 / 8.0 * (8.0f64 / 3.0).ln() + 0.5 * 2.0f64.ln();
        assert_close(&host(&entropy), &[h0, 3.0f64.ln()], 1e-12);
        assert!(matches!(
            log_prob_and_entropy(&logits, &Tensor::from_slice(&[0i64, 3])),
            Err(ObjectiveError::ActionOutOfRange {
                action: 3,
                n_actions: 3
            })
        ));
        assert!(matches!(
            log_prob_and_entropy(&logits, &Tensor::from_slice(&[0i32, 1])),
            Err(ObjectiveError::UnsupportedKind {
                argument: "actions",
                ..
            })
        ));
    }
}
