//! Canonical COLREGs encounters and empty-sea passages: deterministic evaluation scenarios
//! with a known answer (the `canonical` and `empty-sea` families of `sacmrl eval suite`).
//!
//! Construction (every number fixed; no randomness):
//!
//! - The own ship `OS` (a `policy` vessel, type `coastal`, 6.17 m/s) starts at the origin
//!   heading north (000°) for a goal 3 km past the last conflict point on that course.
//! - Target `Ti` (type `coastal`, `keep-course`) is placed so that, with both vessels on their
//!   initial courses, it reaches the conflict point C_i = (0, u_own·t_i) at the same time t_i
//!   as the own ship: start = C_i − v_i·t_i (DCPA 0, TCPA t_i). A variant with a non-zero DCPA
//!   moves the target ahead along its own course by d / |sin ∠(v_i, v_i − v_own)|, so that it
//!   passes ahead of the own ship at closest approach distance d.
//! - Targets keep course and speed throughout: they neither give way nor stand on as the rules
//!   expect of them. That is the conservative test: the own ship has to resolve every
//!   encounter alone. Their goals lie 500 m behind their starts, so they never arrive; they
//!   leave the area (and the run) at least 3 km past everything else.
//! - Several targets: the first conflict is at the nominal TCPA T, the others follow at fixed
//!   delays (minutes) chosen so that the targets, on their straight courses, stay more than
//!   700 m apart from one another over the whole run.
//! - `max_duration_s` = 1.5 × the straight passage time + 300 s; the area is the bounding box
//!   of every start and goal plus 3 km of open water on each side.
//!
//! The table of encounters is in `docs/evaluation.md`.

use serde::Serialize;

use crate::risk::{EncounterClass, Kinematics};
use crate::scenario::{Controller, Scenario, VesselSpec, WaterArea};
use crate::units::{rad_to_deg, wrap_360_deg};

/// Speed of the own ship and of the targets that are neither overtaken nor overtaking: the
/// `coastal` type's service speed.
pub const OWN_SPEED_MPS: f64 = 6.17;
/// The own ship's goal lies this far past the last conflict point.
pub const GOAL_PAST_CONFLICT_M: f64 = 3000.0;
/// Open water around the bounding box of the starts and goals.
pub const AREA_MARGIN_M: f64 = 3000.0;
/// The TCPAs of the full canonical set: 5, 10, 20 and 30 minutes.
pub const CANONICAL_TCPAS_S: [f64; 4] = [300.0, 600.0, 1200.0, 1800.0];
/// Goal radius of every vessel (the scenario default).
pub const GOAL_RADIUS_M: f64 = 150.0;

/// How one target meets the own ship (the own ship's view).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetKind {
    /// Reciprocal course, dead ahead (Rule 14).
    HeadOn,
    /// Crossing from starboard at 90° (target steers 270°): own ship gives way (Rule 15).
    CrossingGiveWay90,
    /// Crossing from starboard at 45° (target steers 315°, seen 67.5° on the starboard bow).
    CrossingGiveWay45,
    /// Crossing from starboard at 135° (target steers 225°, seen 22.5° on the starboard bow).
    CrossingGiveWay135,
    /// Crossing from port at 90° (target steers 090°): own ship stands on (Rule 17).
    CrossingStandOn90,
    /// A slower ship (3 m/s, steering 350°) ahead: own ship overtakes (Rule 13).
    Overtaking,
    /// A faster ship (9 m/s, steering 010°) from astern: own ship is overtaken (Rule 13, 17).
    BeingOvertaken,
}

impl TargetKind {
    pub const ALL: [TargetKind; 7] = [
        TargetKind::HeadOn,
        TargetKind::CrossingGiveWay90,
        TargetKind::CrossingGiveWay45,
        TargetKind::CrossingGiveWay135,
        TargetKind::CrossingStandOn90,
        TargetKind::Overtaking,
        TargetKind::BeingOvertaken,
    ];

    /// The target's compass course (the own ship steers 000°).
    pub fn course_deg(self) -> f64 {
        match self {
            Self::HeadOn => 180.0,
            Self::CrossingGiveWay90 => 270.0,
            Self::CrossingGiveWay45 => 315.0,
            Self::CrossingGiveWay135 => 225.0,
            Self::CrossingStandOn90 => 90.0,
            Self::Overtaking => 350.0,
            Self::BeingOvertaken => 10.0,
        }
    }

    pub fn speed_mps(self) -> f64 {
        match self {
            Self::Overtaking => 3.0,
            Self::BeingOvertaken => 9.0,
            _ => OWN_SPEED_MPS,
        }
    }

