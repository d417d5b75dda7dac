//! Water Area A (paper §4.1.1, Fig. 2 left): random training encounters of an own ship with one
//! to three target ships and a few islands, built "by design" from the encounter geometry in z.
//!
//! Construction, in a local frame whose origin is the planned conflict point C:
//! 1. The own ship `OS` (controller `policy`, seeded heading) sails straight through C and
//!    reaches it after the time to closest approach T; its goal lies 1.5–2.5 km beyond C.
//! 2. The main target `TS1` (like every target `keep-course`, or with a 25% chance
//!    `goal-seeking`, or `vo` with [`WaterAreaA::with_steering_controller`]) gets its course
//!    from the encounter dimension and its speed from the speed ratio, and starts where it
//!    must start so that at time T it is at C + D·n, with n the unit normal of the relative
//!    velocity: the closest approach then happens exactly at T with distance |D| (the signed
//!    DCPA; D > 0 puts the target on the own ship's starboard side).
//! 3. Extra targets `TS2`, `TS3` (vessel count 3 or 4) get seeded courses and, within the
//!    spread s, a conflict point shifted along the own route by up to ±s and a DCPA of D ± s:
//!    spread 0 makes every target converge on the own ship at the same instant.
//! 4. Islands (obstacle circles) are put alongside the own route at the given edge distance and
//!    kept clear of every vessel's straight track (so no start or goal is covered, and a vessel
//!    that keeps its course does not run aground).
//! 5. The area is the bounding box of everything plus 1.5 km, at least 8 km a side.
//!
//! Variants: `long-range` ([`WaterAreaA::long_range`]) is the same construction with the
//! closest approach 15–30 min after the start; [`WaterAreaA::with_policy_target_share`] makes
//! targets `policy` vessels with a given chance (a separate seeded draw, so the layout does
//! not change).
//!
//! Repairs, all deterministic: a main target that would start too close to the own ship (an
//! overtaking encounter at nearly equal speed) gets a longer T, then a speed that opens the
//! distance; an extra target that starts too close to another vessel is pushed back along its
//! course, then given a new course, then dropped; an island that touches a track is moved to
//! the other side, then along the route, then shrunk, then dropped. A scenario that still fails
//! `Scenario::validate` is rebuilt from a derived seed (at most 8 times), and after that the
//! minimal layout (own ship and main target, no islands) is returned.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{
    ScenarioGenerator, Vec2, ZDim, check_z, count_from_z, derived_seed, describe_z,
    generate_validated, min_start_separation_m, obstacle_clearance_m, point_segment_distance_m,
    round_scenario, route_time_budget_s, shift_to_origin,
};
use crate::config::EnvConfig;
use crate::error::{Result, SimError};
use crate::scenario::{Controller, Obstacle, Scenario, VesselSpec, WaterArea};

/// Every generated vessel is of this type (the simulator's default).
const VESSEL_TYPE: &str = "coastal";

const VESSELS: usize = 0;
const ENCOUNTER_COURSE: usize = 1;
const TCPA: usize = 2;
const DCPA: usize = 3;
const SPEED_RATIO: usize = 4;
const TARGET_SPREAD: usize = 5;
const OBSTACLES: usize = 6;
const OBSTACLE_OFFSET: usize = 7;
const OBSTACLE_RADIUS: usize = 8;

