//! The evaluation suite (`sacmrl eval suite`): every evaluation family, several controllers
//! side by side, with the metrics a maritime-autonomy user reads: success, collisions,
//! separations, safe passing, COLREGs compliance, path efficiency and time to goal.
//!
//! Families (the full suite; `quick` uses fewer maps, see [`plan`]):
//!
//! | family | maps | source |
//! |---|---|---|
//! | `high-risk` | 100 | generator `high-risk`, z uniform, seed 7 (map k: scenario seed 7 + k) |
//! | `water-area-a` | 100 | generator `water-area-a`, z uniform, seed 11 |
//! | `water-area-b` | 20 | `configs/scenarios/water-area-b.toml` (embedded), run seeds 0–19 |
//! | `crossing` | 100 | the crossing task of `configs/train.toml` (embedded): its generator, `fixed_z`, eval seed |
//! | `canonical` | 52 | [`sacmrl_sim::canonical`]: 13 COLREGs encounters × TCPA 5, 10, 20, 30 min |
//! | `empty-sea` | 24 | [`sacmrl_sim::canonical::empty_sea`]: 8 bearings × 2, 5, 10 km |
//!
//! Map k of every family runs with seed `seed + k` (what [`evaluate`] does): a policy samples
//! its actions with it; scripted controllers and the simulator have no randomness, so for them
//! the 20 runs of `water-area-b` are 20 identical runs.
//!
//! The metric definitions are in `docs/evaluation.md` and on [`FamilyMetrics`] and
//! [`analyse_encounters`].

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use sacmrl_rollout::ActionSelection;
use sacmrl_sim::canonical::{
    CANONICAL_TCPAS_S, EMPTY_SEA_BEARINGS_DEG, EMPTY_SEA_DISTANCES_M, canonical_encounters,
    empty_sea,
};
use sacmrl_sim::config::DoneVessels;
use sacmrl_sim::env::VesselStatus;
use sacmrl_sim::episode::{EpisodeRecord, Frame};
use sacmrl_sim::risk::{ColregsThresholds, EncounterClass, Kinematics, classify_encounter, cpa};
use sacmrl_sim::{EnvConfig, Outcome, Scenario};

use crate::TrainError;
use crate::eval::{EvalController, evaluate, generate_maps};
use sacmrl_config::TrainConfig;

/// Water Area B as shipped, so the suite runs without the `configs/` directory.
pub const WATER_AREA_B_TOML: &str = sacmrl_sim::generators::water_area_b::SCENARIO_TOML;
/// The default training config, whose task the `crossing` family reproduces.
pub const TRAIN_TOML: &str = include_str!("../../../configs/train.toml");

/// The families of the suite, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    HighRisk,
    WaterAreaA,
    WaterAreaB,
    Crossing,
    Canonical,
    EmptySea,
}

impl Family {
    pub const ALL: [Family; 6] = [
        Family::HighRisk,
        Family::WaterAreaA,
        Family::WaterAreaB,
        Family::Crossing,
        Family::Canonical,
        Family::EmptySea,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::HighRisk => "high-risk",
            Self::WaterAreaA => "water-area-a",
            Self::WaterAreaB => "water-area-b",
            Self::Crossing => "crossing",
            Self::Canonical => "canonical",
            Self::EmptySea => "empty-sea",
        }
    }

    pub fn parse(name: &str) -> Result<Self, TrainError> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| {
                TrainError::Invalid(format!(
                    "unknown suite family `{name}` (known: {})",
                    Self::ALL.map(Family::name).join(", ")
                ))
            })
    }
}

/// Where a family's maps come from.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum FamilySource {
    /// `generate_maps(generator, fixed_z, maps, seed, env)`: the maps of
    /// `sacmrl eval --generator G --fixed-z ... --maps N --seed S`.
    Generator {
        generator: String,
        fixed_z: BTreeMap<String, f64>,
    },
    /// One scenario file run `maps` times (seeds `seed`, `seed + 1`, ...).
    Scenario { file: String },
    /// [`canonical_encounters`] at these nominal TCPAs.
    Canonical { tcpas_s: Vec<f64> },
    /// [`empty_sea`] over these distances and bearings.
    EmptySea {
        distances_m: Vec<f64>,
        bearings_deg: Vec<f64>,
    },
}

/// One family of the suite as it will run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyPlan {
    pub family: Family,
    pub source: FamilySource,
    pub maps: usize,
    /// Map k runs with seed `seed + k` (and, for generators, is drawn with scenario seed
    /// `seed + k` from a z stream seeded with `seed`).
    pub seed: u64,
}

impl FamilyPlan {
    /// The scenarios of this family under `env` (generators and validation use the env).
    pub fn scenarios(&self, env: &EnvConfig) -> Result<Vec<Arc<Scenario>>, TrainError> {
        match &self.source {
            FamilySource::Generator { generator, fixed_z } => {
                generate_maps(generator, fixed_z, self.maps, self.seed, env)
            }
            FamilySource::Scenario { file } => {
                let s = Arc::new(Scenario::from_toml_str(WATER_AREA_B_TOML, file, env)?);
                Ok(vec![s; self.maps])
            }
            FamilySource::Canonical { tcpas_s } => canonical_encounters(tcpas_s)
                .into_iter()
                .map(|e| {
                    e.scenario.validate(env)?;
                    Ok(Arc::new(e.scenario))
                })
                .collect(),
            FamilySource::EmptySea {
                distances_m,
                bearings_deg,
            } => empty_sea(distances_m, bearings_deg)
                .into_iter()
                .map(|s| {
                    s.validate(env)?;
                    Ok(Arc::new(s))
                })
                .collect(),
        }
    }

    /// The designed class of each target (by vessel index) of each map, where the family has
    /// a design (`canonical`).
    fn intended_classes(&self) -> Option<Vec<Vec<Option<EncounterClass>>>> {
        let FamilySource::Canonical { tcpas_s } = &self.source else {
            return None;
        };
        Some(
            canonical_encounters(tcpas_s)
                .iter()
                .map(|e| {
                    std::iter::once(None)
                        .chain(e.targets.iter().map(|t| Some(t.kind.intended_class())))
                        .collect()
                })
                .collect(),
        )
    }
}

