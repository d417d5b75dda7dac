//! The high-risk encounter (paper §4.2.3, Fig. 3): three vessels go through a narrow passage at
//! the same time, two from one end and one from the other.
//!
//! Layout, in a local frame whose y axis is the passage axis and whose origin is the middle of
//! the narrows:
//! - Two banks of overlapping obstacle circles of radius R leave a passage `passage_width_m`
//!   wide (edge to edge) whose straight part is `passage_length_m` long (0: the gap between two
//!   round islands). R is chosen so that the banks reach 800 m past the area's side edges: the
//!   only way from one end of the area to the other is through the passage.
//! - The area is 7 km wide; its length holds the approaches (starts at least 600 m beyond the
//!   land, goals 1.5 km past the end of the straight part).
//! - Vessels `A` and `B` come from the south end, converging from either side of the axis;
//!   `C` comes from the north end. Each sails a straight track that passes the middle of the
//!   narrows `lane_offset_fraction`·width to its own starboard side, at a planned time; the
//!   three planned times lie within `arrival_spread_s`. Tracks are clear of the banks (the
//!   angle, then the offset, is reduced until they are), so a vessel steering straight for its
//!   goal runs aground on nothing; only the traffic is in its way.
//! - A seeded quarter turn (0, 90, 180 or 270°) orients the whole layout.
//!
//! The number of `policy` vessels is a setting of the generator ([`HighRisk::with_policy_vessels`],
//! default all three: the paper's multi-agent test); the others steer for their goals
//! (`goal-seeking`, or another scripted controller such as `vo` with
//! [`HighRisk::with_scripted_controller`]). Which vessels are the policy ones is seeded.
//!
//! Repairs, all deterministic: the angle and offset reductions above; an arrival spread that
//! would not let every vessel finish within 80% of the episode limit is reduced; two vessels
//! that would start too close (same end, same track, same time) have the later one pushed
//! back along its track. A scenario that still fails `Scenario::validate` is rebuilt from a
//! derived seed (at most 8 times), then with every vessel on the centreline of the passage.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{
    ScenarioGenerator, Vec2, ZDim, check_z, derived_seed, describe_z, generate_validated,
    min_start_separation_m, obstacle_clearance_m, point_segment_distance_m, round_scenario,
    route_time_budget_s, shift_to_origin,
};
use crate::config::EnvConfig;
use crate::error::{Result, SimError};
use crate::scenario::{Controller, Obstacle, Scenario, VesselSpec, WaterArea};

const VESSEL_TYPE: &str = "coastal";

const WIDTH: usize = 0;
const LENGTH: usize = 1;
const ARRIVAL_SPREAD: usize = 2;
const APPROACH_ANGLE: usize = 3;
const SPEED_VARIATION: usize = 4;
const LANE_OFFSET: usize = 5;

const DIMS: [ZDim; 6] = [
    ZDim {
        name: "passage_width_m",
        description: "narrowest width of water between the two banks, edge to edge",
        low: 400.0,
        high: 1500.0,
        unit: "m",
    },
    ZDim {
        name: "passage_length_m",
        description: "length of the straight, parallel-sided part of the passage (0: the gap \
                      between two round islands)",
        low: 0.0,
        high: 2000.0,
        unit: "m",
    },
    ZDim {
        name: "arrival_spread_s",
        description: "latest minus earliest planned time at which the vessels pass the middle \
                      of the narrows (0: all three at once); reduced if a vessel could not \
                      finish within 80% of the episode limit",
        low: 0.0,
        high: 300.0,
        unit: "s",
    },
    ZDim {
        name: "approach_angle_deg",
        description: "angle of the tracks to the passage axis (A and B converge from either \
                      side, C within ± this); reduced where the banks leave no room for a \
                      straight track at that angle",
        low: 0.0,
        high: 30.0,
        unit: "deg",
    },
    ZDim {
        name: "speed_variation",
        description: "each vessel's speed is the service speed × (1 + u·this), u seeded in \
                      [−1, 1]",
        low: 0.0,
        high: 0.2,
        unit: "fraction",
    },
    ZDim {
        name: "lane_offset_fraction",
        description: "distance of each track from the passage centreline at the narrows, to \
                      the vessel's own starboard side, as a fraction of the width (0: everyone \
                      on the centreline); ±0.03 seeded jitter",
        low: 0.0,
        high: 0.35,
        unit: "fraction of width",
    },
];