const DIMS: [ZDim; 9] = [
    ZDim {
        name: "vessels",
        description: "vessels in total (own ship + 1..3 targets): the value rounded to the \
                      nearest integer and clamped to 2..=4, so each count gets a third of [0, 1]",
        low: 1.5,
        high: 4.5,
        unit: "vessels",
    },
    ZDim {
        name: "encounter_course_deg",
        description: "course of the main target relative to the own ship's: ±180 head-on, \
                      −90 crossing from starboard (own ship gives way), 0 overtaking or being \
                      overtaken, +90 crossing from port; ±5° seeded jitter",
        low: -180.0,
        high: 180.0,
        unit: "deg",
    },
    ZDim {
        name: "tcpa_s",
        description: "time from the start to the planned closest approach of own ship and \
                      main target (±5% jitter; shortened if the own route would not fit 80% of \
                      the episode limit)",
        low: 120.0,
        high: 900.0,
        unit: "s",
    },
    ZDim {
        name: "dcpa_m",
        description: "signed distance at the planned closest approach of the main target: \
                      z = 0.5 is an exact collision course (±25 m jitter), positive puts the \
                      target on the own ship's starboard side at the CPA, negative on its \
                      port side",
        low: -1500.0,
        high: 1500.0,
        unit: "m",
    },
    ZDim {
        name: "speed_ratio",
        description: "target speed / own speed (extra targets: this ×0.85..1.15)",
        low: 0.5,
        high: 1.5,
        unit: "ratio",
    },
    ZDim {
        name: "target_spread_m",
        description: "spread of the extra targets around the main conflict: each passes the \
                      own route up to this far from the main conflict point, with a DCPA of \
                      the main DCPA ± this (0: all targets converge at once)",
        low: 0.0,
        high: 2000.0,
        unit: "m",
    },
    ZDim {
        name: "obstacles",
        description: "islands (obstacle circles): rounded, clamped to 0..=3 (a quarter of \
                      [0, 1] each); fewer when no clear place is found",
        low: -0.5,
        high: 3.5,
        unit: "obstacles",
    },
    ZDim {
        name: "obstacle_offset_m",
        description: "distance from the own ship's planned track to an island's edge (at \
                      least the obstacle clearance + 50 m): small = islands next to the route",
        low: 100.0,
        high: 2500.0,
        unit: "m",
    },
    ZDim {
        name: "obstacle_radius_m",
        description: "island radius (±15% jitter; shrunk where needed to keep tracks clear)",
        low: 100.0,
        high: 800.0,
        unit: "m",
    },
];

/// Seconds a planned closest approach is never earlier than, whatever the episode limit.
const MIN_TCPA_S: f64 = 60.0;
/// Margin around everything in the area, and the smallest area side.
const AREA_MARGIN_M: f64 = 1500.0;
const MIN_AREA_SIDE_M: f64 = 8000.0;
/// Islands keep this much more than the obstacle clearance from every straight track.
const TRACK_MARGIN_M: f64 = 50.0;
/// Share of targets that steer for their goal instead of keeping their course.
const GOAL_SEEKING_SHARE: f64 = 0.25;
/// The `tcpa_s` range of `long-range`.
const LONG_RANGE_TCPA_S: (f64, f64) = (900.0, 1800.0);
/// Salt of the seed that decides which targets are policy vessels.
const POLICY_TARGET_SALT: u64 = 0x504F_4C49_4359;

/// The Water Area A generator (`water-area-a`).
#[derive(Debug, Clone)]
pub struct WaterAreaA {
    steering: Controller,
    /// Chance that a target is a `policy` vessel instead of a scripted one.
    policy_target_share: f64,
    /// `long-range`: the closest approach 15–30 min after the start, far beyond the sensor range.
    long_range: bool,
    dims: [ZDim; 9],
}

impl Default for WaterAreaA {
    fn default() -> Self {
        Self::new()
    }
}

impl WaterAreaA {
    /// Targets that steer for their goal are `goal-seeking`.
    pub fn new() -> Self {
        Self {
            steering: Controller::GoalSeeking,
            policy_target_share: 0.0,
            long_range: false,
            dims: DIMS,
        }
    }

    /// The `long-range` generator: Water Area A with the planned closest approach of own ship
    /// and main target 900–1800 s after the start (`tcpa_s`), so that the targets start far
    /// outside the sensor range and come into it only later. The scenario's
    /// `max_duration_s` is raised where the env's step limit would not leave time to arrive.
    pub fn long_range() -> Self {
        let mut dims = DIMS;
        dims[TCPA] = ZDim {
            name: "tcpa_s",
            description: "time from the start to the planned closest approach of own ship and \
                          main target (±5% jitter): the targets start far beyond the sensor \
                          range; the scenario's max_duration_s leaves time to arrive",
            low: LONG_RANGE_TCPA_S.0,
            high: LONG_RANGE_TCPA_S.1,
            unit: "s",
        };
        Self {
            long_range: true,
            dims,
            ..Self::new()
        }
    }