/// The families to run: all of them, or with `quick` 10 generator maps, 5 runs of Water Area B,
/// the canonical set at TCPA 10 min only and the 2 km empty-sea maps.
pub fn plan(quick: bool) -> Result<Vec<FamilyPlan>, TrainError> {
    let train = TrainConfig::from_toml_str(TRAIN_TOML, "configs/train.toml")?;
    let n = |full: usize, short: usize| if quick { short } else { full };
    let generator = |g: &str| FamilySource::Generator {
        generator: g.to_string(),
        fixed_z: BTreeMap::new(),
    };
    let tcpas_s = if quick {
        vec![600.0]
    } else {
        CANONICAL_TCPAS_S.to_vec()
    };
    let canonical_maps = canonical_encounters(&tcpas_s).len();
    let distances_m = if quick {
        vec![EMPTY_SEA_DISTANCES_M[0]]
    } else {
        EMPTY_SEA_DISTANCES_M.to_vec()
    };
    let empty_maps = distances_m.len() * EMPTY_SEA_BEARINGS_DEG.len();
    Ok(vec![
        FamilyPlan {
            family: Family::HighRisk,
            source: generator("high-risk"),
            maps: n(100, 10),
            seed: 7,
        },
        FamilyPlan {
            family: Family::WaterAreaA,
            source: generator("water-area-a"),
            maps: n(100, 10),
            seed: 11,
        },
        FamilyPlan {
            family: Family::WaterAreaB,
            source: FamilySource::Scenario {
                file: "configs/scenarios/water-area-b.toml".into(),
            },
            maps: n(20, 5),
            seed: 0,
        },
        FamilyPlan {
            family: Family::Crossing,
            // What the evaluation at the end of `sacmrl train --config configs/train.toml`
            // runs: the eval section's generator and fixed z, else the task's.
            source: FamilySource::Generator {
                generator: train
                    .eval
                    .generator
                    .clone()
                    .unwrap_or_else(|| train.task.generator.clone()),
                fixed_z: train
                    .eval
                    .fixed_z
                    .clone()
                    .unwrap_or_else(|| train.task.fixed_z.clone()),
            },
            maps: n(train.eval.maps, 10),
            seed: train.eval.seed,
        },
        FamilyPlan {
            family: Family::Canonical,
            source: FamilySource::Canonical { tcpas_s },
            maps: canonical_maps,
            seed: 0,
        },
        FamilyPlan {
            family: Family::EmptySea,
            source: FamilySource::EmptySea {
                distances_m,
                bearings_deg: EMPTY_SEA_BEARINGS_DEG.to_vec(),
            },
            maps: empty_maps,
            seed: 0,
        },
    ])
}

/// The thresholds of the encounter metrics (see `docs/evaluation.md`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ComplianceRules {
    /// An encounter is passed safely when the closest approach exceeds this. 926 m (0.5 NM).
    pub safe_distance_m: f64,
    /// A course change is a heading more than this off the reference course. 5°.
    pub course_change_deg: f64,
    /// ... held (same side) for at least this long, or until the own ship's run ends. 30 s.
    pub sustain_s: f64,
    /// A stand-on vessel may (and, if the pass would be closer than `safe_distance_m`, must)
    /// act once TCPA ≤ this with DCPA < `safe_distance_m`, or once the range is below
    /// `safe_distance_m`. 180 s, as `vo`'s `stand_on_tcpa_s`.
    pub stand_on_action_tcpa_s: f64,
    /// The classifier's thresholds (risk of collision: DCPA ≤ 926 m, 0 < TCPA ≤ 1800 s).
    pub thresholds: ColregsThresholds,
}

impl Default for ComplianceRules {
    fn default() -> Self {
        Self {
            safe_distance_m: 926.0,
            course_change_deg: 5.0,
            sustain_s: 30.0,
            stand_on_action_tcpa_s: 180.0,
            thresholds: ColregsThresholds::default(),
        }
    }
}

/// Which way the own ship turned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    Starboard,
    Port,
}

/// The first sustained course change after a reference time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Manoeuvre {
    /// Time of the first frame beyond `course_change_deg`.
    pub start_s: f64,
    pub side: Side,
    /// Largest deviation from the reference course during the change, degrees.
    pub max_deviation_deg: f64,
}

/// How an encounter was judged under the COLREGs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// No risk of collision while in sensor range: no obligation.
    NoObligation,
    /// Give-way: the first manoeuvre was to starboard (either side when overtaking).
    AlteredCorrectly,
    /// Give-way (head-on, crossing): the first manoeuvre was to port.
    AlteredToPort,
    /// Give-way: no course change before the closest approach.
    NoAction,
    /// Give-way: no course change, yet the pass was beyond the safe distance (on a risk of
    /// collision that takes the other vessel's action): the obligation lapsed, not counted.
    ClearedByOther,
    /// Stand-on: held course until action was allowed, then acted or did not need to.
    StoodOn,
    /// Stand-on: changed course before action was allowed (Rule 17(a)(i)).
    CourseNotHeld,
    /// Stand-on in a crossing: the action, once allowed, was a turn to port (Rule 17(c)).
    StandOnTurnedToPort,
    /// Stand-on: action was required (a pass inside the safe distance) and none came
    /// (Rule 17(b)).
    NoActionWhenRequired,
    /// The own ship's run ended (a collision with another vessel, its goal, the time limit)
    /// while it was still closing on this target and before anything decided the verdict:
    /// not counted.
    Unresolved,
}

/// One (policy vessel, other vessel) pair that came within sensor range.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EncounterOutcome {
    pub own: String,
    pub target: String,
    /// First frame with the target within `observation.sensor_range_m`.
    pub detected_s: f64,
    pub detection_range_m: f64,
    /// The classifier's label at the first frame in sensor range with a risk of collision
    /// (`no-encounter` when there was none): the own ship's role.
    pub class: EncounterClass,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub class_s: Option<f64>,
    /// The designed class (canonical family only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub intended_class: Option<EncounterClass>,
    /// Closest approach while both took part (within steps too).
    pub min_separation_m: f64,
    pub cpa_s: f64,
    /// False when the own ship's run ended while still closing on the target (TCPA > 0 at its
    /// last frame) other than by colliding with it: the pair never passed, and counts neither
    /// for safe passing nor, unless a manoeuvre already decided it, for compliance.
    pub resolved: bool,
    /// `min_separation_m` > `safe_distance_m`.
    pub passed_safely: bool,
    /// The first sustained course change after `class_s` (give-way: before the closest
    /// approach; stand-on: the one that broke or ended the stand-on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub manoeuvre: Option<Manoeuvre>,
    /// Stand-on: when action became allowed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_allowed_s: Option<f64>,
    pub verdict: Verdict,
}

impl EncounterOutcome {
    /// `None` where the rules asked nothing of the own ship.
    pub fn compliant(&self) -> Option<bool> {
        match self.verdict {
            Verdict::NoObligation | Verdict::ClearedByOther | Verdict::Unresolved => None,
            Verdict::AlteredCorrectly | Verdict::StoodOn => Some(true),
            _ => Some(false),
        }
    }
}

