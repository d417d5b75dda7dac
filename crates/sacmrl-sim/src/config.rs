//! Environment configuration: time step, episode limits, collision model, observation layout,
//! reward preset and the vessel types. Parsed from TOML (`deny_unknown_fields`), validated once.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::error::{Result, SimError};
use crate::vessel::{VesselType, builtin_vessel_types};
use crate::vo::VoConfig;

/// What happens to a vessel once it is done (goal, collision, left the area).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DoneVessels {
    /// The vessel leaves the simulation: no more collisions, invisible to the others.
    Remove,
    /// The vessel stops where it is and stays a (stationary) collision hazard.
    Hold,
    /// The vessel keeps its last course and speed and still interacts.
    KeepCourse,
}

/// How vessel–vessel collisions are decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VesselCollisionModel {
    /// Collision when the centres come closer than `safety_distance_m`.
    Circle,
    /// Collision when either vessel enters the other's four-quadrant ship domain (fore 3.5L,
    /// aft 1.5L, starboard 3L + B/2, port L + B/2), scaled by `domain_scale`.
    Domain,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionConfig {
    /// Default: `circle`.
    #[serde(default = "default_vessel_model")]
    pub vessel_model: VesselCollisionModel,
    /// Circle model: separation below which two vessels collide. Default 150 m (≈1.4 L of the
    /// default coaster: hulls plus a small safety margin).
    #[serde(default = "default_safety_distance_m")]
    pub safety_distance_m: f64,
    /// Domain model: scale on the four-quadrant domain. Default 0.25 (the full domain is a
    /// comfort zone, a quarter of it is a collision for training purposes).
    #[serde(default = "default_domain_scale")]
    pub domain_scale: f64,
    /// A vessel collides with an obstacle when its centre comes closer than radius + this
    /// clearance. Default: half the vessel's length (`null`/absent) — set a number to override.
    #[serde(default)]
    pub obstacle_clearance_m: Option<f64>,
}

fn default_vessel_model() -> VesselCollisionModel {
    VesselCollisionModel::Circle
}
fn default_safety_distance_m() -> f64 {
    150.0
}
fn default_domain_scale() -> f64 {
    0.25
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            vessel_model: default_vessel_model(),
            safety_distance_m: default_safety_distance_m(),
            domain_scale: default_domain_scale(),
            obstacle_clearance_m: None,
        }
    }
}

/// Size and scaling of the observation vector (see `obs` for the feature table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationConfig {
    /// k nearest other vessels observed. Default 3.
    #[serde(default = "default_nearest_vessels")]
    pub nearest_vessels: usize,
    /// k nearest obstacles observed. Default 3.
    #[serde(default = "default_nearest_obstacles")]
    pub nearest_obstacles: usize,
    /// Vessels and obstacles farther than this are not observed. Default 4000 m.
    #[serde(default = "default_sensor_range_m")]
    pub sensor_range_m: f64,
    /// Distances are divided by this. Default 1000 m.
    #[serde(default = "default_distance_scale_m")]
    pub distance_scale_m: f64,
    /// Relative velocities are divided by this. Default 10 m/s.
    #[serde(default = "default_speed_scale_mps")]
    pub speed_scale_mps: f64,
    /// TCPA is divided by this. Default 600 s.
    #[serde(default = "default_time_scale_s")]
    pub time_scale_s: f64,
    /// Every feature is clipped to [−clip, clip]. Default 5.
    #[serde(default = "default_clip")]
    pub clip: f64,
    /// Range rays to land: this many rays at equal angles around the vessel (the first dead
    /// ahead, then clockwise), each the distance along the ray to the first obstacle edge as a
    /// share of `land_ray_range_m` (1: no land within range). A bank of many overlapping circles
    /// is seen whole this way, where the k nearest circles may all lie on one side. 0 (the
    /// default) leaves them out; at most 64.
    #[serde(default)]
    pub land_rays: usize,
    /// Length of the land rays. Default 2000 m.
    #[serde(default = "default_land_ray_range_m")]
    pub land_ray_range_m: f64,
    /// The COLREGs role of own ship towards each observed vessel, by the Rules 13–15
    /// classifier of `risk` with its default thresholds (risk of collision: DCPA ≤ 926 m, CPA
    /// within 30 min): two features per vessel entry, `gives_way` (head-on, crossing with the
    /// other to starboard, overtaking) and `stands_on` (crossing with the other to port, being
    /// overtaken), both 0 without a risk of collision. Default false.
    #[serde(default)]
    pub colregs_roles: bool,
    /// The goal's bearing relative to the bow as (sin, cos): two features after every other
    /// block. `goal_ahead`/`goal_starboard` are distances over `distance_scale_m`, clipped at
    /// `clip`, so beyond `clip` × the scale (5 km by default) they no longer give the
    /// direction; these two do at any distance. Default false.
    #[serde(default)]
    pub goal_bearing: bool,
}

