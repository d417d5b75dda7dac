//! The learner's update: from a batch of whole meta-rollouts to new weights.
//!
//! One update, on N meta-rollouts (one per task, M = 1):
//! 1. Targets per vessel slot over the acting steps of each meta-rollout; episode ends inside a
//!    meta-rollout cut the bootstrap (the recurrent state carries on). Data of the learner's
//!    current version: GAE on the behaviour values. Data of an older version (a lagged worker;
//!    `learner.off_policy = "vtrace"`): the current network first re-evaluates it without
//!    gradient (the proximal policy π and critic V), then V-trace value targets and
//!    trace-truncated advantages ([`crate::objectives::vtrace_gae`]), with PPO's
//!    clipped ratio still taken against the behaviour policy μ (as APPO does): the trust
//!    region stays anchored at the data, so a lagged batch cannot move the policy further
//!    than a fresh one. `max_policy_lag` is the hard limit beyond which a meta-rollout is
//!    dropped instead.
//! 2. The chunks (truncated-BPTT windows, each with the behaviour recurrent state at its start)
//!    are padded to one length and shuffled into minibatches; for `epochs` passes the network
//!    is unrolled over each window with [`PolicyNet::forward_acting`]: only the slots that act
//!    run the recurrence (slots that do not act at a step keep their state, exactly as in the
//!    worker), everything that does not depend on the recurrent state is one batched op per
//!    minibatch, and the heads and losses see only acting entries. `tests` hold it equal to
//!    the step-by-step dense unroll (loss and every gradient).
//! 3. Loss per minibatch = the inner actor-critic loss (clipped surrogate, value, entropy) combined
//!    with SGMRA (Eq. 10) per `OuterCombination`, plus the ATOC gate classifier loss. Eq. 10 is
//!    linear in the per-step log-probs, so each minibatch contributes the SGMRA term of its own
//!    steps — with q̂_α, the tail and the baseline computed once over the whole batch — and the
//!    minibatch terms add up to exactly Eq. 10's gradient.
//! 4. SGMRA scale: the surrogate sums log-probs over a meta-rollout while the inner loss
//!    averages over steps; the SGMRA loss is divided by the mean number of acting steps per
//!    meta-rollout and by the standard deviation of the batch's returns (positive constants of
//!    the batch: the direction of Eq. 10 is unchanged), so `sgmra_coef` is scale-free.
//! 5. Adam (our own, so that its moments are checkpointed with the weights) with per-group
//!    learning rates: shared trunk, actor head, critic head, gate (`classifier_lr`); global
//!    gradient-norm clipping.

mod central;
mod ma2cl;
mod trpo;

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use sacmrl_infer::{ModelConfig, PolicyWeights};
use sacmrl_rollout::MetaRollout;

use crate::model::{
    ActingNoise, ActingPlan, ModelError, PolicyNet, SequenceInputs, gate_classifier_loss,
};
use crate::objectives::{
    CombineLosses as _, InnerLossConfig, ObjectiveError, VtraceTruncation, gae, inner_loss,
    log_prob_and_entropy, sgmra_surrogate, soft_risk_alpha, tail_sample_weights, vtrace_gae,
};

/// Errors of the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The network: weights that do not fit the model config, inputs of the wrong shape.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The losses and targets (GAE, V-trace, CVaR) given inputs they cannot use.
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
    /// libtorch itself (a device that is not there, an operation that failed).
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    /// A `[learner]` setting this learner cannot run with.
    #[error("learner config field `{field}` = {value}: {message}")]
    Config {
        field: &'static str,
        value: String,
        message: String,
    },
    /// A batch of meta-rollouts the update cannot lay out (empty, or chunks of other shapes
    /// than the model's).
    #[error("batch: {0}")]
    Batch(String),
    /// `learner.ot` / `learner.json` that cannot be written or read back.
    #[error("checkpoint `{path}`: {message}")]
    Checkpoint { path: String, message: String },
    /// An update produced a non-finite loss, gradient or weight; it was undone (weights,
    /// optimiser state and sampling stream are as before it).
    #[error("update skipped: {what} is not finite; the last good weights were restored")]
    NonFinite { what: String },
}

pub use sacmrl_config::learner::{
    Critic, DeviceChoice, LearnerConfig, LearnerConfigError, Ma2clConfig, OffPolicyCorrection,
    PolicyUpdate,
};

/// The tch device of a [`DeviceChoice`] (the choice itself is config data in `sacmrl-config`,
/// which links no libtorch).
pub trait DeviceChoiceExt {
    fn device(self) -> Device;
}

impl DeviceChoiceExt for DeviceChoice {
    fn device(self) -> Device {
        match self {
            Self::Cpu => Device::Cpu,
            Self::Auto => Device::cuda_if_available(),
            Self::Cuda => Device::Cuda(0),
        }
    }
}

/// A learner setting outside its range: the same error, and message, as before the settings
/// moved to `sacmrl-config`.
impl From<LearnerConfigError> for LearnerError {
    fn from(e: LearnerConfigError) -> Self {
        match e {
            LearnerConfigError::Field {
                field,
                value,
                message,
            } => Self::Config {
                field,
                value,
                message,
            },
            LearnerConfigError::Parameter(p) => Self::Objective(p.into()),
        }
    }
}

/// The cores this process may use for libtorch: `OMP_NUM_THREADS` where it is set to a
/// positive number (the user's word), else `std::thread::available_parallelism` (which
/// honours affinity and cgroup quotas), 1 if unknown.
pub fn available_cores() -> usize {
    std::env::var("OMP_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Sets libtorch's intra-op threads (at least 1) for the calling thread's work.
pub fn set_torch_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}

/// libtorch's intra-op thread count in this process (what `torch_threads` set).
pub fn torch_threads() -> i32 {
    tch::get_num_threads()
}

/// What one update did (means over minibatches).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub policy_version: u64,
    pub meta_rollouts: usize,
    pub agent_steps: u64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    pub gate_loss: f64,
    pub sgmra_loss: f64,
    pub alpha: f64,
    /// q̂_α of the task returns (importance-weighted).
    pub quantile: f64,
    /// Weighted mean of the tail returns (CVaR_α estimate).
    pub cvar: f64,
    pub mean_return: f64,
    pub grad_norm: f64,
    /// Mean over the batch's meta-rollouts of how many versions their oldest behaviour policy
    /// lags the learner.
    pub policy_lag_mean: f64,
    pub policy_lag_max: u64,
    /// Share of the batch's meta-rollouts collected (partly) by an older version.
    pub lagged_share: f64,
    /// Mean importance weight π/μ over the acting steps (1 for data of the current version).
    pub is_weight_mean: f64,
    pub is_weight_max: f64,
    /// Share of acting steps whose importance weight exceeded ρ̄ and was truncated.
    pub is_weight_truncated_share: f64,
    /// MA2CL's contrastive loss (0 when `ma2cl` is off).
    #[serde(default)]
    pub ma2cl_loss: f64,
    /// Where the update's wall time went (on a GPU the phases overlap: kernels run
    /// asynchronously, so read the total there).
    pub seconds: PhaseSeconds,
}

/// Wall time of an update's phases, in seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseSeconds {
    /// Checks, the proximal re-evaluation of lagged data, targets, batch-wide quantities.
    pub prepare: f64,
    /// Laying out minibatches (host arrays to tensors).
    pub batch: f64,
    /// The forward unroll and the losses.
    pub forward: f64,
    pub backward: f64,
    /// Gradient clipping and Adam.
    pub optimizer: f64,
    pub total: f64,
}

/// An update's batch, ready for the epochs.
struct Prepared {
    targets: Vec<Vec<ChunkTargets>>,
    chunk_ids: Vec<(usize, usize)>,
    max_len: usize,
    alpha: f64,
    sgmra_scale: f64,
    returns: Tensor,
    weights: Tensor,
    tail_weights: Option<Vec<f32>>,
    stats: UpdateStats,
}

/// Lag over meta-rollouts; importance weights π/μ (before truncation) over the acting steps of
/// the corrected ones (on-policy steps count as weight 1).
fn off_policy_stats(
    learner: &Learner,
    batch: &[MetaRollout],
    targets: &[Vec<ChunkTargets>],
) -> OffPolicyStats {
    let lags: Vec<u64> = batch.iter().map(|m| learner.policy_lag(m)).collect();
    let n = batch.len().max(1) as f64;
    let (mut sum, mut max, mut truncated, mut count) = (0.0f64, 0.0f64, 0u64, 0u64);
    for (m, chunk_targets) in batch.iter().zip(targets) {
        for (c, target) in m.chunks.iter().zip(chunk_targets) {
            for k in 0..c.steps * c.n_vessels {
                if c.active[k] <= 0.5 {
                    continue;
                }
                let ratio = f64::from(target.ratio[k]);
                sum += ratio;
                max = max.max(ratio);
                if ratio > learner.config.vtrace_rho_bar {
                    truncated += 1;
                }
                count += 1;
            }
        }
    }
    let steps = count.max(1) as f64;
    OffPolicyStats {
        lag_mean: lags.iter().sum::<u64>() as f64 / n,
        lag_max: lags.iter().copied().max().unwrap_or(0),
        lagged_share: lags.iter().filter(|&&l| l > 0).count() as f64 / n,
        weight_mean: if count == 0 { 1.0 } else { sum / steps },
        weight_max: if count == 0 { 1.0 } else { max },
        weight_truncated_share: truncated as f64 / steps,
    }
}

