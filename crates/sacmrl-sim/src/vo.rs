//! The `vo` controller: COLREGs-constrained velocity obstacles for a rudder-only ship, in the
//! style of Kuwata, Wolf, Zarzhitsky and Huntsberger (2014), "Safe maritime autonomous
//! navigation with COLREGS, using velocity obstacles", IEEE Journal of Oceanic Engineering
//! 39(1). `docs/controllers.md` describes it with its parameters.
//!
//! Each decision step the own ship chooses a course among candidates (speed is fixed, as for
//! the policy) and tracks it with the PD heading controller of `goal-seeking`, within its
//! rudder and yaw-rate limits. The candidates are the whole circle at `course_step_deg` around
//! the reference course, plus the present heading, the last chosen course and a stand-on
//! vessel's held course. The reference is the line-of-sight course back to and along the
//! vessel's route (its start → goal line; the goal bearing near the goal).
//!
//! A candidate is scored by predicting the own track to it (the ship's Nomoto model under the
//! PD controller until the heading has settled, then a straight line; up to the goal) against
//! every target within sensor range moving on at its present velocity (for `horizon_s`) and
//! every obstacle circle and the area edge (for `obstacle_horizon_s`):
//!
//! ```text
//! J(c) = goal_weight · |c − reference|/π + port_turn_weight · max(0, ψ − c)/π
//!      + Σ targets  proximity_weight · √prox · urg(t_cpa) + collision_weight · urg(t_hit)
//!                   + colregs_weight · [the target's COLREGs constraint is broken]
//!      + max obstacles  proximity_weight · prox · urg_o(t_cpa)
//!      + collision_weight · [the track runs aground or leaves the area]
//! prox = clamp((σ − d_min)/(σ − ρ), 0, 1)
//! urg(t) = 1 − t/(2·horizon_s),  urg_o(t) = 1 − t/(2·obstacle_horizon_s)
//! ```
//!
//! with ψ the present heading, d_min the smallest predicted separation (at t_cpa), σ the safe
//! passing distance, ρ the collision distance plus `critical_margin_m` and t_hit the first time
//! the track comes within ρ. The velocity obstacle of a hazard is the set of candidates with
//! d_min < σ, its collision core the candidates with d_min < ρ. Where no candidate within 90°
//! of the reference that is clear of the obstacles keeps σ from a target (a narrow channel),
//! that target's σ becomes `narrow_safe_distance_m`.
//!
//! COLREGs: each target's class comes from [`crate::risk::classify_geometry`] (risk: DCPA
//! below σ within the horizon), is latched when the risk first appears and is kept until the
//! two have passed and are opening, or the target leaves sensor range:
//! - head-on (Rule 14): passing the target on own starboard side breaks the constraint (port to
//!   port only), so own ship alters to starboard;
//! - crossing, give-way (Rule 15): crossing ahead of the target (own ship forward of its beam
//!   at the closest approach) breaks it, so own ship passes astern;
//! - overtaking (Rule 13): keep clear by the velocity obstacle, on either side;
//! - stand-on (crossing stand-on, being overtaken; Rule 17): own ship holds the course it had
//!   when the encounter began until action is required (TCPA below `stand_on_tcpa_s` with a
//!   DCPA below σ) or the held course runs into something else; then it acts, and in a
//!   crossing a course to port of the held one breaks the constraint (Rule 17(c)).
//!
//! Only passings closer than 2σ break a constraint, and a broken one costs `colregs_weight`,
//! so an unavoidable breach (the target does not keep to the rules, the channel is too narrow)
//! is still chosen when every compliant course is worse. The chosen course is kept unless
//! another candidate is better by more than `hysteresis_cost`.
//!
//! It uses what a ship has: positions and velocities of targets within
//! `observation.sensor_range_m` (radar, AIS), the charted obstacles within that range, its own
//! state, model and route. It is deterministic: plain arithmetic on the state.

use serde::{Deserialize, Serialize};

use crate::collision::segment_min_distance_sq;
use crate::risk::{
    ColregsThresholds, EncounterClass, classify_geometry, cpa_relative, relative_geometry_deg,
};
use crate::scenario::WaterArea;
use crate::units::{bearing_rad, deg_to_rad, sin_cos_small, wrap_pi};
use crate::vessel::Dynamics;