    /// The COLREGs situation of the own ship that this target is built to create.
    pub fn intended_class(self) -> EncounterClass {
        match self {
            Self::HeadOn => EncounterClass::HeadOn,
            Self::CrossingGiveWay90 | Self::CrossingGiveWay45 | Self::CrossingGiveWay135 => {
                EncounterClass::CrossingGiveWay
            }
            Self::CrossingStandOn90 => EncounterClass::CrossingStandOn,
            Self::Overtaking => EncounterClass::Overtaking,
            Self::BeingOvertaken => EncounterClass::BeingOvertaken,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Self::HeadOn => "head-on",
            Self::CrossingGiveWay90 => "crossing-give-way-90",
            Self::CrossingGiveWay45 => "crossing-give-way-45",
            Self::CrossingGiveWay135 => "crossing-give-way-135",
            Self::CrossingStandOn90 => "crossing-stand-on-90",
            Self::Overtaking => "overtaking",
            Self::BeingOvertaken => "being-overtaken",
        }
    }
}

/// One target of a canonical encounter as designed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetDesign {
    pub kind: TargetKind,
    /// Delay of this target's conflict after the first conflict (the nominal TCPA).
    pub delay_s: f64,
    /// Designed DCPA with the own ship (0 = collision course).
    pub dcpa_m: f64,
}

/// An encounter of the canonical set: its design and the scenario built from it.
#[derive(Debug, Clone, PartialEq)]
pub struct CanonicalEncounter {
    /// e.g. `head-on+crossing-give-way-90/tcpa-10min`.
    pub name: String,
    /// The encounter without its TCPA, e.g. `head-on+crossing-give-way-90`.
    pub encounter: String,
    /// Nominal TCPA of the first conflict.
    pub tcpa_s: f64,
    /// In vessel order: target `T1` is `targets[0]`.
    pub targets: Vec<TargetDesign>,
    pub scenario: Scenario,
}

impl CanonicalEncounter {
    /// A collision course with every target (keep-course collides).
    pub fn all_on_collision_course(&self) -> bool {
        self.targets.iter().all(|t| t.dcpa_m == 0.0)
    }
}

/// The encounters of the canonical set, before the TCPA is chosen: (targets, delays in s).
fn designs() -> Vec<Vec<TargetDesign>> {
    use TargetKind::*;
    let t = |kind, delay_s, dcpa_m| TargetDesign {
        kind,
        delay_s,
        dcpa_m,
    };
    let mut list: Vec<Vec<TargetDesign>> = TargetKind::ALL
        .iter()
        .map(|&k| vec![t(k, 0.0, 0.0)])
        .collect();
    // A crossing from starboard that would pass 0.25 NM (463 m) ahead: no collision when
    // nobody acts, but well inside the safe passing distance.
    list.push(vec![t(CrossingGiveWay90, 0.0, 463.0)]);
    // Two ships.
    list.push(vec![t(CrossingGiveWay90, 0.0, 0.0), t(HeadOn, 120.0, 0.0)]);
    list.push(vec![
        t(CrossingStandOn90, 0.0, 0.0),
        t(CrossingGiveWay90, 180.0, 0.0),
    ]);
    list.push(vec![
        t(CrossingGiveWay90, 0.0, 0.0),
        t(Overtaking, 300.0, 0.0),
    ]);
    // Three ships.
    list.push(vec![
        t(CrossingGiveWay90, 0.0, 0.0),
        t(HeadOn, 120.0, 0.0),
        t(CrossingStandOn90, 240.0, 0.0),
    ]);
    list.push(vec![
        t(CrossingGiveWay90, 0.0, 0.0),
        t(Overtaking, 300.0, 0.0),
        t(CrossingStandOn90, 600.0, 0.0),
    ]);
    list
}