fn signed_deg(a: f64) -> f64 {
    (a + 540.0).rem_euclid(360.0) - 180.0
}

fn kinematics(f: &Frame, v: usize) -> Kinematics {
    let s = &f.vessels[v];
    Kinematics {
        x_m: s.x_m,
        y_m: s.y_m,
        heading_deg: s.heading_deg,
        speed_mps: s.speed_mps,
    }
}

/// Frames in which vessel `v` takes part: while active and in the frame it finished in; after
/// that only if done vessels stay in the simulation (`stays`).
fn presence(frames: &[Frame], v: usize, stays: bool) -> Vec<bool> {
    let mut out = Vec::with_capacity(frames.len());
    let mut was_active = true;
    for f in frames {
        let active = matches!(f.vessels[v].status, VesselStatus::Active);
        out.push(active || was_active || stays);
        was_active = active;
    }
    out
}

/// Smallest distance between two points moving linearly from (a0, b0) to (a1, b1).
fn segment_min_m(p0: (f64, f64), p1: (f64, f64)) -> f64 {
    let d = (p1.0 - p0.0, p1.1 - p0.1);
    let dd = d.0 * d.0 + d.1 * d.1;
    let s = if dd > 0.0 {
        (-(p0.0 * d.0 + p0.1 * d.1) / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p0.0 + s * d.0).hypot(p0.1 + s * d.1)
}

/// The first sustained course change of vessel `v` that starts in frames `(from, to]`
/// relative to `reference_deg`. It lasts while the deviation stays beyond the threshold on
/// the same side; it is sustained if that lasts `sustain_s` or until frame `last`.
fn first_course_change(
    frames: &[Frame],
    v: usize,
    from: usize,
    to: usize,
    last: usize,
    reference_deg: f64,
    rules: &ComplianceRules,
) -> Option<Manoeuvre> {
    let dev = |i: usize| signed_deg(frames[i].vessels[v].heading_deg - reference_deg);
    let mut i = from + 1;
    while i <= to.min(last) {
        let d = dev(i);
        if d.abs() > rules.course_change_deg {
            let sign = d.signum();
            let mut j = i;
            let mut max_dev = d.abs();
            while j < last && dev(j + 1) * sign > rules.course_change_deg {
                j += 1;
                max_dev = max_dev.max(dev(j).abs());
            }
            if frames[j].t_s - frames[i].t_s >= rules.sustain_s || j == last {
                return Some(Manoeuvre {
                    start_s: frames[i].t_s,
                    side: if sign > 0.0 {
                        Side::Starboard
                    } else {
                        Side::Port
                    },
                    max_deviation_deg: max_dev,
                });
            }
            i = j + 1;
        } else {
            i += 1;
        }
    }
    None
}

/// Every encounter of the policy vessels of one recorded episode.
///
/// For each policy vessel (own ship) and each other vessel (target), over the frames in which
/// both take part (the own ship until it is done; the target also afterwards if the env keeps
/// done vessels):
///
/// 1. **Detection**: the first frame with the target within `sensor_range_m`; a pair never
///    within range is no encounter.
/// 2. **Role**: the Rules 13–15 class ([`classify_encounter`]) at the first frame from
///    detection on, in range, at which a risk of collision exists (DCPA ≤ 926 m,
///    0 < TCPA ≤ 1800 s); none: no obligation.
/// 3. **Closest approach**: the smallest separation, also between frames (linear motion over
///    a step); passed safely if above `safe_distance_m`.
/// 4. **Course change**: deviation of the heading from the reference course ψ_ref = the own
///    heading at the role frame; a course change is a deviation beyond `course_change_deg`
///    held on one side for `sustain_s` (or until the own ship's run ends). Because ψ_ref is
///    taken at or after detection, every course change counted comes after the target was
///    first within sensor range.
/// 5. **Give-way** (head-on, crossing give-way, overtaking): compliant if the first course
///    change between the role frame and the closest approach is to starboard (overtaking:
///    to either side, Rule 13 allows both); none at all but a pass beyond the safe distance
///    (the other vessel acted) is not judged.
/// 6. **Stand-on** (crossing stand-on, being overtaken): action is allowed from the first
///    frame with TCPA ≤ `stand_on_action_tcpa_s` and DCPA < `safe_distance_m`, or range <
///    `safe_distance_m`. Compliant if no course change starts before that (Rule 17(a)), and,
///    once allowed, the first course change is not to port in a crossing (Rule 17(c)), and
///    some course change comes before the closest approach when that closest approach is
///    inside the safe distance (Rule 17(b)).
pub fn analyse_encounters(
    record: &EpisodeRecord,
    env: &EnvConfig,
    rules: &ComplianceRules,
    intended: Option<&[Option<EncounterClass>]>,
) -> Vec<EncounterOutcome> {
    let frames = &record.frames;
    let n = record.scenario.vessels.len();
    let stays = env.done_vessels != DoneVessels::Remove;
    let range_m = env.observation.sensor_range_m;
    let as_target: Vec<Vec<bool>> = (0..n).map(|v| presence(frames, v, stays)).collect();
    let as_own: Vec<Vec<bool>> = (0..n).map(|v| presence(frames, v, false)).collect();
    let dist = |i: usize, a: usize, b: usize| {
        let (p, q) = (&frames[i].vessels[a], &frames[i].vessels[b]);
        (q.x_m - p.x_m).hypot(q.y_m - p.y_m)
    };
    let mut out = Vec::new();
    let agents = (0..n).filter(|&a| record.summary.vessels[a].is_agent);
    for a in agents {
        let Some(last_own) = (0..frames.len()).rev().find(|&i| as_own[a][i]) else {
            continue;
        };
        for b in (0..n).filter(|&b| b != a) {
            let both: Vec<usize> = (0..frames.len())
                .filter(|&i| as_own[a][i] && as_target[b][i])
                .collect();
            let Some(k_detect) = both.iter().position(|&i| dist(i, a, b) <= range_m) else {
                continue;
            };
            let i_detect = both[k_detect];
            // Closest approach, between frames too.
            let (mut min_sep, mut i_cpa) = (f64::INFINITY, both[0]);
            for (k, &i) in both.iter().enumerate() {
                let d = dist(i, a, b);
                if d < min_sep {
                    (min_sep, i_cpa) = (d, i);
                }
                if let Some(&j) = both.get(k + 1)
                    && j == i + 1
                {
                    let rel = |f: &Frame| {
                        (
                            f.vessels[b].x_m - f.vessels[a].x_m,
                            f.vessels[b].y_m - f.vessels[a].y_m,
                        )
                    };
                    let d = segment_min_m(rel(&frames[i]), rel(&frames[j]));
                    if d < min_sep {
                        min_sep = d;
                        i_cpa = if dist(j, a, b) < dist(i, a, b) { j } else { i };
                    }
                }
            }
            let role = both[k_detect..]
                .iter()
                .filter(|&&i| dist(i, a, b) <= range_m)
                .find_map(|&i| {
                    let c = classify_encounter(
                        &kinematics(&frames[i], a),
                        &kinematics(&frames[i], b),
                        &rules.thresholds,
                    );
                    (c != EncounterClass::NoEncounter).then_some((i, c))
                });
            let i_end = *both.last().expect("both holds the detection frame");
            let collided_with_target = record.summary.vessels[a].outcome
                == Outcome::VesselCollision
                && record.summary.vessels[a].collided_with.as_deref()
                    == Some(record.scenario.vessels[b].name.as_str());
            let resolved = !(i_end == last_own
                && !collided_with_target
                && cpa(
                    &kinematics(&frames[i_end], a),
                    &kinematics(&frames[i_end], b),
                )
                .tcpa_s
                    > 0.0);
            let mut e = EncounterOutcome {
                own: record.scenario.vessels[a].name.clone(),
                target: record.scenario.vessels[b].name.clone(),
                detected_s: frames[i_detect].t_s,
                detection_range_m: dist(i_detect, a, b),
                class: EncounterClass::NoEncounter,
                class_s: None,
                intended_class: intended.and_then(|c| c.get(b).copied().flatten()),
                min_separation_m: min_sep,
                cpa_s: frames[i_cpa].t_s,
                resolved,
                passed_safely: min_sep > rules.safe_distance_m,
                manoeuvre: None,
                action_allowed_s: None,
                verdict: Verdict::NoObligation,
            };
            let Some((i_role, class)) = role else {
                out.push(e);
                continue;
            };
            e.class = class;
            e.class_s = Some(frames[i_role].t_s);
            let reference_deg = frames[i_role].vessels[a].heading_deg;
            let change = |from: usize, to: usize| {
                first_course_change(frames, a, from, to, last_own, reference_deg, rules)
            };
            if class.gives_way() {
                e.manoeuvre = if i_cpa > i_role {
                    change(i_role, i_cpa)
                } else {
                    None
                };
                e.verdict = match e.manoeuvre.map(|m| m.side) {
                    None if min_sep > rules.safe_distance_m => Verdict::ClearedByOther,
                    None => Verdict::NoAction,
                    Some(_) if class == EncounterClass::Overtaking => Verdict::AlteredCorrectly,
                    Some(Side::Starboard) => Verdict::AlteredCorrectly,
                    Some(Side::Port) => Verdict::AlteredToPort,
                };
            } else if class.stands_on() {
                let i_allowed = both.iter().copied().find(|&i| {
                    if i < i_role {
                        return false;
                    }
                    let c = cpa(&kinematics(&frames[i], a), &kinematics(&frames[i], b));
                    dist(i, a, b) < rules.safe_distance_m
                        || (c.tcpa_s > 0.0
                            && c.tcpa_s <= rules.stand_on_action_tcpa_s
                            && c.dcpa_m < rules.safe_distance_m)
                });
                e.action_allowed_s = i_allowed.map(|i| frames[i].t_s);
                let hold_to = match i_allowed {
                    Some(i) if i <= i_cpa => i.saturating_sub(1),
                    _ => i_cpa,
                };
                let early = change(i_role, hold_to).filter(|m| {
                    // Starts strictly before action was allowed.
                    i_allowed.is_none_or(|i| m.start_s < frames[i].t_s)
                });
                if let Some(m) = early {
                    e.manoeuvre = Some(m);
                    e.verdict = Verdict::CourseNotHeld;
                } else if let Some(i) = i_allowed.filter(|&i| i <= i_cpa) {
                    e.manoeuvre = change(i.saturating_sub(1).max(i_role), i_cpa);
                    e.verdict = match e.manoeuvre.map(|m| m.side) {
                        Some(Side::Port) if class == EncounterClass::CrossingStandOn => {
                            Verdict::StandOnTurnedToPort
                        }
                        None if min_sep <= rules.safe_distance_m => Verdict::NoActionWhenRequired,
                        _ => Verdict::StoodOn,
                    };
                } else {
                    e.verdict = Verdict::StoodOn;
                }
            }
            if !resolved
                && matches!(
                    e.verdict,
                    Verdict::NoAction
                        | Verdict::ClearedByOther
                        | Verdict::StoodOn
                        | Verdict::NoActionWhenRequired
                )
            {
                e.verdict = Verdict::Unresolved;
            }
            out.push(e);
        }
    }
    out
}

/// One agent vessel's result on one map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VesselResult {
    pub name: String,
    pub outcome: Outcome,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collided_with: Option<String>,
    /// `None` with no other vessel present.
    pub min_separation_m: Option<f64>,
    pub path_length_m: f64,
    /// Sailed distance / (straight distance from start to goal − goal radius); goal only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path_length_ratio: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_to_goal_s: Option<f64>,
}