/// Parameters of the `vo` controller (the env config's `[vo]` table). Costs are dimensionless:
/// a course opposite to the reference course costs `goal_weight`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoConfig {
    /// Passing distance to other vessels, centre to centre (σ). Also the DCPA below which a
    /// risk of collision exists for the COLREGs classes. Default 926 m (0.5 NM).
    #[serde(default = "default_safe_distance_m")]
    pub safe_distance_m: f64,
    /// Passing distance to a target where the water does not admit `safe_distance_m`: no
    /// course within 90° of the reference course that is clear of the obstacles keeps it.
    /// Default 250 m.
    #[serde(default = "default_narrow_safe_distance_m")]
    pub narrow_safe_distance_m: f64,
    /// Passing distance to obstacles beyond the collision clearance (radius + the vessel's
    /// obstacle clearance), so σ of an obstacle = radius + clearance + this. Default 100 m.
    #[serde(default = "default_obstacle_margin_m")]
    pub obstacle_margin_m: f64,
    /// Added to the collision distance (vessels) or clearance (obstacles) to give ρ, the radius
    /// of the collision core. Default 50 m.
    #[serde(default = "default_critical_margin_m")]
    pub critical_margin_m: f64,
    /// How far ahead tracks are predicted; also the TCPA below which a risk of collision
    /// exists. Default 600 s.
    #[serde(default = "default_horizon_s")]
    pub horizon_s: f64,
    /// How far ahead tracks are checked against obstacles and the area edge: static hazards
    /// matter only for the next manoeuvre, and a course that runs into a bank far ahead can be
    /// changed later (a straight course need not clear a whole channel). Default 180 s.
    #[serde(default = "default_obstacle_horizon_s")]
    pub obstacle_horizon_s: f64,
    /// The preferred course is the line-of-sight course to the route (start → goal) with this
    /// lookahead distance: back to the track after a manoeuvre, then along it; within this of
    /// the goal, the goal bearing. Default 800 m.
    #[serde(default = "default_route_lookahead_m")]
    pub route_lookahead_m: f64,
    /// Step of the predicted turn (the PD command is held over a step, as in the simulator).
    /// Default 5 s.
    #[serde(default = "default_prediction_step_s")]
    pub prediction_step_s: f64,
    /// Spacing of the candidate courses around the reference course (the whole circle), besides
    /// the present heading and the last chosen course. Default 5°.
    #[serde(default = "default_course_step_deg")]
    pub course_step_deg: f64,
    /// A stand-on vessel acts once the TCPA of a target it stands on for falls below this with
    /// a DCPA below `safe_distance_m`. Default 180 s.
    #[serde(default = "default_stand_on_tcpa_s")]
    pub stand_on_tcpa_s: f64,
    /// The last chosen course is kept unless a candidate costs less by more than this.
    /// Default 0.02 (a 3.6° deviation from the reference course).
    #[serde(default = "default_hysteresis_cost")]
    pub hysteresis_cost: f64,
    /// Weight of the deviation from the reference course (per 180°). Default 1.
    #[serde(default = "default_goal_weight")]
    pub goal_weight: f64,
    /// Weight of an alteration to port of the present heading (per 180°): the seaman's
    /// preference for starboard alterations, which also decides a tie. Default 0.1.
    #[serde(default = "default_port_turn_weight")]
    pub port_turn_weight: f64,
    /// Weight of entering a hazard's safe distance (√prox for vessels, prox for obstacles;
    /// 1 at the collision core). Default 1.5.
    #[serde(default = "default_proximity_weight")]
    pub proximity_weight: f64,
    /// Weight of a predicted collision with a vessel (entering ρ; times the urgency), and the
    /// cost of running aground or out of the area within the obstacle horizon. Default 10.
    #[serde(default = "default_collision_weight")]
    pub collision_weight: f64,
    /// Cost of breaking a target's COLREGs constraint. Default 1.5.
    #[serde(default = "default_colregs_weight")]
    pub colregs_weight: f64,
}

fn default_safe_distance_m() -> f64 {
    926.0
}
fn default_narrow_safe_distance_m() -> f64 {
    250.0
}
fn default_obstacle_margin_m() -> f64 {
    100.0
}
fn default_critical_margin_m() -> f64 {
    50.0
}
fn default_horizon_s() -> f64 {
    600.0
}
fn default_obstacle_horizon_s() -> f64 {
    180.0
}
fn default_route_lookahead_m() -> f64 {
    800.0
}
fn default_prediction_step_s() -> f64 {
    5.0
}
fn default_course_step_deg() -> f64 {
    5.0
}
fn default_stand_on_tcpa_s() -> f64 {
    180.0
}
fn default_hysteresis_cost() -> f64 {
    0.02
}
fn default_goal_weight() -> f64 {
    1.0
}
fn default_port_turn_weight() -> f64 {
    0.1
}
fn default_proximity_weight() -> f64 {
    1.5
}
fn default_collision_weight() -> f64 {
    10.0
}
fn default_colregs_weight() -> f64 {
    1.5
}

impl Default for VoConfig {
    fn default() -> Self {
        Self {
            safe_distance_m: default_safe_distance_m(),
            narrow_safe_distance_m: default_narrow_safe_distance_m(),
            obstacle_margin_m: default_obstacle_margin_m(),
            critical_margin_m: default_critical_margin_m(),
            horizon_s: default_horizon_s(),
            obstacle_horizon_s: default_obstacle_horizon_s(),
            route_lookahead_m: default_route_lookahead_m(),
            prediction_step_s: default_prediction_step_s(),
            course_step_deg: default_course_step_deg(),
            stand_on_tcpa_s: default_stand_on_tcpa_s(),
            hysteresis_cost: default_hysteresis_cost(),
            goal_weight: default_goal_weight(),
            port_turn_weight: default_port_turn_weight(),
            proximity_weight: default_proximity_weight(),
            collision_weight: default_collision_weight(),
            colregs_weight: default_colregs_weight(),
        }
    }
}

impl VoConfig {
    /// The (field, value, requirement) of the first bad value, if any.
    pub(crate) fn check(&self) -> Option<(&'static str, f64, &'static str)> {
        let positive = [
            ("vo.safe_distance_m", self.safe_distance_m),
            ("vo.narrow_safe_distance_m", self.narrow_safe_distance_m),
            ("vo.horizon_s", self.horizon_s),
            ("vo.obstacle_horizon_s", self.obstacle_horizon_s),
            ("vo.route_lookahead_m", self.route_lookahead_m),
            ("vo.prediction_step_s", self.prediction_step_s),
            ("vo.course_step_deg", self.course_step_deg),
            ("vo.goal_weight", self.goal_weight),
        ];
        for (f, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Some((f, v, "must be a positive finite number"));
            }
        }
        let non_negative = [
            ("vo.obstacle_margin_m", self.obstacle_margin_m),
            ("vo.critical_margin_m", self.critical_margin_m),
            ("vo.stand_on_tcpa_s", self.stand_on_tcpa_s),
            ("vo.hysteresis_cost", self.hysteresis_cost),
            ("vo.port_turn_weight", self.port_turn_weight),
            ("vo.proximity_weight", self.proximity_weight),
            ("vo.collision_weight", self.collision_weight),
            ("vo.colregs_weight", self.colregs_weight),
        ];
        for (f, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Some((f, v, "must be finite and ≥ 0"));
            }
        }
        if self.course_step_deg > 90.0 {
            return Some(("vo.course_step_deg", self.course_step_deg, "must be ≤ 90°"));
        }
        if self.prediction_step_s > self.horizon_s {
            return Some((
                "vo.prediction_step_s",
                self.prediction_step_s,
                "must not exceed vo.horizon_s",
            ));
        }
        None
    }

    /// The COLREGs thresholds the controller classifies with: risk within the horizon and the
    /// safe distance, the default head-on sectors.
    pub fn colregs(&self) -> ColregsThresholds {
        ColregsThresholds {
            risk_dcpa_m: self.safe_distance_m,
            risk_tcpa_s: self.horizon_s,
            ..ColregsThresholds::default()
        }
    }
}