fn default_land_ray_range_m() -> f64 {
    2000.0
}

fn default_nearest_vessels() -> usize {
    3
}
fn default_nearest_obstacles() -> usize {
    3
}
fn default_sensor_range_m() -> f64 {
    4000.0
}
fn default_distance_scale_m() -> f64 {
    1000.0
}
fn default_speed_scale_mps() -> f64 {
    10.0
}
fn default_time_scale_s() -> f64 {
    600.0
}
fn default_clip() -> f64 {
    5.0
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            nearest_vessels: default_nearest_vessels(),
            nearest_obstacles: default_nearest_obstacles(),
            sensor_range_m: default_sensor_range_m(),
            distance_scale_m: default_distance_scale_m(),
            speed_scale_mps: default_speed_scale_mps(),
            time_scale_s: default_time_scale_s(),
            clip: default_clip(),
            land_rays: 0,
            land_ray_range_m: default_land_ray_range_m(),
            colregs_roles: false,
            goal_bearing: false,
        }
    }
}

/// Which reward: Eqs. 3–8 exactly as printed, or the shaped variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardPreset {
    Paper,
    Shaped,
}

/// The paper's reward (Eq. 8): −‖P^g − P‖ every step; on a collision step
/// R(lane) + R(boat) + R(obst) = −‖P^g − P‖ − |Δψ| − λ·[vessel collision] − λ·[obstacle collision].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperReward {
    /// λ_collision of Eqs. 6–7. Default 100.
    #[serde(default = "default_lambda_collision")]
    pub lambda_collision: f64,
    /// Distances in Eq. 3 are expressed in this unit (the paper does not give one; metres
    /// would make one step's reward thousands). Default 1000 m.
    #[serde(default = "default_distance_scale_m")]
    pub distance_scale_m: f64,
}

fn default_lambda_collision() -> f64 {
    100.0
}

impl Default for PaperReward {
    fn default() -> Self {
        Self {
            lambda_collision: default_lambda_collision(),
            distance_scale_m: default_distance_scale_m(),
        }
    }
}

