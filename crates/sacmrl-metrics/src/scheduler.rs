//! The scheduler's metric families.

use prometheus::{GaugeVec, IntCounter, IntGauge, Opts, Registry};

use crate::{MetricsError, raise_to, register};

/// The scheduler's metrics. Every value is a copy of the scheduler's own counters, taken at
/// scrape time by [`SchedulerMetrics::set`].
#[derive(Debug, Clone)]
pub struct SchedulerMetrics {
    /// The registry every metric below is registered in.
    pub registry: Registry,
    /// Leases issued (first issues and re-issues).
    pub leases_issued: IntCounter,
    /// Leases that passed their deadline and were re-issued.
    pub leases_expired: IntCounter,
    /// Leases completed by a report.
    pub leases_completed: IntCounter,
    /// Leases given back by a worker (re-issued at once).
    pub leases_abandoned: IntCounter,
    /// Leases outstanding now.
    pub leases_outstanding: IntGauge,
    /// The CEM round of the task distribution.
    pub cem_round: IntGauge,
    /// The distribution parameters φ by free dimension and parameter.
    pub cem_phi: GaugeVec,
}

/// A snapshot of the scheduler's counters, as [`SchedulerMetrics::set`] takes it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SchedulerCounts {
    /// Leases issued so far.
    pub issued: u64,
    /// Leases expired so far.
    pub expired: u64,
    /// Leases completed so far.
    pub completed: u64,
    /// Leases abandoned so far.
    pub abandoned: u64,
    /// Leases outstanding now.
    pub outstanding: u64,
    /// The CEM round.
    pub round: u64,
    /// The free dimensions' names, in φ's order.
    pub free_dims: Vec<String>,
    /// φ: `phi.len() / free_dims.len()` values per free dimension.
    pub phi: Vec<f64>,
}

impl SchedulerMetrics {
    /// Every metric name this role registers.
    pub const NAMES: &'static [&'static str] = &[
        "sacmrl_scheduler_leases_issued_total",
        "sacmrl_scheduler_leases_expired_total",
        "sacmrl_scheduler_leases_completed_total",
        "sacmrl_scheduler_leases_abandoned_total",
        "sacmrl_scheduler_leases_outstanding",
        "sacmrl_cem_round",
        "sacmrl_cem_phi",
    ];

    /// Registers the scheduler's metrics.
    pub fn new() -> Result<Self, MetricsError> {
        let r = Registry::new();
        let counter = |name: &str, help: &str| register(&r, name, IntCounter::new(name, help));
        let gauge = |name: &str, help: &str| register(&r, name, IntGauge::new(name, help));
        Ok(Self {
            leases_issued: counter(
                "sacmrl_scheduler_leases_issued_total",
                "Task leases issued (first issues and re-issues).",
            )?,
            leases_expired: counter(
                "sacmrl_scheduler_leases_expired_total",
                "Task leases that passed their deadline and were re-issued.",
            )?,
            leases_completed: counter(
                "sacmrl_scheduler_leases_completed_total",
                "Task leases completed by a report.",
            )?,
            leases_abandoned: counter(
                "sacmrl_scheduler_leases_abandoned_total",
                "Task leases given back by a stopping worker.",
            )?,
            leases_outstanding: gauge(
                "sacmrl_scheduler_leases_outstanding",
                "Task leases outstanding.",
            )?,
            cem_round: gauge(
                "sacmrl_cem_round",
                "The CEM round of the task distribution.",
            )?,
            cem_phi: register(
                &r,
                "sacmrl_cem_phi",
                GaugeVec::new(
                    Opts::new(
                        "sacmrl_cem_phi",
                        "Task distribution parameters: the Beta mean phi of each free z \
                         dimension (param=\"mean\"), or the index of each value.",
                    ),
                    &["dim", "param"],
                ),
            )?,
            registry: r,
        })
    }

    /// Copies the scheduler's counters in (counters only move up).
    pub fn set(&self, c: &SchedulerCounts) {
        raise_to(&self.leases_issued, c.issued);
        raise_to(&self.leases_expired, c.expired);
        raise_to(&self.leases_completed, c.completed);
        raise_to(&self.leases_abandoned, c.abandoned);
        self.leases_outstanding.set(c.outstanding as i64);
        self.cem_round.set(c.round as i64);
        if c.free_dims.is_empty() {
            return;
        }
        let per_dim = c.phi.len() / c.free_dims.len();
        for (d, name) in c.free_dims.iter().enumerate() {
            for k in 0..per_dim {
                let param = if per_dim == 1 {
                    "mean".to_string()
                } else {
                    k.to_string()
                };
                if let Some(v) = c.phi.get(d * per_dim + k) {
                    self.cem_phi.with_label_values(&[name, &param]).set(*v);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_reach_the_text_format_with_phi_per_dimension() {
        let m = SchedulerMetrics::new().unwrap();
        let mut c = SchedulerCounts {
            issued: 10,
            expired: 1,
            completed: 7,
            abandoned: 2,
            outstanding: 3,
            round: 4,
            free_dims: vec!["speed".into(), "heading".into()],
            phi: vec![0.25, 0.75],
        };
        m.set(&c);
        c.issued = 12;
        m.set(&c);
        let text = crate::encode(&m.registry).unwrap();
        for line in [
            "sacmrl_scheduler_leases_issued_total 12",
            "sacmrl_scheduler_leases_expired_total 1",
            "sacmrl_scheduler_leases_completed_total 7",
            "sacmrl_scheduler_leases_abandoned_total 2",
            "sacmrl_scheduler_leases_outstanding 3",
            "sacmrl_cem_round 4",
            "sacmrl_cem_phi{dim=\"speed\",param=\"mean\"} 0.25",
            "sacmrl_cem_phi{dim=\"heading\",param=\"mean\"} 0.75",
        ] {
            assert!(text.contains(line), "missing `{line}` in\n{text}");
        }
        crate::assert_registers_exactly(&m.registry, SchedulerMetrics::NAMES);
    }
}
