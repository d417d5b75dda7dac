//! `TshrSampler`: draws tasks from the CEM proposal, collects scores keyed by task id, refits φ
//! once per round, and saves/restores its whole state.

use std::collections::BTreeMap;
use std::fmt;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, Distribution};
use serde::{Deserialize, Serialize};

use crate::beta::{Z_CLIP, clip_z, ln_product_density, logit, solve_mle_phi};
use crate::quantile::lower_quantile_unchecked;
use crate::{TshrConfig, TshrError, TshrMode};

/// A task's identity. Issued in increasing order from 0; scores are keyed by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TaskId(pub u64);

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One drawn scenario vector and what the learner needs to de-bias it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Task {
    pub id: TaskId,
    /// The scenario vector, each entry in [1e-6, 1 − 1e-6].
    pub z: Vec<f64>,
    /// p_φ0(z) / q(z), q the mixture proposal at draw time; at most 1/nominal_share. It can
    /// underflow to 0 where p_φ0 is tiny (a large κ); use `ln_importance_weight` to normalise
    /// weights in log space when that can happen.
    pub importance_weight: f64,
    /// ln of `importance_weight`, always finite: the value actually stored and persisted.
    pub ln_importance_weight: f64,
    /// Completed rounds (refits) when the task was drawn: the φ version it came from.
    pub round: u64,
    /// Whether z came from the nominal φ0 component of the mixture.
    pub from_nominal: bool,
}

/// What one completed round did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundSummary {
    /// Completed rounds after this one; tasks drawn from now on carry this round number.
    pub round: u64,
    /// φ after the refit (unchanged in uniform mode).
    pub phi: Vec<f64>,
    /// False in uniform mode, where φ never moves.
    pub refit: bool,
    /// The importance-weighted `elite_quantile` of the round's scores.
    pub elite_threshold: f64,
    /// Tasks with score ≤ `elite_threshold`.
    pub n_elites: usize,
    /// (Σw)² / Σw² over the round's importance weights: how many equally weighted samples the
    /// round was worth. Equals the round size when every weight is equal.
    pub effective_sample_size: f64,
}

/// The result of a successful report.
#[derive(Debug, Clone, PartialEq)]
pub enum ReportOutcome {
    /// The score was stored; the round is not complete yet.
    Recorded {
        scores_in_round: usize,
        batch_size: usize,
    },
    /// This score completed a round (and, in CEM mode, triggered a refit).
    RoundCompleted(RoundSummary),
}

/// A snapshot for metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct TshrStats {
    pub phi: Vec<f64>,
    pub round: u64,
    /// Drawn, neither scored nor forgotten.
    pub outstanding: usize,
    /// Scores collected towards the next refit.
    pub scores_in_round: usize,
    pub last_elite_threshold: Option<f64>,
    pub last_n_elites: Option<usize>,
    pub last_effective_sample_size: Option<f64>,
}

/// A drawn task as stored: the weight kept in log space, exactly as computed at draw time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskRecord {
    pub id: TaskId,
    pub z: Vec<f64>,
    pub ln_importance_weight: f64,
    pub round: u64,
    pub from_nominal: bool,
}

impl TaskRecord {
    fn to_task(&self) -> Task {
        Task {
            id: self.id,
            z: self.z.clone(),
            importance_weight: self.ln_importance_weight.exp(),
            ln_importance_weight: self.ln_importance_weight,
            round: self.round,
            from_nominal: self.from_nominal,
        }
    }
}

/// A task scored in the round still being collected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoredTaskRecord {
    pub task: TaskRecord,
    pub score: f64,
}

/// Everything a restarted scheduler needs to continue bit-identically.
///
/// Randomness is reproduced from `seed` and the task id (each task draws from its own ChaCha8
/// stream, number = task id), so `next_task_id` is the whole RNG position. Persist it in a
/// format that keeps f64 exactly (serde_json needs its `float_roundtrip` feature for that).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TshrState {
    pub config: TshrConfig,
    pub seed: u64,
    pub next_task_id: u64,
    pub round: u64,
    pub phi: Vec<f64>,
    pub phi0: Vec<f64>,
    /// In increasing id order.
    pub outstanding: Vec<TaskRecord>,
    /// Scores collected since the last refit, in increasing id order.
    pub scored: Vec<ScoredTaskRecord>,
    pub last_round: Option<RoundSummary>,
}

/// The TSHR task sampler (Algorithm 1) hosting D_φ.
#[derive(Debug, Clone)]
pub struct TshrSampler {
    config: TshrConfig,
    seed: u64,
    phi0: Vec<f64>,
    phi: Vec<f64>,
    round: u64,
    next_task_id: u64,
    // BTreeMaps keyed by id: the refit iterates in id order, so its floating-point sums, and
    // therefore φ, do not depend on the order in which workers reported.
    outstanding: BTreeMap<TaskId, TaskRecord>,
    scored: BTreeMap<TaskId, ScoredTaskRecord>,
    last_round: Option<RoundSummary>,
}

impl TshrSampler {
    /// A fresh sampler at φ = φ0, round 0, first task id 0.
    pub fn new(config: TshrConfig, seed: u64) -> Result<Self, TshrError> {
        config.validate()?;
        let phi0 = config.resolved_phi0();
        Ok(Self {
            phi: phi0.clone(),
            phi0,
            config,
            seed,
            round: 0,
            next_task_id: 0,
            outstanding: BTreeMap::new(),
            scored: BTreeMap::new(),
            last_round: None,
        })
    }

