//! The learner's settings (`[learner]`): learning rates, GAE, batch shape, the SGMRA risk level
//! and schedule, the device. The learner itself is `sacmrl_learner::learner`, which re-exports
//! these types.

use serde::{Deserialize, Serialize};

use crate::objectives::{Baseline, InnerLossConfig, InvalidParameter, OuterCombination};

/// A learner setting outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerConfigError {
    /// A `[learner]` field with a value out of its range or inconsistent with another.
    #[error("learner config field `{field}` = {value}: {message}")]
    Field {
        field: &'static str,
        value: String,
        message: String,
    },
    /// A setting of `[learner.inner]` or `learner.outer`.
    #[error(transparent)]
    Parameter(#[from] InvalidParameter),
}

/// Where the learner runs (`sacmrl_learner::learner::DeviceChoiceExt::device` turns it into a tch
/// device).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceChoice {
    Cpu,
    /// CUDA when present, else CPU.
    Auto,
    Cuda,
}

/// How the learner treats meta-rollouts whose behaviour policy is older than its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OffPolicyCorrection {
    /// V-trace (Espeholt et al. 2018, IMPALA): the learner re-evaluates a lagged
    /// meta-rollout with its current network before the update; value targets are V-trace's
    /// and advantages are GAE with the trace cut by c̄-truncated importance weights π/μ, both
    /// from the current critic. PPO's clipped ratio stays against the behaviour policy μ (as
    /// APPO does), which keeps the trust region at the data. Equal to plain PPO + GAE on data
    /// of the current version.
    #[default]
    Vtrace,
    /// No correction: lagged data is used as if it were on-policy (PPO's ratio against μ, GAE
    /// on the behaviour values).
    None,
}

/// Hyperparameters of the learner. Defaults are the shipped ones; `configs/presets/paper.toml`
/// holds the paper's Table 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// Learning rate of the shared trunk (encoder, attention, GRU). Default 1e-3.
    #[serde(default = "default_lr")]
    pub lr_policy: f64,
    /// Learning rate of the actor head. Default 1e-3.
    #[serde(default = "default_lr")]
    pub actor_lr: f64,
    /// Learning rate of the critic head. Default 1e-3.
    #[serde(default = "default_lr")]
    pub critic_lr: f64,
    /// Learning rate of the ATOC initiation gate (a classifier). Default 1e-3.
    #[serde(default = "default_lr")]
    pub classifier_lr: f64,
    /// Learning rates at the end of training, as a fraction of the ones above: every rate
    /// decays linearly to it over the run (the share of updates done). Default 1 (constant).
    #[serde(default = "default_lr_final_fraction")]
    pub lr_final_fraction: f64,
    /// Discount γ. Default 0.99.
    #[serde(default = "default_gamma")]
    pub gamma: f64,
    /// GAE λ. Default 0.95.
    #[serde(default = "default_gae_lambda")]
    pub gae_lambda: f64,
    /// Passes over each batch. Default 4.
    #[serde(default = "default_epochs")]
    pub epochs: usize,
    /// Chunks per minibatch. Default 32.
    #[serde(default = "default_minibatch_chunks")]
    pub minibatch_chunks: usize,
    /// N: meta-rollouts (tasks) per update. Default 16.
    #[serde(default = "default_meta_rollouts_per_update")]
    pub meta_rollouts_per_update: usize,
    /// Global gradient-norm clip. Default 0.5.
    #[serde(default = "default_max_grad_norm")]
    pub max_grad_norm: f64,
    #[serde(default)]
    pub inner: InnerLossConfig,
    #[serde(default)]
    pub outer: OuterCombination,
    /// α_target of the CVaR objective. Default 0.2.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    /// Share of training over which α anneals from 1 to `alpha` (soft risk). Default 0.8.
    #[serde(default = "default_soft_risk_fraction")]
    pub soft_risk_fraction: f64,
    #[serde(default)]
    pub baseline: Baseline,
    /// Meta-rollouts whose oldest behaviour version lags the learner by more are dropped: the
    /// hard limit, whatever `off_policy` does with the lag below it. Default 8: with V-trace
    /// correcting the lag below it, what matters is that the local cluster's pipeline (ingest
    /// queue, shared-memory buffer, worker outboxes, meta-rollouts in progress) fits, which at
    /// 4 workers on 2 cores and ~3.5 updates/s is about 5 versions deep.
    #[serde(default = "default_max_policy_lag")]
    pub max_policy_lag: u64,
    /// How meta-rollouts collected by an older policy version are learned from. Default
    /// `vtrace`.
    #[serde(default)]
    pub off_policy: OffPolicyCorrection,
    /// V-trace's ρ̄: truncation of the importance weight π/μ of a step's own action in the
    /// value targets, > 0. Default 1.
    #[serde(default = "default_truncation")]
    pub vtrace_rho_bar: f64,
    /// V-trace's c̄: truncation of the importance weights that carry the trace (λ) past a step,
    /// > 0, at most `vtrace_rho_bar`. Default 1.
    #[serde(default = "default_truncation")]
    pub vtrace_c_bar: f64,
    /// Default `auto`: a CUDA device when libtorch sees one, else the CPU.
    #[serde(default = "default_device")]
    pub device: DeviceChoice,
    /// libtorch intra-op threads; 0 (the default) sets them from the cores this process may
    /// use, less one per rollout worker on the same host ([`LearnerConfig::threads_for`]):
    /// oversubscribed threads made two concurrent runs on 2 cores about 5× slower here.
    #[serde(default)]
    pub torch_threads: usize,
    /// How each batch improves the policy: PPO's clipped surrogate with Adam, `epochs` passes
    /// (`kind = "ppo"`, the default and the method's inner loop), or TRPO's natural-gradient
    /// step in a KL trust region (`kind = "trpo"`, the baseline of the paper's comparisons).
    #[serde(default, skip_serializing_if = "PolicyUpdate::is_ppo")]
    pub policy_update: PolicyUpdate,
    /// The critic whose values the advantages and value targets are computed from: the value
    /// head on the policy's own recurrent trunk (`kind = "shared"`, the default and the
    /// method's), or MAPPO's centralised critic, a separate network on the observations of
    /// every policy vessel (`kind = "centralised"`, the `mappo` and `ma2cl` baselines).
    #[serde(default, skip_serializing_if = "Critic::is_shared")]
    pub critic: Critic,
    /// MA2CL's masked-agent latent reconstruction loss (Song et al. 2023) on the encoder's
    /// thoughts, added to every minibatch's loss; `None` (the default): off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ma2cl: Option<Ma2clConfig>,
    /// Updates in a row whose loss, gradient or new weights were not finite after which
    /// training stops with an error (each such update is skipped: the learner keeps its last
    /// good weights and optimiser state, and the batch is dropped). ≥ 1. Default 5.
    #[serde(default = "default_max_non_finite_updates")]
    pub max_non_finite_updates: u32,
}

