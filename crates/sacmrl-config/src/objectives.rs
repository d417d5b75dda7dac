//! The settings of the learner's objectives (`[learner.inner]`, `learner.outer`,
//! `learner.baseline`): the inner-loop loss's hyperparameters, the baseline of Eq. 10 and how the
//! two losses combine. The losses themselves, on tensors, are `sacmrl_learner::objectives`, whose
//! module docs say what each setting does; that module re-exports these types.

use serde::{Deserialize, Serialize};

/// A hyperparameter outside its range, named with its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{name}` = {value} is invalid, expected {expected}")]
pub struct InvalidParameter {
    pub name: &'static str,
    pub value: f64,
    pub expected: &'static str,
}

fn check_positive(name: &'static str, value: f64) -> Result<(), InvalidParameter> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidParameter {
            name,
            value,
            expected: "a finite number > 0",
        })
    }
}

fn check_non_negative(name: &'static str, value: f64) -> Result<(), InvalidParameter> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(InvalidParameter {
            name,
            value,
            expected: "a finite number ≥ 0",
        })
    }
}

/// Hyperparameters of the inner-loop actor-critic loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InnerLossConfig {
    /// PPO clip range ε of the ratio, > 0. Default 0.2 (Schulman et al. 2017).
    pub clip_epsilon: f64,
    /// Weight c_v of the value loss, ≥ 0. Default 0.5.
    pub value_coef: f64,
    /// Weight c_H of the entropy bonus, ≥ 0. Default 0.01: five rudder actions, keep exploring.
    pub entropy_coef: f64,
    /// Weight of the entropy bonus at the end of training: `entropy_coef` anneals linearly to
    /// it over the run (the share of updates done). `None` (default): constant. Annealing to a
    /// small value lets the policy end training decisive, so that its most likely action (the
    /// greedy, deployment mode) does what its samples do, instead of relying on its own noise.
    pub entropy_coef_final: Option<f64>,
    /// Clip δ of the value change from the behaviour-time value, > 0; `None` (default) = plain
    /// squared error: value clipping did not help in the large PPO ablation of Andrychowicz et
    /// al. 2021 and makes the loss depend on the value scale.
    pub value_clip: Option<f64>,
    /// Normalise advantages to zero mean and unit variance over the valid entries of the batch
    /// passed in. Default true.
    pub normalize_advantages: bool,
}

impl Default for InnerLossConfig {
    fn default() -> Self {
        Self {
            clip_epsilon: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            entropy_coef_final: None,
            value_clip: None,
            normalize_advantages: true,
        }
    }
}

impl InnerLossConfig {
    /// The entropy weight when a share `progress` ∈ [0, 1] of training is done.
    pub fn entropy_coef_at(&self, progress: f64) -> f64 {
        match self.entropy_coef_final {
            None => self.entropy_coef,
            Some(last) => {
                let p = progress.clamp(0.0, 1.0);
                self.entropy_coef + (last - self.entropy_coef) * p
            }
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        check_positive("clip_epsilon", self.clip_epsilon)?;
        check_non_negative("value_coef", self.value_coef)?;
        check_non_negative("entropy_coef", self.entropy_coef)?;
        if let Some(last) = self.entropy_coef_final {
            check_non_negative("entropy_coef_final", last)?;
        }
        if let Some(value_clip) = self.value_clip {
            check_positive("value_clip", value_clip)?;
        }
        Ok(())
    }
}

/// The baseline `b` of Eq. 10; always a constant for autograd.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// `b = q̂_α` (CVaR policy gradient, Tamar et al. 2015).
    #[default]
    Quantile,
    /// `b` = weighted mean of the tail task returns (the CVaR estimate).
    TailMean,
    /// `b = 0`.
    Zero,
    /// A fixed `b`.
    Fixed(f64),
}

/// Default `sgmra_coef` of [`OuterCombination::Sum`]; see `sacmrl_learner::objectives`.
pub const DEFAULT_SGMRA_COEF: f64 = 0.01;

fn default_sgmra_coef() -> f64 {
    DEFAULT_SGMRA_COEF
}