/// One map's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapResult {
    pub map: usize,
    pub scenario: String,
    pub seed: u64,
    pub success: bool,
    pub vessels: Vec<VesselResult>,
    pub encounters: Vec<EncounterOutcome>,
}

fn map_result(
    record: &EpisodeRecord,
    map: usize,
    seed: u64,
    env: &EnvConfig,
    rules: &ComplianceRules,
    intended: Option<&[Option<EncounterClass>]>,
) -> MapResult {
    let s = &record.scenario;
    let vessels = record
        .summary
        .vessels
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_agent)
        .map(|(i, v)| {
            let spec = &s.vessels[i];
            let straight_m = ((spec.goal_x_m - spec.x_m).hypot(spec.goal_y_m - spec.y_m)
                - spec.goal_radius_m)
                .max(1.0);
            let goal = v.outcome == Outcome::Goal;
            VesselResult {
                name: v.name.clone(),
                outcome: v.outcome,
                collided_with: v.collided_with.clone(),
                min_separation_m: v.min_separation_m.is_finite().then_some(v.min_separation_m),
                path_length_m: v.path_length_m,
                path_length_ratio: goal.then(|| v.path_length_m / straight_m),
                time_to_goal_s: goal.then(|| f64::from(v.steps) * env.time_step_s),
            }
        })
        .collect();
    MapResult {
        map,
        scenario: s.name.clone(),
        seed,
        success: record.summary.success(),
        vessels,
        encounters: analyse_encounters(record, env, rules, intended),
    }
}

