//! The training distribution over every family of encounter (`mixed`): open water (Water Area
//! A, 1–3 targets and islands), the high-risk narrows and long-range approaches (closest
//! approach 15–30 min after the start), with policy and scripted targets mixed.
//!
//! z is the concatenation of
//! - `family`: which generator builds the task (a third of [0, 1] each: `water-area-a`,
//!   `long-range`, `high-risk`), so the task sampler (TSHR) can move weight between families.
//!   TSHR's mean-parameterised Beta densities are monotone (or uniform), so they can move weight
//!   toward either end of a dimension but not into its middle: the narrows, the hardest
//!   family, lie at the high end, open water at the low one;
//! - `policy_share`: how many of the other vessels are `policy` vessels. In open water and on
//!   long-range approaches each target is a policy vessel with this chance (a seeded draw per
//!   target); in the narrows 1 + round(2·share) of the three vessels are. The rest are scripted
//!   (`goal-seeking` by default, `vo` with [`Mixed::with_scripted_controller`]; in open water a
//!   scripted target keeps its course with a 75% chance, as in `water-area-a`). So the policy
//!   learns both to coordinate with its peers (the communication and its gate get gradients)
//!   and to handle ships that do not;
//! - `wa_*`: the nine dimensions of `water-area-a`, used by both open-water families;
//! - `hr_*`: the six dimensions of `high-risk`;
//! - `lr_tcpa_s`: the long-range family's time to closest approach (it replaces `wa_tcpa_s`).
//!
//! The dimensions of the families a task does not belong to have no effect on it. A scenario is
//! the chosen generator's scenario for the same seed, exactly; its name keeps the family's
//! (`water-area-a-s…`, `high-risk-s…`, `long-range-s…`).

use std::sync::OnceLock;

use super::{HighRisk, ScenarioGenerator, WaterAreaA, ZDim, check_z, count_from_z};
use crate::config::EnvConfig;
use crate::error::{Result, SimError};
use crate::scenario::{Controller, Scenario};

/// The families, in the order of the `family` dimension.
pub const FAMILIES: [&str; 3] = ["water-area-a", "long-range", "high-risk"];

const FAMILY: usize = 0;
const POLICY_SHARE: usize = 1;
const WA_START: usize = 2;
const WA_DIMS: usize = 9;
const HR_START: usize = WA_START + WA_DIMS;
const HR_DIMS: usize = 6;
const LR_TCPA: usize = HR_START + HR_DIMS;
/// Index of `tcpa_s` among the dimensions of `water-area-a`.
const WA_TCPA: usize = 2;

/// The `mixed` generator.
#[derive(Debug, Clone)]
pub struct Mixed {
    scripted: Controller,
}

impl Default for Mixed {
    fn default() -> Self {
        Self::new()
    }
}

impl Mixed {
    /// Scripted vessels are `goal-seeking` (in open water, the quarter of targets that steer).
    pub fn new() -> Self {
        Self {
            scripted: Controller::GoalSeeking,
        }
    }

    /// The controller of the scripted vessels that steer: `goal-seeking` or `vo`.
    pub fn with_scripted_controller(controller: Controller) -> Result<Self> {
        match controller {
            Controller::GoalSeeking | Controller::Vo => Ok(Self {
                scripted: controller,
            }),
            other => Err(SimError::InvalidConfig {
                field: "mixed scripted controller".into(),
                value: other.name().into(),
                message: "must be goal-seeking or vo".into(),
            }),
        }
    }

    fn family_index(z: &[f64]) -> usize {
        count_from_z(&all_dims()[FAMILY], z[FAMILY], 0, FAMILIES.len() - 1)
    }
}

/// A dimension of a family generator under a prefixed name (made once, kept for the process).
fn prefixed(prefix: &str, family: &str, d: &ZDim) -> ZDim {
    ZDim {
        name: Box::leak(format!("{prefix}{}", d.name).into_boxed_str()),
        description: Box::leak(format!("{family}: {}", d.description).into_boxed_str()),
        low: d.low,
        high: d.high,
        unit: d.unit,
    }
}

fn all_dims() -> &'static [ZDim] {
    static DIMS: OnceLock<Vec<ZDim>> = OnceLock::new();
    DIMS.get_or_init(|| {
        let mut dims = vec![
            ZDim {
                name: "family",
                description: "which generator builds the task: water-area-a, long-range or \
                              high-risk (rounded; a third of [0, 1] each)",
                low: -0.5,
                high: 2.5,
                unit: "family",
            },
            ZDim {
                name: "policy_share",
                description: "share of the other vessels that are policy vessels: each open-water \
                              target with this chance; 1 + round(2·share) of the three vessels \
                              in the narrows",
                low: 0.0,
                high: 1.0,
                unit: "fraction",
            },
        ];
        let wa = WaterAreaA::new();
        dims.extend(wa.dims().iter().map(|d| prefixed("wa_", "water-area-a", d)));
        let hr = HighRisk::new();
        dims.extend(hr.dims().iter().map(|d| prefixed("hr_", "high-risk", d)));
        let lr = WaterAreaA::long_range();
        dims.push(prefixed("lr_", "long-range", &lr.dims()[WA_TCPA]));
        debug_assert_eq!(wa.dims().len(), WA_DIMS);
        debug_assert_eq!(hr.dims().len(), HR_DIMS);
        dims
    })
}

