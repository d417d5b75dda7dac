//! `TshrConfig`: the sampler's hyperparameters, their defaults and their validation.

use serde::{Deserialize, Serialize};

use crate::TshrError;

/// How tasks are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TshrMode {
    /// TSHR: the cross-entropy method shifts φ towards low-score (high-risk) scenarios.
    #[default]
    Cem,
    /// The SACMRL/TS ablation: φ stays at φ0 forever, every importance weight is exactly 1.
    /// Reports are still accepted and rounds still counted, so metrics line up with `Cem`.
    Uniform,
}

/// The sampler's hyperparameters. Only `dims` has no default.
///
/// In TOML (every field but `dims` optional):
///
/// ```toml
/// mode = "cem"            # or "uniform" (SACMRL/TS)
/// dims = 6
/// batch_size = 64
/// elite_quantile = 0.2
/// smoothing = 0.5
/// nominal_share = 0.2
/// concentration = 2.0
/// phi_min = 0.02
/// phi_max = 0.98
/// phi0 = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]   # omitted: all 0.5 (uniform when concentration = 2)
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TshrConfig {
    /// `cem` (TSHR) or `uniform` (the SACMRL/TS ablation). Default `cem`.
    #[serde(default)]
    pub mode: TshrMode,

    /// Length d of every scenario vector z ∈ [0, 1]^d. Set by the scenario generator; no default.
    pub dims: usize,

    /// N: scores collected between two refits (Algorithm 1's "sampling quantity"). Default 64.
    #[serde(default = "default_batch_size")]
    pub batch_size: usize,

    /// Share of a round's importance weight that forms the elite set: elites are the tasks whose
    /// score is ≤ the importance-weighted `elite_quantile` of the round's scores. In (0, 1].
    /// Default 0.2.
    #[serde(default = "default_elite_quantile")]
    pub elite_quantile: f64,

    /// s in φ ← s·φ_old + (1−s)·φ_new. In [0, 1). Default 0.5: each round moves φ half-way to
    /// the new fit, which damps the noise of a 64-sample elite set (≈13 tasks) without making
    /// the sampler slow to follow a policy that changes between rounds.
    #[serde(default = "default_smoothing")]
    pub smoothing: f64,

    /// Probability that a draw comes from the nominal φ0 instead of the current φ. In (0, 1].
    /// Default 0.2. It keeps the whole nominal support sampled and bounds every importance
    /// weight by 1 / nominal_share.
    #[serde(default = "default_nominal_share")]
    pub nominal_share: f64,

    /// κ of the mean-parameterised Beta(κφ, κ(1−φ)), the same for every dimension; finite > 0.
    /// Default 2, where φ = 0.5 is the uniform distribution and every other φ a monotone density.
    #[serde(default = "default_concentration")]
    pub concentration: f64,

    /// Lower clip of every φ component. In (0, phi_max). Default 0.02.
    #[serde(default = "default_phi_min")]
    pub phi_min: f64,

    /// Upper clip of every φ component. In (phi_min, 1). Default 0.98.
    #[serde(default = "default_phi_max")]
    pub phi_max: f64,

    /// The nominal φ0, one entry per dimension, each in [phi_min, phi_max]. Default: all 0.5.
    /// Importance weights are relative to this distribution.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phi0: Option<Vec<f64>>,
}

fn default_batch_size() -> usize {
    64
}
fn default_elite_quantile() -> f64 {
    0.2
}
fn default_smoothing() -> f64 {
    0.5
}
fn default_nominal_share() -> f64 {
    0.2
}
fn default_concentration() -> f64 {
    2.0
}
fn default_phi_min() -> f64 {
    0.02
}
fn default_phi_max() -> f64 {
    0.98
}

impl TshrConfig {
    /// The defaults for a `dims`-dimensional scenario vector.
    pub fn with_dims(dims: usize) -> Self {
        Self {
            mode: TshrMode::default(),
            dims,
            batch_size: default_batch_size(),
            elite_quantile: default_elite_quantile(),
            smoothing: default_smoothing(),
            nominal_share: default_nominal_share(),
            concentration: default_concentration(),
            phi_min: default_phi_min(),
            phi_max: default_phi_max(),
            phi0: None,
        }
    }

    /// φ0 as used: the configured one, or all 0.5.
    pub fn resolved_phi0(&self) -> Vec<f64> {
        self.phi0.clone().unwrap_or_else(|| vec![0.5; self.dims])
    }