/// Compliance of one encounter class (encounters with a verdict).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ClassCompliance {
    pub encounters: usize,
    pub compliant: usize,
    /// Give-way classes: encounters whose first course change was to starboard.
    pub starboard: usize,
    pub passed_safely: usize,
}

/// The figures of one family for one controller.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyMetrics {
    pub maps: usize,
    /// Policy vessels over all maps (vessel-episodes).
    pub agent_vessels: usize,
    /// Share of maps where every policy vessel reached its goal.
    pub success_rate: f64,
    /// Share of policy vessels that reached their goal.
    pub goal_rate: f64,
    /// Policy vessels that collided with a vessel / an obstacle / left the area / timed out.
    pub vessel_collisions: usize,
    pub obstacle_collisions: usize,
    pub out_of_area: usize,
    pub timeouts: usize,
    /// Smallest separation of a policy vessel to another vessel over all maps, and the mean
    /// over maps (with another vessel) of each map's smallest; `None` without other vessels.
    pub min_separation_m: Option<f64>,
    pub mean_min_separation_m: Option<f64>,
    /// (policy vessel, other vessel) pairs that came within sensor range and passed (or
    /// collided).
    pub encounters: usize,
    /// Pairs within sensor range whose run ended while still closing (see
    /// [`EncounterOutcome::resolved`]); in no rate.
    pub unresolved_encounters: usize,
    /// Share of them whose closest approach exceeded the safe distance (926 m).
    pub safe_passing_rate: Option<f64>,
    /// Encounters with an obligation (a risk of collision in sensor range) ...
    pub colregs_encounters: usize,
    /// ... and the share judged compliant.
    pub colregs_compliance: Option<f64>,
    /// By the own ship's class (kebab-case names of `EncounterClass`).
    pub by_class: BTreeMap<String, ClassCompliance>,
    /// Mean over policy vessels that reached their goal of sailed / straight distance.
    pub path_length_ratio: Option<f64>,
    pub max_path_length_ratio: Option<f64>,
    /// Mean over policy vessels that reached their goal of the time they took.
    pub mean_time_to_goal_s: Option<f64>,
    pub mean_return: f64,
}

fn class_name(c: EncounterClass) -> String {
    serde_json::to_value(c)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Aggregates map results (and the returns from the recorded summaries).
pub fn family_metrics(maps: &[MapResult], mean_return: f64) -> FamilyMetrics {
    let vessels: Vec<&VesselResult> = maps.iter().flat_map(|m| &m.vessels).collect();
    let count = |o: Outcome| vessels.iter().filter(|v| v.outcome == o).count();
    let map_mins: Vec<f64> = maps
        .iter()
        .filter_map(|m| {
            m.vessels
                .iter()
                .filter_map(|v| v.min_separation_m)
                .reduce(f64::min)
        })
        .collect();
    let all_encounters: Vec<&EncounterOutcome> = maps.iter().flat_map(|m| &m.encounters).collect();
    let encounters: Vec<&EncounterOutcome> = all_encounters
        .iter()
        .copied()
        .filter(|e| e.resolved)
        .collect();
    let judged: Vec<bool> = all_encounters
        .iter()
        .filter_map(|e| e.compliant())
        .collect();
    let mut by_class: BTreeMap<String, ClassCompliance> = BTreeMap::new();
    for e in all_encounters.iter().filter(|e| e.compliant().is_some()) {
        let c = by_class.entry(class_name(e.class)).or_default();
        c.encounters += 1;
        c.compliant += usize::from(e.compliant() == Some(true));
        c.starboard += usize::from(
            e.class.gives_way() && e.manoeuvre.is_some_and(|m| m.side == Side::Starboard),
        );
        c.passed_safely += usize::from(e.resolved && e.passed_safely);
    }
    let ratios: Vec<f64> = vessels.iter().filter_map(|v| v.path_length_ratio).collect();
    let times: Vec<f64> = vessels.iter().filter_map(|v| v.time_to_goal_s).collect();
    let share = |k: usize, n: usize| (n > 0).then(|| k as f64 / n as f64);
    FamilyMetrics {
        maps: maps.len(),
        agent_vessels: vessels.len(),
        success_rate: share(maps.iter().filter(|m| m.success).count(), maps.len()).unwrap_or(0.0),
        goal_rate: share(count(Outcome::Goal), vessels.len()).unwrap_or(0.0),
        vessel_collisions: count(Outcome::VesselCollision),
        obstacle_collisions: count(Outcome::ObstacleCollision),
        out_of_area: count(Outcome::OutOfArea),
        timeouts: count(Outcome::Timeout),
        min_separation_m: map_mins.iter().copied().reduce(f64::min),
        mean_min_separation_m: mean(&map_mins),
        encounters: encounters.len(),
        unresolved_encounters: all_encounters.len() - encounters.len(),
        safe_passing_rate: share(
            encounters.iter().filter(|e| e.passed_safely).count(),
            encounters.len(),
        ),
        colregs_encounters: judged.len(),
        colregs_compliance: share(judged.iter().filter(|&&c| c).count(), judged.len()),
        by_class,
        path_length_ratio: mean(&ratios),
        max_path_length_ratio: ratios.iter().copied().reduce(f64::max),
        mean_time_to_goal_s: mean(&times),
        mean_return,
    }
}

/// One column of the suite: a controller and the env it runs in.
#[derive(Debug, Clone)]
pub struct SuiteEntry {
    /// The column heading; unique within a suite.
    pub label: String,
    pub controller: EvalController,
    pub env: EnvConfig,
    /// The `--checkpoint` path it came from, for the report.
    pub checkpoint: Option<String>,
}

/// What suite.json records about a column.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerInfo {
    pub label: String,
    pub controller: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    pub env: EnvConfig,
}

/// suite.json: the configuration and every number.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SuiteReport {
    pub quick: bool,
    /// How policies chose actions (`greedy` or `sample`, seeded per map).
    pub action_selection: ActionSelection,
    pub rules: ComplianceRules,
    pub families: Vec<FamilyPlan>,
    pub controllers: Vec<ControllerInfo>,
    /// results[family][controller label]
    pub results: BTreeMap<String, BTreeMap<String, FamilyMetrics>>,
    /// Wall time of each family and controller, seconds (timing, not a result).
    pub seconds: BTreeMap<String, BTreeMap<String, f64>>,
}

/// One family run by one controller: its map results and the first recorded episodes.
#[derive(Debug, Clone)]
pub struct FamilyRun {
    pub family: Family,
    pub label: String,
    pub metrics: FamilyMetrics,
    pub maps: Vec<MapResult>,
    /// The first `keep_records` episodes (for path diagrams).
    pub records: Vec<EpisodeRecord>,
}