    /// Each target is, with this chance (seeded per target, independently of the rest of the
    /// layout), a `policy` vessel that steers for its own goal, instead of a scripted one: 0
    /// (the default) is the paper's single-agent training map, 1 makes every vessel a policy
    /// vessel. The layout is the same for the same z and seed whatever the share.
    pub fn with_policy_target_share(self, share: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&share) {
            return Err(SimError::InvalidConfig {
                field: "water-area-a policy_target_share".into(),
                value: share.to_string(),
                message: "must be in [0, 1]".into(),
            });
        }
        Ok(Self {
            policy_target_share: share,
            ..self
        })
    }

    /// The controller of the targets that steer for their goal (a seeded quarter of them; the
    /// others keep course): `goal-seeking` (the default) or `vo` (traffic that keeps to the
    /// rules). The scenarios are otherwise the same for the same z and seed.
    pub fn with_steering_controller(controller: Controller) -> Result<Self> {
        Self::new().steered_by(controller)
    }

    /// [`WaterAreaA::with_steering_controller`] for a configured generator (`long-range`, a
    /// policy-target share).
    pub fn steered_by(self, controller: Controller) -> Result<Self> {
        match controller {
            Controller::GoalSeeking | Controller::Vo => Ok(Self {
                steering: controller,
                ..self
            }),
            other => Err(SimError::InvalidConfig {
                field: "water-area-a steering controller".into(),
                value: other.name().into(),
                message: "must be goal-seeking or vo".into(),
            }),
        }
    }

    pub fn steering_controller(&self) -> Controller {
        self.steering
    }

    pub fn policy_target_share(&self) -> f64 {
        self.policy_target_share
    }
}

/// A vessel being placed, in the local frame.
#[derive(Debug, Clone)]
struct Planned {
    controller: Controller,
    start: Vec2,
    heading_deg: f64,
    speed_mps: f64,
    goal: Vec2,
}

/// What the geometry of one target resolves to.
struct TargetGeometry {
    start: Vec2,
    cpa_position: Vec2,
    speed_mps: f64,
}

/// The unit normal of the relative velocity that points to the own ship's starboard side (ties,
/// i.e. relative motion straight across the bow, go to the side ahead).
fn cpa_normal(v_rel: Vec2, own_dir: Vec2) -> Vec2 {
    let speed = v_rel.norm();
    let starboard = own_dir.starboard();
    if speed < 1e-9 {
        return starboard;
    }
    let n = v_rel.starboard().scale(1.0 / speed);
    let side = n.dot(starboard);
    if side > 1e-9 || (side.abs() <= 1e-9 && n.dot(own_dir) >= 0.0) {
        n
    } else {
        n.scale(-1.0)
    }
}

/// Start of a target that is at `conflict + dcpa·n` after `tcpa_s`, while the own ship (velocity
/// `v_own`) is at `conflict`.
fn place_target(
    conflict: Vec2,
    tcpa_s: f64,
    dcpa_m: f64,
    heading_deg: f64,
    speed_mps: f64,
    v_own: Vec2,
    own_dir: Vec2,
) -> TargetGeometry {
    let v_target = Vec2::from_heading_deg(heading_deg).scale(speed_mps);
    let n = cpa_normal(v_target.sub(v_own), own_dir);
    let cpa_position = conflict.add(n.scale(dcpa_m));
    TargetGeometry {
        start: cpa_position.sub(v_target.scale(tcpa_s)),
        cpa_position,
        speed_mps,
    }
}

impl ScenarioGenerator for WaterAreaA {
    fn name(&self) -> &'static str {
        if self.long_range {
            "long-range"
        } else {
            "water-area-a"
        }
    }

    fn dims(&self) -> &[ZDim] {
        &self.dims
    }

    fn max_vessels(&self) -> usize {
        4
    }

    fn generate(&self, z: &[f64], seed: u64, env: &EnvConfig) -> Result<Scenario> {
        check_z(self, z)?;
        generate_validated(env, |attempt, fallback| {
            self.build(z, seed, attempt, env, fallback)
        })
    }
}