    /// Checks every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<(), TshrError> {
        fn bad(field: &'static str, value: impl ToString, expected: &'static str) -> TshrError {
            TshrError::InvalidConfig {
                field,
                value: value.to_string(),
                expected,
            }
        }
        if self.dims == 0 {
            return Err(bad("dims", self.dims, "must be at least 1"));
        }
        if self.batch_size == 0 {
            return Err(bad("batch_size", self.batch_size, "must be at least 1"));
        }
        if !(self.elite_quantile > 0.0 && self.elite_quantile <= 1.0) {
            return Err(bad(
                "elite_quantile",
                self.elite_quantile,
                "must be in (0, 1]",
            ));
        }
        if !(0.0..1.0).contains(&self.smoothing) {
            return Err(bad("smoothing", self.smoothing, "must be in [0, 1)"));
        }
        if !(self.nominal_share > 0.0 && self.nominal_share <= 1.0) {
            return Err(bad(
                "nominal_share",
                self.nominal_share,
                "must be in (0, 1]",
            ));
        }
        if !(self.concentration.is_finite() && self.concentration > 0.0) {
            return Err(bad(
                "concentration",
                self.concentration,
                "must be finite and > 0",
            ));
        }
        if !(self.phi_min > 0.0 && self.phi_min < 1.0) {
            return Err(bad("phi_min", self.phi_min, "must be in (0, 1)"));
        }
        if !(self.phi_max > self.phi_min && self.phi_max < 1.0) {
            return Err(bad("phi_max", self.phi_max, "must be in (phi_min, 1)"));
        }
        if let Some(phi0) = &self.phi0 {
            if phi0.len() != self.dims {
                return Err(bad(
                    "phi0",
                    format!("{phi0:?} (length {})", phi0.len()),
                    "must have one entry per dimension (length dims)",
                ));
            }
            if let Some(value) = phi0
                .iter()
                .find(|p| !(**p >= self.phi_min && **p <= self.phi_max))
            {
                return Err(bad(
                    "phi0",
                    value,
                    "every entry must be in [phi_min, phi_max]",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(err: TshrError) -> (&'static str, String) {
        match err {
            TshrError::InvalidConfig { field, value, .. } => (field, value),
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_valid_and_documented_values() {
        let config = TshrConfig::with_dims(3);
        config.validate().expect("defaults validate");
        assert_eq!(config.batch_size, 64);
        assert_eq!(config.elite_quantile, 0.2);
        assert_eq!(config.smoothing, 0.5);
        assert_eq!(config.nominal_share, 0.2);
        assert_eq!(config.concentration, 2.0);
        assert_eq!((config.phi_min, config.phi_max), (0.02, 0.98));
        assert_eq!(config.resolved_phi0(), vec![0.5; 3]);
    }

    #[test]
    fn toml_with_only_dims_gives_the_defaults() {
        let parsed: TshrConfig = toml::from_str("dims = 3").expect("parses");
        assert_eq!(parsed, TshrConfig::with_dims(3));
        let uniform: TshrConfig =
            toml::from_str("mode = \"uniform\"\ndims = 2\nphi0 = [0.3, 0.5]").expect("parses");
        assert_eq!(uniform.mode, TshrMode::Uniform);
        assert_eq!(uniform.resolved_phi0(), vec![0.3, 0.5]);
    }

    #[test]
    fn unknown_fields_are_rejected_by_name() {
        let err = toml::from_str::<TshrConfig>("dims = 3\nsmothing = 0.5").expect_err("typo");
        assert!(err.to_string().contains("smothing"), "{err}");
    }

    type Mutation = Box<dyn Fn(&mut TshrConfig)>;

    #[test]
    fn each_bad_field_is_named_with_its_value() {
        let cases: Vec<(Mutation, &str, &str)> = vec![
            (Box::new(|c| c.dims = 0), "dims", "0"),
            (Box::new(|c| c.batch_size = 0), "batch_size", "0"),
            (Box::new(|c| c.elite_quantile = 0.0), "elite_quantile", "0"),
            (
                Box::new(|c| c.elite_quantile = 1.5),
                "elite_quantile",
                "1.5",
            ),
            (Box::new(|c| c.smoothing = 1.0), "smoothing", "1"),
            (Box::new(|c| c.smoothing = -0.1), "smoothing", "-0.1"),
            (Box::new(|c| c.smoothing = f64::NAN), "smoothing", "NaN"),
            (Box::new(|c| c.nominal_share = 0.0), "nominal_share", "0"),
            (Box::new(|c| c.nominal_share = 1.2), "nominal_share", "1.2"),
            (Box::new(|c| c.concentration = 0.0), "concentration", "0"),
            (
                Box::new(|c| c.concentration = f64::INFINITY),
                "concentration",
                "inf",
            ),
            (Box::new(|c| c.phi_min = 0.0), "phi_min", "0"),
            (Box::new(|c| c.phi_max = 0.01), "phi_max", "0.01"),
            (Box::new(|c| c.phi_max = 1.0), "phi_max", "1"),
            (
                Box::new(|c| c.phi0 = Some(vec![0.5, 0.5])),
                "phi0",
                "[0.5, 0.5] (length 2)",
            ),
            (
                Box::new(|c| c.phi0 = Some(vec![0.5, 0.99, 0.5])),
                "phi0",
                "0.99",
            ),
        ];
        for (mutate, field, value) in cases {
            let mut config = TshrConfig::with_dims(3);
            mutate(&mut config);
            let err = config.validate().expect_err(field);
            let message = err.to_string();
            assert_eq!(field_of(err), (field, value.to_string()), "{message}");
            assert!(
                message.contains(field) && message.contains(value),
                "{message}"
            );
        }
        // Boundaries that are allowed.
        let mut edge = TshrConfig::with_dims(1);
        edge.smoothing = 0.0;
        edge.nominal_share = 1.0;
        edge.elite_quantile = 1.0;
        edge.phi0 = Some(vec![0.98]);
        edge.validate().expect("closed ends are allowed");
    }
}
