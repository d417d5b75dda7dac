//! Rewards: the paper's Eqs. 3–8 exactly as printed (`paper` preset) and a `shaped` preset with
//! the same ingredients made learnable. Side by side:
//!
//! | term | paper (Eq.) | shaped |
//! |---|---|---|
//! | distance to goal | R(dist) = −‖P^g − P‖ / scale every step (3, 8) | −distance_weight·d/scale (default 0) |
//! | progress | — | +progress_weight·(d_prev − d)/scale |
//! | heading | R(angle) = −\|Δψ\| (rad), only on collision steps (4, 5, 8) | −heading_weight·\|Δψ\|/π every step |
//! | vessel collision | R(boat) = −λ_collision, only with R(lane) (6, 8) | −vessel_collision_penalty |
//! | obstacle collision | R(obst) = −λ_collision (7, 8); leaving the area counts as one | −obstacle / out_of_area penalty |
//! | goal reached | — (the episode just ends) | +goal_bonus |
//! | near miss | — | −near_miss_weight·Σ max(0, 1 − sep/near_miss_distance) |
//! | land near miss | — | −land_near_miss_weight·max_k max(0, 1 − gap_k/land_near_miss_distance) (default 0) |
//! | rudder, time | — | −rudder_weight·\|δ\|/δ_max − step_penalty |
//! | rudder command change | — | −rudder_change_weight·\|δc − δc_prev\|/(2 δ_max) (default 0) |
//!
//! Eq. 8 as printed gives R(dist) alone when there is no collision and
//! R(lane) + R(boat) + R(obst) = R(dist) + R(angle) + R(boat) + R(obst) on a collision step; the
//! `paper` preset implements exactly that. Eq. 4 is printed as the signed difference
//! −(ψ_in − ψ_iv); we use its magnitude (wrapped to [0, π]) because a signed term would reward
//! pointing to one side of the goal. Eq. 3 has no unit: distances are divided by
//! `distance_scale_m`.

use crate::config::{PaperReward, RewardConfig, RewardPreset, ShapedReward};

/// What ended (or did not end) a vessel's episode on this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepEvent {
    None,
    GoalReached,
    VesselCollision,
    ObstacleCollision,
    OutOfArea,
}

impl StepEvent {
    /// A collision in the sense of `Outcome::is_collision`: with a vessel or an obstacle, or
    /// leaving the area.
    pub fn is_collision(self) -> bool {
        matches!(
            self,
            Self::VesselCollision | Self::ObstacleCollision | Self::OutOfArea
        )
    }
}

/// The quantities one step's reward depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardInputs {
    pub goal_distance_before_m: f64,
    pub goal_distance_m: f64,
    /// Heading error Δψ to the goal bearing, wrapped to (−π, π].
    pub heading_error_rad: f64,
    /// |δ| / δ_max after the step.
    pub rudder_fraction: f64,
    /// Σ over the other vessels of max(0, 1 − separation / near_miss_distance_m).
    pub near_miss_sum: f64,
    /// Σ over the other vessels of [`colregs_violation`] (0 unless `colregs_weight` > 0).
    pub colregs_sum: f64,
    /// |δc − δc_prev| / (2 δ_max): the change of the rudder command from the previous step.
    pub command_change: f64,
    /// max over the obstacles of max(0, 1 − gap / land_near_miss_distance_m), gap the distance
    /// to the obstacle's edge widened by the vessel's clearance (0 unless
    /// `land_near_miss_weight` > 0).
    pub land_near_miss: f64,
    pub event: StepEvent,
}

/// Own ship's COLREGs violation toward one vessel in one step (see `ShapedReward`): `class` is
/// own ship's role after the step, `yaw_ratio` = r / r_max (positive to starboard),
/// `crossing_ahead` whether own ship's closest approach lies ahead of the other's bow, and
/// `distance_m` the separation.
pub fn colregs_violation(
    class: crate::risk::EncounterClass,
    yaw_ratio: f64,
    crossing_ahead: bool,
    distance_m: f64,
    stand_on_m: f64,
) -> f64 {
    use crate::risk::EncounterClass;
    if class.gives_way() {
        let port_turn = (-yaw_ratio).clamp(0.0, 1.0);
        let ahead = if class == EncounterClass::CrossingGiveWay && crossing_ahead {
            1.0
        } else {
            0.0
        };
        port_turn + ahead
    } else if class.stands_on() && distance_m > stand_on_m {
        yaw_ratio.abs().min(1.0)
    } else {
        0.0
    }
}

/// One vessel's reward for one step.
pub fn step_reward(cfg: &RewardConfig, i: &RewardInputs) -> f64 {
    step_reward_scaled(cfg, 1.0 / cfg.shaped.distance_scale_m, i)
}