/// Adam with per-parameter learning rates and checkpointable moments.
#[derive(Debug)]
struct Adam {
    params: Vec<(String, Tensor, f64)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: i64,
}

const ADAM_BETA1: f64 = 0.9;
const ADAM_BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-5;

impl Adam {
    fn new(params: Vec<(String, Tensor, f64)>) -> Self {
        let m = params.iter().map(|(_, p, _)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p, _)| p.zeros_like()).collect();
        Self {
            params,
            m,
            v,
            step: 0,
        }
    }

    /// Deep copies of the parameters and both moments, and the step count.
    fn copy_state(&self) -> AdamState {
        tch::no_grad(|| AdamState {
            params: self.params.iter().map(|(_, p, _)| p.copy()).collect(),
            m: self.m.iter().map(Tensor::copy).collect(),
            v: self.v.iter().map(Tensor::copy).collect(),
            step: self.step,
        })
    }

    /// Puts back what [`Adam::copy_state`] copied (gradients are cleared).
    fn restore_state(&mut self, state: &AdamState) {
        tch::no_grad(|| {
            for (i, (_, p, _)) in self.params.iter_mut().enumerate() {
                p.copy_(&state.params[i]);
                self.m[i].copy_(&state.m[i]);
                self.v[i].copy_(&state.v[i]);
            }
        });
        self.step = state.step;
        self.zero_grad();
    }

    /// The name of the first parameter or moment holding a NaN or ±inf, if any.
    fn first_non_finite(&self) -> Option<String> {
        tch::no_grad(|| {
            for (i, (name, p, _)) in self.params.iter().enumerate() {
                for (kind, t) in [
                    ("weight", p),
                    ("Adam m", &self.m[i]),
                    ("Adam v", &self.v[i]),
                ] {
                    if t.isfinite().all().int64_value(&[]) == 0 {
                        return Some(format!("{kind} of `{name}`"));
                    }
                }
            }
            None
        })
    }

    fn zero_grad(&mut self) {
        for (_, p, _) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Clips the global gradient norm to `max_norm`; returns the norm before clipping.
    fn clip_grad_norm(&self, max_norm: f64) -> f64 {
        tch::no_grad(|| {
            let mut total = 0.0;
            for (_, p, _) in &self.params {
                let g = p.grad();
                if g.defined() {
                    total += g.pow_tensor_scalar(2).sum(Kind::Double).double_value(&[]);
                }
            }
            let norm = total.sqrt();
            if norm > max_norm {
                let scale = max_norm / (norm + 1e-6);
                for (_, p, _) in &self.params {
                    let mut g = p.grad();
                    if g.defined() {
                        let _ = g.g_mul_scalar_(scale);
                    }
                }
            }
            norm
        })
    }

    /// [`Adam::clip_grad_norm`] over the parameters whose name `select` accepts; the others'
    /// gradients are zeroed first.
    fn clip_grad_norm_where(&mut self, max_norm: f64, select: impl Fn(&str) -> bool) -> f64 {
        for (name, p, _) in &mut self.params {
            if !select(name) {
                p.zero_grad();
            }
        }
        self.clip_grad_norm(max_norm)
    }

    /// [`Adam::step`] that moves only the parameters whose name `select` accepts (the others
    /// and their moments stay as they are).
    fn step_where(&mut self, lr_scale: f64, select: impl Fn(&str) -> bool) {
        self.step_filtered(lr_scale, &select);
    }

    /// One Adam step, every group's learning rate times `lr_scale`.
    fn step(&mut self, lr_scale: f64) {
        self.step_filtered(lr_scale, &|_| true);
    }

    fn step_filtered(&mut self, lr_scale: f64, select: &dyn Fn(&str) -> bool) {
        self.step += 1;
        let t = self.step as f64;
        let bc1 = 1.0 - ADAM_BETA1.powf(t);
        let bc2 = 1.0 - ADAM_BETA2.powf(t);
        tch::no_grad(|| {
            for (i, (name, p, lr)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() || !select(name) {
                    continue;
                }
                let m = &self.m[i] * ADAM_BETA1 + &g * (1.0 - ADAM_BETA1);
                let v = &self.v[i] * ADAM_BETA2 + g.square() * (1.0 - ADAM_BETA2);
                let update = (&m / bc1) / ((&v / bc2).sqrt() + ADAM_EPS) * (*lr * lr_scale);
                let _ = p.g_sub_(&update);
                self.m[i].copy_(&m);
                self.v[i].copy_(&v);
            }
        });
    }
}