/// The own ship as the controller sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OwnShip {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub yaw_rate_rad_per_s: f64,
    pub rudder_rad: f64,
    pub speed_mps: f64,
    pub dynamics: Dynamics,
    /// (kp, kd) of the PD heading controller.
    pub pd_gains: (f64, f64),
    pub goal_x_m: f64,
    pub goal_y_m: f64,
    pub goal_radius_m: f64,
    /// Where the vessel's route (its passage plan: a straight line to the goal) starts: the
    /// vessel's start.
    pub route_start_x_m: f64,
    pub route_start_y_m: f64,
    /// Collision with an obstacle at radius + this.
    pub obstacle_clearance_m: f64,
}

/// A target vessel within sensor range: its position and velocity, and the collision
/// distance of the pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Index of the target in its episode (the key of the latched COLREGs role).
    pub id: usize,
    pub x_m: f64,
    pub y_m: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Compass heading (for its bow and beam), even when it is not moving.
    pub heading_rad: f64,
    /// The centre distance at which the two collide (circle model: the safety distance;
    /// domain model: the larger domain's longest semi-axis).
    pub collision_distance_m: f64,
}

/// What the controller remembers of one vessel between steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoMemory {
    /// The course chosen at the last step.
    pub course_rad: Option<f64>,
    /// The latched COLREGs class towards each target id, with the held course of a stand-on.
    roles: Vec<Option<Role>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Role {
    class: EncounterClass,
    hold_rad: f64,
}

impl VoMemory {
    /// Forgets everything (a new episode).
    pub fn clear(&mut self) {
        self.course_rad = None;
        self.roles.clear();
    }

    /// The latched class towards target `id`, if any.
    pub fn role(&self, id: usize) -> Option<EncounterClass> {
        self.roles.get(id).copied().flatten().map(|r| r.class)
    }
}

/// Reused buffers (no allocation per step once warm).
#[derive(Debug, Clone, Default)]
pub struct VoScratch {
    hazards: Vec<Hazard>,
    candidates: Vec<f64>,
    /// [candidate][hazard], row by row.
    encounters: Vec<Encounter>,
    area_hits: Vec<f64>,
    clear_forward: Vec<bool>,
}

/// What a constraint forbids.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Constraint {
    None,
    /// Head-on: the target must not pass on own starboard side.
    PortToPort,
    /// Give-way crossing: own ship must not pass ahead of the target's beam.
    NotAhead,
    /// Stand-on crossing once acting: no course to port of the held one.
    NoPortOf(f64),
}

#[derive(Debug, Clone, Copy)]
struct Hazard {
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    /// The target's bow direction (sin, cos); unused for obstacles.
    bow: (f64, f64),
    rho: f64,
    sigma: f64,
    is_obstacle: bool,
    /// Left out of the hold test (a target own ship stands on for).
    stood_on: bool,
    constraint: Constraint,
}

/// Per hazard, over one candidate's predicted track.
#[derive(Debug, Clone, Copy)]
struct Encounter {
    d_min: f64,
    t_min: f64,
    t_hit: f64,
    /// Own position minus the hazard's at t_min, and own heading (sin, cos) then.
    rel: (f64, f64),
    heading: (f64, f64),
}

impl Encounter {
    const NONE: Self = Self {
        d_min: f64::INFINITY,
        t_min: 0.0,
        t_hit: f64::INFINITY,
        rel: (0.0, 0.0),
        heading: (0.0, 1.0),
    };
}