/// [`step_reward`] with `inv_shaped_scale = 1 / cfg.shaped.distance_scale_m` computed once by
/// the caller instead of once per vessel and step (the same value, so the same reward).
#[inline]
pub(crate) fn step_reward_scaled(
    cfg: &RewardConfig,
    inv_shaped_scale: f64,
    i: &RewardInputs,
) -> f64 {
    match cfg.preset {
        RewardPreset::Paper => paper_reward(
            &cfg.paper,
            i.goal_distance_m,
            i.heading_error_rad,
            i.event.is_collision(),
        ),
        RewardPreset::Shaped => {
            let s = &cfg.shaped;
            shaped_base(
                s,
                inv_shaped_scale,
                i.goal_distance_before_m,
                i.goal_distance_m,
                i.heading_error_rad,
                i.rudder_fraction,
                i.near_miss_sum,
            ) + shaped_addend(
                s,
                shaped_event_terms(s)[i.event as usize],
                i.colregs_sum,
                i.command_change,
                i.land_near_miss,
            )
        }
    }
}

// The formulas themselves, one copy each: `step_reward` above and the environment's batched
// reward (every vessel at once, in vector instructions) both call these, so the two agree bit
// for bit by construction.

/// The `paper` reward (Eq. 8): R(dist), plus R(angle) and −λ on a collision step.
#[inline(always)]
pub(crate) fn paper_reward(
    p: &PaperReward,
    goal_distance_m: f64,
    heading_error_rad: f64,
    collision: bool,
) -> f64 {
    let r_dist = -goal_distance_m / p.distance_scale_m;
    if collision {
        r_dist - heading_error_rad.abs() - p.lambda_collision
    } else {
        r_dist
    }
}

/// The `shaped` reward's terms of every step: progress, distance, heading, rudder, near miss
/// and the step penalty (`inv_scale = 1 / distance_scale_m`).
#[inline(always)]
pub(crate) fn shaped_base(
    s: &ShapedReward,
    inv_scale: f64,
    goal_distance_before_m: f64,
    goal_distance_m: f64,
    heading_error_rad: f64,
    rudder_fraction: f64,
    near_miss_sum: f64,
) -> f64 {
    s.progress_weight * (goal_distance_before_m - goal_distance_m) * inv_scale
        - s.distance_weight * goal_distance_m * inv_scale
        - s.heading_weight * heading_error_rad.abs() * std::f64::consts::FRAC_1_PI
        - s.rudder_weight * rudder_fraction
        - s.near_miss_weight * near_miss_sum
        - s.step_penalty
}

/// The `shaped` reward's event term per [`StepEvent`] (indexed by its discriminant).
pub(crate) fn shaped_event_terms(s: &ShapedReward) -> [f64; 5] {
    [
        0.0,
        s.goal_bonus,
        -s.vessel_collision_penalty,
        -s.obstacle_collision_penalty,
        -s.out_of_area_penalty,
    ]
}