/// How the learner combines the inner-loop loss and SGMRA (see the module docs of
/// `sacmrl_learner::objectives` for which to pick).
/// In TOML: `kind = "sum"` (with optional `sgmra_coef`), `kind = "tail_weighted_inner"`,
/// `kind = "inner_only"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum OuterCombination {
    /// `L = L_inner + sgmra_coef · L_sgmra` (default, `sgmra_coef` 0.01, ≥ 0).
    Sum {
        #[serde(default = "default_sgmra_coef")]
        sgmra_coef: f64,
    },
    /// `L = L_inner` with per-step weights from `sacmrl_learner::objectives::tail_sample_weights`;
    /// no SGMRA term.
    TailWeightedInner,
    /// `L = L_inner`, unweighted; no SGMRA term (the `sacmrl-ts` ablation).
    InnerOnly,
}

impl Default for OuterCombination {
    fn default() -> Self {
        Self::Sum {
            sgmra_coef: DEFAULT_SGMRA_COEF,
        }
    }
}

impl OuterCombination {
    /// The TOML `kind`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Sum { .. } => "sum",
            Self::TailWeightedInner => "tail_weighted_inner",
            Self::InnerOnly => "inner_only",
        }
    }

    /// Checks the coefficient's range.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        match self {
            Self::Sum { sgmra_coef } => check_non_negative("sgmra_coef", *sgmra_coef),
            Self::TailWeightedInner | Self::InnerOnly => Ok(()),
        }
    }

    /// Whether the learner must compute the SGMRA surrogate
    /// (`sacmrl_learner::objectives::sgmra_surrogate`).
    pub fn uses_sgmra(&self) -> bool {
        matches!(self, Self::Sum { .. })
    }

    /// Whether the learner must pass tail sample weights to the inner loss
    /// (`sacmrl_learner::objectives::tail_sample_weights`).
    pub fn uses_tail_weights(&self) -> bool {
        matches!(self, Self::TailWeightedInner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inner_loss_config_parses_with_defaults_and_rejects_unknown_keys() {
        let parsed: InnerLossConfig = toml::from_str("clip_epsilon = 0.1").unwrap();
        assert_eq!(
            parsed,
            InnerLossConfig {
                clip_epsilon: 0.1,
                ..InnerLossConfig::default()
            }
        );
        let error = toml::from_str::<InnerLossConfig>("clip_epsilom = 0.1").unwrap_err();
        assert!(error.to_string().contains("clip_epsilom"), "{error}");
        InnerLossConfig::default().validate().unwrap();
    }

    #[test]
    fn inner_loss_config_names_the_bad_parameter() {
        let bad = InnerLossConfig {
            clip_epsilon: 0.0,
            ..InnerLossConfig::default()
        };
        let error = bad.validate().unwrap_err();
        assert_eq!(error.name, "clip_epsilon");
        assert_eq!(
            error.to_string(),
            "`clip_epsilon` = 0 is invalid, expected a finite number > 0"
        );
        let bad = InnerLossConfig {
            value_clip: Some(-1.0),
            ..InnerLossConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().name, "value_clip");
    }

    #[test]
    fn outer_combination_parses() {
        let sum: OuterCombination = toml::from_str("kind = \"sum\"\nsgmra_coef = 0.5").unwrap();
        assert_eq!(sum, OuterCombination::Sum { sgmra_coef: 0.5 });
        assert!(sum.uses_sgmra() && !sum.uses_tail_weights());
        assert_eq!(sum.name(), "sum");
        let default_coef: OuterCombination = toml::from_str("kind = \"sum\"").unwrap();
        assert_eq!(default_coef, OuterCombination::default());
        let tail: OuterCombination = toml::from_str("kind = \"tail_weighted_inner\"").unwrap();
        assert!(tail.uses_tail_weights() && !tail.uses_sgmra());
        let error =
            toml::from_str::<OuterCombination>("kind = \"sum\"\nsgmra_cof = 1.0").unwrap_err();
        assert!(error.to_string().contains("sgmra_cof"), "{error}");
        let negative = OuterCombination::Sum { sgmra_coef: -1.0 };
        assert_eq!(negative.validate().unwrap_err().name, "sgmra_coef");
        OuterCombination::InnerOnly.validate().unwrap();
    }

    #[test]
    fn baseline_parses() {
        let baseline: Baseline = toml::from_str::<toml::Table>("b = { fixed = 1.5 }").unwrap()["b"]
            .clone()
            .try_into()
            .unwrap();
        assert_eq!(baseline, Baseline::Fixed(1.5));
        let baseline: Baseline = toml::from_str::<toml::Table>("b = \"tail_mean\"").unwrap()["b"]
            .clone()
            .try_into()
            .unwrap();
        assert_eq!(baseline, Baseline::TailMean);
    }
}