/// Chooses the course (compass, radians) for `own` and updates `memory`.
///
/// `targets` are the other vessels within sensor range; `obstacles` are circles
/// [x, y, radius] (all of the scenario's; those beyond `sensor_range_m` of their edge are left
/// out); `area` is the navigable rectangle.
#[allow(clippy::too_many_arguments)]
pub fn choose_course(
    cfg: &VoConfig,
    own: &OwnShip,
    targets: &[Target],
    obstacles: &[[f64; 3]],
    area: &WaterArea,
    sensor_range_m: f64,
    memory: &mut VoMemory,
    scratch: &mut VoScratch,
) -> f64 {
    let psi = own.heading_rad;
    let (sp, cp) = psi.sin_cos();
    let (vx, vy) = (own.speed_mps * sp, own.speed_mps * cp);
    let reference = route_course(own, cfg.route_lookahead_m);
    let previous = memory.course_rad.unwrap_or(psi);
    let thresholds = cfg.colregs();

    // Roles: release the passed or lost ones, latch new ones.
    let max_id = targets.iter().map(|t| t.id + 1).max().unwrap_or(0);
    if memory.roles.len() < max_id {
        memory.roles.resize(max_id, None);
    }
    for (id, role) in memory.roles.iter_mut().enumerate() {
        if role.is_some() && !targets.iter().any(|t| t.id == id) {
            *role = None;
        }
    }
    let hazards = &mut scratch.hazards;
    hazards.clear();
    let mut stand_on_only = false;
    let mut must_act = false;
    for t in targets {
        let (px, py) = (t.x_m - own.x_m, t.y_m - own.y_m);
        let c = cpa_relative(px, py, t.vx_mps - vx, t.vy_mps - vy);
        let (beta_own, beta_other, course_diff) = relative_geometry_deg(px, py, psi, t.heading_rad);
        let rho = t.collision_distance_m + cfg.critical_margin_m;
        let sigma = cfg.safe_distance_m.max(rho + 1.0);
        let role = &mut memory.roles[t.id];
        if let Some(r) = role {
            let abaft = |b: f64| b.abs() > 112.5;
            let passed = abaft(beta_own) || abaft(beta_other);
            let range = px.hypot(py);
            if c.tcpa_s <= 0.0 && (passed || range >= sigma) {
                *role = None;
            } else if r.class.stands_on() {
                must_act |= c.tcpa_s < cfg.stand_on_tcpa_s && c.dcpa_m < sigma;
            }
        }
        if role.is_none() {
            let class = classify_geometry(beta_own, beta_other, course_diff, c, &thresholds);
            if class != EncounterClass::NoEncounter {
                *role = Some(Role {
                    class,
                    hold_rad: previous,
                });
                if class.stands_on() {
                    must_act |= c.tcpa_s < cfg.stand_on_tcpa_s && c.dcpa_m < sigma;
                }
            }
        }
        let constraint = match role.map(|r| r.class) {
            Some(EncounterClass::HeadOn) => Constraint::PortToPort,
            Some(EncounterClass::CrossingGiveWay) => Constraint::NotAhead,
            Some(EncounterClass::CrossingStandOn) => {
                Constraint::NoPortOf(role.map_or(previous, |r| r.hold_rad))
            }
            _ => Constraint::None,
        };
        let stood_on = role.is_some_and(|r| r.class.stands_on());
        stand_on_only |= stood_on;
        hazards.push(Hazard {
            x: t.x_m,
            y: t.y_m,
            vx: t.vx_mps,
            vy: t.vy_mps,
            bow: t.heading_rad.sin_cos(),
            rho,
            sigma,
            is_obstacle: false,
            stood_on,
            constraint,
        });
    }
    if memory.roles.iter().flatten().any(|r| r.class.gives_way()) {
        stand_on_only = false;
    }
    let range2 = sensor_range_m * sensor_range_m;
    for o in obstacles {
        let (dx, dy) = (o[0] - own.x_m, o[1] - own.y_m);
        let edge = (dx * dx + dy * dy).sqrt() - o[2];
        if edge * edge.abs() > range2 {
            continue;
        }
        let rho = o[2] + own.obstacle_clearance_m + cfg.critical_margin_m;
        hazards.push(Hazard {
            x: o[0],
            y: o[1],
            vx: 0.0,
            vy: 0.0,
            bow: (0.0, 1.0),
            rho,
            sigma: o[2]
                + own.obstacle_clearance_m
                + cfg.obstacle_margin_m.max(cfg.critical_margin_m + 1.0),
            is_obstacle: true,
            stood_on: false,
            constraint: Constraint::None,
        });
    }

    // Candidates: the circle around the reference, the present heading, the last chosen
    // course and, for a stand-on vessel, the held course.
    let hold = memory
        .roles
        .iter()
        .flatten()
        .find(|r| r.class.stands_on())
        .map_or(previous, |r| r.hold_rad);
    let candidates = &mut scratch.candidates;
    candidates.clear();
    let step = deg_to_rad(cfg.course_step_deg);
    let n = (std::f64::consts::TAU / step).round().max(4.0) as i64;
    let half = n / 2;
    for k in -half + 1..=n - half {
        candidates.push(wrap_pi(reference + k as f64 * step));
    }
    candidates.push(wrap_pi(psi));
    let i_previous = candidates.len();
    candidates.push(wrap_pi(previous));
    let i_hold = candidates.len();
    candidates.push(wrap_pi(hold));

    // Every candidate's predicted passing of every hazard.
    let n_h = hazards.len();
    let (encounters, area_hits) = (&mut scratch.encounters, &mut scratch.area_hits);
    encounters.clear();
    encounters.resize(candidates.len() * n_h, Encounter::NONE);
    area_hits.clear();
    for (i, &c) in candidates.iter().enumerate() {
        let enc = &mut encounters[i * n_h..(i + 1) * n_h];
        area_hits.push(predict(cfg, own, hazards, enc, area, c));
    }

    // Narrow water: a target from which no course within 90° of the reference, clear of
    // the obstacles' collision cores and the area edge, keeps the safe distance is passed at
    // the narrow-water distance instead (the circumstances do not admit more).
    let forward = std::f64::consts::FRAC_PI_2 + 1e-9;
    let clear_forward = &mut scratch.clear_forward;
    clear_forward.clear();
    for (i, &c) in candidates.iter().enumerate() {
        let enc = &encounters[i * n_h..(i + 1) * n_h];
        clear_forward.push(
            wrap_pi(c - reference).abs() <= forward
                && area_hits[i].is_infinite()
                && hazards
                    .iter()
                    .zip(enc)
                    .all(|(h, e)| !h.is_obstacle || e.t_hit.is_infinite()),
        );
    }
    for (j, h) in hazards.iter_mut().enumerate() {
        if h.is_obstacle {
            continue;
        }
        // Already inside σ is not narrow water: a course that does not close in counts.
        let now = (h.x - own.x_m).hypot(h.y - own.y_m);
        let keep = h.sigma.min(now - cfg.critical_margin_m);
        let room = clear_forward
            .iter()
            .enumerate()
            .any(|(i, &ok)| ok && encounters[i * n_h + j].d_min >= keep);
        if !room {
            h.sigma = cfg.narrow_safe_distance_m.min(h.sigma).max(h.rho + 1.0);
        }
    }

    let cost_of = |i: usize, skip_stood_on: bool| {
        cost(
            cfg,
            own,
            hazards,
            &encounters[i * n_h..(i + 1) * n_h],
            area_hits[i],
            reference,
            candidates[i],
            skip_stood_on,
        )
    };
    // Stand-on: hold the course while nothing else is in the way.
    if stand_on_only && !must_act && cost_of(i_hold, true).1 {
        memory.course_rad = Some(hold);
        return hold;
    }
    let (mut best, mut best_cost) = (previous, f64::INFINITY);
    for (i, &c) in candidates.iter().enumerate() {
        let j = cost_of(i, false).0;
        if j < best_cost {
            best_cost = j;
            best = c;
        }
    }
    let previous_cost = cost_of(i_previous, false).0;
    let chosen = if memory.course_rad.is_some() && previous_cost <= best_cost + cfg.hysteresis_cost
    {
        previous
    } else {
        best
    };
    memory.course_rad = Some(chosen);
    chosen
}