/// A shaped reward with the same ingredients, written so that it can be learned quickly. Per
/// step and active vessel:
///
/// ```text
/// r = progress_weight · (d_prev − d)/scale        progress toward the goal
///   − distance_weight · d/scale                   Eq. 3, optional
///   − heading_weight  · |Δψ|/π                    Eq. 4, normalised
///   − rudder_weight   · |δ|/δ_max                 small cost of steering
///   − rudder_change_weight · |δc − δc_prev|/(2 δ_max)  cost of changing the rudder command
///   − near_miss_weight · Σ_j max(0, 1 − sep_j/near_miss_distance_m)
///   − land_near_miss_weight · max_k max(0, 1 − gap_k/land_near_miss_distance_m)   (off by default)
///   − step_penalty
///   + goal_bonus on reaching the goal
///   − vessel_collision_penalty / obstacle_collision_penalty / out_of_area_penalty
///   − colregs_weight · Σ_j colregs violation toward vessel j   (off by default)
/// ```
///
/// The land near miss is the counterpart of the vessel near miss for obstacles: `gap_k` is the
/// distance from the vessel, after the step, to the edge of obstacle k widened by the vessel's
/// obstacle clearance (the boundary whose crossing is a grounding). Only the nearest obstacle
/// counts (the maximum, not a sum): a bank is many overlapping circles, and a sum would charge a
/// vessel for how finely its bank is drawn.
///
/// The COLREGs violation (Rules 13–17; `reward::colregs_violation`) toward a vessel within
/// sensor range with which a risk of collision exists, classified by `risk::classify_geometry`
/// after the step: where own ship must keep out of the way (head-on, crossing with the other to
/// starboard, overtaking), turning to port (|r|/r_max of a port yaw rate), and in a crossing
/// heading to pass ahead of the stand-on vessel (1); where own ship stands on (crossing with
/// the other to port, being overtaken), any turn (|r|/r_max) while the other is farther than
/// `colregs_stand_on_m` (Rule 17(a)(ii) and (b) allow action closer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapedReward {
    #[serde(default = "default_distance_scale_m")]
    pub distance_scale_m: f64,
    /// Default 1.0.
    #[serde(default = "one")]
    pub progress_weight: f64,
    /// Default 0.
    #[serde(default)]
    pub distance_weight: f64,
    /// Default 0.02.
    #[serde(default = "default_heading_weight")]
    pub heading_weight: f64,
    /// Default 0.005.
    #[serde(default = "default_rudder_weight")]
    pub rudder_weight: f64,
    /// Weight of the change of the rudder command from the previous step, as a fraction of the
    /// full travel 2 δ_max (a swing from hard port to hard starboard costs the whole weight).
    /// A bridge avoids a succession of small alterations (Rule 8(b)); a policy that dithers
    /// between port and starboard commands around a straight course pays for it, so that its
    /// most likely action (greedy, the deployment mode) does what its samples do. Default 0.
    #[serde(default)]
    pub rudder_change_weight: f64,
    /// Which changes of the command `rudder_change_weight` charges: `"any"` (default, every
    /// change) or `"reversal"` (only a command to the side opposite the last non-zero command,
    /// charged by the swing between the two: steering back to midships and alterations to one
    /// side stay free, so a correction of the course costs nothing and a dither between port and
    /// starboard pays every half cycle).
    #[serde(default)]
    pub rudder_change_on: RudderChangeOn,
    /// Default 0.1.
    #[serde(default = "default_near_miss_weight")]
    pub near_miss_weight: f64,
    /// Default 500 m.
    #[serde(default = "default_near_miss_distance_m")]
    pub near_miss_distance_m: f64,
    /// Weight of the land near miss (the nearest obstacle within `land_near_miss_distance_m`
    /// of its edge). Default 0 (off).
    #[serde(default)]
    pub land_near_miss_weight: f64,
    /// Distance from an obstacle's edge (widened by the vessel's clearance) within which the land
    /// near miss is charged. Default 150 m: half the narrowest passage of the high-risk maps
    /// (400 m edge to edge, less the clearance on either side), so that the middle of every
    /// passage is free.
    #[serde(default = "default_land_near_miss_distance_m")]
    pub land_near_miss_distance_m: f64,
    /// Default 0.01.
    #[serde(default = "default_step_penalty")]
    pub step_penalty: f64,
    /// Default 5.
    #[serde(default = "default_goal_bonus")]
    pub goal_bonus: f64,
    /// Default 10.
    #[serde(default = "default_collision_penalty")]
    pub vessel_collision_penalty: f64,
    /// Default 10.
    #[serde(default = "default_collision_penalty")]
    pub obstacle_collision_penalty: f64,
    /// Default 10.
    #[serde(default = "default_collision_penalty")]
    pub out_of_area_penalty: f64,
    /// Weight of the COLREGs violation term. Default 0 (off).
    #[serde(default)]
    pub colregs_weight: f64,
    /// Distance within which a stand-on vessel may act (Rule 17(a)(ii), (b)). Default 1852 m
    /// (1 NM).
    #[serde(default = "default_colregs_stand_on_m")]
    pub colregs_stand_on_m: f64,
}

/// Which rudder-command changes the shaped reward's `rudder_change_weight` charges.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RudderChangeOn {
    /// Every change, |δc − δc_prev| / (2 δ_max).
    #[default]
    Any,
    /// Only a reversal: a non-zero command of the opposite sign to the last non-zero command,
    /// |δc − δc_side| / (2 δ_max) with δc_side that last non-zero command.
    Reversal,
}

fn default_colregs_stand_on_m() -> f64 {
    1852.0
}

fn one() -> f64 {
    1.0
}
fn default_heading_weight() -> f64 {
    0.02
}
fn default_rudder_weight() -> f64 {
    0.005
}
fn default_near_miss_weight() -> f64 {
    0.1
}
fn default_near_miss_distance_m() -> f64 {
    500.0
}
fn default_land_near_miss_distance_m() -> f64 {
    150.0
}
fn default_step_penalty() -> f64 {
    0.01
}
fn default_goal_bonus() -> f64 {
    5.0
}
fn default_collision_penalty() -> f64 {
    10.0
}