impl WaterAreaA {
    /// One construction from (z, derived seed); `minimal` keeps only own ship and main target.
    pub(super) fn build(
        &self,
        z: &[f64],
        seed: u64,
        attempt: u64,
        env: &EnvConfig,
        minimal: bool,
    ) -> Result<Scenario> {
        let vessel_type = env.vessel_type_of("OS", VESSEL_TYPE)?;
        let mut rng = ChaCha8Rng::seed_from_u64(derived_seed(seed, attempt));
        let own_speed = vessel_type.service_speed_mps;
        let clearance = obstacle_clearance_m(env, vessel_type.length_m);
        let min_separation = min_start_separation_m(env, vessel_type.length_m);
        let env_budget_s = route_time_budget_s(env);
        // A long-range approach gets the time it needs: the latest CPA plus the longest run
        // beyond it, with 5% to spare.
        let budget_s = if self.long_range {
            env_budget_s.max(1.05 * LONG_RANGE_TCPA_S.1 + 2500.0 / own_speed)
        } else {
            env_budget_s
        };

        let n_vessels = if minimal {
            2
        } else {
            count_from_z(&DIMS[VESSELS], z[VESSELS], 2, 4)
        };
        let n_obstacles = if minimal {
            0
        } else {
            count_from_z(&DIMS[OBSTACLES], z[OBSTACLES], 0, 3)
        };

        // 1. Own ship.
        let own_heading = rng.random_range(0.0..360.0);
        let own_dir = Vec2::from_heading_deg(own_heading);
        let v_own = own_dir.scale(own_speed);
        let beyond_m = rng.random_range(1500.0..2500.0);
        let tcpa_cap = (budget_s - beyond_m / own_speed).max(MIN_TCPA_S);
        let tcpa_dim = &self.dims[TCPA];
        let mut tcpa = (tcpa_dim.value(z[TCPA]) * (1.0 + rng.random_range(-0.05..0.05)))
            .clamp(tcpa_dim.low, tcpa_dim.high)
            .min(tcpa_cap);

        // 2. Main target.
        let relative_course =
            DIMS[ENCOUNTER_COURSE].value(z[ENCOUNTER_COURSE]) + rng.random_range(-5.0..5.0);
        let main_heading = own_heading + relative_course;
        let ratio = DIMS[SPEED_RATIO].value(z[SPEED_RATIO]) * (1.0 + rng.random_range(-0.03..0.03));
        let mut main_speed = ratio * own_speed;
        let dcpa = DIMS[DCPA].value(z[DCPA]) + rng.random_range(-25.0..25.0);
        let main_dir = Vec2::from_heading_deg(main_heading);
        let v_rel = |speed: f64| main_dir.scale(speed).sub(v_own);
        // Start separation of own ship and main target: √(D² + |v_rel|²·T²) (n ⊥ v_rel).
        let separation =
            |speed: f64, t: f64| (dcpa * dcpa + v_rel(speed).dot(v_rel(speed)) * t * t).sqrt();
        if separation(main_speed, tcpa) < min_separation {
            let rel = v_rel(main_speed).norm();
            // 2% above the minimum, so rounding cannot bring it below.
            let needed = (1.0404 * min_separation * min_separation - dcpa * dcpa)
                .max(0.0)
                .sqrt();
            let t_max = tcpa_dim.high.min(tcpa_cap).max(tcpa);
            if rel > 1e-9 {
                tcpa = (needed / rel).clamp(tcpa, t_max);
            } else {
                tcpa = t_max;
            }
            if separation(main_speed, tcpa) < min_separation {
                // |v_rel|² = (V − U cos θ)² + U² sin² θ: pick the V on the same side of U cos θ
                // as the drawn speed that gives the needed relative speed.
                let v_needed = 1.01 * needed / tcpa;
                let cos_t = relative_course.to_radians().cos();
                let sin_t = relative_course.to_radians().sin();
                let root = (v_needed * v_needed - own_speed * own_speed * sin_t * sin_t)
                    .max(0.0)
                    .sqrt();
                let faster = own_speed * cos_t + root;
                let slower = own_speed * cos_t - root;
                main_speed = if main_speed < own_speed * cos_t && slower > 0.3 * own_speed {
                    slower
                } else {
                    faster.min(25.0)
                };
            }
        }
        let conflict = Vec2::ZERO;
        let own_start = conflict.sub(v_own.scale(tcpa));
        let own_goal = conflict.add(own_dir.scale(beyond_m));
        let mut main = place_target(
            conflict,
            tcpa,
            dcpa,
            main_heading,
            main_speed,
            v_own,
            own_dir,
        );
        // Last resort (not reached for the configured ranges): back along its course.
        for _ in 0..20 {
            if main.start.distance(own_start) >= min_separation {
                break;
            }
            main.start = main.start.sub(main_dir.scale(200.0));
        }
        let mut vessels = vec![Planned {
            controller: Controller::Policy,
            start: own_start,
            heading_deg: own_heading,
            speed_mps: own_speed,
            goal: own_goal,
        }];
        let goal_past_cpa = rng.random_range(1500.0..2500.0);
        vessels.push(Planned {
            controller: target_controller(&mut rng, self.steering),
            start: main.start,
            heading_deg: main_heading,
            speed_mps: main.speed_mps,
            goal: main.cpa_position.add(main_dir.scale(goal_past_cpa)),
        });

        // 3. Extra targets around the main conflict.
        let spread = DIMS[TARGET_SPREAD].value(z[TARGET_SPREAD]);
        let mut courses = vec![relative_course];
        for _ in 2..n_vessels {
            let controller = target_controller(&mut rng, self.steering);
            let speed = (ratio * rng.random_range(0.85..1.15)).clamp(0.4, 1.6) * own_speed;
            let shift = (spread * rng.random_range(-1.0..1.0))
                .clamp(-0.5 * own_speed * tcpa, 0.5 * beyond_m);
            let t_k = tcpa + shift / own_speed;
            let d_k = dcpa + spread * rng.random_range(-1.0..1.0);
            let goal_past = rng.random_range(1500.0..2500.0);
            let conflict_k = conflict.add(own_dir.scale(shift));
            let mut placed = None;
            'courses: for _ in 0..6 {
                let course = draw_distinct_course(&mut rng, &courses);
                let heading = own_heading + course;
                let dir = Vec2::from_heading_deg(heading);
                let g = place_target(conflict_k, t_k, d_k, heading, speed, v_own, own_dir);
                for push in 0..=10 {
                    let start = g.start.sub(dir.scale(300.0 * f64::from(push)));
                    if vessels
                        .iter()
                        .all(|v| v.start.distance(start) >= min_separation)
                    {
                        placed = Some((
                            course,
                            Planned {
                                controller,
                                start,
                                heading_deg: heading,
                                speed_mps: speed,
                                goal: g.cpa_position.add(dir.scale(goal_past)),
                            },
                        ));
                        break 'courses;
                    }
                }
            }
            if let Some((course, p)) = placed {
                courses.push(course);
                vessels.push(p);
            }
        }