/// Predicts the own track to `course` against every hazard (`enc`, one per hazard): the PD
/// turn, then the straight line, within the horizon and until the goal is reached. Returns the
/// time at which the track leaves the area (infinite if it does not).
fn predict(
    cfg: &VoConfig,
    own: &OwnShip,
    hazards: &[Hazard],
    enc: &mut [Encounter],
    area: &WaterArea,
    course: f64,
) -> f64 {
    let horizon = cfg.horizon_s;
    let dt = cfg.prediction_step_s;
    let u = own.speed_mps;
    let d = &own.dynamics;
    let (kp, kd) = own.pd_gains;
    let (gx, gy) = (own.goal_x_m, own.goal_y_m);
    let gr2 = own.goal_radius_m * own.goal_radius_m;
    let (mut x, mut y) = (own.x_m, own.y_m);
    let mut psi = own.heading_rad;
    let (mut s, mut c) = psi.sin_cos();
    let (mut r, mut delta) = (own.yaw_rate_rad_per_s, own.rudder_rad);
    let mut t = 0.0;
    let mut end = horizon;
    let mut area_hit = f64::INFINITY;
    let settle_err = deg_to_rad(1.0);
    let settle_rate = deg_to_rad(0.1);
    let half = 0.5 * dt;
    let static_end = cfg.obstacle_horizon_s.min(horizon);

    // Turn phase: the PD command held over each step, two half steps of rudder and yaw.
    let mut settled = false;
    while t < end {
        let err = wrap_pi(course - psi);
        if err.abs() < settle_err && r.abs() < settle_rate {
            settled = true;
            break;
        }
        let command = (kp * err - kd * r).clamp(-d.max_rudder_rad, d.max_rudder_rad);
        let (x0, y0) = (x, y);
        for _ in 0..2 {
            let max_move = d.rudder_rate_rad_per_s * half;
            delta += (command - delta).clamp(-max_move, max_move);
            let accel =
                (d.gain_per_s * delta - r - d.n3_s2 * r * r * r) * d.inv_time_constant_per_s;
            let r1 = (r + half * accel).clamp(-d.max_yaw_rate_rad_per_s, d.max_yaw_rate_rad_per_s);
            let dpsi = 0.5 * (r + r1) * half;
            let (sm, cm) = rotate(s, c, 0.5 * dpsi);
            x += u * half * sm;
            y += u * half * cm;
            (s, c) = rotate(s, c, dpsi);
            psi = wrap_pi(psi + dpsi);
            r = r1;
        }
        let t0 = t;
        t += dt;
        let statics = t0 < static_end;
        for (h, e) in hazards.iter().zip(enc.iter_mut()) {
            if h.is_obstacle && !statics {
                continue;
            }
            let (p0x, p0y) = (x0 - (h.x + h.vx * t0), y0 - (h.y + h.vy * t0));
            let (p1x, p1y) = (x - (h.x + h.vx * t), y - (h.y + h.vy * t));
            let (d2, tau) = segment_min_distance_sq(p0x, p0y, p1x - p0x, p1y - p0y);
            if d2 < e.d_min * e.d_min {
                e.d_min = d2.sqrt();
                e.t_min = t0 + tau * dt;
                e.rel = (p0x + tau * (p1x - p0x), p0y + tau * (p1y - p0y));
                e.heading = (s, c);
            }
            if e.t_hit.is_infinite() && d2 < h.rho * h.rho {
                e.t_hit = t0 + tau * dt;
            }
        }
        if statics && !area.contains(x, y) {
            area_hit = t;
            end = t;
            break;
        }
        let (ex, ey) = (x - gx, y - gy);
        if ex * ex + ey * ey < gr2 {
            end = t;
            break;
        }
    }

    // Straight phase on the candidate course.
    if settled && t < end {
        let (sc, cc) = course.sin_cos();
        let (ux, uy) = (u * sc, u * cc);
        let mut len = end - t;
        // Goal: the first time within its radius.
        if let Some(s_goal) = first_entry(x - gx, y - gy, ux, uy, gr2)
            && s_goal < len
        {
            len = s_goal;
        }
        // Area: the first time across an edge (within the obstacle horizon).
        let exit = slab_exit(x, y, ux, uy, area);
        if exit < len && t + exit <= static_end {
            len = exit;
            area_hit = t + exit;
        }
        let static_len = len.min(static_end - t).max(0.0);
        for (h, e) in hazards.iter().zip(enc.iter_mut()) {
            let len = if h.is_obstacle { static_len } else { len };
            if len <= 0.0 && h.is_obstacle {
                continue;
            }
            let (q0x, q0y) = (x - (h.x + h.vx * t), y - (h.y + h.vy * t));
            let (wx, wy) = (ux - h.vx, uy - h.vy);
            let ww = wx * wx + wy * wy;
            let s_star = if ww > 0.0 {
                (-(q0x * wx + q0y * wy) / ww).clamp(0.0, len)
            } else {
                0.0
            };
            let (mx, my) = (q0x + wx * s_star, q0y + wy * s_star);
            let dm = (mx * mx + my * my).sqrt();
            if dm < e.d_min {
                e.d_min = dm;
                e.t_min = t + s_star;
                e.rel = (mx, my);
                e.heading = (sc, cc);
            }
            if e.t_hit.is_infinite()
                && let Some(s_hit) = first_entry(q0x, q0y, wx, wy, h.rho * h.rho)
                && s_hit <= len
            {
                e.t_hit = t + s_hit;
            }
        }
    }
    area_hit
}