    pub fn config(&self) -> &TshrConfig {
        &self.config
    }

    /// The current mean vector φ of the proposal's CEM component.
    pub fn phi(&self) -> &[f64] {
        &self.phi
    }

    pub fn phi0(&self) -> &[f64] {
        &self.phi0
    }

    /// Completed rounds.
    pub fn round(&self) -> u64 {
        self.round
    }

    /// Draws one task from the mixture nominal_share·p_φ0 + (1−nominal_share)·p_φ and fixes its
    /// importance weight p_φ0(z) / q(z) now.
    pub fn draw_task(&mut self) -> Task {
        let id = TaskId(self.next_task_id);
        self.next_task_id += 1;
        let mut rng = task_rng(self.seed, id);
        let record = match self.config.mode {
            TshrMode::Uniform => TaskRecord {
                id,
                z: draw_z(&mut rng, &self.phi0, self.config.concentration),
                ln_importance_weight: 0.0,
                round: self.round,
                from_nominal: true,
            },
            TshrMode::Cem => {
                let from_nominal = rng.random::<f64>() < self.config.nominal_share;
                let source = if from_nominal { &self.phi0 } else { &self.phi };
                let z = draw_z(&mut rng, source, self.config.concentration);
                TaskRecord {
                    ln_importance_weight: self.ln_importance_weight(&z),
                    id,
                    z,
                    round: self.round,
                    from_nominal,
                }
            }
        };
        let task = record.to_task();
        self.outstanding.insert(id, record);
        task
    }

    /// ln [p_φ0(z) / q(z)] with q = ns·p_φ0 + (1−ns)·p_φ, in log space throughout.
    fn ln_importance_weight(&self, z: &[f64]) -> f64 {
        let share = self.config.nominal_share;
        if share >= 1.0 {
            return 0.0;
        }
        let kappa = self.config.concentration;
        let ln_nominal = ln_product_density(z, &self.phi0, kappa);
        let ln_current = ln_product_density(z, &self.phi, kappa);
        let ln_proposal = ln_add_exp(share.ln() + ln_nominal, (-share).ln_1p() + ln_current);
        ln_nominal - ln_proposal
    }

    /// Records the score (meta-rollout return; low = high risk) of an outstanding task. The
    /// `batch_size`-th score since the last refit completes the round.
    ///
    /// Errors, which change nothing: the id was never drawn, was already scored this round, is no
    /// longer outstanding (scored in an earlier round or forgotten), or the score is not finite.
    pub fn report(&mut self, id: TaskId, score: f64) -> Result<ReportOutcome, TshrError> {
        self.check_outstanding(id)?;
        if !score.is_finite() {
            return Err(TshrError::NonFiniteScore { id, score });
        }
        let task = self
            .outstanding
            .remove(&id)
            .ok_or(TshrError::NotOutstanding { id })?;
        self.scored.insert(id, ScoredTaskRecord { task, score });
        if self.scored.len() >= self.config.batch_size {
            Ok(ReportOutcome::RoundCompleted(self.complete_round()))
        } else {
            Ok(ReportOutcome::Recorded {
                scores_in_round: self.scored.len(),
                batch_size: self.config.batch_size,
            })
        }
    }

    /// Drops an outstanding task without a score (its lease was abandoned for good).
    pub fn forget(&mut self, id: TaskId) -> Result<Task, TshrError> {
        self.check_outstanding(id)?;
        let record = self
            .outstanding
            .remove(&id)
            .ok_or(TshrError::NotOutstanding { id })?;
        Ok(record.to_task())
    }

    fn check_outstanding(&self, id: TaskId) -> Result<(), TshrError> {
        if id.0 >= self.next_task_id {
            return Err(TshrError::UnknownTask {
                id,
                next_task_id: self.next_task_id,
            });
        }
        if let Some(scored) = self.scored.get(&id) {
            return Err(TshrError::DuplicateReport {
                id,
                previous_score: scored.score,
            });
        }
        if !self.outstanding.contains_key(&id) {
            return Err(TshrError::NotOutstanding { id });
        }
        Ok(())
    }

    /// An outstanding task, e.g. to re-issue an expired lease.
    pub fn outstanding_task(&self, id: TaskId) -> Option<Task> {
        self.outstanding.get(&id).map(TaskRecord::to_task)
    }

    /// All outstanding tasks in id order.
    pub fn outstanding_tasks(&self) -> Vec<Task> {
        self.outstanding.values().map(TaskRecord::to_task).collect()
    }

    pub fn stats(&self) -> TshrStats {
        TshrStats {
            phi: self.phi.clone(),
            round: self.round,
            outstanding: self.outstanding.len(),
            scores_in_round: self.scored.len(),
            last_elite_threshold: self.last_round.as_ref().map(|r| r.elite_threshold),
            last_n_elites: self.last_round.as_ref().map(|r| r.n_elites),
            last_effective_sample_size: self.last_round.as_ref().map(|r| r.effective_sample_size),
        }
    }