impl Default for ShapedReward {
    fn default() -> Self {
        Self {
            distance_scale_m: default_distance_scale_m(),
            progress_weight: one(),
            distance_weight: 0.0,
            heading_weight: default_heading_weight(),
            rudder_weight: default_rudder_weight(),
            rudder_change_weight: 0.0,
            rudder_change_on: RudderChangeOn::Any,
            near_miss_weight: default_near_miss_weight(),
            near_miss_distance_m: default_near_miss_distance_m(),
            land_near_miss_weight: 0.0,
            land_near_miss_distance_m: default_land_near_miss_distance_m(),
            step_penalty: default_step_penalty(),
            goal_bonus: default_goal_bonus(),
            vessel_collision_penalty: default_collision_penalty(),
            obstacle_collision_penalty: default_collision_penalty(),
            out_of_area_penalty: default_collision_penalty(),
            colregs_weight: 0.0,
            colregs_stand_on_m: default_colregs_stand_on_m(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Default `shaped`.
    #[serde(default = "default_preset")]
    pub preset: RewardPreset,
    #[serde(default)]
    pub paper: PaperReward,
    #[serde(default)]
    pub shaped: ShapedReward,
}

fn default_preset() -> RewardPreset {
    RewardPreset::Shaped
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            preset: default_preset(),
            paper: PaperReward::default(),
            shaped: ShapedReward::default(),
        }
    }
}

/// Everything the environment needs besides the scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Decision interval. Default 5 s.
    #[serde(default = "default_time_step_s")]
    pub time_step_s: f64,
    /// RK4 sub-steps per decision interval. Default 1 (RK4 at 5 s is accurate to centimetres
    /// for the shipped vessel types; see the dynamics tests).
    #[serde(default = "default_substeps")]
    pub integration_substeps: u32,
    /// Episode step limit, unless a scenario sets `max_duration_s`. Default 400 (2000 s).
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
    /// Default `remove`.
    #[serde(default = "default_done_vessels")]
    pub done_vessels: DoneVessels,
    #[serde(default)]
    pub collision: CollisionConfig,
    #[serde(default)]
    pub observation: ObservationConfig,
    #[serde(default)]
    pub reward: RewardConfig,
    /// The `vo` controller's parameters (see `vo` and `docs/controllers.md`).
    #[serde(default)]
    pub vo: VoConfig,
    /// Vessel types by name; the built-in ones (`coastal`, `mariner`, `container`, `frigate`)
    /// are always present and can be overridden.
    #[serde(default)]
    pub vessel_types: BTreeMap<String, VesselType>,
}

fn default_time_step_s() -> f64 {
    5.0
}
fn default_substeps() -> u32 {
    1
}
fn default_max_steps() -> u32 {
    400
}
fn default_done_vessels() -> DoneVessels {
    DoneVessels::Remove
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            time_step_s: default_time_step_s(),
            integration_substeps: default_substeps(),
            max_steps: default_max_steps(),
            done_vessels: default_done_vessels(),
            collision: CollisionConfig::default(),
            observation: ObservationConfig::default(),
            reward: RewardConfig::default(),
            vo: VoConfig::default(),
            vessel_types: BTreeMap::new(),
        }
        .resolved()
    }
}