fn default_lr() -> f64 {
    1e-3
}
fn default_lr_final_fraction() -> f64 {
    1.0
}
fn default_gamma() -> f64 {
    0.99
}
fn default_gae_lambda() -> f64 {
    0.95
}
fn default_epochs() -> usize {
    4
}
fn default_minibatch_chunks() -> usize {
    32
}
fn default_meta_rollouts_per_update() -> usize {
    16
}
fn default_max_grad_norm() -> f64 {
    0.5
}
fn default_alpha() -> f64 {
    0.2
}
fn default_soft_risk_fraction() -> f64 {
    0.8
}
fn default_max_policy_lag() -> u64 {
    8
}
fn default_truncation() -> f64 {
    1.0
}
fn default_max_non_finite_updates() -> u32 {
    5
}
fn default_device() -> DeviceChoice {
    DeviceChoice::Auto
}

/// How the learner improves the policy on each batch (`[learner] policy_update`).
///
/// TRPO (Schulman et al. 2015) maximises the importance-weighted surrogate
/// E[π(a|s)/μ(a|s) · A] in one step along the natural gradient F⁻¹g, with F the Fisher matrix
/// of the policy (the Hessian of the mean KL divergence from the batch's policy), solved by
/// conjugate gradient with Fisher-vector products, scaled to the KL radius `max_kl` and
/// accepted by a backtracking line search that requires the surrogate to improve and the KL
/// to stay within 1.5 × `max_kl`. The trust region covers every parameter the policy's logits
/// depend on (encoder, attention, GRU, actor head); the critic head and the communication
/// gate are trained by Adam on their own losses for `epochs` passes, the critic on the shared
/// trunk's features without moving them (the trunk is the policy's). In TOML:
/// `policy_update = { kind = "trpo", max_kl = 0.01 }`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PolicyUpdate {
    #[default]
    Ppo,
    Trpo {
        /// δ: the trust region's radius in mean KL(μ ‖ π) per acting step, > 0. Default 0.01.
        #[serde(default = "default_trpo_max_kl")]
        max_kl: f64,
        /// Conjugate-gradient iterations for F⁻¹g, ≥ 1. Default 10.
        #[serde(default = "default_trpo_cg_iters")]
        cg_iters: usize,
        /// λ added to F (F + λI) for a well-posed solve, ≥ 0. Default 0.1.
        #[serde(default = "default_trpo_cg_damping")]
        cg_damping: f64,
        /// Halvings of the step the line search tries before it keeps the old policy, ≥ 1.
        /// Default 10.
        #[serde(default = "default_trpo_line_search_steps")]
        line_search_steps: usize,
        /// Share of the batch's minibatches (every k-th, at least one) the Fisher-vector
        /// products are computed on, in (0, 1]: the usual subsampling that makes the solve
        /// cheap. Default 0.25.
        #[serde(default = "default_trpo_fisher_share")]
        fisher_share: f64,
    },
}