/// Half the area's width across the passage.
const HALF_WIDTH_M: f64 = 3500.0;
/// How far the bank circles reach past the side edges of the area.
const BANK_OVERLAP_M: f64 = 800.0;
/// Starts keep at least this far (along the axis) beyond the land.
const START_BEYOND_LAND_M: f64 = 600.0;
/// Goals lie this far past the end of the straight part of the passage.
const GOAL_PAST_PASSAGE_M: f64 = 1500.0;
/// Tracks keep this much more than the obstacle clearance from the banks.
const TRACK_MARGIN_M: f64 = 30.0;
/// Starts and goals keep this far from the side edges of the area.
const SIDE_MARGIN_M: f64 = 600.0;
/// Margin beyond the outermost start or goal at the ends of the area.
const END_MARGIN_M: f64 = 1000.0;

/// The high-risk narrow-passage generator (`high-risk`).
#[derive(Debug, Clone)]
pub struct HighRisk {
    policy_vessels: usize,
    scripted: Controller,
}

impl Default for HighRisk {
    fn default() -> Self {
        Self::new()
    }
}

impl HighRisk {
    /// All three vessels are `policy` vessels.
    pub fn new() -> Self {
        Self {
            policy_vessels: 3,
            scripted: Controller::GoalSeeking,
        }
    }

    /// `policy_vessels` (0..=3) of the three vessels are `policy` vessels, the others
    /// `goal-seeking`.
    pub fn with_policy_vessels(policy_vessels: usize) -> Result<Self> {
        if policy_vessels > 3 {
            return Err(SimError::InvalidConfig {
                field: "high-risk policy_vessels".into(),
                value: policy_vessels.to_string(),
                message: "the high-risk encounter has 3 vessels".into(),
            });
        }
        Ok(Self {
            policy_vessels,
            ..Self::new()
        })
    }

    /// The controller of the vessels that are not policy vessels: `goal-seeking` (the
    /// default), `vo` (traffic that keeps to the rules) or `keep-course`. The scenarios are
    /// otherwise the same for the same z and seed.
    pub fn with_scripted_controller(self, controller: Controller) -> Result<Self> {
        if controller == Controller::Policy {
            return Err(SimError::InvalidConfig {
                field: "high-risk scripted controller".into(),
                value: controller.name().into(),
                message: "must be a scripted controller (goal-seeking, vo, keep-course)".into(),
            });
        }
        Ok(Self {
            scripted: controller,
            ..self
        })
    }

    pub fn policy_vessels(&self) -> usize {
        self.policy_vessels
    }

    pub fn scripted_controller(&self) -> Controller {
        self.scripted
    }
}

/// The banks: circle centres and their common radius.
struct Banks {
    radius_m: f64,
    centres: Vec<Vec2>,
}

impl Banks {
    fn new(width_m: f64, length_m: f64) -> Self {
        // Inner edge at x = ±w/2, outer edge at ±(w/2 + 2R) = ±(half width + overlap).
        let radius_m = 0.5 * (HALF_WIDTH_M + BANK_OVERLAP_M - 0.5 * width_m);
        // Centres at most R/2 apart along the axis keep the scallops of the bank under 4% of R.
        let per_bank = if length_m < 1.0 {
            1
        } else {
            (length_m / (0.5 * radius_m)).ceil() as usize + 1
        };
        let mut centres = Vec::with_capacity(2 * per_bank);
        for side in [-1.0, 1.0] {
            for j in 0..per_bank {
                let y = if per_bank == 1 {
                    0.0
                } else {
                    -0.5 * length_m + length_m * j as f64 / (per_bank - 1) as f64
                };
                centres.push(Vec2::new(side * (0.5 * width_m + radius_m), y));
            }
        }
        Self { radius_m, centres }
    }

    /// Whether the segment keeps `clearance` + margin from every bank circle.
    fn segment_clear(&self, a: Vec2, b: Vec2, clearance: f64) -> bool {
        let need = self.radius_m + clearance + TRACK_MARGIN_M;
        self.centres
            .iter()
            .all(|&c| point_segment_distance_m(c, a, b) >= need)
    }
}

/// The straight line x = offset + y·tan(angle) over the land's extent along the axis.
fn line_segment(offset_m: f64, angle_rad: f64, half_extent_m: f64) -> (Vec2, Vec2) {
    let t = angle_rad.tan();
    (
        Vec2::new(offset_m - half_extent_m * t, -half_extent_m),
        Vec2::new(offset_m + half_extent_m * t, half_extent_m),
    )
}

/// The largest |angle| ≤ |requested| (21 steps) and then the largest |offset| ≤ |requested|
/// (11 steps) whose line clears the banks; (0, 0) when nothing does.
fn feasible_track(
    banks: &Banks,
    offset_m: f64,
    angle_rad: f64,
    half_extent_m: f64,
    clearance: f64,
) -> (f64, f64) {
    for k in 0..=20 {
        let a = angle_rad * (1.0 - f64::from(k) / 20.0);
        let (p, q) = line_segment(offset_m, a, half_extent_m);
        if banks.segment_clear(p, q, clearance) {
            return (offset_m, a);
        }
    }
    for m in 1..=10 {
        let o = offset_m * (1.0 - f64::from(m) / 10.0);
        let (p, q) = line_segment(o, 0.0, half_extent_m);
        if banks.segment_clear(p, q, clearance) {
            return (o, 0.0);
        }
    }
    (0.0, 0.0)
}