        // Policy targets: their own draw, so the layout is the same whatever the share.
        if self.policy_target_share > 0.0 {
            let mut pick = ChaCha8Rng::seed_from_u64(derived_seed(seed ^ POLICY_TARGET_SALT, 1));
            for v in vessels.iter_mut().skip(1) {
                if pick.random::<f64>() < self.policy_target_share {
                    v.controller = Controller::Policy;
                }
            }
        }

        // 4. Islands alongside the own route, clear of every track.
        let offset = DIMS[OBSTACLE_OFFSET]
            .value(z[OBSTACLE_OFFSET])
            .max(clearance + TRACK_MARGIN_M);
        let radius_dim = &DIMS[OBSTACLE_RADIUS];
        let mut obstacles: Vec<Obstacle> = Vec::new();
        for k in 0..n_obstacles {
            let radius = (radius_dim.value(z[OBSTACLE_RADIUS]) * rng.random_range(0.85..1.15))
                .clamp(radius_dim.low, radius_dim.high);
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let along = rng.random_range(0.1..0.9);
            if let Some((centre, r)) = place_island(
                &vessels, own_start, own_goal, own_dir, offset, radius, side, along, clearance,
            ) {
                obstacles.push(Obstacle {
                    name: Some(format!("island {}", k + 1)),
                    x_m: centre.x,
                    y_m: centre.y,
                    radius_m: r,
                });
            }
        }

        // 5. Area.
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut include = |p: Vec2, r: f64| {
            lo = Vec2::new(lo.x.min(p.x - r), lo.y.min(p.y - r));
            hi = Vec2::new(hi.x.max(p.x + r), hi.y.max(p.y + r));
        };
        for v in &vessels {
            include(v.start, 0.0);
            include(v.goal, 0.0);
        }
        for o in &obstacles {
            include(Vec2::new(o.x_m, o.y_m), o.radius_m);
        }
        let (lo, hi) = pad_area(lo, hi);