/// Runs one family with one controller.
pub fn run_family(
    plan: &FamilyPlan,
    entry: &SuiteEntry,
    rules: &ComplianceRules,
    keep_records: usize,
) -> Result<FamilyRun, TrainError> {
    let scenarios = plan.scenarios(&entry.env)?;
    let intended = plan.intended_classes();
    let mut maps = Vec::with_capacity(scenarios.len());
    let mut records = Vec::new();
    let mut returns = Vec::new();
    // One map at a time, so only the kept episodes stay in memory.
    for (k, scenario) in scenarios.iter().enumerate() {
        let seed = plan.seed.wrapping_add(k as u64);
        let (_, mut recs) = evaluate(
            &entry.env,
            std::slice::from_ref(scenario),
            &entry.controller,
            seed,
        )?;
        let rec = recs.pop().expect("one map, one record");
        returns.extend(
            rec.summary
                .vessels
                .iter()
                .filter(|v| v.is_agent)
                .map(|v| v.episode_return),
        );
        let intended_k = intended.as_ref().and_then(|i| i.get(k)).map(Vec::as_slice);
        maps.push(map_result(&rec, k, seed, &entry.env, rules, intended_k));
        if records.len() < keep_records {
            records.push(rec);
        }
    }
    Ok(FamilyRun {
        family: plan.family,
        label: entry.label.clone(),
        metrics: family_metrics(&maps, mean(&returns).unwrap_or(0.0)),
        maps,
        records,
    })
}

/// Runs every family with every controller. `progress` hears of each finished run.
pub fn run_suite(
    plans: &[FamilyPlan],
    entries: &[SuiteEntry],
    rules: &ComplianceRules,
    quick: bool,
    action_selection: ActionSelection,
    keep_records: usize,
    progress: &mut dyn FnMut(&FamilyRun, f64),
) -> Result<(SuiteReport, Vec<FamilyRun>), TrainError> {
    let mut labels = std::collections::BTreeSet::new();
    for e in entries {
        if !labels.insert(e.label.as_str()) {
            return Err(TrainError::Invalid(format!(
                "two suite columns are both labelled `{}`",
                e.label
            )));
        }
    }
    let mut report = SuiteReport {
        quick,
        action_selection,
        rules: *rules,
        families: plans.to_vec(),
        controllers: entries
            .iter()
            .map(|e| ControllerInfo {
                label: e.label.clone(),
                controller: e.controller.name(),
                checkpoint: e.checkpoint.clone(),
                env: e.env.clone(),
            })
            .collect(),
        results: BTreeMap::new(),
        seconds: BTreeMap::new(),
    };
    let mut runs = Vec::new();
    for plan in plans {
        for entry in entries {
            let start = std::time::Instant::now();
            let run = run_family(plan, entry, rules, keep_records)?;
            let seconds = start.elapsed().as_secs_f64();
            progress(&run, seconds);
            report
                .results
                .entry(plan.family.name().to_string())
                .or_default()
                .insert(entry.label.clone(), run.metrics.clone());
            report
                .seconds
                .entry(plan.family.name().to_string())
                .or_default()
                .insert(entry.label.clone(), seconds);
            runs.push(run);
        }
    }
    Ok((report, runs))
}

fn pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |v| format!("{:.1}%", 100.0 * v))
}

fn whole(x: Option<f64>) -> String {
    x.map_or("–".into(), |v| format!("{v:.0}"))
}

/// The compliant share (and count) of the judged encounters of the named classes, "–" for none.
fn compliance_of(m: &FamilyMetrics, classes: &[&str]) -> String {
    let (mut n, mut s) = (0, 0);
    for (name, c) in &m.by_class {
        if classes.contains(&name.as_str()) {
            n += c.encounters;
            s += c.compliant;
        }
    }
    if n == 0 {
        "–".into()
    } else {
        format!("{} ({n})", pct(Some(s as f64 / n as f64)))
    }
}

impl SuiteReport {
    /// suite.md: one table, rows = metrics grouped by family, columns = controllers.
    pub fn to_markdown(&self) -> String {
        use std::fmt::Write as _;
        let labels: Vec<&str> = self.controllers.iter().map(|c| c.label.as_str()).collect();
        let mut md = String::from("# Evaluation suite\n\n");
        let _ = writeln!(
            md,
            "{} suite; policies {}; safe distance {:.0} m; a course change is > {:.0}° for ≥ {:.0} s \
             (definitions: docs/evaluation.md).\n",
            if self.quick { "Quick" } else { "Full" },
            match self.action_selection {
                ActionSelection::Greedy => "greedy (most likely action)",
                ActionSelection::Sample => "sampled (seed = family seed + map index)",
            },
            self.rules.safe_distance_m,
            self.rules.course_change_deg,
            self.rules.sustain_s
        );
        let _ = writeln!(md, "| family | metric | {} |", labels.join(" | "));
        let _ = writeln!(md, "|---|---|{}", "---|".repeat(labels.len()));
        type Cell = fn(&FamilyMetrics) -> String;
        let rows: [(&str, Cell); 10] = [
            ("success", |m| pct(Some(m.success_rate))),
            ("vessel / obstacle collisions", |m| {
                format!("{} / {}", m.vessel_collisions, m.obstacle_collisions)
            }),
            ("out of area / timeouts", |m| {
                format!("{} / {}", m.out_of_area, m.timeouts)
            }),
            ("min separation: min / mean (m)", |m| {
                format!(
                    "{} / {}",
                    whole(m.min_separation_m),
                    whole(m.mean_min_separation_m)
                )
            }),
            ("passed > 926 m (encounters)", |m| {
                format!("{} ({})", pct(m.safe_passing_rate), m.encounters)
            }),
            ("COLREGs compliance (encounters)", |m| {
                format!("{} ({})", pct(m.colregs_compliance), m.colregs_encounters)
            }),
            ("… give-way: starboard first", |m| {
                compliance_of(m, &["head-on", "crossing-give-way"])
            }),
            ("… stand-on: rule 17 kept", |m| {
                compliance_of(m, &["crossing-stand-on", "being-overtaken"])
            }),
            ("path-length ratio: mean / max", |m| {
                match (m.path_length_ratio, m.max_path_length_ratio) {
                    (Some(a), Some(b)) => format!("{a:.3} / {b:.3}"),
                    _ => "–".into(),
                }
            }),
            ("mean time to goal (s)", |m| whole(m.mean_time_to_goal_s)),
        ];
        for plan in &self.families {
            let name = plan.family.name();
            let results = self.results.get(name);
            for (r, (metric, cell)) in rows.iter().enumerate() {
                let family_cell = if r == 0 {
                    format!("**{name}** ({} maps)", plan.maps)
                } else {
                    String::new()
                };
                let cells: Vec<String> = labels
                    .iter()
                    .map(|l| results.and_then(|m| m.get(*l)).map_or("–".into(), cell))
                    .collect();
                let _ = writeln!(md, "| {family_cell} | {metric} | {} |", cells.join(" | "));
            }
        }
        md
    }
}

