//! The learner's update: from a batch of whole meta-rollouts to new weights.
//!
//! One update, on N meta-rollouts (one per task, M = 1):
//! 1. GAE per vessel slot over the acting steps of each meta-rollout, from the behaviour values;
//!    episode ends inside a meta-rollout cut the bootstrap (the recurrent state carries on).
//! 2. The chunks (truncated-BPTT windows, each with the behaviour recurrent state at its start)
//!    are padded to one length and shuffled into minibatches; for `epochs` passes the network
//!    is unrolled over each window (`PolicyNet::forward_step`, slots that did not act keep their
//!    state, exactly as in the worker).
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

use std::path::Path;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use sacmrl_infer::{ModelConfig, PolicyWeights};
use sacmrl_rollout::MetaRollout;

use crate::model::{ModelError, PolicyNet, SequenceInputs, gate_classifier_loss};
use crate::objectives::{
    CombineLosses as _, ObjectiveError, gae, inner_loss, log_prob_and_entropy, sgmra_surrogate,
    soft_risk_alpha, tail_sample_weights,
};

/// Errors of the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    #[error("learner config field `{field}` = {value}: {message}")]
    Config {
        field: &'static str,
        value: String,
        message: String,
    },
    #[error("batch: {0}")]
    Batch(String),
    #[error("checkpoint `{path}`: {message}")]
    Checkpoint { path: String, message: String },
}

pub use sacmrl_config::learner::{DeviceChoice, LearnerConfig, LearnerConfigError};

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

    fn step(&mut self) {
        self.step += 1;
        let t = self.step as f64;
        let bc1 = 1.0 - ADAM_BETA1.powf(t);
        let bc2 = 1.0 - ADAM_BETA2.powf(t);
        tch::no_grad(|| {
            for (i, (_, p, lr)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let m = &self.m[i] * ADAM_BETA1 + &g * (1.0 - ADAM_BETA1);
                let v = &self.v[i] * ADAM_BETA2 + g.square() * (1.0 - ADAM_BETA2);
                let update = (&m / bc1) / ((&v / bc2).sqrt() + ADAM_EPS) * *lr;
                let _ = p.g_sub_(&update);
                self.m[i].copy_(&m);
                self.v[i].copy_(&v);
            }
        });
    }
}

/// The learner: model, optimiser, counters.
#[derive(Debug)]
pub struct Learner {
    config: LearnerConfig,
    _vs: nn::VarStore,
    net: PolicyNet,
    adam: Adam,
    policy_version: u64,
    updates: u64,
    rng: ChaCha8Rng,
    device: Device,
}

/// GAE targets of one chunk: (advantages, returns), each `[S_c, V]`.
type ChunkTargets = (Vec<f32>, Vec<f32>);

/// The padded tensors of a batch of chunks.
struct ChunkTensors {
    inputs: SequenceInputs,
    active: Tensor,
    action: Tensor,
    behaviour_log_prob: Tensor,
    behaviour_value: Tensor,
    advantage: Tensor,
    returns: Tensor,
    h0: Tensor,
    meta_index: Tensor,
}