/// A `Write` into shared memory (libtorch's stream writer takes its writer by value).
#[derive(Debug, Clone, Default)]
struct SharedBuffer(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for SharedBuffer {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// What an update may change, copied before it so a non-finite one can be undone.
#[derive(Debug)]
struct AdamState {
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: i64,
}

/// The learner: model, optimiser, counters.
#[derive(Debug)]
pub struct Learner {
    config: LearnerConfig,
    _vs: nn::VarStore,
    net: PolicyNet,
    /// MAPPO's centralised critic (`critic = centralised`).
    central: Option<central::CentralCritic>,
    /// MA2CL's reconstruction network (`ma2cl`).
    ma2cl: Option<ma2cl::Ma2cl>,
    adam: Adam,
    policy_version: u64,
    updates: u64,
    rng: ChaCha8Rng,
    device: Device,
    /// Updates undone because something became non-finite (this process's count).
    non_finite_updates: u64,
}

/// What the losses of one chunk learn towards, each `[S_c, V]` in the chunk's layout (only the
/// acting entries are meaningful).
#[derive(Debug, Clone)]
struct ChunkTargets {
    advantage: Vec<f32>,
    returns: Vec<f32>,
    /// The critic's value the targets were computed from (the current critic's for lagged
    /// data, the behaviour's otherwise): the value clip's centre.
    value: Vec<f32>,
    /// π/μ, the current policy's probability of the taken action over the behaviour's
    /// (1 where the data is of the current version), before truncation.
    ratio: Vec<f32>,
}

/// One minibatch of chunks as [`PolicyNet::forward_acting`] takes it, with the targets of its
/// acting entries (`[N]`, in the plan's entry order).
struct Minibatch {
    inputs: SequenceInputs,
    h0: Tensor,
    plan: ActingPlan,
    action: Tensor,
    log_prob: Tensor,
    value: Tensor,
    advantage: Tensor,
    returns: Tensor,
    /// `[N]` i64: the entry's meta-rollout in the batch.
    meta_index: Tensor,
    /// `[N]`: the IS weight times the tail weight; `None` where every one is 1.
    sample_weight: Option<Tensor>,
    /// The chunk and the `t·V + v` index of each entry, to write per-entry results back.
    entry_source: Vec<(usize, usize)>,
    /// `[N, central_state_dim]`: each entry's global state, with `critic = centralised`.
    central_state: Option<Tensor>,
    /// `[S, B, V_kept]` row-major: the action of every slot of the layout, −1 where it does
    /// not act; with `ma2cl` only (empty otherwise).
    slot_action: Vec<i64>,
    /// With a `noisy_actor` network: the NoisyNet noise each entry was acted with.
    actor_noise: Option<ActingNoise>,
}

/// The losses of one minibatch, attached to the graph, and its detached diagnostics.
struct MinibatchLoss {
    total: Tensor,
    policy: f64,
    value: f64,
    entropy: f64,
    approx_kl: f64,
    clip_fraction: f64,
    gate: f64,
    sgmra: f64,
    quantile: f64,
    cvar: f64,
    ma2cl: f64,
}

/// What the minibatch loss needs of the whole batch (Eq. 10's quantities are batch-wide).
struct BatchContext<'a> {
    n_meta: usize,
    /// The inner loss of this update, its entropy weight at this point of the schedule.
    inner: InnerLossConfig,
    alpha: f64,
    sgmra_scale: f64,
    returns: &'a Tensor,
    weights: &'a Tensor,
    tail_weights: Option<&'a [f32]>,
}

/// Staleness and importance-weight statistics of one update's batch.
#[derive(Debug, Clone, Copy, Default)]
struct OffPolicyStats {
    lag_mean: f64,
    lag_max: u64,
    lagged_share: f64,
    weight_mean: f64,
    weight_max: f64,
    weight_truncated_share: f64,
}

impl Learner {
    pub fn new(model: ModelConfig, config: LearnerConfig, seed: u64) -> Result<Self, LearnerError> {
        config.validate()?;
        // `torch_threads = 0`: every core this process may use (cgroup limits included, which
        // libtorch's own default ignores); callers with rollout workers beside the learner set
        // `torch_threads` from `LearnerConfig::threads_for` first.
        tch::set_num_threads(config.threads_for(available_cores(), 0) as i32);
        let device = config.device.device();
        let vs = nn::VarStore::new(device);
        let (obs_dim, thought_dim, n_actions) = (model.obs_dim, model.thought_dim, model.n_actions);
        let (net, central, ma2cl) = crate::with_seeded_torch_rng(seed as i64, || {
            let net = PolicyNet::new(&vs.root(), model)?;
            // Built after the policy, so that its initial weights do not depend on them.
            let central = match config.critic {
                Critic::Shared => None,
                Critic::Centralised { hidden } => Some(central::CentralCritic::new(
                    &(vs.root() / "central_critic"),
                    obs_dim,
                    hidden,
                )),
            };
            let ma2cl = config
                .ma2cl
                .map(|_| ma2cl::Ma2cl::new(&(vs.root() / "ma2cl"), thought_dim, n_actions));
            Ok::<_, ModelError>((net, central, ma2cl))
        })?;
        let mut params: Vec<(String, Tensor, f64)> = net
            .named_parameters()
            .into_iter()
            .map(|(name, t)| {
                let lr = if name.starts_with("gate") {
                    config.classifier_lr
                } else if name.starts_with("policy_head") {
                    config.actor_lr
                } else if name.starts_with("value_head") {
                    config.critic_lr
                } else {
                    config.lr_policy
                };
                (name.to_string(), t, lr)
            })
            .collect();
        if let Some(c) = &central {
            params.extend(
                c.named_parameters()
                    .into_iter()
                    .map(|(n, t)| (n, t, config.critic_lr)),
            );
        }
        if let Some(m) = &ma2cl {
            params.extend(
                m.named_parameters()
                    .into_iter()
                    .map(|(n, t)| (n, t, config.lr_policy)),
            );
        }
        Ok(Self {
            adam: Adam::new(params),
            config,
            _vs: vs,
            net,
            central,
            ma2cl,
            policy_version: 0,
            updates: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5EED),
            device,
            non_finite_updates: 0,
        })
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }
    pub fn model_config(&self) -> &ModelConfig {
        self.net.config()
    }
    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn device(&self) -> Device {
        self.device
    }
    /// Updates this learner undid because their loss, gradient or new weights were not
    /// finite ([`LearnerError::NonFinite`]).
    pub fn non_finite_updates(&self) -> u64 {
        self.non_finite_updates
    }

    /// The current weights for the workers, stamped with the policy version.
    pub fn weights(&self) -> Result<PolicyWeights, LearnerError> {
        Ok(self.net.export_weights(self.policy_version)?)
    }

    /// Overwrites the network's parameters with `weights` (fine-tuning from another run's
    /// policy): the optimiser moments, counters and policy version stay as they are, so a fresh
    /// learner starts its own run from them. Nothing changes unless the model configs match.
    pub fn load_policy_weights(&mut self, weights: &PolicyWeights) -> Result<(), LearnerError> {
        Ok(self.net.load_weights(weights)?)
    }

    /// How many versions the oldest behaviour policy of a meta-rollout lags the learner.
    pub fn policy_lag(&self, m: &MetaRollout) -> u64 {
        let oldest = m.chunks.iter().map(|c| c.policy_version).min().unwrap_or(0);
        self.policy_version.saturating_sub(oldest)
    }

    /// Whether a meta-rollout is too stale to learn from (lag > `max_policy_lag`).
    pub fn is_stale(&self, m: &MetaRollout) -> bool {
        self.policy_lag(m) > self.config.max_policy_lag
    }

    /// Whether the learner re-evaluates a meta-rollout with its current network before
    /// learning from it (V-trace), instead of using the behaviour log-probs and values.
    fn corrects(&self, m: &MetaRollout) -> bool {
        self.config.off_policy == OffPolicyCorrection::Vtrace
            && m.chunks
                .iter()
                .any(|c| c.policy_version != self.policy_version)
    }

    /// The targets of every chunk of a meta-rollout, per vessel slot over its acting steps
    /// (episode ends inside the meta-rollout cut the bootstrap). `proximal`, when given, holds
    /// the current network's log-prob of the taken action and value at every acting entry of
    /// each chunk (`[S_c, V]`): then V-trace; otherwise GAE on the behaviour values.
    ///
    /// `central`, when given, holds the centralised critic's value at every acting entry of
    /// each chunk (`[S_c, V]`), which then replaces the shared head's.
    fn targets(
        &self,
        m: &MetaRollout,
        proximal: Option<&[(Vec<f32>, Vec<f32>)]>,
        central: Option<&[Vec<f32>]>,
    ) -> Result<Vec<ChunkTargets>, LearnerError> {
        let v_n = m.chunks.first().map(|c| c.n_vessels).unwrap_or(0);
        let mut out: Vec<ChunkTargets> = m
            .chunks
            .iter()
            .enumerate()
            .map(|(ci, c)| {
                let (ratio, value) = match proximal {
                    Some(p) => (
                        p[ci]
                            .0
                            .iter()
                            .zip(&c.behaviour_log_prob)
                            .map(|(current, behaviour)| (current - behaviour).exp())
                            .collect(),
                        p[ci].1.clone(),
                    ),
                    None => (vec![1.0; c.steps * v_n], c.behaviour_value.clone()),
                };
                let value = central.map_or(value, |values| values[ci].clone());
                let n = c.steps * v_n;
                ChunkTargets {
                    advantage: vec![0.0; n],
                    returns: vec![0.0; n],
                    value,
                    ratio,
                }
            })
            .collect();
        let truncation = VtraceTruncation {
            rho_bar: self.config.vtrace_rho_bar,
            c_bar: self.config.vtrace_c_bar,
        };
        for v in 0..v_n {
            let mut idx = Vec::new();
            let (mut rewards, mut values, mut dones, mut ratios) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (ci, c) in m.chunks.iter().enumerate() {
                for t in 0..c.steps {
                    let k = t * v_n + v;
                    if c.active[k] > 0.5 {
                        idx.push((ci, k));
                        rewards.push(c.reward[k]);
                        values.push(out[ci].value[k]);
                        dones.push(c.done[k] > 0.5);
                        ratios.push(out[ci].ratio[k]);
                    }
                }
            }
            if idx.is_empty() {
                continue;
            }
            let (adv, ret) = if proximal.is_some() {
                let (adv, ret) = vtrace_gae(
                    &rewards,
                    &values,
                    0.0,
                    &dones,
                    &ratios,
                    self.config.gamma as f32,
                    self.config.gae_lambda as f32,
                    truncation,
                )?;
                (adv, ret)
            } else {
                gae(
                    &rewards,
                    &values,
                    0.0,
                    &dones,
                    self.config.gamma as f32,
                    self.config.gae_lambda as f32,
                )?
            };
            for (n, &(ci, k)) in idx.iter().enumerate() {
                out[ci].advantage[k] = adv[n];
                out[ci].returns[k] = ret[n];
            }
        }
        Ok(out)
    }

    /// Lays out a minibatch of chunks (`chunk_ids` = (meta-rollout, chunk) pairs), padded to
    /// `len` steps. `targets` may be `None` for the proximal pass, which reads only the inputs
    /// and the taken actions. With `compact_slots` the layout keeps only the vessel slots the
    /// losses can see (the tests compare with the full layout).
    fn minibatch(
        &self,
        batch: &[MetaRollout],
        chunk_ids: &[(usize, usize)],
        targets: Option<&[Vec<ChunkTargets>]>,
        tail_weights: Option<&[f32]>,
        len: usize,
        compact_slots: bool,
    ) -> Minibatch {
        let first = &batch[chunk_ids[0].0].chunks[chunk_ids[0].1];
        let (v_n, d, h_dim) = (first.n_vessels, first.obs_dim, first.hidden);
        let b = chunk_ids.len();
        // The slots the losses can see in any chunk of the minibatch: those that act and
        // those an acting vessel reads (communication). Every other slot (absent vessels,
        // scripted ones out of range) cannot change an acting output — attention gives it
        // weight exactly 0 — so the layout leaves it out.
        let slots: Vec<usize> = if compact_slots {
            let mut needed = vec![false; v_n];
            for &(mi, ci) in chunk_ids {
                let c = &batch[mi].chunks[ci];
                for t in 0..c.steps {
                    for i in 0..v_n {
                        if c.active[t * v_n + i] <= 0.5 {
                            continue;
                        }
                        needed[i] = true;
                        let mask = &c.comm_mask[(t * v_n + i) * v_n..(t * v_n + i + 1) * v_n];
                        for (j, &m) in mask.iter().enumerate() {
                            needed[j] |= m > 0.5;
                        }
                    }
                }
            }
            let kept: Vec<usize> = (0..v_n).filter(|&v| needed[v]).collect();
            if kept.is_empty() { vec![0] } else { kept }
        } else {
            (0..v_n).collect()
        };
        let vk = slots.len();
        let sv = len * b * vk;
        let mut obs = vec![0f32; sv * d];
        let mut prev_action = vec![-1i64; sv];
        let mut prev_reward = vec![0f32; sv];
        let mut prev_done = vec![0f32; sv];
        let mut comm = vec![0f32; sv * vk];
        let mut h0 = vec![0f32; b * vk * h_dim];
        let mut slot_action = if self.ma2cl.is_some() {
            vec![-1i64; sv]
        } else {
            Vec::new()
        };
        for (bi, &(mi, ci)) in chunk_ids.iter().enumerate() {
            let c = &batch[mi].chunks[ci];
            for (a, &v) in slots.iter().enumerate() {
                let dst = (bi * vk + a) * h_dim;
                h0[dst..dst + h_dim].copy_from_slice(&c.h0[v * h_dim..(v + 1) * h_dim]);
            }
            for t in 0..c.steps {
                for (a, &v) in slots.iter().enumerate() {
                    let (src, dst) = (t * v_n + v, (t * b + bi) * vk + a);
                    obs[dst * d..(dst + 1) * d].copy_from_slice(&c.obs[src * d..(src + 1) * d]);
                    prev_action[dst] = c.prev_action[src];
                    prev_reward[dst] = c.prev_reward[src];
                    prev_done[dst] = c.prev_done[src];
                    for (e, &w) in slots.iter().enumerate() {
                        comm[dst * vk + e] = c.comm_mask[src * v_n + w];
                    }
                    if !slot_action.is_empty() && c.active[src] > 0.5 {
                        slot_action[dst] = c.action[src].max(0);
                    }
                }
            }
        }

        // Rows: the (chunk, kept slot) pairs that act at least once; entries: their acting
        // steps, step-major (t·R + r), the order of every per-entry tensor.
        let mut rows: Vec<(usize, usize, usize)> = Vec::new(); // (chunk, slot, kept index)
        for (bi, &(mi, ci)) in chunk_ids.iter().enumerate() {
            let c = &batch[mi].chunks[ci];
            for (a, &v) in slots.iter().enumerate() {
                if (0..c.steps).any(|t| c.active[t * v_n + v] > 0.5) {
                    rows.push((bi, v, a));
                }
            }
        }
        let n_rows = rows.len();
        let mut row_active = vec![false; len * n_rows];
        let mut entry_source = Vec::new();
        let mut action = Vec::new();
        let (mut log_prob, mut value, mut advantage, mut returns, mut meta, mut weight) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        for t in 0..len {
            for (r, &(bi, v, _)) in rows.iter().enumerate() {
                let (mi, ci) = chunk_ids[bi];
                let c = &batch[mi].chunks[ci];
                let k = t * v_n + v;
                if t >= c.steps || c.active[k] <= 0.5 {
                    continue;
                }
                row_active[t * n_rows + r] = true;
                entry_source.push((bi, k));
                action.push(c.action[k].max(0));
                meta.push(mi as i64);
                if let Some(targets) = targets {
                    let target = &targets[mi][ci];
                    log_prob.push(c.behaviour_log_prob[k]);
                    value.push(target.value[k]);
                    advantage.push(target.advantage[k]);
                    returns.push(target.returns[k]);
                    let tail = tail_weights.map_or(1.0, |w| w[mi]);
                    weight.push(tail);
                }
            }
        }
        let dev = self.device;
        let (l, b, v, d, h) = (len as i64, b as i64, vk as i64, d as i64, h_dim as i64);
        let f = |x: &[f32], shape: &[i64]| Tensor::from_slice(x).view(shape).to_device(dev);
        let i = |x: &[i64], shape: &[i64]| Tensor::from_slice(x).view(shape).to_device(dev);
        let n = entry_source.len() as i64;
        let rows_flat: Vec<i64> = rows
            .iter()
            .map(|&(bi, _, a)| (bi * vk + a) as i64)
            .collect();
        let vector = |x: &[f32]| {
            if x.is_empty() {
                Tensor::zeros([n], (Kind::Float, dev))
            } else {
                f(x, &[n])
            }
        };
        let sample_weight = (weight.iter().any(|&w| w != 1.0)).then(|| f(&weight, &[n]));
        let central_state = self.central.as_ref().map(|_| {
            let mut state =
                Vec::with_capacity(entry_source.len() * central::central_state_dim(d as usize));
            for &(bi, k) in &entry_source {
                let (mi, ci) = chunk_ids[bi];
                central::central_state(&batch[mi].chunks[ci], k / v_n, k % v_n, &mut state);
            }
            f(&state, &[n, central::central_state_dim(d as usize) as i64])
        });
        let config = self.net.config();
        let actor_noise = config.noisy_actor.then(|| {
            let (hidden, n_actions) = (config.gru_hidden, config.n_actions);
            let mut cache: std::collections::HashMap<(u64, usize), sacmrl_infer::ActorNoise> =
                std::collections::HashMap::new();
            let (mut input, mut output) = (
                Vec::with_capacity(entry_source.len() * hidden),
                Vec::with_capacity(entry_source.len() * n_actions),
            );
            for &(bi, k) in &entry_source {
                let (mi, ci) = chunk_ids[bi];
                let task = batch[mi].chunks[ci].task_id;
                let noise = cache
                    .entry((task, k % v_n))
                    .or_insert_with(|| sacmrl_infer::actor_noise(task, k % v_n, hidden, n_actions));
                input.extend_from_slice(&noise.input);
                output.extend_from_slice(&noise.output);
            }
            ActingNoise {
                input: f(&input, &[n, hidden as i64]),
                output: f(&output, &[n, n_actions as i64]),
            }
        });
        Minibatch {
            inputs: SequenceInputs {
                obs: f(&obs, &[l, b, v, d]),
                prev_action: i(&prev_action, &[l, b, v]),
                prev_reward: f(&prev_reward, &[l, b, v]),
                prev_done: f(&prev_done, &[l, b, v]),
                comm_mask: f(&comm, &[l, b, v, v]),
            },
            h0: f(&h0, &[b, v, h]),
            plan: ActingPlan::new(len, &rows_flat, &row_active),
            action: i(&action, &[n]),
            log_prob: vector(&log_prob),
            value: vector(&value),
            advantage: vector(&advantage),
            returns: vector(&returns),
            meta_index: i(&meta, &[n]),
            sample_weight,
            entry_source,
            central_state,
            slot_action,
            actor_noise,
        }
    }

    /// The current network's log-prob of the taken action and value at every acting step of
    /// the meta-rollouts it [`corrects`](Self::corrects), per chunk (`[S_c, V]`); `None` for
    /// the others. No gradient.
    #[allow(clippy::type_complexity)]
    fn proximal(
        &self,
        batch: &[MetaRollout],
        max_len: usize,
    ) -> Result<Vec<Option<Vec<(Vec<f32>, Vec<f32>)>>>, LearnerError> {
        let mut out: Vec<Option<Vec<(Vec<f32>, Vec<f32>)>>> = batch
            .iter()
            .map(|m| {
                self.corrects(m).then(|| {
                    m.chunks
                        .iter()
                        .map(|c| {
                            let n = c.steps * c.n_vessels;
                            (vec![0.0; n], vec![0.0; n])
                        })
                        .collect()
                })
            })
            .collect();
        let chunk_ids: Vec<(usize, usize)> = batch
            .iter()
            .enumerate()
            .filter(|(mi, _)| out[*mi].is_some())
            .flat_map(|(mi, m)| (0..m.chunks.len()).map(move |ci| (mi, ci)))
            .collect();
        tch::no_grad(|| -> Result<(), LearnerError> {
            for ids in chunk_ids.chunks(self.config.minibatch_chunks) {
                let mb = self.minibatch(batch, ids, None, None, max_len, true);
                if mb.plan.n_entries() == 0 {
                    continue;
                }
                let net_out = self.net.forward_acting(
                    &mb.inputs,
                    &mb.h0,
                    &mb.plan,
                    mb.actor_noise.as_ref(),
                )?;
                let (log_prob, _) = log_prob_and_entropy(&net_out.logits, &mb.action)?;
                let log_prob = Vec::<f32>::try_from(&log_prob.to_device(Device::Cpu))?;
                let value = Vec::<f32>::try_from(&net_out.value.to_device(Device::Cpu))?;
                for (e, &(bi, k)) in mb.entry_source.iter().enumerate() {
                    let (mi, ci) = ids[bi];
                    let chunk = &mut out[mi].as_mut().expect("selected above")[ci];
                    chunk.0[k] = log_prob[e];
                    chunk.1[k] = value[e];
                }
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// The centralised critic's value at every acting entry of every chunk (`[S_c, V]` per
    /// chunk, per meta-rollout), without gradient; `None` with the shared critic.
    #[allow(clippy::type_complexity)]
    fn central_values(
        &self,
        batch: &[MetaRollout],
    ) -> Result<Option<Vec<Vec<Vec<f32>>>>, LearnerError> {
        let Some(critic) = &self.central else {
            return Ok(None);
        };
        /// Entries per forward pass: bounds the host and device buffers.
        const BLOCK: usize = 4096;
        let mut out: Vec<Vec<Vec<f32>>> = batch
            .iter()
            .map(|m| {
                m.chunks
                    .iter()
                    .map(|c| vec![0.0; c.steps * c.n_vessels])
                    .collect()
            })
            .collect();
        let entries: Vec<(usize, usize, usize)> = batch
            .iter()
            .enumerate()
            .flat_map(|(mi, m)| {
                m.chunks.iter().enumerate().flat_map(move |(ci, c)| {
                    (0..c.steps * c.n_vessels)
                        .filter(move |&k| c.active[k] > 0.5)
                        .map(move |k| (mi, ci, k))
                })
            })
            .collect();
        let Some(&(m0, c0, _)) = entries.first() else {
            return Ok(Some(out));
        };
        let dim = central::central_state_dim(batch[m0].chunks[c0].obs_dim);
        tch::no_grad(|| -> Result<(), LearnerError> {
            let mut state = Vec::with_capacity(BLOCK * dim);
            for block in entries.chunks(BLOCK) {
                state.clear();
                for &(mi, ci, k) in block {
                    let c = &batch[mi].chunks[ci];
                    central::central_state(c, k / c.n_vessels, k % c.n_vessels, &mut state);
                }
                let x = Tensor::from_slice(&state)
                    .view([block.len() as i64, dim as i64])
                    .to_device(self.device);
                let values = Vec::<f32>::try_from(&critic.forward(&x).to_device(Device::Cpu))?;
                for (&(mi, ci, k), v) in block.iter().zip(values) {
                    out[mi][ci][k] = v;
                }
            }
            Ok(())
        })?;
        Ok(Some(out))
    }

    /// The loss of one minibatch: inner actor-critic loss, the minibatch's share of SGMRA, the
    /// gate classifier.
    ///
    /// With `critic = centralised` the value loss is the centralised critic's and the gate
    /// has no loss (its label is the shared head's, which is then not trained); with `ma2cl`
    /// its contrastive loss is added, masks drawn from stream `aux_stream` of a generator
    /// seeded by the update count (not from the shuffling stream, which MA2CL leaves as it is).
    fn minibatch_loss(
        &self,
        mb: &Minibatch,
        context: &BatchContext<'_>,
        aux_stream: u64,
    ) -> Result<MinibatchLoss, LearnerError> {
        let out = self
            .net
            .forward_acting(&mb.inputs, &mb.h0, &mb.plan, mb.actor_noise.as_ref())?;
        let n = mb.plan.n_entries() as i64;
        let (lp, ent) = log_prob_and_entropy(&out.logits, &mb.action)?;
        let mask = Tensor::ones([n], (Kind::Float, self.device));
        let value = match (&self.central, &mb.central_state) {
            (Some(critic), Some(state)) => critic.forward(state),
            _ => out.value.shallow_clone(),
        };
        let inner = inner_loss(
            &context.inner,
            &lp,
            &mb.log_prob,
            &mb.advantage,
            &value,
            &mb.value,
            &mb.returns,
            &ent,
            &mask,
            mb.sample_weight.as_ref(),
        )?;
        let (mut quantile, mut cvar) = (0.0, 0.0);
        let sgmra = if self.config.outer.uses_sgmra() {
            // Σ over the minibatch's steps of each meta-rollout's log-probs → [N_meta, 1].
            let n_meta = context.n_meta as i64;
            let sums = Tensor::zeros([n_meta], (Kind::Float, self.device)).index_add(
                0,
                &mb.meta_index,
                &lp,
            );
            let out = sgmra_surrogate(
                context.returns,
                context.weights,
                &(sums.view([n_meta, 1]) * context.sgmra_scale),
                context.alpha,
                self.config.baseline,
            )?;
            quantile = out.quantile;
            cvar = out.cvar_estimate;
            Some(out.loss)
        } else {
            None
        };
        let gate_loss = if self.central.is_some() {
            Tensor::zeros([], (Kind::Float, self.device))
        } else {
            gate_classifier_loss(&out.gate_prob, &out.value_comm, &out.value_nocomm, &mask)
        };
        let mut total = self.config.outer.combine(&inner.total, sgmra.as_ref())? + &gate_loss;
        let mut ma2cl_loss = 0.0;
        if let (Some(aux), Some(config)) = (&self.ma2cl, &self.config.ma2cl) {
            let mut rng = ChaCha8Rng::seed_from_u64(self.updates);
            rng.set_stream(aux_stream);
            if let Some(loss) = aux.loss(&out.thought, &mb.slot_action, config, &mut rng) {
                ma2cl_loss = loss.double_value(&[]);
                // Out of place: `+=` on a tensor in the graph would be an in-place op.
                total = &total + loss * config.coef;
            }
        }
        Ok(MinibatchLoss {
            ma2cl: ma2cl_loss,
            policy: inner.policy.double_value(&[]),
            value: inner.value.double_value(&[]),
            entropy: inner.entropy.double_value(&[]),
            approx_kl: inner.approx_kl,
            clip_fraction: inner.clip_fraction,
            gate: gate_loss.double_value(&[]),
            sgmra: sgmra.as_ref().map(|s| s.double_value(&[])).unwrap_or(0.0),
            quantile,
            cvar,
            total,
        })
    }

    /// One update on a batch of whole meta-rollouts; `progress` ∈ [0, 1] is the share of
    /// training done (for the soft-risk α schedule).
    ///
    /// All or nothing: an update whose loss or gradient norm in any minibatch, or whose new
    /// weights or Adam moments, are NaN or ±inf is undone — weights, moments, Adam's step and
    /// the shuffling stream are put back as they were — and [`LearnerError::NonFinite`] is
    /// returned (counted in [`Learner::non_finite_updates`]); so are the weights after any
    /// other error. The policy version only moves on success, so non-finite weights are never
    /// exported.
    pub fn update(
        &mut self,
        batch: &[MetaRollout],
        progress: f64,
    ) -> Result<UpdateStats, LearnerError> {
        let good = self.adam.copy_state();
        let rng = self.rng.clone();
        let result = self.update_unguarded(batch, progress).and_then(|stats| {
            match self.adam.first_non_finite() {
                Some(what) => Err(LearnerError::NonFinite { what }),
                None => Ok(stats),
            }
        });
        match result {
            Ok(stats) => {
                self.policy_version += 1;
                self.updates += 1;
                Ok(UpdateStats {
                    policy_version: self.policy_version,
                    ..stats
                })
            }
            Err(e) => {
                self.adam.restore_state(&good);
                self.rng = rng;
                if matches!(e, LearnerError::NonFinite { .. }) {
                    self.non_finite_updates += 1;
                }
                Err(e)
            }
        }
    }

    /// [`Learner::update`] without the undo; leaves the counters to it.
    fn update_unguarded(
        &mut self,
        batch: &[MetaRollout],
        progress: f64,
    ) -> Result<UpdateStats, LearnerError> {
        if let PolicyUpdate::Trpo { .. } = self.config.policy_update {
            return self.update_trpo(batch, progress);
        }
        let started = Instant::now();
        let prepared = self.prepare(batch, progress)?;
        let mut seconds = PhaseSeconds {
            prepare: started.elapsed().as_secs_f64(),
            ..Default::default()
        };
        let mut lap = Instant::now();
        let mut split = |slot: &mut f64| {
            let now = Instant::now();
            *slot += (now - lap).as_secs_f64();
            lap = now;
        };
        let mut chunk_ids = prepared.chunk_ids.clone();
        let context = BatchContext {
            n_meta: batch.len(),
            inner: InnerLossConfig {
                entropy_coef: self.config.inner.entropy_coef_at(progress),
                entropy_coef_final: None,
                ..self.config.inner.clone()
            },
            alpha: prepared.alpha,
            sgmra_scale: prepared.sgmra_scale,
            returns: &prepared.returns,
            weights: &prepared.weights,
            tail_weights: prepared.tail_weights.as_deref(),
        };
        let mut stats = prepared.stats.clone();
        let lr_scale = self.config.lr_scale_at(progress);
        let mut count = 0.0;
        for _ in 0..self.config.epochs {
            chunk_ids.shuffle(&mut self.rng);
            for ids in chunk_ids.chunks(self.config.minibatch_chunks) {
                let mb = self.minibatch(
                    batch,
                    ids,
                    Some(&prepared.targets),
                    context.tail_weights,
                    prepared.max_len,
                    true,
                );
                split(&mut seconds.batch);
                if mb.plan.n_entries() == 0 {
                    continue; // no vessel acted in these chunks: nothing to learn
                }
                let loss = self.minibatch_loss(&mb, &context, count as u64)?;
                split(&mut seconds.forward);
                let total = loss.total.double_value(&[]);
                if !total.is_finite() {
                    return Err(LearnerError::NonFinite {
                        what: format!("the minibatch loss ({total})"),
                    });
                }
                self.adam.zero_grad();
                loss.total.backward();
                split(&mut seconds.backward);
                let grad_norm = self.adam.clip_grad_norm(self.config.max_grad_norm);
                if !grad_norm.is_finite() {
                    return Err(LearnerError::NonFinite {
                        what: format!("the gradient norm ({grad_norm})"),
                    });
                }
                stats.grad_norm += grad_norm;
                self.adam.step(lr_scale);
                split(&mut seconds.optimizer);
                stats.policy_loss += loss.policy;
                stats.value_loss += loss.value;
                stats.entropy += loss.entropy;
                stats.approx_kl += loss.approx_kl;
                stats.clip_fraction += loss.clip_fraction;
                stats.gate_loss += loss.gate;
                stats.sgmra_loss += loss.sgmra;
                stats.ma2cl_loss += loss.ma2cl;
                if self.config.outer.uses_sgmra() {
                    stats.quantile = loss.quantile;
                    stats.cvar = loss.cvar;
                }
                count += 1.0;
            }
        }
        if count == 0.0 {
            return Err(LearnerError::Batch(
                "no policy vessel acted in any meta-rollout of the batch".into(),
            ));
        }
        for x in [
            &mut stats.policy_loss,
            &mut stats.value_loss,
            &mut stats.entropy,
            &mut stats.approx_kl,
            &mut stats.clip_fraction,
            &mut stats.gate_loss,
            &mut stats.sgmra_loss,
            &mut stats.ma2cl_loss,
            &mut stats.grad_norm,
        ] {
            *x /= count;
        }
        seconds.total = started.elapsed().as_secs_f64();
        stats.seconds = seconds;
        Ok(stats)
    }

    /// Everything of an update that comes before the epochs: checks, the proximal pass for
    /// lagged data, targets, the batch-wide SGMRA quantities and the statistics that do not
    /// depend on the minibatches.
    fn prepare(&self, batch: &[MetaRollout], progress: f64) -> Result<Prepared, LearnerError> {
        if batch.is_empty() {
            return Err(LearnerError::Batch("no meta-rollouts".into()));
        }
        let v_n = batch[0]
            .chunks
            .first()
            .map(|c| c.n_vessels)
            .ok_or_else(|| LearnerError::Batch("meta-rollout without chunks".into()))?;
        if batch
            .iter()
            .flat_map(|m| &m.chunks)
            .any(|c| c.n_vessels != v_n)
        {
            return Err(LearnerError::Batch(
                "chunks with different vessel counts in one batch".into(),
            ));
        }
        let max_len = batch
            .iter()
            .flat_map(|m| &m.chunks)
            .map(|c| c.steps)
            .max()
            .unwrap_or(1);
        let proximal = self.proximal(batch, max_len)?;
        let central = self.central_values(batch)?;
        let targets: Vec<Vec<ChunkTargets>> = batch
            .iter()
            .enumerate()
            .zip(&proximal)
            .map(|((mi, m), p)| {
                self.targets(m, p.as_deref(), central.as_ref().map(|c| c[mi].as_slice()))
            })
            .collect::<Result<_, _>>()?;
        let chunk_ids: Vec<(usize, usize)> = batch
            .iter()
            .enumerate()
            .flat_map(|(mi, m)| (0..m.chunks.len()).map(move |ci| (mi, ci)))
            .collect();

        // SGMRA quantities over the whole batch.
        let n = batch.len();
        let task_returns: Vec<f64> = batch.iter().map(|m| m.meta_return).collect();
        let weights: Vec<f64> = batch.iter().map(|m| m.importance_weight).collect();
        let alpha = soft_risk_alpha(
            progress.clamp(0.0, 1.0),
            self.config.alpha,
            self.config.soft_risk_fraction,
        )?;
        let agent_steps: u64 = batch.iter().map(|m| m.agent_steps).sum();
        let mean_steps = (agent_steps as f64 / n as f64).max(1.0);
        let mean_r = task_returns.iter().sum::<f64>() / n as f64;
        let std_r = (task_returns
            .iter()
            .map(|r| (r - mean_r).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        let tail_weights = if self.config.outer.uses_tail_weights() {
            Some(tail_sample_weights(&task_returns, &weights, alpha)?)
        } else {
            None
        };
        let off_policy = off_policy_stats(self, batch, &targets);
        let mut stats = UpdateStats {
            meta_rollouts: n,
            agent_steps,
            alpha,
            mean_return: mean_r,
            policy_lag_mean: off_policy.lag_mean,
            policy_lag_max: off_policy.lag_max,
            lagged_share: off_policy.lagged_share,
            is_weight_mean: off_policy.weight_mean,
            is_weight_max: off_policy.weight_max,
            is_weight_truncated_share: off_policy.weight_truncated_share,
            ..Default::default()
        };
        if !self.config.outer.uses_sgmra() {
            let tail = crate::objectives::cvar_tail(&task_returns, &weights, alpha)?;
            stats.quantile = tail.quantile;
            stats.cvar = tail.cvar_estimate;
        }
        Ok(Prepared {
            targets,
            chunk_ids,
            max_len,
            alpha,
            sgmra_scale: 1.0 / (mean_steps * (std_r + 1e-3)),
            returns: Tensor::from_slice(&task_returns)
                .view([n as i64, 1])
                .to_device(self.device),
            weights: Tensor::from_slice(&weights).to_device(self.device),
            tail_weights,
            stats,
        })
    }

    /// Writes weights, optimiser moments and counters to `dir/learner.ot` (+ `learner.json`).
    pub fn save(&self, dir: &Path) -> Result<(), LearnerError> {
        let err = |message: String| LearnerError::Checkpoint {
            path: dir.display().to_string(),
            message,
        };
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (i, (name, p, _)) in self.adam.params.iter().enumerate() {
            named.push((format!("param.{name}"), p.shallow_clone()));
            named.push((format!("adam_m.{name}"), self.adam.m[i].shallow_clone()));
            named.push((format!("adam_v.{name}"), self.adam.v[i].shallow_clone()));
        }
        // Serialised in memory first: writing can then only fail in Rust IO (a full disk is an
        // error here, not an exception inside libtorch), through the one atomic-write helper.
        let buffer = SharedBuffer::default();
        Tensor::save_multi_to_stream(&named, buffer.clone()).map_err(|e| err(e.to_string()))?;
        let bytes = std::mem::take(&mut *buffer.0.lock().unwrap_or_else(|p| p.into_inner()));
        sacmrl_fs::write_atomic(&dir.join("learner.ot"), &bytes)
            .map_err(|e| err(format!("writing learner.ot: {e}")))?;
        let counters = serde_json::json!({ "policy_version": self.policy_version, "updates": self.updates, "adam_step": self.adam.step });
        sacmrl_fs::write_atomic(&dir.join("learner.json"), counters.to_string().as_bytes())
            .map_err(|e| err(format!("writing learner.json: {e}")))?;
        Ok(())
    }

    /// Restores what [`Learner::save`] wrote (same model config).
    pub fn load(&mut self, dir: &Path) -> Result<(), LearnerError> {
        let err = |message: String| LearnerError::Checkpoint {
            path: dir.display().to_string(),
            message,
        };
        let named = Tensor::load_multi_with_device(dir.join("learner.ot"), self.device)
            .map_err(|e| err(e.to_string()))?;
        let map: std::collections::HashMap<String, Tensor> = named.into_iter().collect();
        tch::no_grad(|| -> Result<(), LearnerError> {
            for (i, (name, p, _)) in self.adam.params.iter_mut().enumerate() {
                let get = |prefix: &str| {
                    map.get(&format!("{prefix}.{name}"))
                        .ok_or_else(|| err(format!("missing tensor `{prefix}.{name}`")))
                };
                p.copy_(get("param")?);
                self.adam.m[i].copy_(get("adam_m")?);
                self.adam.v[i].copy_(get("adam_v")?);
            }
            Ok(())
        })?;
        let text =
            std::fs::read_to_string(dir.join("learner.json")).map_err(|e| err(e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        let field = |k: &str| {
            v.get(k)
                .and_then(|x| x.as_u64())
                .ok_or_else(|| err(format!("learner.json lacks `{k}`")))
        };
        self.policy_version = field("policy_version")?;
        self.updates = field("updates")?;
        self.adam.step = field("adam_step")? as i64;
        Ok(())
    }
}

#[cfg(test)]
mod tests_support {
    use super::{MetaRollout, ModelConfig};
    use rand::Rng;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use sacmrl_rollout::TrajectoryChunk;

    pub const OBS_DIM: usize = 6;
    pub const HIDDEN: usize = 7;
    /// Slot 3 is an absent vessel: it never acts and nobody hears it.
    pub const V: usize = 4;

    pub fn model() -> ModelConfig {
        ModelConfig {
            obs_dim: OBS_DIM,
            n_actions: 5,
            encoder_hidden: 8,
            thought_dim: 8,
            gru_hidden: HIDDEN,
            attention_dim: 4,
            attention_heads: 1,
            noisy_actor: false,
        }
    }

    /// A chunk whose slot 0 acts with a gap in the middle (it keeps its state there), slot 1
    /// acts in the second half only and slot 2 never acts (a scripted vessel), with random
    /// inputs, communication and behaviour values.
    pub fn chunk(
        rng: &mut ChaCha8Rng,
        task_id: u64,
        index: u32,
        steps: usize,
        version: u64,
    ) -> TrajectoryChunk {
        let sv = steps * V;
        let mut active = vec![0.0f32; sv];
        for t in 0..steps {
            active[t * V] = if (steps / 3..steps / 3 + 3).contains(&t) {
                0.0
            } else {
                1.0
            };
            active[t * V + 1] = if t >= steps / 2 { 1.0 } else { 0.0 };
        }
        let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let obs = uniform(sv * OBS_DIM, -1.0, 1.0);
        let h0 = uniform(V * HIDDEN, -0.5, 0.5);
        let prev_reward = uniform(sv, -1.0, 1.0);
        let comm_mask: Vec<f32> = (0..sv * V)
            .map(|k| {
                let (i, j) = (k / V % V, k % V);
                if i == j || i == 3 || j == 3 {
                    0.0
                } else if (k / (V * V) + i + j).is_multiple_of(2) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        let behaviour_value = uniform(sv, -1.0, 1.0);
        let reward = uniform(sv, -1.0, 1.0);
        let behaviour_log_prob = uniform(sv, -2.0, -1.0);
        let action: Vec<i64> = (0..sv).map(|k| (k * 7 % 5) as i64).collect();
        let prev_action: Vec<i64> = (0..sv).map(|k| (k * 3 % 6) as i64 - 1).collect();
        let done: Vec<f32> = (0..sv)
            .map(|k| if k == sv / 2 * V / V { 1.0 } else { 0.0 })
            .collect();
        let prev_done: Vec<f32> = (0..sv)
            .map(|k| if k == V * 2 { 1.0 } else { 0.0 })
            .collect();
        TrajectoryChunk {
            task_id,
            chunk_index: index,
            policy_version: version,
            steps,
            n_vessels: V,
            obs_dim: OBS_DIM,
            hidden: HIDDEN,
            h0,
            obs,
            prev_action,
            prev_reward,
            prev_done,
            comm_mask,
            active,
            action,
            behaviour_log_prob,
            behaviour_value,
            reward,
            done,
        }
    }

    /// Four meta-rollouts of two chunks each, the last chunk shorter (padding in a minibatch).
    pub fn batch(version: u64) -> Vec<MetaRollout> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..4u64)
            .map(|task_id| {
                let chunks = vec![
                    chunk(&mut rng, task_id, 0, 12, version),
                    chunk(&mut rng, task_id, 1, 7 + task_id as usize, version),
                ];
                let agent_steps = chunks
                    .iter()
                    .flat_map(|c| &c.active)
                    .filter(|&&a| a > 0.5)
                    .count() as u64;
                MetaRollout {
                    task_id,
                    importance_weight: 1.0 + 0.25 * task_id as f64,
                    z: vec![0.5],
                    from_nominal: false,
                    meta_return: -(task_id as f64) * 3.0 + 1.0,
                    episodes: Vec::new(),
                    chunks,
                    agent_steps,
                    vessel_steps: agent_steps,
                    newest_policy_version: version,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::*;
    use super::*;

    fn learner(outer: &str) -> Learner {
        let config: LearnerConfig =
            toml::from_str(&format!("minibatch_chunks = 8\nouter = {outer}")).unwrap();
        Learner::new(model(), config, 5).unwrap()
    }

    /// The loss as the learner computed it before the masked unroll: every slot of every
    /// step through `forward_step`, non-acting slots keeping their state, losses masked.
    fn dense_loss(
        learner: &Learner,
        batch: &[MetaRollout],
        mb: &Minibatch,
        context: &BatchContext,
    ) -> (Tensor, f64) {
        let size = mb.inputs.obs.size();
        let (l, b, v) = (size[0], size[1], size[2]);
        let dense = (l * b * v) as usize;
        let mut active = vec![0f32; dense];
        let mut scatter = |values: &Tensor| {
            let values = Vec::<f32>::try_from(values).unwrap();
            let mut out = vec![0f32; dense];
            for (e, &(bi, k)) in mb.entry_source.iter().enumerate() {
                let (t, slot) = (k / V, k % V);
                let index = (t * b as usize + bi) * V + slot;
                out[index] = values[e];
                active[index] = 1.0;
            }
            Tensor::from_slice(&out).view([l, b, v])
        };
        let log_prob = scatter(&mb.log_prob);
        let value = scatter(&mb.value);
        let advantage = scatter(&mb.advantage);
        let returns = scatter(&mb.returns);
        let weight = mb.sample_weight.as_ref().map(&mut scatter);
        let action = {
            let a = Vec::<i64>::try_from(&mb.action).unwrap();
            let mut out = vec![0i64; dense];
            for (e, &(bi, k)) in mb.entry_source.iter().enumerate() {
                out[(k / V * b as usize + bi) * V + k % V] = a[e];
            }
            Tensor::from_slice(&out).view([l, b, v])
        };
        let active = Tensor::from_slice(&active).view([l, b, v]);
        let mut h = mb.h0.shallow_clone();
        let (mut logits, mut values, mut vcomm, mut vnocomm, mut gates) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in 0..l {
            let out = learner.net.forward_step(&mb.inputs.step(s), &h).unwrap();
            let act = active.select(0, s).unsqueeze(-1);
            h = &act * &out.h_next + (1.0 - &act) * &h;
            logits.push(out.logits);
            values.push(out.value);
            vcomm.push(out.value_comm);
            vnocomm.push(out.value_nocomm);
            gates.push(out.gate_prob);
        }
        let logits = Tensor::stack(&logits, 0).view([-1, 5]);
        let mask = active.view([-1]);
        let (lp, ent) = log_prob_and_entropy(&logits, &action.view([-1])).unwrap();
        let inner = inner_loss(
            &learner.config.inner,
            &lp,
            &log_prob.view([-1]),
            &advantage.view([-1]),
            &Tensor::stack(&values, 0).view([-1]),
            &value.view([-1]),
            &returns.view([-1]),
            &ent,
            &mask,
            weight.map(|w| w.view([-1])).as_ref(),
        )
        .unwrap();
        let meta_of_chunk: Vec<i64> = {
            // The minibatch's chunks in order: recover each one's meta-rollout from the entries.
            let mut meta = vec![0i64; b as usize];
            let m = Vec::<i64>::try_from(&mb.meta_index).unwrap();
            for (e, &(bi, _)) in mb.entry_source.iter().enumerate() {
                meta[bi] = m[e];
            }
            meta
        };
        let per_chunk = (lp.view([l, b, v]) * &active).sum_dim_intlist(
            [0i64, 2].as_slice(),
            false,
            Kind::Float,
        );
        let n = batch.len() as i64;
        let sums = Tensor::zeros([n], (Kind::Float, Device::Cpu)).index_add(
            0,
            &Tensor::from_slice(&meta_of_chunk),
            &per_chunk,
        );
        let sgmra = sgmra_surrogate(
            context.returns,
            context.weights,
            &(sums.view([n, 1]) * context.sgmra_scale),
            context.alpha,
            learner.config.baseline,
        )
        .unwrap();
        let gate = gate_classifier_loss(
            &Tensor::stack(&gates, 0).view([-1]),
            &Tensor::stack(&vcomm, 0).view([-1]),
            &Tensor::stack(&vnocomm, 0).view([-1]),
            &mask,
        );
        let sgmra = learner.config.outer.uses_sgmra().then_some(sgmra.loss);
        let total = learner
            .config
            .outer
            .combine(&inner.total, sgmra.as_ref())
            .unwrap()
            + &gate;
        let policy = inner.policy.double_value(&[]);
        (total, policy)
    }

    fn gradients(learner: &mut Learner, loss: &Tensor) -> Vec<Tensor> {
        learner.adam.zero_grad();
        loss.backward();
        learner
            .adam
            .params
            .iter()
            .map(|(_, p, _)| p.grad().copy())
            .collect()
    }

    /// The masked unroll skips padding, scripted and absent slots and hoists the work that does
    /// not depend on the recurrent state: the loss and every gradient must equal the dense
    /// step-by-step computation within float rounding.
    #[test]
    fn masked_unroll_equals_the_dense_loss_and_gradients() {
        for (outer, version) in [
            ("{ kind = \"sum\", sgmra_coef = 0.1 }", 0),
            ("{ kind = \"tail_weighted_inner\" }", 0),
            ("{ kind = \"sum\", sgmra_coef = 0.1 }", 1),
        ] {
            let mut learner = learner(outer);
            learner.policy_version = 2; // version 1 data is lagged: the V-trace path
            let batch = batch(if version == 1 { 1 } else { 2 });
            let prepared = learner.prepare(&batch, 0.5).unwrap();
            let context = BatchContext {
                n_meta: batch.len(),
                inner: learner.config.inner.clone(),
                alpha: prepared.alpha,
                sgmra_scale: prepared.sgmra_scale,
                returns: &prepared.returns,
                weights: &prepared.weights,
                tail_weights: prepared.tail_weights.as_deref(),
            };
            let ids = &prepared.chunk_ids;
            let layout = |compact| {
                learner.minibatch(
                    &batch,
                    ids,
                    Some(&prepared.targets),
                    context.tail_weights,
                    prepared.max_len,
                    compact,
                )
            };
            let (compact, full) = (layout(true), layout(false));
            assert_eq!(
                compact.inputs.obs.size()[2],
                3,
                "the absent slot is left out"
            );
            assert_eq!(full.inputs.obs.size()[2], V as i64);
            assert!(
                compact.plan.n_entries() > 0 && compact.plan.n_entries() == full.plan.n_entries()
            );
            let masked = learner.minibatch_loss(&compact, &context, 0).unwrap();
            let (dense, dense_policy) = dense_loss(&learner, &batch, &full, &context);
            let (a, b) = (masked.total.double_value(&[]), dense.double_value(&[]));
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "{outer}: total {a} vs dense {b}"
            );
            assert!((masked.policy - dense_policy).abs() <= 1e-5 * (1.0 + dense_policy.abs()));
            let masked_grads = gradients(&mut learner, &masked.total);
            let dense_grads = gradients(&mut learner, &dense);
            for ((name, _, _), (g, h)) in learner
                .adam
                .params
                .iter()
                .zip(masked_grads.iter().zip(&dense_grads))
            {
                let scale = h.abs().max().double_value(&[]).max(1e-3);
                let diff = (g - h).abs().max().double_value(&[]);
                assert!(
                    diff <= 2e-5 * scale,
                    "{outer}: gradient of {name} differs by {diff} (scale {scale})"
                );
            }
        }
    }

    /// With every importance weight 1, V-trace is GAE exactly.
    #[test]
    fn on_policy_vtrace_equals_gae() {
        let learner = learner("{ kind = \"sum\", sgmra_coef = 0.1 }");
        let batch = batch(0);
        let m = &batch[1];
        let behaviour: Vec<(Vec<f32>, Vec<f32>)> = m
            .chunks
            .iter()
            .map(|c| (c.behaviour_log_prob.clone(), c.behaviour_value.clone()))
            .collect();
        let plain = learner.targets(m, None, None).unwrap();
        let corrected = learner.targets(m, Some(&behaviour), None).unwrap();
        for (p, c) in plain.iter().zip(&corrected) {
            assert_eq!(p.advantage, c.advantage);
            assert_eq!(p.returns, c.returns);
            assert!(c.ratio.iter().all(|&w| w == 1.0));
        }
    }

    /// Lagged data is re-evaluated by the current network: the ratio's denominator and the
    /// values are the learner's, not the behaviour's, and the statistics say so.
    #[test]
    fn lagged_meta_rollouts_are_re_evaluated() {
        let mut learner = learner("{ kind = \"sum\", sgmra_coef = 0.1 }");
        learner.policy_version = 3;
        let batch = batch(1);
        let prepared = learner.prepare(&batch, 0.1).unwrap();
        let target = &prepared.targets[0][0];
        let chunk = &batch[0].chunks[0];
        let k = 0; // slot 0 acts at step 0
        assert!(chunk.active[k] > 0.5);
        assert_ne!(target.ratio[k], 1.0);
        assert_ne!(target.value[k], chunk.behaviour_value[k]);
        assert_eq!(prepared.stats.policy_lag_max, 2);
        assert_eq!(prepared.stats.lagged_share, 1.0);
        assert!(prepared.stats.is_weight_mean > 0.0);

        // No correction: the behaviour's numbers, as before V-trace.
        let mut plain: Learner = {
            let config: LearnerConfig =
                toml::from_str("minibatch_chunks = 8\noff_policy = \"none\"").unwrap();
            Learner::new(model(), config, 5).unwrap()
        };
        plain.policy_version = 3;
        let prepared = plain.prepare(&batch, 0.1).unwrap();
        assert_eq!(prepared.targets[0][0].ratio[k], 1.0);
        assert_eq!(prepared.targets[0][0].value[k], chunk.behaviour_value[k]);
        // And an update runs on both.
        learner.update(&batch, 0.1).unwrap();
        plain.update(&batch, 0.1).unwrap();
    }
}

/// The learner on a GPU: the whole update on the device, with the same result as on the CPU
/// within float tolerance. Skipped, saying so, where no CUDA device is present.
#[cfg(test)]
mod cuda_tests {
    use super::tests_support::*;
    use super::*;

    /// `lr_final_fraction` scales every step: decayed to 0, an update at the end of the run
    /// changes no weight, while the same update halfway through does (with the entropy
    /// weight of that point of its schedule: the config's tests check the values).
    #[test]
    fn the_learning_rate_schedule_scales_every_step() {
        let make = || {
            let config: LearnerConfig = toml::from_str(
                "minibatch_chunks = 8\nepochs = 1\nlr_final_fraction = 0.0\n\
                 inner = { entropy_coef = 0.01, entropy_coef_final = 0.5 }",
            )
            .unwrap();
            Learner::new(model(), config, 5).unwrap()
        };
        let batch = batch(0);
        let max_change = |before: &PolicyWeights, after: &PolicyWeights| {
            before
                .tensors
                .iter()
                .flat_map(|(name, t)| {
                    t.data
                        .iter()
                        .zip(&after.tensors[name].data)
                        .map(|(a, b)| (a - b).abs())
                })
                .fold(0.0f32, f32::max)
        };
        let mut end = make();
        let before = end.weights().unwrap();
        end.update(&batch, 1.0).unwrap();
        assert_eq!(max_change(&before, &end.weights().unwrap()), 0.0);
        let mut halfway = make();
        halfway.update(&batch, 0.5).unwrap();
        assert!(max_change(&before, &halfway.weights().unwrap()) > 0.0);
    }

    /// A parameter's name, values and both Adam moments, on the host.
    type HostState = (String, Vec<f32>, Vec<f32>, Vec<f32>);

    /// The parameters and both Adam moments, as host vectors by name.
    fn optimiser_state(l: &Learner) -> Vec<HostState> {
        l.adam
            .params
            .iter()
            .enumerate()
            .map(|(i, (name, p, _))| {
                let host = |t: &Tensor| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
                (
                    name.clone(),
                    host(p),
                    host(&l.adam.m[i]),
                    host(&l.adam.v[i]),
                )
            })
            .collect()
    }

    /// A batch whose rewards overflow the returns to +inf (what the admission gate refuses,
    /// built here directly): the update is undone — weights, both Adam moments and Adam's step
    /// as before it, the policy version unchanged, the counter moved — and the next honest
    /// update gives exactly what it gives on a learner that never saw the bad batch.
    #[test]
    fn a_non_finite_update_is_undone_and_counted() {
        let make = || {
            let config: LearnerConfig = toml::from_str("minibatch_chunks = 8\nepochs = 2").unwrap();
            Learner::new(model(), config, 5).unwrap()
        };
        let honest = batch(0);
        let mut learner = make();
        let initial = optimiser_state(&learner);
        // One honest update first, so the moments are not zeros.
        learner.update(&honest, 0.1).unwrap();
        let before = optimiser_state(&learner);
        let step_before = learner.adam.step;
        assert!(
            before
                .iter()
                .any(|(_, _, m, _)| m.iter().any(|&x| x != 0.0))
        );

        for poison in ["reward", "behaviour_value", "behaviour_log_prob"] {
            let mut bad = batch(1);
            for c in bad.iter_mut().flat_map(|m| &mut m.chunks) {
                let values = match poison {
                    "reward" => &mut c.reward,
                    "behaviour_value" => &mut c.behaviour_value,
                    _ => &mut c.behaviour_log_prob,
                };
                let x = if poison == "behaviour_log_prob" {
                    -3e38
                } else {
                    3e38
                };
                values.iter_mut().for_each(|v| *v = x);
            }
            let counted = learner.non_finite_updates();
            let err = learner.update(&bad, 0.2).unwrap_err();
            assert!(
                matches!(err, LearnerError::NonFinite { .. }),
                "{poison}: {err}"
            );
            assert_eq!(learner.non_finite_updates(), counted + 1, "{poison}");
            assert_eq!(learner.policy_version(), 1, "{poison}");
            assert_eq!(learner.updates(), 1, "{poison}");
            assert_eq!(learner.adam.step, step_before, "{poison}");
            assert!(
                optimiser_state(&learner) == before,
                "{poison}: the weights or moments changed"
            );
            let w = learner.weights().unwrap();
            assert!(
                w.tensors
                    .values()
                    .all(|t| t.data.iter().all(|x| x.is_finite())),
                "{poison}"
            );
        }

        // The honest update afterwards equals that of a learner that never saw the bad ones.
        let mut clean = make();
        // The same seed gives the same weights, however many tests build networks beside
        // this one (the seeded initialisation holds libtorch's generator).
        assert!(
            optimiser_state(&clean) == initial,
            "the seed gave other weights"
        );
        clean.update(&honest, 0.1).unwrap();
        learner.update(&honest, 0.3).unwrap();
        clean.update(&honest, 0.3).unwrap();
        assert_eq!(learner.policy_version(), 2);
        // Equal to float rounding: libtorch's thread count is process-wide, and a test running
        // beside this one may change it between the two learners' updates, which reorders
        // the reductions. A moment or weight the roll-back had missed would differ by far more.
        let (a, b) = (optimiser_state(&learner), optimiser_state(&clean));
        assert_eq!(a.len(), b.len());
        for ((name, pa, ma, va), (nb, pb, mb, vb)) in a.iter().zip(&b) {
            assert_eq!(name, nb);
            for (x, y) in [(pa, pb), (ma, mb), (va, vb)] {
                assert_eq!(x.len(), y.len(), "{name}");
                for (u, w) in x.iter().zip(y) {
                    let tol = 1e-5 * u.abs().max(w.abs()) + 1e-9;
                    assert!((u - w).abs() <= tol, "{name}: {u} against {w}");
                }
            }
        }
    }

    #[test]
    fn update_on_cuda_matches_the_cpu() {
        if !tch::Cuda::is_available() {
            eprintln!("skipped: no CUDA device (tch::Cuda::is_available() is false)");
            return;
        }
        let make = |device: &str| {
            let config: LearnerConfig = toml::from_str(&format!(
                "minibatch_chunks = 8\nepochs = 1\ndevice = \"{device}\""
            ))
            .unwrap();
            Learner::new(model(), config, 5).unwrap()
        };
        let mut cpu = make("cpu");
        let mut gpu = make("cuda");
        assert!(gpu.device().is_cuda());
        gpu.net.load_weights(&cpu.weights().unwrap()).unwrap();
        let batch = batch(0);
        let a = cpu.update(&batch, 0.5).unwrap();
        let b = gpu.update(&batch, 0.5).unwrap();
        for (name, x, y) in [
            ("policy_loss", a.policy_loss, b.policy_loss),
            ("value_loss", a.value_loss, b.value_loss),
            ("entropy", a.entropy, b.entropy),
            ("gate_loss", a.gate_loss, b.gate_loss),
        ] {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                "{name}: cpu {x} vs cuda {y}"
            );
        }
        let (wa, wb) = (cpu.weights().unwrap(), gpu.weights().unwrap());
        for (name, ta) in &wa.tensors {
            let tb = &wb.tensors[name];
            let worst = ta
                .data
                .iter()
                .zip(&tb.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{name} differs by {worst} after one update");
        }
    }
}