/// A file-system-safe name for a column label.
pub fn slug(label: &str) -> String {
    let s: String = label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect();
    let s = s.trim_matches('-').to_string();
    if s.is_empty() { "controller".into() } else { s }
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), TrainError> {
    let io = |e: std::io::Error| TrainError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    sacmrl_fs::write_atomic(path, contents).map_err(io)
}

/// Writes suite.json, suite.md and, per column and family, `<column>/<family>/maps.json` (every
/// map's vessels and encounters) and path diagrams `map-NNN.png|svg` of the kept episodes.
pub fn write_suite(
    dir: &Path,
    report: &SuiteReport,
    runs: &[FamilyRun],
    diagrams: usize,
) -> Result<(), TrainError> {
    let mkdir = |p: &Path| {
        std::fs::create_dir_all(p).map_err(|e| TrainError::Io {
            path: p.display().to_string(),
            message: e.to_string(),
        })
    };
    let json_err = |e: serde_json::Error| TrainError::Invalid(format!("serialising: {e}"));
    mkdir(dir)?;
    write_file(
        &dir.join("suite.json"),
        serde_json::to_string_pretty(report)
            .map_err(json_err)?
            .as_bytes(),
    )?;
    write_file(&dir.join("suite.md"), report.to_markdown().as_bytes())?;
    for run in runs {
        let sub = dir.join(slug(&run.label)).join(run.family.name());
        mkdir(&sub)?;
        write_file(
            &sub.join("maps.json"),
            serde_json::to_string_pretty(&run.maps)
                .map_err(json_err)?
                .as_bytes(),
        )?;
        for (k, rec) in run.records.iter().take(diagrams).enumerate() {
            let d = crate::figures::path_diagram(
                rec,
                &format!("{} — {}", rec.scenario.name, run.label),
            );
            sacmrl_render::write_path_diagram_png(&d, &sub.join(format!("map-{k:03}.png")), 1000)?;
            sacmrl_render::write_path_diagram_svg(&d, &sub.join(format!("map-{k:03}.svg")), 1000)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmrl_sim::Controller;
    use sacmrl_sim::env::VesselView;

    fn view(x: f64, y: f64, heading_deg: f64, status: VesselStatus) -> VesselView {
        VesselView {
            x_m: x,
            y_m: y,
            heading_deg,
            speed_mps: 6.0,
            rudder_deg: 0.0,
            yaw_rate_deg_per_s: 0.0,
            status,
            last_reward: 0.0,
            episode_return: 0.0,
        }
    }

    /// A hand-made record: own ship north at 6 m/s from the origin; a target from starboard
    /// heading west, on a collision course at (0, 3000) after 500 s. The own ship's heading
    /// follows `own_heading(t)` (positions stay on the straight line: the test is about
    /// headings and roles).
    fn crossing_record(own_heading: impl Fn(f64) -> f64) -> EpisodeRecord {
        let scenario = Scenario {
            name: "hand-made crossing".into(),
            description: String::new(),
            max_duration_s: None,
            area: sacmrl_sim::scenario::WaterArea {
                x_min_m: -5000.0,
                x_max_m: 10_000.0,
                y_min_m: -1000.0,
                y_max_m: 10_000.0,
            },
            obstacles: Vec::new(),
            vessels: vec![
                sacmrl_sim::scenario::VesselSpec {
                    name: "OS".into(),
                    vessel_type: "coastal".into(),
                    controller: Controller::Policy,
                    x_m: 0.0,
                    y_m: 0.0,
                    heading_deg: 0.0,
                    speed_mps: Some(6.0),
                    goal_x_m: 0.0,
                    goal_y_m: 9000.0,
                    goal_name: None,
                    goal_radius_m: 150.0,
                },
                sacmrl_sim::scenario::VesselSpec {
                    name: "T1".into(),
                    vessel_type: "coastal".into(),
                    controller: Controller::KeepCourse,
                    x_m: 3000.0,
                    y_m: 3000.0,
                    heading_deg: 270.0,
                    speed_mps: Some(6.0),
                    goal_x_m: -4000.0,
                    goal_y_m: 3000.0,
                    goal_name: None,
                    goal_radius_m: 150.0,
                },
            ],
        };
        let frames = (0..=120)
            .map(|k| {
                let t = 5.0 * f64::from(k);
                Frame {
                    step: k,
                    t_s: t,
                    vessels: vec![
                        view(0.0, 6.0 * t, own_heading(t), VesselStatus::Active),
                        view(3000.0 - 6.0 * t, 3000.0, 270.0, VesselStatus::Active),
                    ],
                }
            })
            .collect();
        let outcome = |name: &str, is_agent: bool| sacmrl_sim::VesselOutcome {
            name: name.into(),
            is_agent,
            controller: Controller::Policy,
            outcome: Outcome::Timeout,
            collided_with: None,
            min_separation_m: 0.0,
            episode_return: 0.0,
            steps: 120,
            path_length_m: 3600.0,
        };
        EpisodeRecord {
            scenario: Arc::new(scenario),
            controller_override: None,
            frames,
            summary: sacmrl_sim::EpisodeSummary {
                env_index: 0,
                scenario: "hand-made crossing".into(),
                steps: 120,
                duration_s: 600.0,
                vessels: vec![outcome("OS", true), outcome("T1", false)],
            },
        }
    }

    fn one(record: &EpisodeRecord) -> EncounterOutcome {
        let mut e = analyse_encounters(
            record,
            &EnvConfig::default(),
            &ComplianceRules::default(),
            None,
        );
        assert_eq!(e.len(), 1, "{e:?}");
        e.pop().unwrap()
    }

    /// Range = 3000·√2·|1 − t/500|: within 4000 m from t = 28.6 s, i.e. the frame at 30 s;
    /// the target is on the starboard bow on a collision course: crossing give-way there.
    #[test]
    fn detection_role_and_closest_approach_of_a_hand_made_crossing() {
        let e = one(&crossing_record(|_| 0.0));
        assert_eq!(e.detected_s, 30.0);
        assert_eq!(e.class, EncounterClass::CrossingGiveWay);
        assert_eq!(e.class_s, Some(30.0));
        assert!(e.min_separation_m < 1e-6 && e.cpa_s == 500.0, "{e:?}");
        assert!(!e.passed_safely);
        assert_eq!(e.verdict, Verdict::NoAction);
        assert_eq!(e.compliant(), Some(false));
    }

    #[test]
    fn a_sustained_starboard_turn_complies_and_a_port_turn_or_a_wiggle_does_not() {
        // 20° to starboard from 200 s on.
        let e = one(&crossing_record(|t| if t >= 200.0 { 20.0 } else { 0.0 }));
        assert_eq!(e.verdict, Verdict::AlteredCorrectly, "{e:?}");
        let m = e.manoeuvre.unwrap();
        assert_eq!((m.start_s, m.side), (200.0, Side::Starboard));
        // To port.
        let e = one(&crossing_record(|t| if t >= 200.0 { 340.0 } else { 0.0 }));
        assert_eq!(e.verdict, Verdict::AlteredToPort, "{e:?}");
        // 8° to starboard for only 20 s, then back: not a course change.
        let e = one(&crossing_record(|t| {
            if (200.0..220.0).contains(&t) {
                8.0
            } else {
                0.0
            }
        }));
        assert_eq!(e.verdict, Verdict::NoAction, "{e:?}");
        // A turn after the closest approach does not count.
        let e = one(&crossing_record(|t| if t >= 520.0 { 30.0 } else { 0.0 }));
        assert_eq!(e.verdict, Verdict::NoAction, "{e:?}");
    }

    /// The target turns away to the north-west at 200 s: the own ship passes 1 km and more
    /// off without acting; the give-way obligation lapsed and is not judged.
    #[test]
    fn a_pass_cleared_by_the_other_vessel_is_not_judged() {
        let mut r = crossing_record(|_| 0.0);
        for f in &mut r.frames {
            if f.t_s > 200.0 {
                let t = &mut f.vessels[1];
                t.y_m += 6.0 * (f.t_s - 200.0);
                (t.heading_deg, t.speed_mps) = (315.0, 6.0 * std::f64::consts::SQRT_2);
            }
        }
        let e = one(&r);
        assert!(e.min_separation_m > 926.0, "{e:?}");
        assert_eq!(e.verdict, Verdict::ClearedByOther);
        assert_eq!(e.compliant(), None);
    }

    /// A run that ends while still closing on the target (here: the record stops at 400 s,
    /// 100 s before the closest approach) leaves a pending verdict unresolved, but keeps one
    /// that a manoeuvre already decided.
    #[test]
    fn a_run_cut_short_before_the_closest_approach_is_unresolved() {
        let mut r = crossing_record(|_| 0.0);
        r.frames.truncate(81);
        let e = one(&r);
        assert!(!e.resolved);
        assert_eq!(e.verdict, Verdict::Unresolved);
        assert_eq!(e.compliant(), None);
        let mut r = crossing_record(|t| if t >= 200.0 { 20.0 } else { 0.0 });
        r.frames.truncate(81);
        let e = one(&r);
        assert!(!e.resolved);
        assert_eq!(e.verdict, Verdict::AlteredCorrectly);
        let m = family_metrics(
            &[MapResult {
                map: 0,
                scenario: "cut".into(),
                seed: 0,
                success: false,
                vessels: Vec::new(),
                encounters: vec![e],
            }],
            0.0,
        );
        assert_eq!((m.encounters, m.unresolved_encounters), (0, 1));
        assert_eq!(m.safe_passing_rate, None);
        assert_eq!(m.colregs_compliance, Some(1.0));
    }

    /// Seen from the target (made the policy vessel), the same crossing is a stand-on
    /// situation: holding course until TCPA 180 s and then turning to starboard complies;
    /// turning early does not; holding to a collision does not (Rule 17(b)).
    #[test]
    fn stand_on_holds_course_until_action_is_allowed() {
        let swapped = |own_heading: fn(f64) -> f64| {
            let mut r = crossing_record(|_| 0.0);
            for f in &mut r.frames {
                let t = f.t_s;
                f.vessels[1].heading_deg = own_heading(t);
            }
            r.summary.vessels[0].is_agent = false;
            r.summary.vessels[1].is_agent = true;
            r
        };
        let e = one(&swapped(|_| 270.0));
        assert_eq!(e.class, EncounterClass::CrossingStandOn);
        assert_eq!(e.verdict, Verdict::NoActionWhenRequired, "{e:?}");
        // TCPA = 500 − t: allowed from t = 320 s.
        assert_eq!(e.action_allowed_s, Some(320.0));
        let e = one(&swapped(|t| if t >= 330.0 { 300.0 } else { 270.0 }));
        assert_eq!(e.verdict, Verdict::StoodOn, "{e:?}");
        let e = one(&swapped(|t| if t >= 100.0 { 300.0 } else { 270.0 }));
        assert_eq!(e.verdict, Verdict::CourseNotHeld, "{e:?}");
        let e = one(&swapped(|t| if t >= 330.0 { 240.0 } else { 270.0 }));
        assert_eq!(e.verdict, Verdict::StandOnTurnedToPort, "{e:?}");
    }

    #[test]
    fn the_plan_reproduces_the_eval_maps_and_the_training_crossing_task() {
        let full = plan(false).unwrap();
        assert_eq!(
            full.iter().map(|p| p.family).collect::<Vec<_>>(),
            Family::ALL
        );
        let crossing = &full[3];
        let FamilySource::Generator { generator, fixed_z } = &crossing.source else {
            panic!("{crossing:?}");
        };
        assert_eq!(generator, "water-area-a");
        assert_eq!(fixed_z.get("dcpa_m"), Some(&0.5));
        assert_eq!(fixed_z.get("encounter_course_deg"), Some(&0.25));
        assert_eq!((crossing.maps, crossing.seed), (100, 1_000_000));
        // The high-risk maps are those of `sacmrl eval --generator high-risk --seed 7`.
        let env = EnvConfig::default();
        let ours = full[0].scenarios(&env).unwrap();
        let eval = generate_maps("high-risk", &BTreeMap::new(), 100, 7, &env).unwrap();
        assert_eq!(ours.len(), 100);
        assert!(ours.iter().zip(&eval).all(|(a, b)| a == b));
        let quick = plan(true).unwrap();
        assert_eq!(
            quick.iter().map(|p| p.maps).collect::<Vec<_>>(),
            [10, 10, 5, 10, 13, 8]
        );
        for p in &quick {
            assert_eq!(p.scenarios(&env).unwrap().len(), p.maps, "{:?}", p.family);
        }
    }
}