impl ScenarioGenerator for Mixed {
    fn name(&self) -> &'static str {
        "mixed"
    }

    fn dims(&self) -> &[ZDim] {
        all_dims()
    }

    fn max_vessels(&self) -> usize {
        4
    }

    fn families(&self) -> Vec<&'static str> {
        FAMILIES.to_vec()
    }

    fn family(&self, z: &[f64]) -> &'static str {
        z.get(FAMILY)
            .map_or(FAMILIES[0], |_| FAMILIES[Self::family_index(z)])
    }

    fn generate(&self, z: &[f64], seed: u64, env: &EnvConfig) -> Result<Scenario> {
        check_z(self, z)?;
        let share = z[POLICY_SHARE];
        let wa_z = &z[WA_START..WA_START + WA_DIMS];
        match FAMILIES[Self::family_index(z)] {
            "water-area-a" => WaterAreaA::new()
                .steered_by(self.scripted)?
                .with_policy_target_share(share)?
                .generate(wa_z, seed, env),
            "long-range" => {
                let mut lr_z = wa_z.to_vec();
                lr_z[WA_TCPA] = z[LR_TCPA];
                WaterAreaA::long_range()
                    .steered_by(self.scripted)?
                    .with_policy_target_share(share)?
                    .generate(&lr_z, seed, env)
            }
            _ => {
                let policy_vessels = 1 + (2.0 * share).round() as usize;
                HighRisk::with_policy_vessels(policy_vessels)?
                    .with_scripted_controller(self.scripted)?
                    .generate(&z[HR_START..HR_START + HR_DIMS], seed, env)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn z_for(family: &str, share: f64) -> Vec<f64> {
        let k = FAMILIES.iter().position(|f| *f == family).unwrap();
        let mut z = vec![0.5; all_dims().len()];
        z[FAMILY] = (k as f64 + 0.5) / 3.0;
        z[POLICY_SHARE] = share;
        z
    }

    fn policy_count(s: &Scenario) -> usize {
        s.vessels
            .iter()
            .filter(|v| v.controller == Controller::Policy)
            .count()
    }

    #[test]
    fn dimensions_are_the_families_dimensions_under_prefixed_names() {
        let g = Mixed::new();
        let names: Vec<&str> = g.dims().iter().map(|d| d.name).collect();
        assert_eq!(names.len(), 2 + 9 + 6 + 1);
        assert_eq!(&names[..3], &["family", "policy_share", "wa_vessels"]);
        assert!(names.contains(&"hr_passage_width_m"));
        assert_eq!(*names.last().unwrap(), "lr_tcpa_s");
        assert_eq!(g.dims()[LR_TCPA].low, 900.0);
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "duplicate dimension names");
    }

    #[test]
    fn each_family_gives_that_generators_scenario_for_the_same_seed() {
        let env = EnvConfig::default();
        let g = Mixed::new();
        for seed in [3u64, 17, 40] {
            let z = z_for("water-area-a", 0.0);
            let a = WaterAreaA::new()
                .generate(&z[WA_START..WA_START + WA_DIMS], seed, &env)
                .unwrap();
            assert_eq!(g.generate(&z, seed, &env).unwrap(), a);
            assert_eq!(g.family(&z), "water-area-a");

            let z = z_for("high-risk", 1.0);
            let hr = HighRisk::new()
                .generate(&z[HR_START..HR_START + HR_DIMS], seed, &env)
                .unwrap();
            assert_eq!(g.generate(&z, seed, &env).unwrap(), hr);
            assert_eq!(g.family(&z), "high-risk");

            let z = z_for("long-range", 0.0);
            let s = g.generate(&z, seed, &env).unwrap();
            assert!(s.name.starts_with("long-range-s"), "{}", s.name);
            assert_eq!(g.family(&z), "long-range");
            s.validate(&env).unwrap();
        }
    }

    #[test]
    fn the_policy_share_sets_how_many_vessels_are_policy_vessels() {
        let env = EnvConfig::default();
        let g = Mixed::new();
        for (share, expected) in [(0.0, 1), (0.5, 2), (1.0, 3)] {
            let s = g.generate(&z_for("high-risk", share), 5, &env).unwrap();
            assert_eq!(policy_count(&s), expected, "high-risk, share {share}");
        }
        // Open water with four vessels: no target is a policy vessel at share 0, all at 1,
        // and the layout does not depend on the share.
        let mut z = z_for("water-area-a", 0.0);
        z[WA_START] = 1.0;
        let none = g.generate(&z, 9, &env).unwrap();
        z[POLICY_SHARE] = 1.0;
        let all = g.generate(&z, 9, &env).unwrap();
        assert_eq!(policy_count(&none), 1);
        assert_eq!(policy_count(&all), all.vessels.len());
        assert!(all.vessels.len() > 2);
        for (a, b) in none.vessels.iter().zip(&all.vessels) {
            assert_eq!((a.x_m, a.y_m, a.heading_deg), (b.x_m, b.y_m, b.heading_deg));
        }
    }

    #[test]
    fn long_range_targets_start_outside_the_sensor_range_and_have_time_to_arrive() {
        let env = EnvConfig::default();
        let g = Mixed::new();
        let mut z = z_for("long-range", 0.0);
        z[LR_TCPA] = 1.0;
        z[WA_START] = 0.0; // one target
        z[WA_START + 1] = 0.0; // head-on
        for seed in 0..10u64 {
            let s = g.generate(&z, seed, &env).unwrap();
            let (os, ts) = (&s.vessels[0], &s.vessels[1]);
            let d = (os.x_m - ts.x_m).hypot(os.y_m - ts.y_m);
            assert!(d > env.observation.sensor_range_m, "seed {seed}: {d} m");
            let limit_s = s
                .max_duration_s
                .unwrap_or(f64::from(env.max_steps) * env.time_step_s);
            assert!(limit_s >= 1800.0 * 0.95 / 0.8, "seed {seed}: {limit_s} s");
        }
    }
}
