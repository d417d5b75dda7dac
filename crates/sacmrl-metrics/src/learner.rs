//! The learner's metric families.

use prometheus::{
    Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
};

use crate::{MetricsError, register};

/// Episode outcomes (label `outcome` of `sacmrl_episodes_total`), one per `sacmrl_sim::Outcome`.
pub const OUTCOMES: [&str; 5] = [
    "goal",
    "vessel_collision",
    "obstacle_collision",
    "timeout",
    "out_of_area",
];
/// Trajectory transports (label `transport`).
pub const TRANSPORTS: [&str; 2] = ["shm", "grpc"];
/// Loss kinds (label `loss` of `sacmrl_loss`).
pub const LOSS_KINDS: [&str; 5] = ["policy", "value", "entropy", "sgmra", "gate"];
/// Reasons the learner rejects an input for (label `reason` of `sacmrl_rejected_total`): the
/// admission gate's and `sacmrl_proto::WireError::reason`'s. Others are counted as `other`.
pub const REJECT_REASONS: [&str; 20] = [
    "missing",
    "shape",
    "inconsistent",
    "decode",
    "non_finite",
    "dtype",
    "too_large",
    "out_of_range",
    "scenario",
    "future_policy_version",
    "stale_policy_version",
    "scheduler_unavailable",
    "unknown_task",
    "not_lease_owner",
    "lease_mismatch",
    "duplicate_task",
    "identity",
    "busy",
    "timeout",
    "other",
];

/// The learner's metrics (one registry per process).
#[derive(Debug, Clone)]
pub struct LearnerMetrics {
    /// The registry every metric below is registered in.
    pub registry: Registry,
    /// Policy-vessel episodes by outcome.
    pub episodes: IntCounterVec,
    /// Whole scenario episodes (every vessel of one environment episode).
    pub scenario_episodes: IntCounter,
    /// Scenario episodes in which every policy vessel reached its goal.
    pub scenario_successes: IntCounter,
    /// Vessel-steps of admitted meta-rollouts.
    pub vessel_steps: IntCounter,
    /// Encoded bytes of admitted meta-rollouts, by transport.
    pub trajectory_bytes: IntCounterVec,
    /// Trajectory chunks of admitted meta-rollouts, by transport.
    pub trajectory_chunks: IntCounterVec,
    /// Admitted meta-rollouts, by transport.
    pub meta_rollouts: IntCounterVec,
    /// Rejected inputs by reason.
    pub rejected: IntCounterVec,
    /// Learner updates done by this process.
    pub updates: IntCounter,
    /// Losses of the last update, by kind.
    pub loss: prometheus::GaugeVec,
    /// q̂_α of the task returns at the last update.
    pub return_quantile: prometheus::Gauge,
    /// CVaR_α (weighted mean of the tail returns) at the last update.
    pub return_cvar: prometheus::Gauge,
    /// Mean task return at the last update.
    pub return_mean: prometheus::Gauge,
    /// The risk level α of the last update.
    pub cvar_alpha: prometheus::Gauge,
    /// The newest published policy version.
    pub policy_version: IntGauge,
    /// Policy lag at admission: learner version − the meta-rollout's oldest behaviour version.
    pub policy_lag: Histogram,
    /// Meta-rollouts waiting in the ingest queue.
    pub ingest_queue_depth: IntGauge,
    /// Capacity of the ingest queue.
    pub ingest_queue_capacity: IntGauge,
    /// Workers heard from within the liveness window, by transport.
    pub workers_connected: IntGaugeVec,
    /// Meta-rollouts dropped by the staleness rule in the training thread.
    pub stale_dropped: IntCounter,
    /// Updates undone because their loss, gradient or weights were not finite.
    pub non_finite_updates: IntCounter,
    /// Checkpoint writes that failed (the previous checkpoint was kept).
    pub checkpoint_failures: IntCounter,
    /// Seconds spent in updates.
    pub update_seconds: prometheus::Counter,
    /// Mean policy lag of the last update's batch (versions; V-trace corrects what lags).
    pub update_policy_lag: prometheus::Gauge,
    /// Share of the last update's meta-rollouts collected (partly) by an older version.
    pub update_lagged_ratio: prometheus::Gauge,
    /// Importance weights π/μ over the last update's acting steps.
    pub importance_weight_mean: prometheus::Gauge,
    pub importance_weight_max: prometheus::Gauge,
    /// Share of the last update's acting steps whose importance weight V-trace truncated.
    pub importance_weight_truncated_ratio: prometheus::Gauge,
}