    /// One CEM round over the collected scores: elite threshold, weighted MLE, smoothing, clip.
    fn complete_round(&mut self) -> RoundSummary {
        let records: Vec<&ScoredTaskRecord> = self.scored.values().collect();
        let scores: Vec<f64> = records.iter().map(|r| r.score).collect();
        // Normalising by the largest log weight keeps every weight in (0, 1] even where the raw
        // ratios would overflow or underflow; all uses below are scale invariant.
        let max_ln_weight = records
            .iter()
            .map(|r| r.task.ln_importance_weight)
            .fold(f64::NEG_INFINITY, f64::max);
        let weights: Vec<f64> = records
            .iter()
            .map(|r| (r.task.ln_importance_weight - max_ln_weight).exp())
            .collect();
        let weight_sum: f64 = weights.iter().sum();
        let weight_square_sum: f64 = weights.iter().map(|w| w * w).sum();
        let effective_sample_size = weight_sum * weight_sum / weight_square_sum;

        let elite_threshold =
            lower_quantile_unchecked(&scores, &weights, self.config.elite_quantile);
        let is_elite: Vec<bool> = scores.iter().map(|&s| s <= elite_threshold).collect();
        let n_elites = is_elite.iter().filter(|&&e| e).count();

        let refit = self.config.mode == TshrMode::Cem;
        if refit {
            let elite_weight: f64 = weights
                .iter()
                .zip(&is_elite)
                .filter(|(_, e)| **e)
                .map(|(w, _)| w)
                .sum();
            let smoothing = self.config.smoothing;
            for dim in 0..self.config.dims {
                let weighted_logit: f64 = records
                    .iter()
                    .zip(&weights)
                    .zip(&is_elite)
                    .filter(|(_, e)| **e)
                    .map(|((r, w), _)| w * logit(r.task.z[dim]))
                    .sum();
                let fitted = solve_mle_phi(
                    weighted_logit / elite_weight,
                    self.config.concentration,
                    self.config.phi_min,
                    self.config.phi_max,
                );
                let smoothed = smoothing * self.phi[dim] + (1.0 - smoothing) * fitted;
                self.phi[dim] = smoothed.clamp(self.config.phi_min, self.config.phi_max);
            }
        }

        self.round += 1;
        self.scored.clear();
        let summary = RoundSummary {
            round: self.round,
            phi: self.phi.clone(),
            refit,
            elite_threshold,
            n_elites,
            effective_sample_size,
        };
        self.last_round = Some(summary.clone());
        summary
    }

    /// A snapshot from which [`TshrSampler::from_state`] continues identically.
    pub fn state(&self) -> TshrState {
        TshrState {
            config: self.config.clone(),
            seed: self.seed,
            next_task_id: self.next_task_id,
            round: self.round,
            phi: self.phi.clone(),
            phi0: self.phi0.clone(),
            outstanding: self.outstanding.values().cloned().collect(),
            scored: self.scored.values().cloned().collect(),
            last_round: self.last_round.clone(),
        }
    }

    /// Restores a sampler from [`TshrSampler::state`], checking the state against its config.
    pub fn from_state(state: TshrState) -> Result<Self, TshrError> {
        state.config.validate()?;
        let config = &state.config;
        let invalid = |reason: String| TshrError::InvalidState { reason };
        if state.phi0 != config.resolved_phi0() {
            return Err(invalid(format!(
                "phi0 {:?} differs from the config's {:?}",
                state.phi0,
                config.resolved_phi0()
            )));
        }
        if state.phi.len() != config.dims
            || state
                .phi
                .iter()
                .any(|p| !(*p >= config.phi_min && *p <= config.phi_max))
        {
            return Err(invalid(format!(
                "phi {:?} needs {} entries in [{}, {}]",
                state.phi, config.dims, config.phi_min, config.phi_max
            )));
        }
        if config.mode == TshrMode::Uniform && state.phi != state.phi0 {
            return Err(invalid(format!(
                "uniform mode needs phi = phi0, got phi {:?}",
                state.phi
            )));
        }
        if state.scored.len() >= config.batch_size {
            return Err(invalid(format!(
                "{} scores are pending but batch_size is {}",
                state.scored.len(),
                config.batch_size
            )));
        }
        let check_record = |record: &TaskRecord| -> Result<(), TshrError> {
            let z_ok = record.z.len() == config.dims
                && record.z.iter().all(|z| (Z_CLIP..=1.0 - Z_CLIP).contains(z));
            if record.id.0 >= state.next_task_id
                || !z_ok
                || !record.ln_importance_weight.is_finite()
                || record.round > state.round
            {
                return Err(invalid(format!(
                    "task record {record:?} does not fit next_task_id {}, dims {}, round {}",
                    state.next_task_id, config.dims, state.round
                )));
            }
            Ok(())
        };
        let mut outstanding = BTreeMap::new();
        for record in &state.outstanding {
            check_record(record)?;
            if outstanding.insert(record.id, record.clone()).is_some() {
                return Err(invalid(format!("task {} is outstanding twice", record.id)));
            }
        }
        let mut scored = BTreeMap::new();
        for record in &state.scored {
            check_record(&record.task)?;
            if !record.score.is_finite() {
                return Err(invalid(format!(
                    "task {} has non-finite score {}",
                    record.task.id, record.score
                )));
            }
            let id = record.task.id;
            if outstanding.contains_key(&id) || scored.insert(id, record.clone()).is_some() {
                return Err(invalid(format!("task {id} appears more than once")));
            }
        }
        Ok(Self {
            config: state.config,
            seed: state.seed,
            phi0: state.phi0,
            phi: state.phi,
            round: state.round,
            next_task_id: state.next_task_id,
            outstanding,
            scored,
            last_round: state.last_round,
        })
    }
}