impl EnvConfig {
    /// Parses a TOML text (`source_name` is used in messages) and validates it.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        let raw: EnvConfig = toml::from_str(text).map_err(|e| SimError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        let config = raw.resolved();
        config.validate()?;
        Ok(config)
    }

    /// Adds the built-in vessel types that the config does not override.
    pub fn resolved(mut self) -> Self {
        for (name, t) in builtin_vessel_types() {
            self.vessel_types.entry(name).or_insert(t);
        }
        self
    }

    pub fn vessel_type(&self, name: &str) -> Option<&VesselType> {
        self.vessel_types.get(name)
    }

    /// The type `type_name` of the vessel `vessel`, or the error that names both and the types
    /// this config knows.
    pub fn vessel_type_of(&self, vessel: &str, type_name: &str) -> Result<&VesselType> {
        self.vessel_type(type_name)
            .ok_or_else(|| SimError::UnknownVesselType {
                vessel: vessel.into(),
                vessel_type: type_name.into(),
                known: self
                    .vessel_types
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Checks every range; errors name the field and the value.
    pub fn validate(&self) -> Result<()> {
        fn bad(field: &str, value: impl ToString, message: &str) -> SimError {
            SimError::InvalidConfig {
                field: field.into(),
                value: value.to_string(),
                message: message.into(),
            }
        }
        fn positive(field: &str, v: f64) -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "must be a positive finite number"))
            }
        }
        fn non_negative(field: &str, v: f64) -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "must be finite and ≥ 0"))
            }
        }
        positive("time_step_s", self.time_step_s)?;
        if self.integration_substeps == 0 {
            return Err(bad("integration_substeps", 0, "must be ≥ 1"));
        }
        if self.max_steps == 0 {
            return Err(bad("max_steps", 0, "must be ≥ 1"));
        }
        positive(
            "collision.safety_distance_m",
            self.collision.safety_distance_m,
        )?;
        positive("collision.domain_scale", self.collision.domain_scale)?;
        if let Some(c) = self.collision.obstacle_clearance_m {
            non_negative("collision.obstacle_clearance_m", c)?;
        }
        let o = &self.observation;
        positive("observation.sensor_range_m", o.sensor_range_m)?;
        positive("observation.distance_scale_m", o.distance_scale_m)?;
        positive("observation.speed_scale_mps", o.speed_scale_mps)?;
        positive("observation.time_scale_s", o.time_scale_s)?;
        positive("observation.clip", o.clip)?;
        positive("observation.land_ray_range_m", o.land_ray_range_m)?;
        if o.land_rays > 64 {
            return Err(bad(
                "observation.land_rays",
                o.land_rays.to_string(),
                "at most 64",
            ));
        }
        if o.nearest_vessels > 16 || o.nearest_obstacles > 16 {
            return Err(bad(
                "observation.nearest_vessels/nearest_obstacles",
                format!("{}/{}", o.nearest_vessels, o.nearest_obstacles),
                "at most 16 each",
            ));
        }
        let p = &self.reward.paper;
        non_negative("reward.paper.lambda_collision", p.lambda_collision)?;
        positive("reward.paper.distance_scale_m", p.distance_scale_m)?;
        let s = &self.reward.shaped;
        positive("reward.shaped.distance_scale_m", s.distance_scale_m)?;
        positive("reward.shaped.near_miss_distance_m", s.near_miss_distance_m)?;
        positive(
            "reward.shaped.land_near_miss_distance_m",
            s.land_near_miss_distance_m,
        )?;
        non_negative("reward.shaped.colregs_weight", s.colregs_weight)?;
        non_negative("reward.shaped.colregs_stand_on_m", s.colregs_stand_on_m)?;
        for (field, v) in [
            ("reward.shaped.progress_weight", s.progress_weight),
            ("reward.shaped.distance_weight", s.distance_weight),
            ("reward.shaped.heading_weight", s.heading_weight),
            ("reward.shaped.rudder_weight", s.rudder_weight),
            ("reward.shaped.rudder_change_weight", s.rudder_change_weight),
            ("reward.shaped.near_miss_weight", s.near_miss_weight),
            (
                "reward.shaped.land_near_miss_weight",
                s.land_near_miss_weight,
            ),
            ("reward.shaped.step_penalty", s.step_penalty),
            ("reward.shaped.goal_bonus", s.goal_bonus),
            (
                "reward.shaped.vessel_collision_penalty",
                s.vessel_collision_penalty,
            ),
            (
                "reward.shaped.obstacle_collision_penalty",
                s.obstacle_collision_penalty,
            ),
            ("reward.shaped.out_of_area_penalty", s.out_of_area_penalty),
        ] {
            non_negative(field, v)?;
        }
        if let Some((field, value, message)) = self.vo.check() {
            return Err(bad(field, value, message));
        }
        for (name, t) in &self.vessel_types {
            t.validate(name)?;
        }
        Ok(())
    }

    /// Length of one vessel's observation vector.
    pub fn obs_dim(&self) -> usize {
        crate::obs::obs_dim(&self.observation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_text_gives_the_documented_defaults() {
        let c = EnvConfig::from_toml_str("", "empty").unwrap();
        assert_eq!(c, EnvConfig::default());
        assert_eq!(c.time_step_s, 5.0);
        assert!(c.vessel_type("coastal").is_some() && c.vessel_type("mariner").is_some());
    }

    #[test]
    fn unknown_key_is_rejected_with_its_name_and_line() {
        let text = "time_step_s = 5.0\n[collision]\nsafety_distance = 100.0\n";
        let err = EnvConfig::from_toml_str(text, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.toml"), "{err}");
        assert!(err.contains("safety_distance"), "{err}");
        assert!(err.contains("line 3"), "{err}");
    }

    #[test]
    fn out_of_range_value_names_the_field() {
        let err = EnvConfig::from_toml_str("time_step_s = -1.0", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("time_step_s") && err.contains("-1"), "{err}");
    }

    #[test]
    fn vessel_types_can_be_added_and_overridden() {
        let text = r#"
[vessel_types.tug]
length_m = 30.0
beam_m = 10.0
service_speed_mps = 5.0
nomoto_gain_per_s = 0.3
nomoto_time_constant_s = 8.0
max_rudder_deg = 35.0
rudder_rate_deg_per_s = 10.0
max_yaw_rate_deg_per_s = 6.0
"#;
        let c = EnvConfig::from_toml_str(text, "x").unwrap();
        assert_eq!(c.vessel_type("tug").unwrap().length_m, 30.0);
        assert!(c.vessel_type("coastal").is_some());
    }
}