/// One vessel's plan in the local frame.
#[derive(Debug, Clone)]
struct Track {
    /// +1 northbound (from the south end), −1 southbound.
    direction: f64,
    offset_m: f64,
    angle_rad: f64,
    speed_mps: f64,
    arrival_s: f64,
    start: Vec2,
    goal: Vec2,
}

impl Track {
    fn heading_deg(&self) -> f64 {
        let a = self.angle_rad.to_degrees();
        if self.direction > 0.0 { a } else { 180.0 + a }
    }
    /// Unit vector of the direction of travel.
    fn dir(&self) -> Vec2 {
        Vec2::from_heading_deg(self.heading_deg())
    }
    /// The point of the track at the middle of the narrows.
    fn narrows_point(&self) -> Vec2 {
        Vec2::new(self.offset_m, 0.0)
    }
}

impl ScenarioGenerator for HighRisk {
    fn name(&self) -> &'static str {
        "high-risk"
    }

    fn dims(&self) -> &[ZDim] {
        &DIMS
    }

    fn max_vessels(&self) -> usize {
        3
    }

    fn generate(&self, z: &[f64], seed: u64, env: &EnvConfig) -> Result<Scenario> {
        check_z(self, z)?;
        generate_validated(env, |attempt, fallback| {
            self.build(z, seed, attempt, env, fallback)
        })
    }
}