fn encounter_label(targets: &[TargetDesign]) -> String {
    targets
        .iter()
        .map(|t| {
            if t.dcpa_m > 0.0 {
                format!("{}-dcpa-{:.0}m", t.kind.label(), t.dcpa_m)
            } else {
                t.kind.label().to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("+")
}

fn velocity(course_deg: f64, speed_mps: f64) -> (f64, f64) {
    let (s, c) = course_deg.to_radians().sin_cos();
    (speed_mps * s, speed_mps * c)
}

/// The canonical set at the given nominal TCPAs (the full set uses [`CANONICAL_TCPAS_S`]):
/// every encounter design at every TCPA, designs in the order of the table in
/// `docs/evaluation.md`, TCPAs within each design in the given order.
pub fn canonical_encounters(tcpas_s: &[f64]) -> Vec<CanonicalEncounter> {
    let mut out = Vec::new();
    for design in designs() {
        for &tcpa_s in tcpas_s {
            out.push(build(&design, tcpa_s));
        }
    }
    out
}

fn build(targets: &[TargetDesign], tcpa_s: f64) -> CanonicalEncounter {
    let own_v = (0.0, OWN_SPEED_MPS);
    let last_conflict_s = targets
        .iter()
        .map(|t| tcpa_s + t.delay_s)
        .fold(0.0, f64::max);
    let route_m = OWN_SPEED_MPS * last_conflict_s + GOAL_PAST_CONFLICT_M;
    let max_duration_s = (1.5 * route_m / OWN_SPEED_MPS + 300.0).round();
    let mut vessels = vec![VesselSpec {
        name: "OS".into(),
        vessel_type: "coastal".into(),
        controller: Controller::Policy,
        x_m: 0.0,
        y_m: 0.0,
        heading_deg: 0.0,
        speed_mps: Some(OWN_SPEED_MPS),
        goal_x_m: 0.0,
        goal_y_m: route_m,
        goal_name: Some("DOS".into()),
        goal_radius_m: GOAL_RADIUS_M,
    }];
    for (i, t) in targets.iter().enumerate() {
        let t_conflict_s = tcpa_s + t.delay_s;
        let (course, speed) = (t.kind.course_deg(), t.kind.speed_mps());
        let v = velocity(course, speed);
        let conflict = (0.0, OWN_SPEED_MPS * t_conflict_s);
        let mut start = (
            conflict.0 - v.0 * t_conflict_s,
            conflict.1 - v.1 * t_conflict_s,
        );
        if t.dcpa_m > 0.0 {
            // Moving the target by s along its course moves the relative position by s·û;
            // the DCPA is the part of that across the relative velocity w = v − v_own.
            let w = (v.0 - own_v.0, v.1 - own_v.1);
            let (ux, uy) = (v.0 / speed, v.1 / speed);
            let sin = (ux * w.1 - uy * w.0).abs() / w.0.hypot(w.1);
            let s = t.dcpa_m / sin;
            start = (start.0 + s * ux, start.1 + s * uy);
        }
        let (ux, uy) = (v.0 / speed, v.1 / speed);
        vessels.push(VesselSpec {
            name: format!("T{}", i + 1),
            vessel_type: "coastal".into(),
            controller: Controller::KeepCourse,
            x_m: start.0,
            y_m: start.1,
            heading_deg: course,
            speed_mps: Some(speed),
            // Behind the start: a keep-course target never gets there.
            goal_x_m: start.0 - 500.0 * ux,
            goal_y_m: start.1 - 500.0 * uy,
            goal_name: None,
            goal_radius_m: GOAL_RADIUS_M,
        });
    }
    let encounter = encounter_label(targets);
    let minutes = tcpa_s / 60.0;
    let name = format!("{encounter}/tcpa-{minutes:.0}min");
    let description = format!(
        "canonical COLREGs encounter: own ship OS north at {OWN_SPEED_MPS} m/s; {}; first conflict after {minutes:.0} min; targets keep course",
        targets
            .iter()
            .enumerate()
            .map(|(i, t)| format!(
                "T{} {} ({:?} for OS) conflict at +{:.0} s, DCPA {:.0} m",
                i + 1,
                t.kind.label(),
                t.kind.intended_class(),
                t.delay_s,
                t.dcpa_m
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    CanonicalEncounter {
        name: name.clone(),
        encounter,
        tcpa_s,
        targets: targets.to_vec(),
        scenario: Scenario {
            name,
            description,
            max_duration_s: Some(max_duration_s),
            area: bounding_area(&vessels),
            obstacles: Vec::new(),
            vessels,
        },
    }
}

fn bounding_area(vessels: &[VesselSpec]) -> WaterArea {
    let mut a = WaterArea {
        x_min_m: f64::INFINITY,
        x_max_m: f64::NEG_INFINITY,
        y_min_m: f64::INFINITY,
        y_max_m: f64::NEG_INFINITY,
    };
    for v in vessels {
        for (x, y) in [(v.x_m, v.y_m), (v.goal_x_m, v.goal_y_m)] {
            a.x_min_m = a.x_min_m.min(x);
            a.x_max_m = a.x_max_m.max(x);
            a.y_min_m = a.y_min_m.min(y);
            a.y_max_m = a.y_max_m.max(y);
        }
    }
    // Whole metres, so the scenario files `sacmrl scenario` could write stay readable.
    WaterArea {
        x_min_m: (a.x_min_m - AREA_MARGIN_M).floor(),
        x_max_m: (a.x_max_m + AREA_MARGIN_M).ceil(),
        y_min_m: (a.y_min_m - AREA_MARGIN_M).floor(),
        y_max_m: (a.y_max_m + AREA_MARGIN_M).ceil(),
    }
}

/// Goal distances of the full empty-sea family.
pub const EMPTY_SEA_DISTANCES_M: [f64; 3] = [2000.0, 5000.0, 10_000.0];
/// Goal bearings of the full empty-sea family: every 45°.
pub const EMPTY_SEA_BEARINGS_DEG: [f64; 8] = [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0];
/// The initial heading is the goal bearing plus these offsets, in turn.
pub const EMPTY_SEA_HEADING_OFFSETS_DEG: [f64; 3] = [0.0, 30.0, -30.0];

/// The own ship alone in open water: one scenario per (distance, bearing), distances outer,
/// bearings inner. Map k starts with a heading of goal bearing + offset[(k) mod 3] (offsets
/// 0°, +30°, −30°), so two in three maps begin with a turn. `max_duration_s` = 1.5 × the
/// straight passage time + 300 s; the area is the bounding box of start and goal plus 2 km.
pub fn empty_sea(distances_m: &[f64], bearings_deg: &[f64]) -> Vec<Scenario> {
    let mut out = Vec::new();
    for &d in distances_m {
        for &b in bearings_deg {
            let k = out.len();
            let offset = EMPTY_SEA_HEADING_OFFSETS_DEG[k % EMPTY_SEA_HEADING_OFFSETS_DEG.len()];
            let (s, c) = b.to_radians().sin_cos();
            let goal = (d * s, d * c);
            let margin = 2000.0;
            out.push(Scenario {
                name: format!("empty-sea/{:.0}km-{b:03.0}deg", d / 1000.0),
                description: format!(
                    "own ship alone: goal {d:.0} m away bearing {b:03.0}°, initial heading {:03.0}°",
                    wrap_360_deg(b + offset)
                ),
                max_duration_s: Some((1.5 * d / OWN_SPEED_MPS + 300.0).round()),
                area: WaterArea {
                    x_min_m: goal.0.min(0.0) - margin,
                    x_max_m: goal.0.max(0.0) + margin,
                    y_min_m: goal.1.min(0.0) - margin,
                    y_max_m: goal.1.max(0.0) + margin,
                },
                obstacles: Vec::new(),
                vessels: vec![VesselSpec {
                    name: "OS".into(),
                    vessel_type: "coastal".into(),
                    controller: Controller::Policy,
                    x_m: 0.0,
                    y_m: 0.0,
                    heading_deg: wrap_360_deg(b + offset),
                    speed_mps: Some(OWN_SPEED_MPS),
                    goal_x_m: goal.0,
                    goal_y_m: goal.1,
                    goal_name: Some("DOS".into()),
                    goal_radius_m: GOAL_RADIUS_M,
                }],
            });
        }
    }
    out
}

/// The kinematics of vessel `v` of a scenario at time `t_s` on its initial course and speed
/// (`speed_mps` must be set, as in every scenario of this module).
pub fn straight_line_kinematics(scenario: &Scenario, v: usize, t_s: f64) -> Kinematics {
    let spec = &scenario.vessels[v];
    let speed = spec.speed_mps.unwrap_or(OWN_SPEED_MPS);
    let (vx, vy) = velocity(spec.heading_deg, speed);
    Kinematics {
        x_m: spec.x_m + vx * t_s,
        y_m: spec.y_m + vy * t_s,
        heading_deg: spec.heading_deg,
        speed_mps: speed,
    }
}

/// Bearing of the own ship's goal from its start (the course of its passage plan), degrees.
pub fn route_course_deg(spec: &VesselSpec) -> f64 {
    wrap_360_deg(rad_to_deg(
        (spec.goal_x_m - spec.x_m).atan2(spec.goal_y_m - spec.y_m),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::EnvConfig;
    use crate::risk::{ColregsThresholds, classify_encounter, cpa};

    #[test]
    fn every_scenario_is_valid_and_the_names_are_unique() {
        let env = EnvConfig::default();
        let set = canonical_encounters(&CANONICAL_TCPAS_S);
        assert_eq!(set.len(), 13 * 4);
        let mut names = std::collections::BTreeSet::new();
        for e in &set {
            e.scenario.validate(&env).unwrap();
            assert!(names.insert(e.name.clone()), "{}", e.name);
            // No target starts in its goal circle or heads for it (it would be done at once
            // or arrive): keep-course carries it away from its goal behind it.
            for t in &e.scenario.vessels[1..] {
                let (dx, dy) = (t.goal_x_m - t.x_m, t.goal_y_m - t.y_m);
                assert!(dx.hypot(dy) > t.goal_radius_m, "{}", e.name);
                let (s, c) = t.heading_deg.to_radians().sin_cos();
                assert!(dx * s + dy * c < 0.0, "{}", e.name);
            }
        }
        for s in empty_sea(&EMPTY_SEA_DISTANCES_M, &EMPTY_SEA_BEARINGS_DEG) {
            s.validate(&env).unwrap();
            assert!(names.insert(s.name.clone()), "{}", s.name);
        }
    }

    /// On the initial courses each target meets the own ship at its designed TCPA and DCPA,
    /// and the targets keep more than 700 m from one another for the whole run.
    #[test]
    fn targets_meet_the_own_ship_as_designed_and_not_each_other() {
        for e in canonical_encounters(&CANONICAL_TCPAS_S) {
            let s = &e.scenario;
            let own = straight_line_kinematics(s, 0, 0.0);
            for (i, t) in e.targets.iter().enumerate() {
                let c = cpa(&own, &straight_line_kinematics(s, i + 1, 0.0));
                assert!(
                    (c.dcpa_m - t.dcpa_m).abs() < 1e-6,
                    "{} T{}: {c:?}",
                    e.name,
                    i + 1
                );
                if t.dcpa_m == 0.0 {
                    assert!(
                        (c.tcpa_s - (e.tcpa_s + t.delay_s)).abs() < 1e-6,
                        "{} T{}: {c:?}",
                        e.name,
                        i + 1
                    );
                }
            }
            let duration_s = s.max_duration_s.unwrap();
            for i in 1..s.vessels.len() {
                for j in (i + 1)..s.vessels.len() {
                    let (a, b) = (
                        straight_line_kinematics(s, i, 0.0),
                        straight_line_kinematics(s, j, 0.0),
                    );
                    let c = cpa(&a, &b);
                    let t = c.tcpa_s.clamp(0.0, duration_s);
                    let (pa, pb) = (
                        straight_line_kinematics(s, i, t),
                        straight_line_kinematics(s, j, t),
                    );
                    let d = (pa.x_m - pb.x_m).hypot(pa.y_m - pb.y_m);
                    assert!(d > 700.0, "{}: T{i} and T{j} pass at {d:.0} m", e.name);
                }
            }
        }
    }

    /// The classifier of `risk` gives each target its intended class once it is within the
    /// default sensor range (4000 m), on straight courses.
    #[test]
    fn the_classifier_sees_the_intended_class_at_detection() {
        let range_m = crate::config::ObservationConfig::default().sensor_range_m;
        let thresholds = ColregsThresholds::default();
        for e in canonical_encounters(&CANONICAL_TCPAS_S) {
            let s = &e.scenario;
            for (i, t) in e.targets.iter().enumerate() {
                let detect_s = (0..)
                    .map(|k| f64::from(k) * 5.0)
                    .find(|&t_s| {
                        let (a, b) = (
                            straight_line_kinematics(s, 0, t_s),
                            straight_line_kinematics(s, i + 1, t_s),
                        );
                        (a.x_m - b.x_m).hypot(a.y_m - b.y_m) <= range_m
                    })
                    .unwrap();
                let class = classify_encounter(
                    &straight_line_kinematics(s, 0, detect_s),
                    &straight_line_kinematics(s, i + 1, detect_s),
                    &thresholds,
                );
                assert_eq!(class, t.kind.intended_class(), "{} T{}", e.name, i + 1);
            }
        }
    }

    #[test]
    fn empty_sea_covers_every_direction_and_turns_two_maps_in_three() {
        let maps = empty_sea(&EMPTY_SEA_DISTANCES_M, &EMPTY_SEA_BEARINGS_DEG);
        assert_eq!(maps.len(), 24);
        let turned = maps
            .iter()
            .filter(|m| {
                let v = &m.vessels[0];
                let off_deg =
                    (route_course_deg(v) - v.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
                off_deg.abs() > 1.0
            })
            .count();
        assert_eq!(turned, 16);
    }
}