fn default_trpo_max_kl() -> f64 {
    0.01
}
fn default_trpo_cg_iters() -> usize {
    10
}
fn default_trpo_cg_damping() -> f64 {
    0.1
}
fn default_trpo_line_search_steps() -> usize {
    10
}
fn default_trpo_fisher_share() -> f64 {
    0.25
}

/// The critic of the advantages and value targets (`[learner] critic`).
///
/// MAPPO (Yu et al. 2022) trains decentralised actors with a centralised value function
/// V(s) on a global state. Here the global state of policy vessel i at a step is the
/// concatenation of its own observation and, for every other vessel slot j in the order
/// i+1, i+2, … (cyclic), a flag for whether j is a policy vessel acting at that step and j's
/// observation (zeros when not): MAPPO's "concatenated local observations, agent-specific"
/// state, the one available from what the workers record. The critic is a multilayer
/// perceptron (two tanh layers of `hidden` units) in the learner only: workers never run it
/// and the exported policy does not contain it; it is checkpointed with the learner. In
/// TOML: `critic = { kind = "centralised", hidden = 128 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Critic {
    /// The policy network's value head, on its recurrent trunk.
    #[default]
    Shared,
    Centralised {
        /// Width of the critic's two hidden layers, ≥ 1. Default 128.
        #[serde(default = "default_central_hidden")]
        hidden: usize,
    },
}

fn default_central_hidden() -> usize {
    128
}

impl Critic {
    pub fn is_shared(&self) -> bool {
        matches!(self, Self::Shared)
    }
}

/// MA2CL's auxiliary loss (`[learner] ma2cl`): at every step of a minibatch, a random share
/// of the acting vessels' thoughts (the encoder's outputs) is replaced by a learned mask
/// token; an attention layer over the vessels of the same environment, fed every vessel's
/// (masked or not) thought and the action it took, reconstructs the masked thoughts; a
/// contrastive loss (InfoNCE over cosine similarities at temperature `temperature`, the other
/// masked entries of the minibatch as negatives) pulls each reconstruction toward the true
/// thought, held without gradient. Its weight in the loss is `coef`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ma2clConfig {
    /// Weight of the contrastive loss, ≥ 0. Default 0.1.
    #[serde(default = "default_ma2cl_coef")]
    pub coef: f64,
    /// Probability that an acting vessel's thought is masked at a step, in (0, 1]; at least
    /// one per environment and step is. Default 0.5.
    #[serde(default = "default_ma2cl_mask_share")]
    pub mask_share: f64,
    /// Temperature τ of the InfoNCE logits, > 0. Default 0.1.
    #[serde(default = "default_ma2cl_temperature")]
    pub temperature: f64,
    /// At most this many masked entries per minibatch enter the loss (a random subset: the
    /// logits are a square matrix of them), ≥ 2. Default 256.
    #[serde(default = "default_ma2cl_max_entries")]
    pub max_entries: usize,
}

fn default_ma2cl_coef() -> f64 {
    0.1
}
fn default_ma2cl_mask_share() -> f64 {
    0.5
}
fn default_ma2cl_temperature() -> f64 {
    0.1
}
fn default_ma2cl_max_entries() -> usize {
    256
}

impl Default for Ma2clConfig {
    fn default() -> Self {
        Self {
            coef: default_ma2cl_coef(),
            mask_share: default_ma2cl_mask_share(),
            temperature: default_ma2cl_temperature(),
            max_entries: default_ma2cl_max_entries(),
        }
    }
}

impl PolicyUpdate {
    /// TRPO with every setting at its default.
    pub fn trpo() -> Self {
        Self::Trpo {
            max_kl: default_trpo_max_kl(),
            cg_iters: default_trpo_cg_iters(),
            cg_damping: default_trpo_cg_damping(),
            line_search_steps: default_trpo_line_search_steps(),
            fisher_share: default_trpo_fisher_share(),
        }
    }

