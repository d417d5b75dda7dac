//! A rollout worker's metric families.

use prometheus::{IntCounter, IntCounterVec, IntGauge, Opts, Registry};

use crate::{MetricsError, TRANSPORTS, register};

/// A rollout worker's metrics.
#[derive(Debug, Clone)]
pub struct WorkerMetrics {
    /// The registry every metric below is registered in.
    pub registry: Registry,
    /// Vessel-steps simulated in finished meta-rollouts.
    pub vessel_steps: IntCounter,
    /// Meta-rollouts delivered to the learner, by transport.
    pub meta_rollouts_pushed: IntCounterVec,
    /// Meta-rollouts the learner did not take (refused or undeliverable).
    pub push_failures: IntCounter,
    /// The policy version the worker acts with.
    pub policy_version: IntGauge,
}

impl WorkerMetrics {
    /// Every metric name this role registers.
    pub const NAMES: &'static [&'static str] = &[
        "sacmrl_worker_vessel_steps_total",
        "sacmrl_worker_meta_rollouts_pushed_total",
        "sacmrl_worker_push_failures_total",
        "sacmrl_worker_policy_version",
    ];

    /// Registers a worker's metrics.
    pub fn new() -> Result<Self, MetricsError> {
        let r = Registry::new();
        let m = Self {
            vessel_steps: register(
                &r,
                "sacmrl_worker_vessel_steps_total",
                IntCounter::new(
                    "sacmrl_worker_vessel_steps_total",
                    "Vessel-steps simulated in finished meta-rollouts.",
                ),
            )?,
            meta_rollouts_pushed: register(
                &r,
                "sacmrl_worker_meta_rollouts_pushed_total",
                IntCounterVec::new(
                    Opts::new(
                        "sacmrl_worker_meta_rollouts_pushed_total",
                        "Meta-rollouts delivered to the learner, by transport.",
                    ),
                    &["transport"],
                ),
            )?,
            push_failures: register(
                &r,
                "sacmrl_worker_push_failures_total",
                IntCounter::new(
                    "sacmrl_worker_push_failures_total",
                    "Meta-rollouts the learner did not take (refused or undeliverable).",
                ),
            )?,
            policy_version: register(
                &r,
                "sacmrl_worker_policy_version",
                IntGauge::new(
                    "sacmrl_worker_policy_version",
                    "The policy version the worker acts with.",
                ),
            )?,
            registry: r,
        };
        for t in TRANSPORTS {
            m.meta_rollouts_pushed.with_label_values(&[t]);
        }
        Ok(m)
    }

    /// Counts a meta-rollout delivered over `transport` (`shm` or `grpc`).
    pub fn pushed(&self, transport: &str) {
        self.meta_rollouts_pushed
            .with_label_values(&[transport])
            .inc();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_the_registry() {
        let m = WorkerMetrics::new().unwrap();
        m.pushed("shm");
        m.push_failures.inc();
        let text = crate::encode(&m.registry).unwrap();
        assert!(text.contains("sacmrl_worker_meta_rollouts_pushed_total{transport=\"shm\"} 1"));
        assert!(text.contains("sacmrl_worker_push_failures_total 1"));
        crate::assert_registers_exactly(&m.registry, WorkerMetrics::NAMES);
    }
}