impl Learner {
    pub fn new(model: ModelConfig, config: LearnerConfig, seed: u64) -> Result<Self, LearnerError> {
        config.validate()?;
        if config.torch_threads > 0 {
            tch::set_num_threads(config.torch_threads as i32);
        }
        tch::manual_seed(seed as i64);
        let device = config.device.device();
        let vs = nn::VarStore::new(device);
        let net = PolicyNet::new(&vs.root(), model)?;
        let params = net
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
        Ok(Self {
            adam: Adam::new(params),
            config,
            _vs: vs,
            net,
            policy_version: 0,
            updates: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5EED),
            device,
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

    /// The current weights for the workers, stamped with the policy version.
    pub fn weights(&self) -> Result<PolicyWeights, LearnerError> {
        Ok(self.net.export_weights(self.policy_version)?)
    }

    /// Whether a meta-rollout is too stale to learn from.
    pub fn is_stale(&self, m: &MetaRollout) -> bool {
        let oldest = m.chunks.iter().map(|c| c.policy_version).min().unwrap_or(0);
        self.policy_version.saturating_sub(oldest) > self.config.max_policy_lag
    }

    /// GAE for every acting step of a meta-rollout, in chunk layout: (advantages, returns) per
    /// chunk, `[S_c, V]` each.
    fn advantages(&self, m: &MetaRollout) -> Result<Vec<ChunkTargets>, LearnerError> {
        let v_n = m.chunks.first().map(|c| c.n_vessels).unwrap_or(0);
        let mut out: Vec<ChunkTargets> = m
            .chunks
            .iter()
            .map(|c| (vec![0.0; c.steps * v_n], vec![0.0; c.steps * v_n]))
            .collect();
        for v in 0..v_n {
            let mut idx = Vec::new();
            let (mut rewards, mut values, mut dones) = (Vec::new(), Vec::new(), Vec::new());
            for (ci, c) in m.chunks.iter().enumerate() {
                for t in 0..c.steps {
                    let k = t * v_n + v;
                    if c.active[k] > 0.5 {
                        idx.push((ci, k));
                        rewards.push(c.reward[k]);
                        values.push(c.behaviour_value[k]);
                        dones.push(c.done[k] > 0.5);
                    }
                }
            }
            if idx.is_empty() {
                continue;
            }
            let (adv, ret) = gae(
                &rewards,
                &values,
                0.0,
                &dones,
                self.config.gamma as f32,
                self.config.gae_lambda as f32,
            )?;
            for (n, &(ci, k)) in idx.iter().enumerate() {
                out[ci].0[k] = adv[n];
                out[ci].1[k] = ret[n];
            }
        }
        Ok(out)
    }

    fn chunk_tensors(
        &self,
        batch: &[MetaRollout],
        chunk_ids: &[(usize, usize)],
        gae_out: &[Vec<ChunkTargets>],
        len: usize,
    ) -> ChunkTensors {
        let first = &batch[chunk_ids[0].0].chunks[chunk_ids[0].1];
        let (v_n, d, h_dim) = (first.n_vessels, first.obs_dim, first.hidden);
        let b = chunk_ids.len();
        let sv = len * b * v_n;
        let mut obs = vec![0f32; sv * d];
        let mut prev_action = vec![-1i64; sv];
        let mut prev_reward = vec![0f32; sv];
        let mut prev_done = vec![0f32; sv];
        let mut comm = vec![0f32; sv * v_n];
        let mut active = vec![0f32; sv];
        let mut action = vec![0i64; sv];
        let mut blp = vec![0f32; sv];
        let mut bval = vec![0f32; sv];
        let mut adv = vec![0f32; sv];
        let mut ret = vec![0f32; sv];
        let mut h0 = vec![0f32; b * v_n * h_dim];
        let mut meta = vec![0i64; b];
        for (bi, &(mi, ci)) in chunk_ids.iter().enumerate() {
            let c = &batch[mi].chunks[ci];
            meta[bi] = mi as i64;
            h0[bi * v_n * h_dim..(bi + 1) * v_n * h_dim].copy_from_slice(&c.h0);
            let (a, r) = &gae_out[mi][ci];
            for t in 0..c.steps {
                for v in 0..v_n {
                    let src = t * v_n + v;
                    let dst = (t * b + bi) * v_n + v;
                    obs[dst * d..(dst + 1) * d].copy_from_slice(&c.obs[src * d..(src + 1) * d]);
                    prev_action[dst] = c.prev_action[src];
                    prev_reward[dst] = c.prev_reward[src];
                    prev_done[dst] = c.prev_done[src];
                    comm[dst * v_n..(dst + 1) * v_n]
                        .copy_from_slice(&c.comm_mask[src * v_n..(src + 1) * v_n]);
                    active[dst] = c.active[src];
                    action[dst] = c.action[src].max(0);
                    blp[dst] = c.behaviour_log_prob[src];
                    bval[dst] = c.behaviour_value[src];
                    adv[dst] = a[src];
                    ret[dst] = r[src];
                }
            }
        }
        let dev = self.device;
        let (l, b, v, d, h) = (len as i64, b as i64, v_n as i64, d as i64, h_dim as i64);
        let f = |x: &[f32], shape: &[i64]| Tensor::from_slice(x).view(shape).to_device(dev);
        let i = |x: &[i64], shape: &[i64]| Tensor::from_slice(x).view(shape).to_device(dev);
        ChunkTensors {
            inputs: SequenceInputs {
                obs: f(&obs, &[l, b, v, d]),
                prev_action: i(&prev_action, &[l, b, v]),
                prev_reward: f(&prev_reward, &[l, b, v]),
                prev_done: f(&prev_done, &[l, b, v]),
                comm_mask: f(&comm, &[l, b, v, v]),
            },
            active: f(&active, &[l, b, v]),
            action: i(&action, &[l, b, v]),
            behaviour_log_prob: f(&blp, &[l, b, v]),
            behaviour_value: f(&bval, &[l, b, v]),
            advantage: f(&adv, &[l, b, v]),
            returns: f(&ret, &[l, b, v]),
            h0: f(&h0, &[b, v, h]),
            meta_index: i(&meta, &[b]),
        }
    }

    /// One update on a batch of whole meta-rollouts; `progress` ∈ [0, 1] is the share of
    /// training done (for the soft-risk α schedule).
    pub fn update(
        &mut self,
        batch: &[MetaRollout],
        progress: f64,
    ) -> Result<UpdateStats, LearnerError> {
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
        let gae_out: Vec<_> = batch
            .iter()
            .map(|m| self.advantages(m))
            .collect::<Result<_, _>>()?;
        let mut chunk_ids: Vec<(usize, usize)> = batch
            .iter()
            .enumerate()
            .flat_map(|(mi, m)| (0..m.chunks.len()).map(move |ci| (mi, ci)))
            .collect();
        let max_len = batch
            .iter()
            .flat_map(|m| &m.chunks)
            .map(|c| c.steps)
            .max()
            .unwrap_or(1);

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
        let sgmra_scale = 1.0 / (mean_steps * (std_r + 1e-3));
        let returns_t = Tensor::from_slice(&task_returns)
            .view([n as i64, 1])
            .to_device(self.device);
        let weights_t = Tensor::from_slice(&weights).to_device(self.device);
        let tail_weights = if self.config.outer.uses_tail_weights() {
            Some(tail_sample_weights(&task_returns, &weights, alpha)?)
        } else {
            None
        };

        let mut stats = UpdateStats {
            meta_rollouts: n,
            agent_steps,
            alpha,
            mean_return: mean_r,
            ..Default::default()
        };
        let mut count = 0.0;
        for _ in 0..self.config.epochs {
            chunk_ids.shuffle(&mut self.rng);
            for mb in chunk_ids.chunks(self.config.minibatch_chunks) {
                let t = self.chunk_tensors(batch, mb, &gae_out, max_len);
                let (l, b) = (max_len as i64, mb.len() as i64);
                // Unroll with the worker's rule: non-acting slots keep their state.
                let mut h = t.h0.shallow_clone();
                let (mut logits, mut values, mut vcomm, mut vnocomm, mut gates) =
                    (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
                for s in 0..l {
                    let out = self.net.forward_step(&t.inputs.step(s), &h)?;
                    let act = t.active.select(0, s).unsqueeze(-1);
                    h = &act * &out.h_next + (1.0 - &act) * &h;
                    logits.push(out.logits);
                    values.push(out.value);
                    vcomm.push(out.value_comm);
                    vnocomm.push(out.value_nocomm);
                    gates.push(out.gate_prob);
                }
                let a = self.net.config().n_actions as i64;
                let logits = Tensor::stack(&logits, 0).view([-1, a]);
                let values = Tensor::stack(&values, 0).view([-1]);
                let mask = t.active.view([-1]);
                let (lp, ent) = log_prob_and_entropy(&logits, &t.action.view([-1]))?;
                let sample_weight = tail_weights.as_ref().map(|w| {
                    let per_chunk: Vec<f32> = mb.iter().map(|&(mi, _)| w[mi]).collect();
                    Tensor::from_slice(&per_chunk)
                        .view([1, b, 1])
                        .expand([l, b, v_n as i64], false)
                        .contiguous()
                        .view([-1])
                        .to_device(self.device)
                });
                let inner = inner_loss(
                    &self.config.inner,
                    &lp,
                    &t.behaviour_log_prob.view([-1]),
                    &t.advantage.view([-1]),
                    &values,
                    &t.behaviour_value.view([-1]),
                    &t.returns.view([-1]),
                    &ent,
                    &mask,
                    sample_weight.as_ref(),
                )?;
                let sgmra = if self.config.outer.uses_sgmra() {
                    // Σ over the minibatch's steps of each meta-rollout's log-probs → [N, 1].
                    let per_chunk = (lp.view([l, b, v_n as i64]) * &t.active).sum_dim_intlist(
                        [0i64, 2].as_slice(),
                        false,
                        Kind::Float,
                    );
                    let sums = Tensor::zeros([n as i64], (Kind::Float, self.device)).index_add(
                        0,
                        &t.meta_index,
                        &per_chunk,
                    );
                    let out = sgmra_surrogate(
                        &returns_t,
                        &weights_t,
                        &(sums.view([n as i64, 1]) * sgmra_scale),
                        alpha,
                        self.config.baseline,
                    )?;
                    stats.quantile = out.quantile;
                    stats.cvar = out.cvar_estimate;
                    Some(out.loss)
                } else {
                    None
                };
                let gate_loss = gate_classifier_loss(
                    &Tensor::stack(&gates, 0).view([-1]),
                    &Tensor::stack(&vcomm, 0).view([-1]),
                    &Tensor::stack(&vnocomm, 0).view([-1]),
                    &mask,
                );
                let total = self.config.outer.combine(&inner.total, sgmra.as_ref())? + &gate_loss;
                self.adam.zero_grad();
                total.backward();
                stats.grad_norm += self.adam.clip_grad_norm(self.config.max_grad_norm);
                self.adam.step();
                stats.policy_loss += inner.policy.double_value(&[]);
                stats.value_loss += inner.value.double_value(&[]);
                stats.entropy += inner.entropy.double_value(&[]);
                stats.approx_kl += inner.approx_kl;
                stats.clip_fraction += inner.clip_fraction;
                stats.gate_loss += gate_loss.double_value(&[]);
                stats.sgmra_loss += sgmra.map(|s| s.double_value(&[])).unwrap_or(0.0);
                count += 1.0;
            }
        }
        for x in [
            &mut stats.policy_loss,
            &mut stats.value_loss,
            &mut stats.entropy,
            &mut stats.approx_kl,
            &mut stats.clip_fraction,
            &mut stats.gate_loss,
            &mut stats.sgmra_loss,
            &mut stats.grad_norm,
        ] {
            *x /= count;
        }
        if !self.config.outer.uses_sgmra() {
            let tail = crate::objectives::cvar_tail(&task_returns, &weights, alpha)?;
            stats.quantile = tail.quantile;
            stats.cvar = tail.cvar_estimate;
        }
        self.policy_version += 1;
        self.updates += 1;
        stats.policy_version = self.policy_version;
        Ok(stats)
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
        let tmp = dir.join(".learner.ot.tmp");
        Tensor::save_multi(&named, &tmp).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, dir.join("learner.ot")).map_err(|e| err(e.to_string()))?;
        let counters = serde_json::json!({ "policy_version": self.policy_version, "updates": self.updates, "adam_step": self.adam.step });
        std::fs::write(dir.join("learner.json"), counters.to_string())
            .map_err(|e| err(e.to_string()))?;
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