    pub fn is_ppo(&self) -> bool {
        matches!(self, Self::Ppo)
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        toml::from_str("").expect("the empty learner config is valid")
    }
}

impl LearnerConfig {
    /// The factor on every learning rate when a share `progress` ∈ [0, 1] of training is done:
    /// 1 at the start, `lr_final_fraction` at the end, linear between.
    pub fn lr_scale_at(&self, progress: f64) -> f64 {
        1.0 + (self.lr_final_fraction - 1.0) * progress.clamp(0.0, 1.0)
    }

    /// The libtorch threads to use on a host with `cores` usable cores and `colocated_workers`
    /// busy rollout-worker threads beside the learner: `torch_threads` when set, else
    /// `max(1, cores − colocated_workers)`.
    pub fn threads_for(&self, cores: usize, colocated_workers: usize) -> usize {
        if self.torch_threads > 0 {
            self.torch_threads
        } else {
            cores.saturating_sub(colocated_workers).max(1)
        }
    }

    pub fn validate(&self) -> Result<(), LearnerConfigError> {
        let bad = |field: &'static str, value: String, message: &str| LearnerConfigError::Field {
            field,
            value,
            message: message.into(),
        };
        for (field, v) in [
            ("lr_policy", self.lr_policy),
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("classifier_lr", self.classifier_lr),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    field,
                    v.to_string(),
                    "must be a positive finite number",
                ));
            }
        }
        for (field, v) in [
            ("gamma", self.gamma),
            ("gae_lambda", self.gae_lambda),
            ("soft_risk_fraction", self.soft_risk_fraction),
            ("lr_final_fraction", self.lr_final_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(field, v.to_string(), "must be in [0, 1]"));
            }
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(bad("alpha", self.alpha.to_string(), "must be in (0, 1]"));
        }
        for (field, v) in [
            ("epochs", self.epochs),
            ("minibatch_chunks", self.minibatch_chunks),
            ("meta_rollouts_per_update", self.meta_rollouts_per_update),
        ] {
            if v == 0 {
                return Err(bad(field, "0".into(), "must be ≥ 1"));
            }
        }
        for (field, v) in [
            ("vtrace_rho_bar", self.vtrace_rho_bar),
            ("vtrace_c_bar", self.vtrace_c_bar),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    field,
                    v.to_string(),
                    "must be a positive finite number",
                ));
            }
        }
        if let PolicyUpdate::Trpo {
            max_kl,
            cg_iters,
            cg_damping,
            line_search_steps,
            fisher_share,
        } = self.policy_update
        {
            if !(max_kl.is_finite() && max_kl > 0.0) {
                return Err(bad(
                    "policy_update.max_kl",
                    max_kl.to_string(),
                    "must be a positive finite number",
                ));
            }
            if !(cg_damping.is_finite() && cg_damping >= 0.0) {
                return Err(bad(
                    "policy_update.cg_damping",
                    cg_damping.to_string(),
                    "must be ≥ 0",
                ));
            }
            for (field, v) in [
                ("policy_update.cg_iters", cg_iters),
                ("policy_update.line_search_steps", line_search_steps),
            ] {
                if v == 0 {
                    return Err(bad(field, "0".into(), "must be ≥ 1"));
                }
            }
            if !(fisher_share > 0.0 && fisher_share <= 1.0) {
                return Err(bad(
                    "policy_update.fisher_share",
                    fisher_share.to_string(),
                    "must be in (0, 1]",
                ));
            }
            if !matches!(self.outer, OuterCombination::InnerOnly) {
                return Err(bad(
                    "policy_update",
                    "trpo".into(),
                    "TRPO is the baseline without meta-learning: it needs outer = { kind = \"inner_only\" }",
                ));
            }
        }
        if let Critic::Centralised { hidden } = self.critic
            && hidden == 0
        {
            return Err(bad("critic.hidden", "0".into(), "must be ≥ 1"));
        }
        if let Some(m) = &self.ma2cl {
            if !(m.coef.is_finite() && m.coef >= 0.0) {
                return Err(bad("ma2cl.coef", m.coef.to_string(), "must be ≥ 0"));
            }
            if !(m.mask_share > 0.0 && m.mask_share <= 1.0) {
                return Err(bad(
                    "ma2cl.mask_share",
                    m.mask_share.to_string(),
                    "must be in (0, 1]",
                ));
            }
            if !(m.temperature.is_finite() && m.temperature > 0.0) {
                return Err(bad(
                    "ma2cl.temperature",
                    m.temperature.to_string(),
                    "must be a positive finite number",
                ));
            }
            if m.max_entries < 2 {
                return Err(bad(
                    "ma2cl.max_entries",
                    m.max_entries.to_string(),
                    "must be ≥ 2 (a contrastive loss needs negatives)",
                ));
            }
        }
        if !self.policy_update.is_ppo() && (!self.critic.is_shared() || self.ma2cl.is_some()) {
            return Err(bad(
                "policy_update",
                "trpo".into(),
                "TRPO trains the shared value head: it takes neither critic = centralised nor ma2cl",
            ));
        }
        if self.vtrace_c_bar > self.vtrace_rho_bar {
            return Err(bad(
                "vtrace_c_bar",
                self.vtrace_c_bar.to_string(),
                "must be at most vtrace_rho_bar (V-trace's c̄ ≤ ρ̄)",
            ));
        }
        if self.max_non_finite_updates == 0 {
            return Err(bad("max_non_finite_updates", "0".into(), "must be ≥ 1"));
        }
        self.inner.validate()?;
        self.outer.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threads_come_from_the_cores_left_by_the_workers() {
        let auto = LearnerConfig::default();
        assert_eq!(auto.threads_for(2, 0), 2);
        assert_eq!(auto.threads_for(2, 1), 1);
        assert_eq!(auto.threads_for(2, 4), 1);
        assert_eq!(auto.threads_for(16, 3), 13);
        let fixed = LearnerConfig {
            torch_threads: 3,
            ..LearnerConfig::default()
        };
        assert_eq!(fixed.threads_for(2, 1), 3);
    }

    #[test]
    fn learning_rates_and_the_entropy_weight_anneal_linearly_over_the_run() {
        let constant = LearnerConfig::default();
        for p in [0.0, 0.5, 1.0] {
            assert_eq!(constant.lr_scale_at(p), 1.0);
            assert_eq!(
                constant.inner.entropy_coef_at(p),
                constant.inner.entropy_coef
            );
        }
        let annealed: LearnerConfig = toml::from_str(
            "lr_final_fraction = 0.3\ninner = { entropy_coef = 0.01, entropy_coef_final = 0.001 }",
        )
        .unwrap();
        annealed.validate().unwrap();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(annealed.lr_scale_at(0.0), 1.0));
        assert!(close(annealed.lr_scale_at(0.5), 0.65));
        assert!(close(annealed.lr_scale_at(1.0), 0.3));
        assert!(
            close(annealed.lr_scale_at(2.0), 0.3),
            "clamped past the end"
        );
        assert!(close(annealed.inner.entropy_coef_at(0.0), 0.01));
        assert!(close(annealed.inner.entropy_coef_at(0.5), 0.0055));
        assert!(close(annealed.inner.entropy_coef_at(1.0), 0.001));
        for bad in [
            "lr_final_fraction = 1.5",
            "lr_final_fraction = -0.1",
            "inner = { entropy_coef_final = -0.001 }",
        ] {
            let config: LearnerConfig = toml::from_str(bad).unwrap();
            assert!(config.validate().is_err(), "{bad}");
        }
    }

    #[test]
    fn the_empty_learner_config_is_the_default_and_valid() {
        let config = LearnerConfig::default();
        assert_eq!(config, toml::from_str::<LearnerConfig>("").unwrap());
        assert_eq!(config.device, DeviceChoice::Auto);
        assert_eq!(config.outer, OuterCombination::default());
        config.validate().unwrap();
        let error = toml::from_str::<LearnerConfig>("learning_rate = 0.1").unwrap_err();
        assert!(error.to_string().contains("learning_rate"), "{error}");
        let auto: LearnerConfig = toml::from_str("device = \"auto\"").unwrap();
        assert_eq!(auto.device, DeviceChoice::Auto);
    }

    #[test]
    fn validation_names_the_field_and_value() {
        let bad = LearnerConfig {
            gamma: 1.5,
            ..LearnerConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "learner config field `gamma` = 1.5: must be in [0, 1]"
        );
        let bad = LearnerConfig {
            epochs: 0,
            ..LearnerConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(LearnerConfigError::Field {
                field: "epochs",
                ..
            })
        ));
        let bad = LearnerConfig {
            inner: InnerLossConfig {
                entropy_coef: -1.0,
                ..InnerLossConfig::default()
            },
            ..LearnerConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "`entropy_coef` = -1 is invalid, expected a finite number ≥ 0"
        );
    }
}
