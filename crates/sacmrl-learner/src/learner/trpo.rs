//! TRPO's update (`[learner] policy_update = { kind = "trpo" }`): the baseline of the paper's
//! comparisons, on the same recurrent actor-critic, batch, targets and checkpoint as PPO.
//!
//! One update:
//! 1. The same targets as PPO ([`Learner::prepare`]: GAE, or V-trace for lagged data).
//! 2. Every minibatch of chunks, in a fixed order, unrolled once with gradient: the surrogate
//!    `E[π/μ · Â] + c_H · H(π)` over every acting entry of the batch (advantages normalised
//!    over the whole batch when `inner.normalize_advantages`), its gradient g over the policy's
//!    parameters (everything the logits depend on: encoder, attention, GRU, actor head), and
//!    the logits of the batch's policy θ_old, detached, for the KL.
//! 3. Conjugate gradient for x ≈ (F + λI)⁻¹ g, with Fisher-vector products `F·v = ∇(∇KL · v)`
//!    (double backward through the unroll) of the mean KL(π_old ‖ π) over every k-th minibatch
//!    (`fisher_share`).
//! 4. The step s = √(2δ / xᵀFx) · x, then a backtracking line search over s, s/2, … that keeps
//!    the first step whose surrogate improves and whose mean KL over the whole batch is within
//!    1.5 δ; if none does, the policy stays where it was (counted as a rejected step).
//! 5. The critic head and the communication gate: `epochs` passes of Adam over shuffled
//!    minibatches on the value loss and the gate's classifier loss, with the shared trunk held
//!    still (its gradient is discarded), so the trust region is the only thing that moves the
//!    policy.

use std::time::Instant;

use rand::seq::SliceRandom;
use tch::{Kind, Tensor};

use super::{Learner, LearnerError, Minibatch, PhaseSeconds, PolicyUpdate, UpdateStats};
use crate::model::gate_classifier_loss;
use crate::objectives::log_prob_and_entropy;
use sacmrl_infer::tensor_names;
use sacmrl_rollout::MetaRollout;

/// Whether a parameter is trained by the trust-region step (everything the logits depend on
/// but the gate, which has its own classifier loss) rather than by Adam.
pub(super) fn in_trust_region(name: &str) -> bool {
    !matches!(
        name,
        tensor_names::GATE_WEIGHT
            | tensor_names::GATE_BIAS
            | tensor_names::VALUE_HEAD_WEIGHT
            | tensor_names::VALUE_HEAD_BIAS
    )
}

/// Σ_i ⟨a_i, b_i⟩ over a list of tensors.
fn dot(a: &[Tensor], b: &[Tensor]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x * y).sum(Kind::Double).double_value(&[]))
        .sum()
}

/// Gradients of `of` with respect to `params`, zeros where a parameter is not in its graph.
fn gradients(of: &Tensor, params: &[Tensor], create_graph: bool) -> Vec<Tensor> {
    Tensor::run_backward(&[of], params, create_graph, create_graph)
        .into_iter()
        .zip(params)
        .map(|(g, p)| if g.defined() { g } else { p.zeros_like() })
        .collect()
}

/// KL(π_old ‖ π) summed over the rows of two `[N, A]` logit tensors.
fn kl_sum(old_logits: &Tensor, logits: &Tensor) -> Tensor {
    let old_log_p = old_logits.log_softmax(-1, Kind::Float);
    let log_p = logits.log_softmax(-1, Kind::Float);
    (old_log_p.exp() * (&old_log_p - log_p)).sum(Kind::Float)
}

impl Learner {
    /// The policy's parameters in the trust region, in `named_parameters` order.
    fn trust_region_params(&self) -> Vec<Tensor> {
        self.adam
            .params
            .iter()
            .filter(|(name, _, _)| in_trust_region(name))
            .map(|(_, p, _)| p.shallow_clone())
            .collect()
    }

    /// The surrogate's sum `Σ w · (π/μ) · Â + c_H · H` over a minibatch's entries (attached to
    /// the graph), and its entropy sum.
    fn trpo_surrogate(
        &self,
        mb: &Minibatch,
        advantage_mean: f64,
        advantage_scale: f64,
        entropy_coef: f64,
    ) -> Result<(Tensor, Tensor, Tensor), LearnerError> {
        let out = self
            .net
            .forward_acting(&mb.inputs, &mb.h0, &mb.plan, mb.actor_noise.as_ref())?;
        let (log_prob, entropy) = log_prob_and_entropy(&out.logits, &mb.action)?;
        let advantage = (&mb.advantage - advantage_mean) * advantage_scale;
        let ratio = (log_prob - &mb.log_prob).exp();
        let gain = match &mb.sample_weight {
            Some(w) => ratio * advantage * w,
            None => ratio * advantage,
        };
        let entropy_sum = entropy.sum(Kind::Float);
        let surrogate = gain.sum(Kind::Float) + &entropy_sum * entropy_coef;
        Ok((surrogate, entropy_sum, out.logits))
    }