/// Each task draws from its own ChaCha8 stream (number = task id) of the sampler's seed, so a
/// restored sampler needs no RNG position beyond the next task id.
fn task_rng(seed: u64, id: TaskId) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(id.0);
    rng
}

fn draw_z(rng: &mut ChaCha8Rng, phi: &[f64], concentration: f64) -> Vec<f64> {
    phi.iter()
        .map(|&p| {
            // Validation keeps κ finite > 0 and φ inside [phi_min, phi_max] ⊂ (0, 1).
            let beta = Beta::new(concentration * p, concentration * (1.0 - p))
                .expect("shape parameters are finite and positive by validation");
            clip_z(beta.sample(rng))
        })
        .collect()
}

/// ln(e^a + e^b) without overflow; a and b finite.
fn ln_add_exp(a: f64, b: f64) -> f64 {
    let (high, low) = if a >= b { (a, b) } else { (b, a) };
    high + (low - high).exp().ln_1p()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::beta::ln_density;

    /// The headline test's known high-risk point: score = ‖z − z*‖² is lowest there.
    const Z_STAR: [f64; 4] = [0.85, 0.15, 0.7, 0.3];

    fn synthetic_score(z: &[f64], noise_rng: &mut ChaCha8Rng) -> f64 {
        let squared_distance: f64 = z.iter().zip(&Z_STAR).map(|(a, b)| (a - b).powi(2)).sum();
        squared_distance + 0.01 * (noise_rng.random::<f64>() - 0.5)
    }

    fn sampler(config: TshrConfig, seed: u64) -> TshrSampler {
        TshrSampler::new(config, seed).expect("valid config")
    }

    fn with_phi(sampler: &TshrSampler, phi: &[f64]) -> TshrSampler {
        let mut state = sampler.state();
        state.phi = phi.to_vec();
        TshrSampler::from_state(state).expect("valid state")
    }

    /// The large-N fixed point of the CEM with weighted elite quantile and weighted refit, for a
    /// uniform nominal (κ = 2, φ0 = 0.5): the κ-fixed Beta MLE of the nominal tail
    /// p_φ0(z | score ≤ q_α), estimated from `n` nominal draws; also returns the tail's
    /// nominal score quantile q_α.
    fn nominal_tail_fixed_point(alpha: f64, n: usize) -> (Vec<f64>, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let mut noise = ChaCha8Rng::seed_from_u64(2025);
        let samples: Vec<(Vec<f64>, f64)> = (0..n)
            .map(|_| {
                let z: Vec<f64> = (0..4).map(|_| clip_z(rng.random::<f64>())).collect();
                let score = synthetic_score(&z, &mut noise);
                (z, score)
            })
            .collect();
        let mut scores: Vec<f64> = samples.iter().map(|(_, s)| *s).collect();
        scores.sort_by(f64::total_cmp);
        let threshold = scores[(alpha * n as f64).ceil() as usize - 1];
        let tail: Vec<&Vec<f64>> = samples
            .iter()
            .filter(|(_, s)| *s <= threshold)
            .map(|(z, _)| z)
            .collect();
        let phi = (0..4)
            .map(|d| {
                let mean_logit = tail.iter().map(|z| logit(z[d])).sum::<f64>() / tail.len() as f64;
                solve_mle_phi(mean_logit, 2.0, 0.02, 0.98)
            })
            .collect();
        (phi, threshold)
    }

    struct HeadlineRun {
        /// φ averaged over rounds 11..=30.
        mean_phi: Vec<f64>,
        /// Share of tasks drawn in rounds 11..=30 whose score is within the nominal 20% tail.
        tail_hit_rate: f64,
        /// The importance-weighted estimate of the same share under the nominal.
        weighted_tail_rate: f64,
        final_phi: Vec<f64>,
    }

    fn run_headline(mode: TshrMode, seed: u64, tail_threshold: f64) -> HeadlineRun {
        let mut config = TshrConfig::with_dims(4);
        config.mode = mode;
        let mut tshr = sampler(config, seed);
        let mut noise = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
        let (mut phi_sum, mut late_rounds) = (vec![0.0; 4], 0.0);
        let (mut hits, mut weighted_hits, mut late_draws) = (0.0, 0.0, 0.0);
        for round in 1..=30 {
            let tasks: Vec<Task> = (0..64).map(|_| tshr.draw_task()).collect();
            let mut completed = None;
            for task in &tasks {
                let score = synthetic_score(&task.z, &mut noise);
                if round > 10 {
                    late_draws += 1.0;
                    if score <= tail_threshold {
                        hits += 1.0;
                        weighted_hits += task.importance_weight;
                    }
                }
                completed = Some(tshr.report(task.id, score).expect("outstanding task"));
            }
            assert!(
                matches!(completed, Some(ReportOutcome::RoundCompleted(ref s)) if s.round == round),
                "round {round} did not complete: {completed:?}"
            );
            if round > 10 {
                late_rounds += 1.0;
                phi_sum
                    .iter_mut()
                    .zip(tshr.phi())
                    .for_each(|(s, p)| *s += p);
            }
        }
        HeadlineRun {
            mean_phi: phi_sum.iter().map(|s| s / late_rounds).collect(),
            tail_hit_rate: hits / late_draws,
            weighted_tail_rate: weighted_hits / late_draws,
            final_phi: tshr.phi().to_vec(),
        }
    }

    #[test]
    fn cem_moves_phi_to_the_nominal_low_score_tail_and_uniform_mode_stays() {
        // With the weighted elite quantile and weighted refit (the de-biased CEM), φ converges
        // to the Beta fit of the nominal 20% tail, not to z* itself: with κ = 2 a Beta(2φ, 2−2φ)
        // is a monotone density and cannot put a bump at an interior z*, and the weights keep the
        // fit on the nominal tail rather than on the minimum. This fixed point is computed
        // independently from 400k nominal draws.
        let (fixed_point, tail_threshold) = nominal_tail_fixed_point(0.2, 400_000);
        for (d, (&target, &z_star)) in fixed_point.iter().zip(&Z_STAR).enumerate() {
            // The fixed point lies on z*'s side of 0.5, well away from it.
            assert!(
                (target - 0.5) * (z_star - 0.5).signum() > 0.08,
                "dim {d}: {target}"
            );
        }
        for seed in [1, 2, 3] {
            let cem = run_headline(TshrMode::Cem, seed, tail_threshold);
            for d in 0..4 {
                // Per-round fit noise (~13 elites) has sd ≈ 0.06 on φ; smoothing 0.5 and the
                // 20-round average bring the mean's sd to ≈ 0.012. Over seeds 1..=12 the largest
                // deviation seen was 0.019; 0.04 is over 3 sd.
                assert!(
                    (cem.mean_phi[d] - fixed_point[d]).abs() < 0.04,
                    "seed {seed} dim {d}: mean phi {:?} vs fixed point {fixed_point:?}",
                    cem.mean_phi
                );
                assert!((cem.final_phi[d] - 0.5) * (Z_STAR[d] - 0.5).signum() > 0.0);
            }
            // The nominal puts 20% of draws in the tail; the CEM proposal roughly doubles that
            // (seeds 1..=12 gave 0.40–0.46 over 1280 late draws; a share's sd is ≤ 0.014) ...
            assert!(
                cem.tail_hit_rate > 0.33,
                "seed {seed}: hit rate {}",
                cem.tail_hit_rate
            );
            // ... while the importance weights still estimate the nominal share 0.2: this is the
            // guard against double risk-aversion. w ≤ 5 bounds the sd by
            // sqrt(5 · 0.2 / 1280) ≈ 0.028 (seen: 0.18–0.22).
            assert!(
                (cem.weighted_tail_rate - 0.2).abs() < 0.07,
                "seed {seed}: weighted tail rate {}",
                cem.weighted_tail_rate
            );

            let uniform = run_headline(TshrMode::Uniform, seed, tail_threshold);
            assert_eq!(uniform.final_phi, vec![0.5; 4]);
            assert_eq!(uniform.mean_phi, vec![0.5; 4]);
            // sd of a 0.2 share over 1280 draws is 0.011; 0.045 is 4 sd.
            assert!(
                (uniform.tail_hit_rate - 0.2).abs() < 0.045,
                "{}",
                uniform.tail_hit_rate
            );
            assert_eq!(
                uniform.tail_hit_rate, uniform.weighted_tail_rate,
                "weights are 1"
            );
        }
    }

    #[test]
    fn refit_matches_a_hand_computed_round() {
        // d = 1, κ = 2, s = 0.5, N = 4, elite_quantile 0.4, every draw nominal (weight 1).
        // Pending: A z = logistic(1), score 0, w 1; B z = logistic(4), score 1, w 0.5;
        // C z = 0.5, score 10, w 1. The 4th task D is drawn (w 1) and scored 20.
        // Sorted cumulative weight: 1, 1.5, 2.5, 3.5 of 3.5; 0.4 · 3.5 = 1.4 → threshold 1,
        // elites A and B; weighted mean logit (1·1 + 0.5·4) / 1.5 = 2; ψ(1.5) − ψ(0.5) = 2 gives
        // φ_new = 0.75; φ = 0.5 · 0.5 + 0.5 · 0.75 = 0.625.
        let mut config = TshrConfig::with_dims(1);
        config.batch_size = 4;
        config.elite_quantile = 0.4;
        config.nominal_share = 1.0;
        let fresh = sampler(config, 5);
        let logistic = |x: f64| 1.0 / (1.0 + (-x).exp());
        let record = |id: u64, z: f64, ln_w: f64, score: f64| ScoredTaskRecord {
            task: TaskRecord {
                id: TaskId(id),
                z: vec![z],
                ln_importance_weight: ln_w,
                round: 0,
                from_nominal: true,
            },
            score,
        };
        let mut state = fresh.state();
        state.next_task_id = 3;
        state.scored = vec![
            record(0, logistic(1.0), 0.0, 0.0),
            record(1, logistic(4.0), 0.5f64.ln(), 1.0),
            record(2, 0.5, 0.0, 10.0),
        ];
        let mut tshr = TshrSampler::from_state(state).expect("valid state");
        let task = tshr.draw_task();
        assert_eq!((task.id, task.importance_weight), (TaskId(3), 1.0));
        let ReportOutcome::RoundCompleted(summary) = tshr.report(task.id, 20.0).expect("ok") else {
            panic!("the 4th score completes the round");
        };
        assert!((summary.phi[0] - 0.625).abs() < 1e-12, "{summary:?}");
        assert_eq!(
            (summary.round, summary.n_elites, summary.refit),
            (1, 2, true)
        );
        assert_eq!(summary.elite_threshold, 1.0);
        assert!((summary.effective_sample_size - 3.5 * 3.5 / 3.25).abs() < 1e-12);
        let stats = tshr.stats();
        assert_eq!(
            (stats.round, stats.scores_in_round, stats.outstanding),
            (1, 0, 0)
        );
        assert_eq!(stats.last_n_elites, Some(2));
        // The next draw carries the new round number.
        assert_eq!(tshr.draw_task().round, 1);
    }

    #[test]
    fn importance_weights_recover_nominal_expectations() {
        // Nominal φ0 = (0.3, 0.5) (κ = 2: Beta(0.6, 1.4) × uniform), CEM component fixed at
        // φ = (0.8, 0.2), no reports so φ never moves.
        let mut config = TshrConfig::with_dims(2);
        config.phi0 = Some(vec![0.3, 0.5]);
        let mut tshr = with_phi(&sampler(config, 11), &[0.8, 0.2]);
        let n = 40_000;
        let tasks: Vec<Task> = (0..n).map(|_| tshr.draw_task()).collect();
        let n_f = n as f64;
        let mean = |f: &dyn Fn(&Task) -> f64| tasks.iter().map(f).sum::<f64>() / n_f;

        // Every weight is p0/q ≤ 1/0.2 = 5.
        assert!(
            tasks
                .iter()
                .all(|t| t.importance_weight > 0.0 && t.importance_weight <= 5.0)
        );
        // w f has variance ≤ E_q[w² f²] = E_p0[w f²] ≤ 5 E_p0[f²]. For f = z1, E_p0[z1²] = 0.16
        // (var 0.84 / 12 + 0.3²): sd of the mean ≤ sqrt(0.8 / 40000) ≈ 0.0045; tolerance 0.02.
        let weighted_z1 = mean(&|t| t.importance_weight * t.z[0]);
        assert!(
            (weighted_z1 - 0.3).abs() < 0.02,
            "weighted E[z1] = {weighted_z1}"
        );
        // f = z1 z2, nominal expectation 0.3 · 0.5 = 0.15, E_p0[f²] ≤ 0.16 / 3: tolerance 0.015.
        let weighted_product = mean(&|t| t.importance_weight * t.z[0] * t.z[1]);
        assert!(
            (weighted_product - 0.15).abs() < 0.015,
            "{weighted_product}"
        );
        // E_q[w] = 1 with variance ≤ E_p0[w] ≤ 5: sd ≤ 0.0112; tolerance 0.05.
        let mean_weight = mean(&|t| t.importance_weight);
        assert!(
            (mean_weight - 1.0).abs() < 0.05,
            "mean weight {mean_weight}"
        );
        // Without the weights the estimate is the proposal's 0.2 · 0.3 + 0.8 · 0.8 = 0.7.
        let unweighted_z1 = mean(&|t| t.z[0]);
        assert!(
            (unweighted_z1 - 0.7).abs() < 0.02,
            "unweighted E[z1] = {unweighted_z1}"
        );
        // The nominal share of draws is 0.2 (sd 0.002).
        let nominal = mean(&|t| f64::from(u8::from(t.from_nominal)));
        assert!((nominal - 0.2).abs() < 0.01, "nominal share {nominal}");

        // One weight recomputed by hand from the densities: p0 / (0.2 p0 + 0.8 pφ).
        let t = &tasks[0];
        let p0 = (ln_density(t.z[0], 0.3, 2.0) + ln_density(t.z[1], 0.5, 2.0)).exp();
        let p_phi = (ln_density(t.z[0], 0.8, 2.0) + ln_density(t.z[1], 0.2, 2.0)).exp();
        let expected = p0 / (0.2 * p0 + 0.8 * p_phi);
        assert!((t.importance_weight - expected).abs() < 1e-12 * expected);
    }

    #[test]
    fn extreme_phi_draws_stay_finite_and_bounded() {
        // Shape parameters from κ·φ_min = 0.002 (draws underflow to 0 and are clipped) up to 196.
        for concentration in [0.1, 2.0, 200.0] {
            let config = TshrConfig {
                concentration,
                ..TshrConfig::with_dims(3)
            };
            let mut tshr = with_phi(&sampler(config, 3), &[0.02, 0.98, 0.02]);
            for _ in 0..5_000 {
                let task = tshr.draw_task();
                assert!(
                    task.z.iter().all(|z| (Z_CLIP..=1.0 - Z_CLIP).contains(z)),
                    "kappa {concentration}: {task:?}"
                );
                // At κ = 200 the nominal Beta(100, 100) makes some weights underflow to 0; the
                // log weight stays finite and ≤ ln 5.
                assert!(
                    task.ln_importance_weight.is_finite()
                        && task.ln_importance_weight <= 5f64.ln() + 1e-12
                        && task.importance_weight >= 0.0,
                    "kappa {concentration}: {task:?}"
                );
            }
        }
    }

    #[test]
    fn weights_are_fixed_at_draw_time_and_late_scores_count_in_the_next_round() {
        let mut config = TshrConfig::with_dims(2);
        config.batch_size = 8;
        let mut tshr = sampler(config, 21);
        let mut noise = ChaCha8Rng::seed_from_u64(4);
        // Three rounds to move φ away from φ0, so weights differ from 1.
        for _ in 0..3 {
            for _ in 0..8 {
                let task = tshr.draw_task();
                let score = task.z[0] + 0.1 * noise.random::<f64>();
                tshr.report(task.id, score).expect("ok");
            }
        }
        let phi_before = tshr.phi().to_vec();
        assert_ne!(phi_before, vec![0.5; 2]);
        let early: Vec<Task> = (0..3).map(|_| tshr.draw_task()).collect();
        for _ in 0..8 {
            let task = tshr.draw_task();
            tshr.report(task.id, task.z[0]).expect("ok");
        }
        assert_ne!(tshr.phi(), phi_before.as_slice(), "a refit happened");
        for task in &early {
            let kept = tshr.outstanding_task(task.id).expect("still outstanding");
            assert_eq!(kept, *task, "weight and round unchanged after the refit");
            assert_eq!(kept.round, 3);
        }
        for task in &early {
            tshr.report(task.id, 0.0).expect("late score accepted");
        }
        assert_eq!(tshr.stats().scores_in_round, 3);
        assert_eq!(tshr.round(), 4);
    }

    fn moved_sampler(seed: u64) -> (TshrSampler, ChaCha8Rng) {
        let mut tshr = sampler(TshrConfig::with_dims(4), seed);
        let mut noise = ChaCha8Rng::seed_from_u64(seed + 100);
        for _ in 0..3 {
            let tasks: Vec<Task> = (0..64).map(|_| tshr.draw_task()).collect();
            for task in &tasks {
                tshr.report(task.id, synthetic_score(&task.z, &mut noise))
                    .expect("ok");
            }
        }
        (tshr, noise)
    }

    #[test]
    fn report_order_does_not_change_the_refit() {
        let (mut forward, mut noise) = moved_sampler(8);
        let mut backward = forward.clone();
        let phi_before = forward.phi().to_vec();
        let tasks: Vec<Task> = (0..64).map(|_| forward.draw_task()).collect();
        assert_eq!(
            tasks,
            (0..64).map(|_| backward.draw_task()).collect::<Vec<_>>()
        );
        let scores: Vec<f64> = tasks
            .iter()
            .map(|t| synthetic_score(&t.z, &mut noise))
            .collect();
        let mut last_forward = None;
        for (task, &score) in tasks.iter().zip(&scores) {
            last_forward = Some(forward.report(task.id, score).expect("ok"));
        }
        let mut last_backward = None;
        for (task, &score) in tasks.iter().zip(&scores).rev() {
            last_backward = Some(backward.report(task.id, score).expect("ok"));
        }
        assert!(matches!(
            last_forward,
            Some(ReportOutcome::RoundCompleted(_))
        ));
        assert_eq!(last_forward, last_backward);
        let bits = |s: &TshrSampler| s.phi().iter().map(|p| p.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&forward), bits(&backward));
        assert_ne!(forward.phi(), phi_before.as_slice());
        assert_eq!(forward.state(), backward.state());
    }

    #[test]
    fn errors_change_nothing() {
        let mut config = TshrConfig::with_dims(2);
        config.batch_size = 4;
        let mut tshr = sampler(config, 9);
        let a = tshr.draw_task();
        let b = tshr.draw_task();
        let c = tshr.draw_task();
        tshr.report(a.id, 1.0).expect("ok");
        tshr.forget(c.id).expect("ok");
        let before = tshr.state();

        assert_eq!(
            tshr.report(TaskId(99), 0.0),
            Err(TshrError::UnknownTask {
                id: TaskId(99),
                next_task_id: 3
            })
        );
        assert_eq!(
            tshr.report(a.id, 2.0),
            Err(TshrError::DuplicateReport {
                id: a.id,
                previous_score: 1.0
            })
        );
        assert_eq!(
            tshr.report(c.id, 2.0),
            Err(TshrError::NotOutstanding { id: c.id })
        );
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(matches!(
                tshr.report(b.id, bad),
                Err(TshrError::NonFiniteScore { id, .. }) if id == b.id
            ));
        }
        assert_eq!(
            tshr.forget(c.id),
            Err(TshrError::NotOutstanding { id: c.id })
        );
        assert_eq!(
            tshr.forget(a.id),
            Err(TshrError::DuplicateReport {
                id: a.id,
                previous_score: 1.0
            })
        );
        assert!(matches!(
            tshr.forget(TaskId(3)),
            Err(TshrError::UnknownTask { .. })
        ));
        assert_eq!(tshr.state(), before, "failed calls left the state alone");

        // A task from an earlier round is not outstanding either.
        let mut round_sampler = sampler(
            TshrConfig {
                batch_size: 1,
                ..TshrConfig::with_dims(1)
            },
            1,
        );
        let old = round_sampler.draw_task();
        round_sampler.report(old.id, 0.5).expect("ok");
        assert_eq!(
            round_sampler.report(old.id, 0.5),
            Err(TshrError::NotOutstanding { id: old.id })
        );
        // The messages name the task and the value.
        let message = TshrError::NonFiniteScore {
            id: TaskId(7),
            score: f64::NAN,
        }
        .to_string();
        assert_eq!(message, "score NaN reported for task 7 is not finite");
    }

    #[test]
    fn uniform_mode_keeps_phi0_and_unit_weights_but_counts_rounds() {
        let mut config = TshrConfig::with_dims(2);
        config.mode = TshrMode::Uniform;
        config.batch_size = 16;
        config.phi0 = Some(vec![0.3, 0.6]);
        let mut tshr = sampler(config, 13);
        let mut summaries = Vec::new();
        for _ in 0..48 {
            let task = tshr.draw_task();
            assert_eq!((task.importance_weight, task.from_nominal), (1.0, true));
            if let ReportOutcome::RoundCompleted(s) = tshr.report(task.id, task.z[0]).expect("ok") {
                summaries.push(s);
            }
        }
        assert_eq!(summaries.len(), 3);
        for (i, s) in summaries.iter().enumerate() {
            assert_eq!(
                (s.round, s.refit, s.n_elites >= 1),
                (i as u64 + 1, false, true)
            );
            assert_eq!(s.phi, vec![0.3, 0.6]);
            assert_eq!(s.effective_sample_size, 16.0);
        }
        assert_eq!(tshr.phi(), &[0.3, 0.6]);
        // Draws follow φ0: the mean of z1 under Beta(0.6, 1.4) is 0.3 (sd of a 4000-draw mean
        // ≈ 0.0042; tolerance 0.02).
        let mean: f64 = (0..4000).map(|_| tshr.draw_task().z[0]).sum::<f64>() / 4000.0;
        assert!((mean - 0.3).abs() < 0.02, "{mean}");
    }

    #[test]
    fn restored_sampler_continues_bit_identically() {
        let (mut original, mut noise) = moved_sampler(17);
        // Sequence A: draw 150, report 100 of them out of order (crossing a refit), forget 5.
        let drawn: Vec<Task> = (0..150).map(|_| original.draw_task()).collect();
        let mut order: Vec<usize> = (0..150).collect();
        order.sort_by_key(|i| (i * 37) % 150);
        for &i in order.iter().take(100) {
            original
                .report(drawn[i].id, synthetic_score(&drawn[i].z, &mut noise))
                .expect("ok");
        }
        for &i in order.iter().skip(100).take(5) {
            original.forget(drawn[i].id).expect("ok");
        }
        assert!(original.stats().scores_in_round > 0 && original.stats().outstanding == 45);

        let json = serde_json::to_string(&original.state()).expect("serialises");
        let state: TshrState = serde_json::from_str(&json).expect("deserialises");
        assert_eq!(state, original.state());
        let mut restored = TshrSampler::from_state(state).expect("restores");

        // Sequence B, applied to both: draw 100 more, report everything outstanding in reverse.
        let mut noise_restored = noise.clone();
        for _ in 0..100 {
            let a = original.draw_task();
            let b = restored.draw_task();
            assert_eq!(a.id, b.id);
            assert_eq!(a.importance_weight.to_bits(), b.importance_weight.to_bits());
            let bits = |t: &Task| t.z.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b));
        }
        for task in original.outstanding_tasks().iter().rev() {
            let a = original.report(task.id, synthetic_score(&task.z, &mut noise));
            let b = restored.report(task.id, synthetic_score(&task.z, &mut noise_restored));
            assert_eq!(a, b);
        }
        assert!(original.round() >= 6, "sequence B crossed refits");
        let phi_bits = |s: &TshrSampler| s.phi().iter().map(|p| p.to_bits()).collect::<Vec<_>>();
        assert_eq!(phi_bits(&original), phi_bits(&restored));
        assert_eq!(original.state(), restored.state());
        assert_eq!(original.draw_task(), restored.draw_task());
    }

    #[test]
    fn inconsistent_states_are_rejected() {
        let (tshr, _) = moved_sampler(2);
        let mut tshr = tshr;
        let task = tshr.draw_task();
        let good = tshr.state();
        let mut cases: Vec<(TshrState, &str)> = Vec::new();
        let mut s = good.clone();
        s.phi.pop();
        cases.push((s, "phi"));
        let mut s = good.clone();
        s.phi0 = vec![0.4; 4];
        cases.push((s, "phi0"));
        let mut s = good.clone();
        s.outstanding.push(s.outstanding[0].clone());
        cases.push((s, "twice"));
        let mut s = good.clone();
        s.next_task_id = task.id.0;
        cases.push((s, "next_task_id"));
        let mut s = good.clone();
        s.outstanding[0].z[0] = 0.0;
        cases.push((s, "task record"));
        let mut s = good.clone();
        s.config.smoothing = 1.0;
        cases.push((s, "smoothing"));
        for (state, needle) in cases {
            let err = TshrSampler::from_state(state).expect_err(needle);
            assert!(err.to_string().contains(needle), "{needle}: {err}");
        }
        TshrSampler::from_state(good).expect("the unmodified state restores");
    }
}