impl HighRisk {
    /// One construction from (z, derived seed); `centreline` puts every track on the axis.
    pub(super) fn build(
        &self,
        z: &[f64],
        seed: u64,
        attempt: u64,
        env: &EnvConfig,
        centreline: bool,
    ) -> Result<Scenario> {
        let vessel_type = env.vessel_type_of("A", VESSEL_TYPE)?;
        let mut rng = ChaCha8Rng::seed_from_u64(derived_seed(seed, attempt));
        let service_speed = vessel_type.service_speed_mps;
        let clearance = obstacle_clearance_m(env, vessel_type.length_m);
        let min_separation = min_start_separation_m(env, vessel_type.length_m);
        let budget_s = route_time_budget_s(env);

        let width = DIMS[WIDTH].value(z[WIDTH]);
        let length = DIMS[LENGTH].value(z[LENGTH]);
        let banks = Banks::new(width, length);
        let land_half_extent = 0.5 * length + banks.radius_m;
        let start_y = land_half_extent + START_BEYOND_LAND_M.max(clearance + 300.0);
        let goal_y = 0.5 * length + GOAL_PAST_PASSAGE_M;

        // Requested tracks: A and B northbound from either side, C southbound.
        let angle = DIMS[APPROACH_ANGLE].value(z[APPROACH_ANGLE]).to_radians();
        let lane = DIMS[LANE_OFFSET].value(z[LANE_OFFSET]);
        let variation = DIMS[SPEED_VARIATION].value(z[SPEED_VARIATION]);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let c_angle = angle * rng.random_range(-1.0..1.0);
        let mut tracks: Vec<Track> = [(1.0, side * angle), (1.0, -side * angle), (-1.0, c_angle)]
            .into_iter()
            .map(|(direction, requested_angle)| {
                let fraction = (lane + rng.random_range(-0.03..0.03)).max(0.0);
                // Starboard of a northbound vessel is +x, of a southbound one −x.
                let requested_offset = direction * fraction * width;
                let speed = service_speed * (1.0 + variation * rng.random_range(-1.0..1.0));
                let (offset_m, angle_rad) = if centreline {
                    (0.0, 0.0)
                } else {
                    feasible_track(
                        &banks,
                        requested_offset,
                        requested_angle,
                        land_half_extent + 1.0,
                        clearance,
                    )
                };
                Track {
                    direction,
                    offset_m,
                    angle_rad,
                    speed_mps: speed,
                    arrival_s: 0.0,
                    start: Vec2::ZERO,
                    goal: Vec2::ZERO,
                }
            })
            .collect();

        // Timing: the earliest arrival still starts beyond the land; the spread is capped so
        // that the last vessel can reach its goal within the budget.
        let t0 = tracks
            .iter()
            .map(|t| start_y / (t.speed_mps * t.angle_rad.cos()))
            .fold(0.0, f64::max);
        let finish_cap = tracks
            .iter()
            .map(|t| budget_s - t0 - goal_y / (t.angle_rad.cos() * t.speed_mps))
            .fold(f64::INFINITY, f64::min);
        let spread = DIMS[ARRIVAL_SPREAD]
            .value(z[ARRIVAL_SPREAD])
            .min(finish_cap)
            .max(0.0);
        let mut offsets = [0.0, spread, spread * rng.random_range(0.0..1.0)];
        offsets.shuffle(&mut rng);
        let max_push = 2.0 * min_separation;
        for (t, delta) in tracks.iter_mut().zip(offsets) {
            t.arrival_s = t0 + delta;
            let along = t.speed_mps * t.arrival_s;
            // Keep the start (even after a push-back) inside the area's side margins; a smaller
            // angle only moves the start farther from the land.
            let room = HALF_WIDTH_M - SIDE_MARGIN_M - t.offset_m.abs();
            let max_sin = (room / (along + max_push)).clamp(0.0, 1.0);
            if t.angle_rad.sin().abs() > max_sin {
                t.angle_rad = max_sin.asin().copysign(t.angle_rad);
            }
            let dir = t.dir();
            t.start = t.narrows_point().sub(dir.scale(along));
            t.goal = t.narrows_point().add(dir.scale(goal_y / t.angle_rad.cos()));
        }
        // Two starts too close: push the later arrival back along its track.
        for j in 1..tracks.len() {
            for i in 0..j {
                let (later, earlier) = if tracks[j].arrival_s >= tracks[i].arrival_s {
                    (j, i)
                } else {
                    (i, j)
                };
                let steps = (max_push / 100.0).ceil() as u32;
                for _ in 0..steps {
                    if tracks[later].start.distance(tracks[earlier].start) >= min_separation {
                        break;
                    }
                    let back = tracks[later].dir().scale(100.0);
                    tracks[later].start = tracks[later].start.sub(back);
                    tracks[later].arrival_s += 100.0 / tracks[later].speed_mps;
                }
            }
        }

        // Which vessels the policy steers.
        let mut order = [0usize, 1, 2];
        order.shuffle(&mut rng);
        let mut controllers = [self.scripted; 3];
        for &v in order.iter().take(self.policy_vessels) {
            controllers[v] = Controller::Policy;
        }

        // Area (local frame), then a seeded quarter turn and a shift to the origin.
        let (mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for t in &tracks {
            for p in [t.start, t.goal] {
                y_lo = y_lo.min(p.y);
                y_hi = y_hi.max(p.y);
            }
        }
        let lo = Vec2::new(-HALF_WIDTH_M, y_lo - END_MARGIN_M);
        let hi = Vec2::new(HALF_WIDTH_M, y_hi + END_MARGIN_M);
        let quarter_turns: u32 = rng.random_range(0..4);
        let rotate = |p: Vec2| p.rotated_quarter_turns(quarter_turns);
        let (c1, c2) = (rotate(lo), rotate(hi));
        let (lo, hi) = (
            Vec2::new(c1.x.min(c2.x), c1.y.min(c2.y)),
            Vec2::new(c1.x.max(c2.x), c1.y.max(c2.y)),
        );
        let n_per_bank = banks.centres.len() / 2;
        let names = ["A", "B", "C"];
        let mut scenario = Scenario {
            name: format!("high-risk-s{seed}"),
            description: format!(
                "high-risk narrow passage (generated, seed {seed}, {} policy vessels{}): {}",
                self.policy_vessels,
                if centreline {
                    ", centreline fallback layout"
                } else {
                    ""
                },
                describe_z(&DIMS, z)
            ),
            max_duration_s: None,
            area: WaterArea {
                x_min_m: lo.x,
                x_max_m: hi.x,
                y_min_m: lo.y,
                y_max_m: hi.y,
            },
            obstacles: banks
                .centres
                .iter()
                .enumerate()
                .map(|(k, &c)| {
                    let c = rotate(c);
                    let bank = if k < n_per_bank { 1 } else { 2 };
                    Obstacle {
                        name: Some(format!("bank {bank}.{}", k % n_per_bank + 1)),
                        x_m: c.x,
                        y_m: c.y,
                        radius_m: banks.radius_m,
                    }
                })
                .collect(),
            vessels: tracks
                .iter()
                .zip(names)
                .zip(controllers)
                .map(|((t, name), controller)| {
                    let (s, g) = (rotate(t.start), rotate(t.goal));
                    VesselSpec {
                        name: name.to_string(),
                        vessel_type: VESSEL_TYPE.to_string(),
                        controller,
                        x_m: s.x,
                        y_m: s.y,
                        heading_deg: t.heading_deg() + 90.0 * f64::from(quarter_turns),
                        speed_mps: Some(t.speed_mps),
                        goal_x_m: g.x,
                        goal_y_m: g.y,
                        goal_name: None,
                        goal_radius_m: 150.0,
                    }
                })
                .collect(),
        };
        shift_to_origin(&mut scenario, lo, hi);
        round_scenario(&mut scenario);
        Ok(scenario)
    }
}