/// The cost of `course` from its predicted passings `enc`, and whether the track keeps σ from
/// every hazard and stays in the area; with `skip_stood_on`, targets own ship stands on for
/// are left out.
#[allow(clippy::too_many_arguments)]
fn cost(
    cfg: &VoConfig,
    own: &OwnShip,
    hazards: &[Hazard],
    enc: &[Encounter],
    area_hit: f64,
    reference: f64,
    course: f64,
    skip_stood_on: bool,
) -> (f64, bool) {
    let horizon = cfg.horizon_s;
    let static_horizon = cfg.obstacle_horizon_s.min(horizon);
    let urg = |t: f64| 1.0 - 0.5 * (t / horizon).min(1.0);
    let urg_static = |t: f64| 1.0 - 0.5 * (t / static_horizon).min(1.0);
    let pi = std::f64::consts::PI;
    let dev = wrap_pi(course - reference).abs();
    let port = (-wrap_pi(course - own.heading_rad)).max(0.0);
    let mut total = cfg.goal_weight * dev / pi + cfg.port_turn_weight * port / pi;
    let mut clear = area_hit.is_infinite();
    let mut obstacle_term: f64 = 0.0;
    let mut obstacle_hit = f64::INFINITY;
    for (h, e) in hazards.iter().zip(enc) {
        if skip_stood_on && h.stood_on {
            continue;
        }
        let prox = ((h.sigma - e.d_min) / (h.sigma - h.rho)).clamp(0.0, 1.0);
        clear &= prox == 0.0;
        if h.is_obstacle {
            let near = cfg.proximity_weight * prox * urg_static(e.t_min);
            obstacle_term = obstacle_term.max(near);
            obstacle_hit = obstacle_hit.min(e.t_hit);
            continue;
        }
        // Square root for vessels: a small intrusion into the safe distance already costs, so
        // the own ship does not trade much of it for getting back to its route early.
        total += cfg.proximity_weight * prox.sqrt() * urg(e.t_min);
        if e.t_hit.is_finite() {
            total += cfg.collision_weight * urg(e.t_hit);
        }
        if e.d_min < 2.0 * h.sigma && e.t_min > 0.0 && breaks(h.constraint, h, e, course) {
            total += cfg.colregs_weight;
        }
    }
    total += obstacle_term;
    // Running aground or out of the area within the obstacle horizon is certain (a target may
    // still manoeuvre, an island does not): the whole weight, whenever it happens.
    if obstacle_hit.is_finite() || area_hit.is_finite() {
        total += cfg.collision_weight;
    }
    (total, clear)
}

/// Whether the predicted passing `e` of hazard `h` on `course` breaks its constraint.
fn breaks(constraint: Constraint, h: &Hazard, e: &Encounter, course: f64) -> bool {
    match constraint {
        Constraint::None => false,
        Constraint::PortToPort => {
            // Target − own in own frame: starboard component > 0 = on own starboard side.
            let (qx, qy) = (-e.rel.0, -e.rel.1);
            let (s, c) = e.heading;
            qx * c - qy * s > 0.0
        }
        Constraint::NotAhead => e.rel.0 * h.bow.0 + e.rel.1 * h.bow.1 > 0.0,
        Constraint::NoPortOf(hold) => wrap_pi(course - hold) < -1e-9,
    }
}

/// The preferred course: line of sight to the route from the start to the goal,
/// χ = bearing of the route − atan(e/Δ) with e the cross-track distance to starboard of the
/// route and Δ the lookahead; the goal bearing within Δ of the goal (along the route) or when
/// the route is shorter than that.
pub fn route_course(own: &OwnShip, lookahead_m: f64) -> f64 {
    let (gx, gy) = (own.goal_x_m - own.x_m, own.goal_y_m - own.y_m);
    let (rx, ry) = (
        own.goal_x_m - own.route_start_x_m,
        own.goal_y_m - own.route_start_y_m,
    );
    let length = (rx * rx + ry * ry).sqrt();
    if length <= lookahead_m {
        return bearing_rad(gx, gy);
    }
    let (tx, ty) = (rx / length, ry / length);
    let (px, py) = (own.x_m - own.route_start_x_m, own.y_m - own.route_start_y_m);
    let along = px * tx + py * ty;
    if length - along <= lookahead_m {
        return bearing_rad(gx, gy);
    }
    // Starboard of the route direction (sin χ, cos χ) = (tx, ty) is (ty, −tx).
    let cross = px * ty - py * tx;
    wrap_pi(bearing_rad(tx, ty) - (cross / lookahead_m).atan())
}

/// (sin, cos) of the heading after turning by `a` from (s, c).
#[inline]
fn rotate(s: f64, c: f64, a: f64) -> (f64, f64) {
    let (sa, ca) = sin_cos_small(a);
    (s * ca + c * sa, c * ca - s * sa)
}

/// The first s ≥ 0 at which |q + w·s|² < r2, if any (s = 0 when already inside).
#[inline]
fn first_entry(qx: f64, qy: f64, wx: f64, wy: f64, r2: f64) -> Option<f64> {
    let cc = qx * qx + qy * qy - r2;
    if cc < 0.0 {
        return Some(0.0);
    }
    let a = wx * wx + wy * wy;
    let b = qx * wx + qy * wy;
    if a <= 0.0 || b >= 0.0 {
        return None;
    }
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    Some((-b - disc.sqrt()) / a)
}