impl LearnerMetrics {
    /// Every metric name this role registers (the Prometheus names, without suffixes such as
    /// `_bucket` that the histogram adds).
    pub const NAMES: &'static [&'static str] = &[
        "sacmrl_episodes_total",
        "sacmrl_scenario_episodes_total",
        "sacmrl_scenario_successes_total",
        "sacmrl_vessel_steps_total",
        "sacmrl_trajectory_bytes_total",
        "sacmrl_trajectory_chunks_total",
        "sacmrl_meta_rollouts_total",
        "sacmrl_rejected_total",
        "sacmrl_learner_updates_total",
        "sacmrl_loss",
        "sacmrl_return_quantile",
        "sacmrl_return_cvar",
        "sacmrl_return_mean",
        "sacmrl_cvar_alpha",
        "sacmrl_policy_version",
        "sacmrl_policy_lag",
        "sacmrl_ingest_queue_depth",
        "sacmrl_ingest_queue_capacity",
        "sacmrl_workers_connected",
        "sacmrl_stale_dropped_total",
        "sacmrl_learner_non_finite_updates_total",
        "sacmrl_checkpoint_failures_total",
        "sacmrl_learner_update_seconds_total",
        "sacmrl_update_policy_lag",
        "sacmrl_update_lagged_ratio",
        "sacmrl_importance_weight_mean",
        "sacmrl_importance_weight_max",
        "sacmrl_importance_weight_truncated_ratio",
    ];

    /// Registers the learner's metrics; the policy-lag buckets are 0, 1, …, `max_policy_lag`
    /// (at most 64 buckets: beyond that they spread geometrically up to `max_policy_lag`).
    pub fn new(max_policy_lag: u64) -> Result<Self, MetricsError> {
        let r = Registry::new();
        let counter_vec = |name: &str, help: &str, label: &str| {
            register(
                &r,
                name,
                IntCounterVec::new(Opts::new(name, help), &[label]),
            )
        };
        let counter = |name: &str, help: &str| register(&r, name, IntCounter::new(name, help));
        let gauge = |name: &str, help: &str| register(&r, name, prometheus::Gauge::new(name, help));
        let int_gauge = |name: &str, help: &str| register(&r, name, IntGauge::new(name, help));
        let m = Self {
            episodes: counter_vec(
                "sacmrl_episodes_total",
                "Policy-vessel episodes of admitted meta-rollouts by outcome.",
                "outcome",
            )?,
            scenario_episodes: counter(
                "sacmrl_scenario_episodes_total",
                "Scenario (environment) episodes of admitted meta-rollouts.",
            )?,
            scenario_successes: counter(
                "sacmrl_scenario_successes_total",
                "Scenario episodes in which every policy vessel reached its goal.",
            )?,
            vessel_steps: counter(
                "sacmrl_vessel_steps_total",
                "Vessel-steps of admitted meta-rollouts.",
            )?,
            trajectory_bytes: counter_vec(
                "sacmrl_trajectory_bytes_total",
                "Encoded bytes of admitted meta-rollouts by transport.",
                "transport",
            )?,
            trajectory_chunks: counter_vec(
                "sacmrl_trajectory_chunks_total",
                "Trajectory chunks of admitted meta-rollouts by transport.",
                "transport",
            )?,
            meta_rollouts: counter_vec(
                "sacmrl_meta_rollouts_total",
                "Admitted meta-rollouts by transport.",
                "transport",
            )?,
            rejected: counter_vec(
                "sacmrl_rejected_total",
                "Inputs the learner rejected, by reason.",
                "reason",
            )?,
            updates: counter(
                "sacmrl_learner_updates_total",
                "Learner updates done by this process.",
            )?,
            loss: register(
                &r,
                "sacmrl_loss",
                prometheus::GaugeVec::new(
                    Opts::new("sacmrl_loss", "Losses of the last update by kind."),
                    &["loss"],
                ),
            )?,
            return_quantile: gauge(
                "sacmrl_return_quantile",
                "Importance-weighted alpha-quantile of the task returns at the last update.",
            )?,
            return_cvar: gauge(
                "sacmrl_return_cvar",
                "CVaR_alpha: weighted mean of the tail task returns at the last update.",
            )?,
            return_mean: gauge("sacmrl_return_mean", "Mean task return at the last update.")?,
            cvar_alpha: gauge(
                "sacmrl_cvar_alpha",
                "The risk level alpha of the last update.",
            )?,
            policy_version: int_gauge(
                "sacmrl_policy_version",
                "The newest published policy version.",
            )?,
            policy_lag: register(
                &r,
                "sacmrl_policy_lag",
                Histogram::with_opts(
                    HistogramOpts::new(
                        "sacmrl_policy_lag",
                        "Policy versions between the learner and a meta-rollout's oldest \
                         behaviour policy at admission.",
                    )
                    .buckets(lag_buckets(max_policy_lag)),
                ),
            )?,
            ingest_queue_depth: int_gauge(
                "sacmrl_ingest_queue_depth",
                "Meta-rollouts waiting in the ingest queue.",
            )?,
            ingest_queue_capacity: int_gauge(
                "sacmrl_ingest_queue_capacity",
                "Capacity of the ingest queue.",
            )?,
            workers_connected: register(
                &r,
                "sacmrl_workers_connected",
                IntGaugeVec::new(
                    Opts::new(
                        "sacmrl_workers_connected",
                        "Workers heard from within the liveness window, by transport.",
                    ),
                    &["transport"],
                ),
            )?,
            stale_dropped: counter(
                "sacmrl_stale_dropped_total",
                "Meta-rollouts dropped by the staleness rule (max_policy_lag).",
            )?,
            non_finite_updates: counter(
                "sacmrl_learner_non_finite_updates_total",
                "Learner updates undone because their loss, gradient or weights were not finite \
                 (the last good weights were kept).",
            )?,
            checkpoint_failures: counter(
                "sacmrl_checkpoint_failures_total",
                "Checkpoint writes that failed (a full disk, ...); the previous checkpoint was \
                 kept and training went on.",
            )?,
            update_seconds: register(
                &r,
                "sacmrl_learner_update_seconds_total",
                prometheus::Counter::new(
                    "sacmrl_learner_update_seconds_total",
                    "Seconds spent in learner updates.",
                ),
            )?,
            update_policy_lag: gauge(
                "sacmrl_update_policy_lag",
                "Mean policy lag (versions) of the meta-rollouts of the last update.",
            )?,
            update_lagged_ratio: gauge(
                "sacmrl_update_lagged_ratio",
                "Share of the last update's meta-rollouts collected by an older policy version.",
            )?,
            importance_weight_mean: gauge(
                "sacmrl_importance_weight_mean",
                "Mean importance weight pi/mu over the last update's acting steps.",
            )?,
            importance_weight_max: gauge(
                "sacmrl_importance_weight_max",
                "Largest importance weight pi/mu among the last update's acting steps.",
            )?,
            importance_weight_truncated_ratio: gauge(
                "sacmrl_importance_weight_truncated_ratio",
                "Share of the last update's acting steps whose importance weight V-trace \
                 truncated at rho-bar.",
            )?,
            registry: r,
        };
        // Bounded labels: create every series up front so dashboards see zeros, not gaps.
        for o in OUTCOMES {
            m.episodes.with_label_values(&[o]);
        }
        for t in TRANSPORTS {
            m.trajectory_bytes.with_label_values(&[t]);
            m.trajectory_chunks.with_label_values(&[t]);
            m.meta_rollouts.with_label_values(&[t]);
            m.workers_connected.with_label_values(&[t]);
        }
        for k in LOSS_KINDS {
            m.loss.with_label_values(&[k]);
        }
        for r in REJECT_REASONS {
            m.rejected.with_label_values(&[r]);
        }
        Ok(m)
    }

    /// Counts a rejected input; a reason outside [`REJECT_REASONS`] counts as `other`.
    pub fn reject(&self, reason: &str) {
        let r = if REJECT_REASONS.contains(&reason) {
            reason
        } else {
            "other"
        };
        self.rejected.with_label_values(&[r]).inc();
    }

    /// Counts one admitted meta-rollout.
    pub fn admitted(&self, transport: &str, bytes: u64, chunks: u64, vessel_steps: u64) {
        let t = if TRANSPORTS.contains(&transport) {
            transport
        } else {
            "grpc"
        };
        self.meta_rollouts.with_label_values(&[t]).inc();
        self.trajectory_bytes.with_label_values(&[t]).inc_by(bytes);
        self.trajectory_chunks
            .with_label_values(&[t])
            .inc_by(chunks);
        self.vessel_steps.inc_by(vessel_steps);
    }

    /// Counts one policy-vessel episode with `outcome` (one of [`OUTCOMES`]).
    pub fn episode(&self, outcome: &str) {
        self.episodes.with_label_values(&[outcome]).inc();
    }
}