    /// `(F + λI)·v` of the mean KL over `fisher` (minibatch, its old logits) pairs.
    fn fisher_vector_product(
        &self,
        fisher: &[(&Minibatch, &Tensor)],
        params: &[Tensor],
        v: &[Tensor],
        damping: f64,
    ) -> Result<Vec<Tensor>, LearnerError> {
        let n: f64 = fisher
            .iter()
            .map(|(mb, _)| mb.plan.n_entries() as f64)
            .sum();
        let mut acc: Vec<Tensor> = v.iter().map(|t| t * damping).collect();
        for (mb, old_logits) in fisher {
            let out =
                self.net
                    .forward_acting(&mb.inputs, &mb.h0, &mb.plan, mb.actor_noise.as_ref())?;
            let kl = kl_sum(old_logits, &out.logits) / n;
            let grads = gradients(&kl, params, true);
            let grad_v = grads
                .iter()
                .zip(v)
                .map(|(g, x)| (g * x).sum(Kind::Float))
                .fold(Tensor::zeros([], (Kind::Float, self.device)), |a, b| a + b);
            for (a, h) in acc.iter_mut().zip(gradients(&grad_v, params, false)) {
                *a += h.detach();
            }
        }
        Ok(acc)
    }

    /// The surrogate (mean over entries) and the mean KL from the old logits over the whole
    /// batch, without gradient.
    fn trpo_evaluate(
        &self,
        mbs: &[Minibatch],
        old_logits: &[Tensor],
        advantage: (f64, f64),
        entropy_coef: f64,
        n_total: f64,
    ) -> Result<(f64, f64), LearnerError> {
        tch::no_grad(|| {
            let (mut surrogate, mut kl) = (0.0, 0.0);
            for (mb, old) in mbs.iter().zip(old_logits) {
                let (s, _, logits) =
                    self.trpo_surrogate(mb, advantage.0, advantage.1, entropy_coef)?;
                surrogate += s.double_value(&[]);
                kl += kl_sum(old, &logits).double_value(&[]);
            }
            Ok((surrogate / n_total, kl / n_total))
        })
    }