/// Time until a point at (x, y) moving at (ux, uy) leaves `area` (infinite if never).
#[inline]
fn slab_exit(x: f64, y: f64, ux: f64, uy: f64, area: &WaterArea) -> f64 {
    let axis = |p: f64, v: f64, lo: f64, hi: f64| {
        if v > 0.0 {
            (hi - p) / v
        } else if v < 0.0 {
            (lo - p) / v
        } else {
            f64::INFINITY
        }
    };
    axis(x, ux, area.x_min_m, area.x_max_m)
        .min(axis(y, uy, area.y_min_m, area.y_max_m))
        .max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::risk::cpa_relative;
    use crate::units::rad_to_deg;
    use crate::vessel::builtin_vessel_types;

    const U: f64 = 6.0;

    /// The coaster (L 106 m) at `(x, y)` heading `heading_deg` at 6 m/s, rudder amidships, bound
    /// for `goal` on a route that starts where it is.
    fn own_at(x: f64, y: f64, heading_deg: f64, goal: (f64, f64)) -> OwnShip {
        let t = &builtin_vessel_types()["coastal"];
        let dynamics = Dynamics::from_type(t);
        OwnShip {
            x_m: x,
            y_m: y,
            heading_rad: wrap_pi(deg_to_rad(heading_deg)),
            yaw_rate_rad_per_s: 0.0,
            rudder_rad: 0.0,
            speed_mps: U,
            dynamics,
            pd_gains: crate::env::pd_gains(&dynamics),
            goal_x_m: goal.0,
            goal_y_m: goal.1,
            goal_radius_m: 150.0,
            route_start_x_m: x,
            route_start_y_m: y,
            obstacle_clearance_m: 0.5 * t.length_m,
        }
    }

    fn target(id: usize, x: f64, y: f64, heading_deg: f64, speed: f64) -> Target {
        let h = deg_to_rad(heading_deg);
        Target {
            id,
            x_m: x,
            y_m: y,
            vx_mps: speed * h.sin(),
            vy_mps: speed * h.cos(),
            heading_rad: wrap_pi(h),
            collision_distance_m: 150.0,
        }
    }

    fn area() -> WaterArea {
        WaterArea {
            x_min_m: -10_000.0,
            x_max_m: 10_000.0,
            y_min_m: -10_000.0,
            y_max_m: 10_000.0,
        }
    }

    fn choose(
        own: &OwnShip,
        targets: &[Target],
        obstacles: &[[f64; 3]],
        memory: &mut VoMemory,
    ) -> f64 {
        let mut scratch = VoScratch::default();
        choose_course(
            &VoConfig::default(),
            own,
            targets,
            obstacles,
            &area(),
            4000.0,
            memory,
            &mut scratch,
        )
    }

    /// DCPA of the own ship sailing `course` at once (no turn) with target `t`.
    fn dcpa_on(own: &OwnShip, t: &Target, course: f64) -> f64 {
        let (s, c) = course.sin_cos();
        cpa_relative(
            t.x_m - own.x_m,
            t.y_m - own.y_m,
            t.vx_mps - U * s,
            t.vy_mps - U * c,
        )
        .dcpa_m
    }

    /// Own ship heading north, the target 3 km dead ahead on the reciprocal course (closing at
    /// 12 m/s, TCPA 250 s, DCPA 0): head-on. The chosen course alters to starboard (between 0°
    /// and 90°) and, sailed straight away, passes the target at more than the safe distance
    /// (926 m) — more still than the prediction, which accounts for the turn. The target ends
    /// up on own port side (port to port): the sign of p × w with p = target − own and w the
    /// relative velocity of own ship is negative (clockwise).
    #[test]
    fn head_on_alters_to_starboard_and_passes_port_to_port_beyond_the_safe_distance() {
        let own = own_at(0.0, 0.0, 0.0, (0.0, 8000.0));
        let t = target(1, 0.0, 3000.0, 180.0, U);
        let mut memory = VoMemory::default();
        let course = choose(&own, &[t], &[], &mut memory);
        let deg = rad_to_deg(course);
        assert!(deg > 0.0 && deg < 90.0, "{deg}");
        assert!(
            dcpa_on(&own, &t, course) >= 926.0,
            "{}",
            dcpa_on(&own, &t, course)
        );
        let (s, c) = course.sin_cos();
        let (wx, wy) = (U * s - t.vx_mps, U * c - t.vy_mps);
        assert!(
            t.x_m * wy - t.y_m * wx < 0.0,
            "target passes on own port side"
        );
        assert_eq!(memory.role(1), Some(EncounterClass::HeadOn));
    }

    /// A target 2 km east and 2 km north heading west at 6 m/s meets own ship (heading north)
    /// at (0, 2000) after 333 s: a crossing from starboard, own ship gives way. It alters to
    /// starboard and passes astern: at the closest approach of the straight new course own ship
    /// is behind the target's beam, beyond the safe distance.
    #[test]
    fn give_way_crossing_alters_to_starboard_and_passes_astern() {
        let own = own_at(0.0, 0.0, 0.0, (0.0, 8000.0));
        let t = target(1, 2000.0, 2000.0, 270.0, U);
        let mut memory = VoMemory::default();
        let course = choose(&own, &[t], &[], &mut memory);
        let deg = rad_to_deg(course);
        assert!(deg > 0.0 && deg < 135.0, "{deg}");
        assert_eq!(memory.role(1), Some(EncounterClass::CrossingGiveWay));
        assert!(
            dcpa_on(&own, &t, course) >= 926.0,
            "{}",
            dcpa_on(&own, &t, course)
        );
        let (s, c) = course.sin_cos();
        let (px, py) = (own.x_m - t.x_m, own.y_m - t.y_m);
        let (wx, wy) = (U * s - t.vx_mps, U * c - t.vy_mps);
        let tcpa = -(px * wx + py * wy) / (wx * wx + wy * wy);
        // Own ship relative to the target at the CPA; the target's bow points west (−1, 0), so
        // own ship astern of its beam means r · bow = −r_x < 0.
        let rx = px + wx * tcpa;
        assert!(rx > 0.0, "own ship {rx:.0} m east of the target at the CPA");
    }

    /// The mirror image: the target comes from port, own ship stands on. With TCPA 333 s
    /// (above `stand_on_tcpa_s`, 180 s) it holds its course exactly. Once the target is closer,
    /// 900 m west and 900 m north (TCPA 150 s, DCPA 0) and has not given way, own ship acts, and
    /// not to port (Rule 17(c)).
    #[test]
    fn stand_on_holds_course_until_action_is_required_then_not_to_port() {
        let own = own_at(0.0, 0.0, 0.0, (0.0, 8000.0));
        let far = target(1, -2000.0, 2000.0, 90.0, U);
        let mut memory = VoMemory::default();
        assert_eq!(choose(&own, &[far], &[], &mut memory), 0.0);
        assert_eq!(memory.role(1), Some(EncounterClass::CrossingStandOn));
        // The next steps, still far: the same course.
        assert_eq!(choose(&own, &[far], &[], &mut memory), 0.0);
        let near = target(1, -900.0, 900.0, 90.0, U);
        let course = choose(&own, &[near], &[], &mut memory);
        let deg = rad_to_deg(course);
        assert!(deg > 0.0 && deg < 180.0, "acts, to starboard: {deg}");
    }

    /// A rock of radius 300 m 1 km ahead on the goal line (its edge 700 m ahead, reached in
    /// under 2 min): the chosen course clears it by more than the collision clearance (the
    /// coaster's half length, 53 m) plus the critical margin, and leaves the reference course
    /// as little as that allows (under 60°).
    #[test]
    fn a_rock_across_the_goal_line_is_avoided() {
        let own = own_at(0.0, 0.0, 0.0, (0.0, 4000.0));
        let rock = [0.0, 1000.0, 300.0];
        let course = choose(&own, &[], &[rock], &mut VoMemory::default());
        let deg = rad_to_deg(course);
        assert!(deg.abs() > 5.0 && deg.abs() < 60.0, "{deg}");
        // Distance of the rock's centre from the straight new course line.
        let (s, c) = course.sin_cos();
        let miss = (rock[0] * c - rock[1] * s).abs();
        assert!(miss > 300.0 + 53.0 + 50.0, "{miss}");
        // Without the rock: straight on.
        assert_eq!(
            choose(&own, &[], &[], &mut VoMemory::default()),
            0.0,
            "reference course"
        );
    }

    /// The same inputs give the same course to the bit, with fresh or carried memory; the
    /// memory carries the course between steps (hysteresis: a course within `hysteresis_cost`
    /// of the best is kept, one farther off is left).
    #[test]
    fn deterministic_and_the_last_course_is_kept_within_the_hysteresis() {
        let own = own_at(100.0, -50.0, 10.0, (0.0, 8000.0));
        let ts = [
            target(1, 500.0, 2500.0, 200.0, 5.0),
            target(2, 2500.0, 1500.0, 260.0, 7.0),
        ];
        let rocks = [[-800.0, 1500.0, 200.0]];
        let (mut m1, mut m2) = (VoMemory::default(), VoMemory::default());
        for _ in 0..3 {
            let a = choose(&own, &ts, &rocks, &mut m1);
            let b = choose(&own, &ts, &rocks, &mut m2);
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(m1, m2);
        // Open water, route straight north; the last course 2° off (cost 0.011 < 0.02) is
        // kept, 10° off (0.056) is given up for the reference course.
        let own = own_at(0.0, 0.0, 0.0, (0.0, 8000.0));
        let mut memory = VoMemory {
            course_rad: Some(deg_to_rad(2.0)),
            ..VoMemory::default()
        };
        assert_eq!(choose(&own, &[], &[], &mut memory), deg_to_rad(2.0));
        let mut memory = VoMemory {
            course_rad: Some(deg_to_rad(10.0)),
            ..VoMemory::default()
        };
        assert_eq!(choose(&own, &[], &[], &mut memory), 0.0);
    }

    /// The reference course: on the route it is the route's bearing; 800 m to starboard of it
    /// (the lookahead), 45° back toward it; within 800 m of the goal, the goal bearing.
    #[test]
    fn route_course_is_line_of_sight_to_the_route() {
        let mut own = own_at(0.0, 0.0, 0.0, (0.0, 5000.0));
        assert_eq!(route_course(&own, 800.0), 0.0);
        own.x_m = 800.0;
        own.y_m = 1000.0;
        assert!((rad_to_deg(route_course(&own, 800.0)) + 45.0).abs() < 1e-9);
        own.x_m = 300.0;
        own.y_m = 4400.0;
        let goal_bearing = rad_to_deg(bearing_rad(-300.0, 600.0));
        assert!((rad_to_deg(route_course(&own, 800.0)) - goal_bearing).abs() < 1e-9);
    }

    #[test]
    fn config_checks_name_the_bad_field() {
        assert_eq!(VoConfig::default().check(), None);
        let bad = VoConfig {
            horizon_s: -1.0,
            ..VoConfig::default()
        };
        assert_eq!(bad.check().map(|c| c.0), Some("vo.horizon_s"));
        let bad = VoConfig {
            course_step_deg: 120.0,
            ..VoConfig::default()
        };
        assert_eq!(bad.check().map(|c| c.0), Some("vo.course_step_deg"));
    }
}