fn lag_buckets(max_lag: u64) -> Vec<f64> {
    if max_lag <= 64 {
        return (0..=max_lag).map(|l| l as f64).collect();
    }
    let mut b: Vec<f64> = (0..=16).map(|l| l as f64).collect();
    let ratio = (max_lag as f64 / 16.0).powf(1.0 / 47.0);
    let mut v = 16.0;
    while b.len() < 64 {
        v *= ratio;
        let r = v.round();
        if r > *b.last().expect("non-empty") {
            b.push(r);
        }
    }
    if *b.last().expect("non-empty") < max_lag as f64 {
        b.push(max_lag as f64);
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_is_registered_and_nothing_else() {
        let m = LearnerMetrics::new(8).unwrap();
        m.policy_lag.observe(0.0);
        crate::assert_registers_exactly(&m.registry, LearnerMetrics::NAMES);
    }

    #[test]
    fn lag_buckets_cover_zero_to_the_max_lag() {
        assert_eq!(lag_buckets(3), vec![0.0, 1.0, 2.0, 3.0]);
        let b = lag_buckets(1000);
        assert!(b.len() <= 65, "{}", b.len());
        assert_eq!(b[0], 0.0);
        assert_eq!(*b.last().unwrap(), 1000.0);
        assert!(b.windows(2).all(|w| w[0] < w[1]), "{b:?}");
    }

    #[test]
    fn admissions_and_rejections_show_in_the_text_format() {
        let m = LearnerMetrics::new(2).unwrap();
        m.admitted("shm", 100, 3, 40);
        m.admitted("grpc", 50, 1, 10);
        m.reject("unknown_task");
        m.reject("something new");
        m.episode("vessel_collision");
        m.policy_lag.observe(1.0);
        let text = crate::encode(&m.registry).unwrap();
        for line in [
            "sacmrl_trajectory_bytes_total{transport=\"shm\"} 100",
            "sacmrl_trajectory_chunks_total{transport=\"grpc\"} 1",
            "sacmrl_vessel_steps_total 50",
            "sacmrl_rejected_total{reason=\"unknown_task\"} 1",
            "sacmrl_rejected_total{reason=\"other\"} 1",
            "sacmrl_episodes_total{outcome=\"vessel_collision\"} 1",
            "sacmrl_episodes_total{outcome=\"goal\"} 0",
            "sacmrl_policy_lag_bucket{le=\"0\"} 0",
            "sacmrl_policy_lag_bucket{le=\"1\"} 1",
        ] {
            assert!(text.contains(line), "missing `{line}` in\n{text}");
        }
    }
}