    /// One TRPO update (the module docs); the caller ([`Learner::update`]) undoes it on error.
    pub(super) fn update_trpo(
        &mut self,
        batch: &[MetaRollout],
        progress: f64,
    ) -> Result<UpdateStats, LearnerError> {
        let PolicyUpdate::Trpo {
            max_kl,
            cg_iters,
            cg_damping,
            line_search_steps,
            fisher_share,
        } = self.config.policy_update
        else {
            unreachable!("dispatched by Learner::update only for TRPO");
        };
        let started = Instant::now();
        let prepared = self.prepare(batch, progress)?;
        let mut seconds = PhaseSeconds {
            prepare: started.elapsed().as_secs_f64(),
            ..Default::default()
        };
        let mut stats = prepared.stats.clone();
        let entropy_coef = self.config.inner.entropy_coef_at(progress);
        let mbs: Vec<Minibatch> = prepared
            .chunk_ids
            .chunks(self.config.minibatch_chunks)
            .map(|ids| {
                self.minibatch(
                    batch,
                    ids,
                    Some(&prepared.targets),
                    None,
                    prepared.max_len,
                    true,
                )
            })
            .filter(|mb| mb.plan.n_entries() > 0)
            .collect();
        if mbs.is_empty() {
            return Err(LearnerError::Batch(
                "no policy vessel acted in any meta-rollout of the batch".into(),
            ));
        }
        let n_total: f64 = mbs.iter().map(|mb| mb.plan.n_entries() as f64).sum();
        let advantage = if self.config.inner.normalize_advantages {
            let all = Tensor::cat(&mbs.iter().map(|mb| &mb.advantage).collect::<Vec<_>>(), 0)
                .to_kind(Kind::Double);
            let mean = all.mean(Kind::Double).double_value(&[]);
            let std = all.std(false).double_value(&[]);
            (mean, 1.0 / (std + 1e-8))
        } else {
            (0.0, 1.0)
        };
        seconds.batch = started.elapsed().as_secs_f64() - seconds.prepare;
        let lap = Instant::now();

        // The surrogate's gradient g and the old policy's logits.
        let params = self.trust_region_params();
        let mut g: Vec<Tensor> = params.iter().map(Tensor::zeros_like).collect();
        let mut old_logits = Vec::with_capacity(mbs.len());
        let (mut surrogate_old, mut entropy) = (0.0, 0.0);
        for mb in &mbs {
            let (s, ent, logits) =
                self.trpo_surrogate(mb, advantage.0, advantage.1, entropy_coef)?;
            let s = s / n_total;
            surrogate_old += s.double_value(&[]);
            entropy += ent.double_value(&[]);
            for (acc, grad) in g.iter_mut().zip(gradients(&s, &params, false)) {
                *acc += grad;
            }
            old_logits.push(logits.detach());
        }
        let g_norm = dot(&g, &g).sqrt();
        if !(surrogate_old.is_finite() && g_norm.is_finite()) {
            return Err(LearnerError::NonFinite {
                what: format!("the TRPO surrogate ({surrogate_old}) or its gradient ({g_norm})"),
            });
        }
        seconds.forward = lap.elapsed().as_secs_f64();
        let lap = Instant::now();

        // Conjugate gradient on the Fisher matrix of every k-th minibatch.
        let stride = ((1.0 / fisher_share).round() as usize).max(1);
        let fisher: Vec<(&Minibatch, &Tensor)> =
            mbs.iter().zip(&old_logits).step_by(stride).collect();
        let fvp = |v: &[Tensor]| self.fisher_vector_product(&fisher, &params, v, cg_damping);
        let mut x: Vec<Tensor> = g.iter().map(Tensor::zeros_like).collect();
        let mut r: Vec<Tensor> = g.iter().map(Tensor::copy).collect();
        let mut p: Vec<Tensor> = g.iter().map(Tensor::copy).collect();
        let mut rr = dot(&r, &r);
        for _ in 0..cg_iters {
            if rr < 1e-12 {
                break;
            }
            let fp = fvp(&p)?;
            let alpha = rr / dot(&p, &fp).max(1e-12);
            for i in 0..x.len() {
                x[i] += &p[i] * alpha;
                r[i] -= &fp[i] * alpha;
            }
            let rr_new = dot(&r, &r);
            for i in 0..p.len() {
                p[i] = &r[i] + &p[i] * (rr_new / rr);
            }
            rr = rr_new;
        }
        let x_fx = dot(&x, &fvp(&x)?);
        seconds.backward = lap.elapsed().as_secs_f64();
        let lap = Instant::now();

        // The step to the trust region's edge and the line search.
        let old_params: Vec<Tensor> = tch::no_grad(|| params.iter().map(Tensor::copy).collect());
        let mut accepted = None;
        if x_fx.is_finite() && x_fx > 0.0 {
            let scale = (2.0 * max_kl / x_fx).sqrt();
            let mut fraction = 1.0;
            for _ in 0..line_search_steps {
                tch::no_grad(|| {
                    for ((param, old), step) in params.iter().zip(&old_params).zip(&x) {
                        let mut param = param.shallow_clone();
                        param.copy_(&(old + step * (scale * fraction)));
                    }
                });
                let (surrogate, kl) =
                    self.trpo_evaluate(&mbs, &old_logits, advantage, entropy_coef, n_total)?;
                if surrogate.is_finite()
                    && kl.is_finite()
                    && surrogate > surrogate_old
                    && kl <= 1.5 * max_kl
                {
                    accepted = Some((surrogate, kl, fraction));
                    break;
                }
                fraction *= 0.5;
            }
        }
        if accepted.is_none() {
            tch::no_grad(|| {
                for (param, old) in params.iter().zip(&old_params) {
                    param.shallow_clone().copy_(old);
                }
            });
        }
        let (surrogate_new, kl, fraction) = accepted.unwrap_or((surrogate_old, 0.0, 0.0));
        seconds.optimizer = lap.elapsed().as_secs_f64();
        let lap = Instant::now();

        // The critic head and the gate, by Adam, the trunk held still.
        let lr_scale = self.config.lr_scale_at(progress);
        let value_coef = self.config.inner.value_coef;
        let mut chunk_ids = prepared.chunk_ids.clone();
        let (mut value_loss, mut gate_loss, mut grad_norm, mut count) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..self.config.epochs {
            chunk_ids.shuffle(&mut self.rng);
            for ids in chunk_ids.chunks(self.config.minibatch_chunks) {
                let mb = self.minibatch(
                    batch,
                    ids,
                    Some(&prepared.targets),
                    None,
                    prepared.max_len,
                    true,
                );
                if mb.plan.n_entries() == 0 {
                    continue;
                }
                let out = self.net.forward_acting(
                    &mb.inputs,
                    &mb.h0,
                    &mb.plan,
                    mb.actor_noise.as_ref(),
                )?;
                let value: Tensor = (&out.value - &mb.returns).square().mean(Kind::Float) * 0.5;
                let mask = Tensor::ones([mb.plan.n_entries() as i64], (Kind::Float, self.device));
                let gate =
                    gate_classifier_loss(&out.gate_prob, &out.value_comm, &out.value_nocomm, &mask);
                let total: Tensor = &value * value_coef + &gate;
                let total_value = total.double_value(&[]);
                if !total_value.is_finite() {
                    return Err(LearnerError::NonFinite {
                        what: format!("the TRPO critic loss ({total_value})"),
                    });
                }
                self.adam.zero_grad();
                total.backward();
                let norm = self
                    .adam
                    .clip_grad_norm_where(self.config.max_grad_norm, |n| !in_trust_region(n));
                if !norm.is_finite() {
                    return Err(LearnerError::NonFinite {
                        what: format!("the critic's gradient norm ({norm})"),
                    });
                }
                self.adam.step_where(lr_scale, |n| !in_trust_region(n));
                value_loss += value.double_value(&[]);
                gate_loss += gate.double_value(&[]);
                grad_norm += norm;
                count += 1.0;
            }
        }
        self.adam.zero_grad();
        seconds.optimizer += lap.elapsed().as_secs_f64();
        let count = f64::max(count, 1.0);
        stats.policy_loss = -surrogate_new;
        stats.value_loss = value_loss / count;
        stats.gate_loss = gate_loss / count;
        stats.grad_norm = grad_norm / count;
        stats.entropy = entropy / n_total;
        stats.approx_kl = kl;
        // The share of the full step taken (0: the line search kept the old policy).
        stats.clip_fraction = fraction;
        seconds.total = started.elapsed().as_secs_f64();
        stats.seconds = seconds;
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests_support::{batch, model};
    use super::*;
    use crate::learner::LearnerConfig;

    fn trpo_learner(max_kl: f64) -> Learner {
        let config: LearnerConfig = toml::from_str(&format!(
            "minibatch_chunks = 2\nepochs = 2\nouter = {{ kind = \"inner_only\" }}\n\
             policy_update = {{ kind = \"trpo\", max_kl = {max_kl}, fisher_share = 0.5 }}"
        ))
        .unwrap();
        Learner::new(model(), config, 5).unwrap()
    }

    /// Host copies of every parameter, by name.
    fn host(l: &Learner) -> Vec<(String, Vec<f32>)> {
        l.adam
            .params
            .iter()
            .map(|(n, p, _)| (n.clone(), Vec::<f32>::try_from(&p.flatten(0, -1)).unwrap()))
            .collect()
    }

    fn moved(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn a_trpo_step_stays_in_the_trust_region_and_improves_the_surrogate() {
        for max_kl in [1e-3, 1e-2] {
            let mut l = trpo_learner(max_kl);
            let before = host(&l);
            let stats = l.update(&batch(0), 0.0).unwrap();
            // The line search accepted a step (the synthetic batch has informative advantages)
            // whose mean KL over the batch is inside 1.5 δ, and which raised the surrogate.
            assert!(stats.clip_fraction > 0.0, "no step accepted: {stats:?}");
            assert!(
                stats.approx_kl > 0.0 && stats.approx_kl <= 1.5 * max_kl,
                "KL {} for δ {max_kl}",
                stats.approx_kl
            );
            assert_eq!(l.policy_version(), 1);
            let after = host(&l);
            for ((name, a), (_, b)) in before.iter().zip(&after) {
                let change = moved(a, b);
                if in_trust_region(name) && name.contains("policy_head") {
                    assert!(change > 0.0, "{name} did not move");
                }
                if name.contains("value_head") {
                    assert!(change > 0.0, "the critic head {name} did not move");
                }
            }
        }
    }

    /// The trust region's radius bounds the step: with a smaller δ the policy moves less.
    #[test]
    fn a_smaller_trust_region_moves_the_policy_less() {
        let change = |max_kl: f64| {
            let mut l = trpo_learner(max_kl);
            let before = host(&l);
            l.update(&batch(0), 0.0).unwrap();
            let after = host(&l);
            before
                .iter()
                .zip(&after)
                .filter(|((n, _), _)| in_trust_region(n))
                .map(|((_, a), (_, b))| moved(a, b))
                .fold(0.0, f32::max)
        };
        let (small, large) = (change(1e-4), change(1e-2));
        assert!(small > 0.0 && small < 0.5 * large, "{small} vs {large}");
    }

    #[test]
    fn trpo_is_refused_beside_sgmra() {
        let config: Result<LearnerConfig, _> =
            toml::from_str("policy_update = { kind = \"trpo\" }");
        let err = config.unwrap().validate().unwrap_err().to_string();
        assert!(err.contains("inner_only"), "{err}");
        let bad: Result<LearnerConfig, _> = toml::from_str(
            "outer = { kind = \"inner_only\" }\npolicy_update = { kind = \"trpo\", max_kl = 0.0 }",
        );
        assert!(
            bad.unwrap()
                .validate()
                .unwrap_err()
                .to_string()
                .contains("max_kl")
        );
    }
}