/// The `shaped` reward's event, COLREGs, command-change and land terms as one addend to
/// [`shaped_base`] (the batch computes it while it gathers the step's events).
#[inline(always)]
pub(crate) fn shaped_addend(
    s: &ShapedReward,
    event_term: f64,
    colregs_sum: f64,
    command_change: f64,
    land_near_miss: f64,
) -> f64 {
    event_term
        - s.colregs_weight * colregs_sum
        - s.rudder_change_weight * command_change
        - s.land_near_miss_weight * land_near_miss
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inputs(event: StepEvent) -> RewardInputs {
        RewardInputs {
            goal_distance_before_m: 2030.0,
            goal_distance_m: 2000.0,
            heading_error_rad: -0.5,
            rudder_fraction: 0.4,
            near_miss_sum: 0.25,
            colregs_sum: 0.0,
            command_change: 0.0,
            land_near_miss: 0.0,
            event,
        }
    }

    fn paper() -> RewardConfig {
        RewardConfig {
            preset: RewardPreset::Paper,
            paper: PaperReward {
                lambda_collision: 100.0,
                distance_scale_m: 1000.0,
            },
            shaped: ShapedReward::default(),
        }
    }

    /// Eq. 3/8, no collision: −2000/1000 = −2.
    #[test]
    fn paper_no_collision_is_r_dist_only() {
        assert_eq!(step_reward(&paper(), &inputs(StepEvent::None)), -2.0);
        assert_eq!(step_reward(&paper(), &inputs(StepEvent::GoalReached)), -2.0);
    }

    /// Eq. 8, collision: R(dist) + R(angle) + R(boat) = −2 − 0.5 − 100 = −102.5.
    #[test]
    fn paper_collision_adds_angle_and_lambda() {
        assert_eq!(
            step_reward(&paper(), &inputs(StepEvent::VesselCollision)),
            -102.5
        );
        assert_eq!(
            step_reward(&paper(), &inputs(StepEvent::ObstacleCollision)),
            -102.5
        );
        assert_eq!(step_reward(&paper(), &inputs(StepEvent::OutOfArea)), -102.5);
    }

    #[test]
    fn colregs_violations_by_rule() {
        use crate::risk::EncounterClass as E;
        // Giving way: a port turn and, in a crossing, heading ahead of the stand-on vessel.
        assert_eq!(
            colregs_violation(E::HeadOn, -0.5, false, 3000.0, 1852.0),
            0.5
        );
        assert_eq!(
            colregs_violation(E::HeadOn, 0.8, false, 3000.0, 1852.0),
            0.0
        );
        assert_eq!(
            colregs_violation(E::CrossingGiveWay, 0.3, true, 3000.0, 1852.0),
            1.0
        );
        assert_eq!(
            colregs_violation(E::CrossingGiveWay, -2.0, true, 900.0, 1852.0),
            2.0
        );
        assert_eq!(
            colregs_violation(E::Overtaking, 0.0, true, 3000.0, 1852.0),
            0.0
        );
        // Standing on: any turn while farther than the action distance.
        assert_eq!(
            colregs_violation(E::CrossingStandOn, -0.4, false, 3000.0, 1852.0),
            0.4
        );
        assert_eq!(
            colregs_violation(E::BeingOvertaken, 0.4, false, 3000.0, 1852.0),
            0.4
        );
        assert_eq!(
            colregs_violation(E::CrossingStandOn, 0.9, false, 1000.0, 1852.0),
            0.0
        );
        assert_eq!(
            colregs_violation(E::NoEncounter, -1.0, true, 500.0, 1852.0),
            0.0
        );
        // In the reward: the weight times the sum.
        let mut cfg = RewardConfig::default();
        let mut i = inputs(StepEvent::None);
        let base = step_reward(&cfg, &i);
        cfg.shaped.colregs_weight = 0.05;
        i.colregs_sum = 2.0;
        assert!((step_reward(&cfg, &i) - (base - 0.1)).abs() < 1e-12);
    }

    /// Shaped, each term on its own with the others zeroed.
    #[test]
    fn shaped_terms_by_hand() {
        let zero = ShapedReward {
            distance_scale_m: 1000.0,
            progress_weight: 0.0,
            distance_weight: 0.0,
            heading_weight: 0.0,
            rudder_weight: 0.0,
            rudder_change_weight: 0.0,
            rudder_change_on: crate::config::RudderChangeOn::Any,
            near_miss_weight: 0.0,
            near_miss_distance_m: 500.0,
            land_near_miss_weight: 0.0,
            land_near_miss_distance_m: 200.0,
            step_penalty: 0.0,
            goal_bonus: 0.0,
            vessel_collision_penalty: 0.0,
            obstacle_collision_penalty: 0.0,
            out_of_area_penalty: 0.0,
            colregs_weight: 0.0,
            colregs_stand_on_m: 1852.0,
        };
        let cfg = |s: ShapedReward| RewardConfig {
            preset: RewardPreset::Shaped,
            paper: PaperReward::default(),
            shaped: s,
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        let i = inputs(StepEvent::None);
        // progress: 1.0 · 30/1000 = 0.03
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    progress_weight: 1.0,
                    ..zero.clone()
                }),
                &i
            ),
            0.03
        ));
        // distance: −0.5 · 2 = −1
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    distance_weight: 0.5,
                    ..zero.clone()
                }),
                &i
            ),
            -1.0
        ));
        // heading: −0.02 · 0.5/π = −0.0031831
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    heading_weight: 0.02,
                    ..zero.clone()
                }),
                &i
            ),
            -0.02 * 0.5 / std::f64::consts::PI
        ));
        // rudder: −0.005 · 0.4 = −0.002
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    rudder_weight: 0.005,
                    ..zero.clone()
                }),
                &i
            ),
            -0.002
        ));
        // rudder command change: −0.2 · 0.25 = −0.05
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    rudder_change_weight: 0.2,
                    ..zero.clone()
                }),
                &RewardInputs {
                    command_change: 0.25,
                    ..i
                }
            ),
            -0.05
        ));
        // near miss: −0.1 · 0.25 = −0.025
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    near_miss_weight: 0.1,
                    ..zero.clone()
                }),
                &i
            ),
            -0.025
        ));
        // land near miss: −0.2 · 0.75 = −0.15
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    land_near_miss_weight: 0.2,
                    ..zero.clone()
                }),
                &RewardInputs {
                    land_near_miss: 0.75,
                    ..i
                }
            ),
            -0.15
        ));
        // step penalty
        assert!(close(
            step_reward(
                &cfg(ShapedReward {
                    step_penalty: 0.01,
                    ..zero.clone()
                }),
                &i
            ),
            -0.01
        ));
        // events
        let s = ShapedReward {
            goal_bonus: 5.0,
            vessel_collision_penalty: 10.0,
            obstacle_collision_penalty: 7.0,
            out_of_area_penalty: 3.0,
            ..zero
        };
        assert!(close(
            step_reward(&cfg(s.clone()), &inputs(StepEvent::GoalReached)),
            5.0
        ));
        assert!(close(
            step_reward(&cfg(s.clone()), &inputs(StepEvent::VesselCollision)),
            -10.0
        ));
        assert!(close(
            step_reward(&cfg(s.clone()), &inputs(StepEvent::ObstacleCollision)),
            -7.0
        ));
        assert!(close(
            step_reward(&cfg(s), &inputs(StepEvent::OutOfArea)),
            -3.0
        ));
    }
}