        let names = ["OS", "TS1", "TS2", "TS3"];
        let mut scenario = Scenario {
            name: format!("{}-s{seed}", self.name()),
            description: format!(
                "{} (generated, seed {seed}{}): {} vessels, {} islands; {}",
                if self.long_range {
                    "Long-range approach"
                } else {
                    "Water Area A"
                },
                if minimal {
                    ", minimal fallback layout"
                } else {
                    ""
                },
                vessels.len(),
                obstacles.len(),
                describe_z(&self.dims, z)
            ),
            // 0.8 of the duration is the route budget (as `route_time_budget_s` for the env's).
            max_duration_s: (budget_s > env_budget_s)
                .then(|| (budget_s / 0.8 / 60.0).ceil() * 60.0),
            area: WaterArea {
                x_min_m: lo.x,
                x_max_m: hi.x,
                y_min_m: lo.y,
                y_max_m: hi.y,
            },
            obstacles,
            vessels: vessels
                .iter()
                .zip(names)
                .map(|(v, name)| VesselSpec {
                    name: name.to_string(),
                    vessel_type: VESSEL_TYPE.to_string(),
                    controller: v.controller,
                    x_m: v.start.x,
                    y_m: v.start.y,
                    heading_deg: v.heading_deg,
                    speed_mps: Some(v.speed_mps),
                    goal_x_m: v.goal.x,
                    goal_y_m: v.goal.y,
                    goal_name: None,
                    goal_radius_m: 150.0,
                })
                .collect(),
        };
        shift_to_origin(&mut scenario, lo, hi);
        round_scenario(&mut scenario);
        Ok(scenario)
    }
}

fn target_controller(rng: &mut ChaCha8Rng, steering: Controller) -> Controller {
    if rng.random_bool(GOAL_SEEKING_SHARE) {
        steering
    } else {
        Controller::KeepCourse
    }
}

/// A relative course in (−180, 180] at least 30° from every course in `taken` (up to 12
/// draws; the last draw is kept when none is far enough).
fn draw_distinct_course(rng: &mut ChaCha8Rng, taken: &[f64]) -> f64 {
    let mut course = 0.0;
    for _ in 0..12 {
        course = rng.random_range(-180.0..180.0);
        let far = taken.iter().all(|&t| {
            let d = (course - t).rem_euclid(360.0);
            d.min(360.0 - d) >= 30.0
        });
        if far {
            break;
        }
    }
    course
}

/// Where an island of `radius` goes: beside the own route at `along` ∈ [0, 1] of it, on `side`
/// (+1 starboard), its edge `offset` from the track. Tries the other side, then fixed positions
/// along the route, then half and a quarter of the radius (never under 50 m); None = drop it.
#[allow(clippy::too_many_arguments)]
fn place_island(
    vessels: &[Planned],
    own_start: Vec2,
    own_goal: Vec2,
    own_dir: Vec2,
    offset: f64,
    radius: f64,
    side: f64,
    along: f64,
    clearance: f64,
) -> Option<(Vec2, f64)> {
    let starboard = own_dir.starboard();
    for shrink in [1.0, 0.5, 0.25] {
        let r = (radius * shrink).max(50.0);
        for a in [along, 0.2, 0.8, 0.35, 0.65, 0.5] {
            for s in [side, -side] {
                let on_route = own_start.add(own_goal.sub(own_start).scale(a));
                let centre = on_route.add(starboard.scale(s * (offset + r)));
                let clear = vessels.iter().all(|v| {
                    point_segment_distance_m(centre, v.start, v.goal)
                        >= r + clearance + TRACK_MARGIN_M
                });
                if clear {
                    return Some((centre, r));
                }
            }
        }
    }
    None
}

/// The bounding box grown by the margin and to the smallest side.
fn pad_area(lo: Vec2, hi: Vec2) -> (Vec2, Vec2) {
    let mut lo = lo.sub(Vec2::new(AREA_MARGIN_M, AREA_MARGIN_M));
    let mut hi = hi.add(Vec2::new(AREA_MARGIN_M, AREA_MARGIN_M));
    let grow_x = (MIN_AREA_SIDE_M - (hi.x - lo.x)).max(0.0) / 2.0;
    let grow_y = (MIN_AREA_SIDE_M - (hi.y - lo.y)).max(0.0) / 2.0;
    lo = lo.sub(Vec2::new(grow_x, grow_y));
    hi = hi.add(Vec2::new(grow_x, grow_y));
    (lo, hi)
}
