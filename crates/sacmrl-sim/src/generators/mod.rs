//! Random scenario generators parameterised by a bounded vector z ∈ \[0,1\]^d.
//!
//! A generator is a deterministic map (z, seed) → scenario that always yields a valid scenario
//! for the given env config. z carries the quantities the CEM task sampler should be able to move
//! (encounter geometry, time to closest approach, speeds, obstacles, channel width, vessel
//! count); the seed supplies everything else.

use crate::config::EnvConfig;
use crate::error::{Result, SimError};
use crate::scenario::Scenario;

/// One dimension of a generator's z: its name, what it controls and the physical range that
/// z_i ∈ [0, 1] maps to.
#[derive(Debug, Clone, PartialEq)]
pub struct ZDim {
    pub name: &'static str,
    pub description: &'static str,
    pub low: f64,
    pub high: f64,
    pub unit: &'static str,
}

impl ZDim {
    /// Maps z ∈ \[0,1\] linearly onto \[low, high\].
    pub fn value(&self, z: f64) -> f64 {
        self.low + z * (self.high - self.low)
    }
}

/// A deterministic scenario generator.
pub trait ScenarioGenerator: Send + Sync {
    fn name(&self) -> &'static str;
    fn dims(&self) -> &[ZDim];
    /// Always returns a scenario that passes `Scenario::validate(env)` for valid z.
    fn generate(&self, z: &[f64], seed: u64, env: &EnvConfig) -> Result<Scenario>;
    /// The largest number of vessels a generated scenario can have.
    fn max_vessels(&self) -> usize;
    /// The families of tasks it draws, for per-family statistics: one (its name) for a plain
    /// generator, each generator it combines for `mixed`.
    fn families(&self) -> Vec<&'static str> {
        vec![self.name()]
    }
    /// The family (one of [`ScenarioGenerator::families`]) of the task drawn with `z`.
    fn family(&self, _z: &[f64]) -> &'static str {
        self.name()
    }
}

/// Checks z's length and range against the generator's dimensions.
pub fn check_z(generator: &dyn ScenarioGenerator, z: &[f64]) -> Result<()> {
    let dims = generator.dims();
    if z.len() != dims.len() {
        return Err(SimError::InvalidZ {
            generator: generator.name().to_string(),
            message: format!(
                "z has {} entries, expected {} ({})",
                z.len(),
                dims.len(),
                dims.iter().map(|d| d.name).collect::<Vec<_>>().join(", ")
            ),
        });
    }
    for (d, &v) in dims.iter().zip(z) {
        if !(0.0..=1.0).contains(&v) {
            return Err(SimError::InvalidZ {
                generator: generator.name().to_string(),
                message: format!("z[{}] = {v} is outside [0, 1]", d.name),
            });
        }
    }
    Ok(())
}

pub mod high_risk;
pub mod mixed;
pub mod water_area_a;
pub mod water_area_b;

pub use high_risk::HighRisk;
pub use mixed::Mixed;
pub use water_area_a::WaterAreaA;
pub use water_area_b::WaterAreaB;

use crate::scenario::Controller;

/// The names [`by_name`] knows, in the order the CLI lists them.
pub const GENERATOR_NAMES: [&str; 5] = [
    "water-area-a",
    "high-risk",
    "long-range",
    "mixed",
    "water-area-b",
];

/// The generator called `name` (one of [`GENERATOR_NAMES`]) with its default settings.
pub fn by_name(name: &str) -> Result<Box<dyn ScenarioGenerator>> {
    configured(name, None)
}

/// `n` maps of the generator `name`, the maps `sacmrl eval`, the evaluation suite and the
/// Python package run: the free dimensions of z drawn uniformly (the nominal distribution) from
/// one RNG seeded with `seed`, the dimensions in `fixed_z` held; map k is generated with
/// scenario seed `seed + k`.
pub fn eval_maps(
    name: &str,
    fixed_z: &std::collections::BTreeMap<String, f64>,
    n: usize,
    seed: u64,
    env: &EnvConfig,
) -> Result<Vec<Scenario>> {
    use rand::{Rng as _, SeedableRng as _};
    let g = by_name(name)?;
    if let Some(unknown) = fixed_z
        .keys()
        .find(|k| !g.dims().iter().any(|d| d.name == k.as_str()))
    {
        return Err(SimError::InvalidZ {
            generator: name.into(),
            message: format!("no z dimension `{unknown}`"),
        });
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let z: Vec<f64> = g
                .dims()
                .iter()
                .map(|d| {
                    fixed_z
                        .get(d.name)
                        .copied()
                        .unwrap_or_else(|| rng.random::<f64>())
                })
                .collect();
            g.generate(&z, seed.wrapping_add(k as u64), env)
        })
        .collect()
}

/// The generator called `name` whose scripted vessels are steered by `scripted` (the default
/// where `None`): for `water-area-a`, `long-range` and `mixed` the targets that steer
/// (`goal-seeking` or `vo`), for `high-risk` the vessels that are not policy vessels (also
/// `keep-course`); `water-area-b` has none and refuses one.
pub fn configured(name: &str, scripted: Option<Controller>) -> Result<Box<dyn ScenarioGenerator>> {
    let unknown = || SimError::UnknownName {
        what: "generator",
        name: name.to_string(),
        known: GENERATOR_NAMES.join(", "),
    };
    Ok(match (name, scripted) {
        ("water-area-a", None) => Box::new(WaterAreaA::new()),
        ("water-area-a", Some(c)) => Box::new(WaterAreaA::new().steered_by(c)?),
        ("long-range", None) => Box::new(WaterAreaA::long_range()),
        ("long-range", Some(c)) => Box::new(WaterAreaA::long_range().steered_by(c)?),
        ("high-risk", None) => Box::new(HighRisk::new()),
        ("high-risk", Some(c)) => Box::new(HighRisk::new().with_scripted_controller(c)?),
        ("mixed", None) => Box::new(Mixed::new()),
        ("mixed", Some(c)) => Box::new(Mixed::with_scripted_controller(c)?),
        ("water-area-b", None) => Box::new(WaterAreaB::new()),
        ("water-area-b", Some(c)) => return Err(water_area_b::refuse_scripted(c)),
        _ => return Err(unknown()),
    })
}

// ---------------------------------------------------------------------------------------------
// Helpers shared by the generators (private to this module and its children).

/// How many times a generator rebuilds a scenario from a derived seed before it falls back to
/// its minimal layout.
const MAX_ATTEMPTS: u64 = 8;

/// The generation loop of the generators that build from a derived seed: `build(attempt,
/// fallback)` for attempts 0..[`MAX_ATTEMPTS`] until one validates, then once with the
/// generator's fallback layout (`fallback = true`, attempt 0); when that fails too, the first
/// attempts' last validation error.
fn generate_validated(
    env: &EnvConfig,
    mut build: impl FnMut(u64, bool) -> Result<Scenario>,
) -> Result<Scenario> {
    let mut last_error = None;
    for attempt in 0..MAX_ATTEMPTS {
        let s = build(attempt, false)?;
        match s.validate(env) {
            Ok(()) => return Ok(s),
            Err(e) => last_error = Some(e),
        }
    }
    let s = build(0, true)?;
    match s.validate(env) {
        Ok(()) => Ok(s),
        Err(e) => Err(last_error.unwrap_or(e)),
    }
}

/// A plane vector: x east, y north (metres, or m/s for velocities).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Vec2 {
    x: f64,
    y: f64,
}

impl Vec2 {
    const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    /// The unit vector of a compass heading (0 = north, 90 = east).
    fn from_heading_deg(heading_deg: f64) -> Self {
        let (s, c) = heading_deg.to_radians().sin_cos();
        Self { x: s, y: c }
    }
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
    fn scale(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
    fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    fn distance(self, o: Vec2) -> f64 {
        self.sub(o).norm()
    }
    /// Rotated 90° clockwise (compass sense): the starboard side of a heading vector.
    fn starboard(self) -> Vec2 {
        Vec2::new(self.y, -self.x)
    }
    /// Rotated clockwise (compass sense) by a multiple of 90°, exactly.
    fn rotated_quarter_turns(self, quarter_turns: u32) -> Vec2 {
        match quarter_turns % 4 {
            0 => self,
            1 => Vec2::new(self.y, -self.x),
            2 => Vec2::new(-self.x, -self.y),
            _ => Vec2::new(-self.y, self.x),
        }
    }
}

/// Distance from point `p` to the segment `a`–`b`.
fn point_segment_distance_m(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b.sub(a);
    let len2 = ab.dot(ab);
    let t = if len2 > 0.0 {
        (p.sub(a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a.add(ab.scale(t)))
}

/// A seed for retry `salt` of a generation: the map seed itself for the first attempt, so a
/// map that is valid at once is the seed's own draw, else decorrelated from it.
fn derived_seed(seed: u64, salt: u64) -> u64 {
    if salt == 0 {
        seed
    } else {
        crate::seed::mix_seed(seed, salt)
    }
}

/// An integer dimension: `dim.value(z)` rounded to the nearest integer, clamped to
/// [`min`, `max`]. With `low = min − 0.5` and `high = max + 0.5` every value gets an equal
/// share of [0, 1].
fn count_from_z(dim: &ZDim, z: f64, min: usize, max: usize) -> usize {
    (dim.value(z).round().max(0.0) as usize).clamp(min, max)
}

/// Smallest distance between two vessel starts that passes `Scenario::validate` under both
/// collision models (circle and four-quadrant domain, whichever the config selects), with room
/// to spare: twice the larger of the safety circle and the domain's longest semi-axis, plus
/// 200 m, and never under 600 m.
fn min_start_separation_m(env: &EnvConfig, length_m: f64) -> f64 {
    let domain_m = 3.5 * length_m * env.collision.domain_scale;
    (2.0 * env.collision.safety_distance_m.max(domain_m) + 200.0).max(600.0)
}

/// The obstacle clearance of a vessel of this length under `env` (see `CollisionConfig`).
fn obstacle_clearance_m(env: &EnvConfig, length_m: f64) -> f64 {
    env.collision.obstacle_clearance_m.unwrap_or(0.5 * length_m)
}

/// Time (s) within which a generated route should be sailed: 80% of the episode limit, so
/// that a vessel that manoeuvres a little still arrives before the step limit.
fn route_time_budget_s(env: &EnvConfig) -> f64 {
    0.8 * f64::from(env.max_steps) * env.time_step_s
}

/// "name=value unit (z=…)" for every dimension, for a generated scenario's description.
fn describe_z(dims: &[ZDim], z: &[f64]) -> String {
    dims.iter()
        .zip(z)
        .map(|(d, &v)| format!("{}={:.3} {} (z={v:.3})", d.name, d.value(v), d.unit))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `v` rounded to `per_unit`ths (10 → 0.1): dividing the rounded integer gives the double
/// nearest to the decimal, which TOML then prints without a tail of digits.
fn round_to(v: f64, per_unit: f64) -> f64 {
    (v * per_unit).round() / per_unit
}

/// Rounds positions to 0.1 m, headings to 0.01° in [0, 360) and speeds to 0.01 m/s, so that a
/// generated scenario reads well as TOML; every generator leaves margins far above these
/// rounding errors.
fn round_scenario(s: &mut Scenario) {
    for o in &mut s.obstacles {
        o.x_m = round_to(o.x_m, 10.0);
        o.y_m = round_to(o.y_m, 10.0);
        o.radius_m = round_to(o.radius_m, 10.0);
    }
    for v in &mut s.vessels {
        v.x_m = round_to(v.x_m, 10.0);
        v.y_m = round_to(v.y_m, 10.0);
        v.goal_x_m = round_to(v.goal_x_m, 10.0);
        v.goal_y_m = round_to(v.goal_y_m, 10.0);
        v.heading_deg = round_to(crate::units::wrap_360_deg(v.heading_deg), 100.0);
        if v.heading_deg >= 360.0 {
            v.heading_deg = 0.0;
        }
        v.speed_mps = v.speed_mps.map(|u| round_to(u, 100.0));
    }
}

/// Translates a scenario whose area is `lo`–`hi` so that the area starts at (0, 0), with its
/// size rounded up to whole metres.
fn shift_to_origin(s: &mut Scenario, lo: Vec2, hi: Vec2) {
    let (dx, dy) = (-lo.x, -lo.y);
    s.area = crate::scenario::WaterArea {
        x_min_m: 0.0,
        x_max_m: (hi.x - lo.x).ceil(),
        y_min_m: 0.0,
        y_max_m: (hi.y - lo.y).ceil(),
    };
    for o in &mut s.obstacles {
        o.x_m += dx;
        o.y_m += dy;
    }
    for v in &mut s.vessels {
        v.x_m += dx;
        v.y_m += dy;
        v.goal_x_m += dx;
        v.goal_y_m += dy;
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::config::VesselCollisionModel;
    use crate::env::{BatchEnv, EpisodeSummary, Outcome};
    use crate::scenario::Controller;

    /// Every generator that builds scenarios itself (`mixed` hands each z to one of these and
    /// is tested in its own module; its 18 dimensions would make 2^18 corners here).
    fn all_generators() -> Vec<Box<dyn ScenarioGenerator>> {
        GENERATOR_NAMES
            .iter()
            .filter(|&&n| n != "mixed")
            .map(|n| by_name(n).unwrap())
            .collect()
    }

    fn domain_env() -> EnvConfig {
        let mut env = EnvConfig::default();
        env.collision.vessel_model = VesselCollisionModel::Domain;
        env
    }

    /// Every corner of [0, 1]^d, then `n` random points (a fifth of their coordinates snapped
    /// to 0 or 1).
    fn sweep(d: usize, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        let mut zs: Vec<Vec<f64>> = (0..1u32 << d)
            .map(|bits| (0..d).map(|i| f64::from((bits >> i) & 1)).collect())
            .collect();
        for _ in 0..n {
            zs.push(
                (0..d)
                    .map(|_| {
                        let u: f64 = rng.random();
                        if u < 0.1 {
                            0.0
                        } else if u < 0.2 {
                            1.0
                        } else {
                            rng.random()
                        }
                    })
                    .collect(),
            );
        }
        zs
    }

    /// Runs one episode to its end with every policy vessel given rudder amidships (action 2).
    fn run_episode(scenario: Scenario, agents: &[bool], max_vessels: usize) -> EpisodeSummary {
        let mut env =
            BatchEnv::new(EnvConfig::default(), 1, max_vessels, Arc::new(scenario)).unwrap();
        env.set_agent_flags(0, agents);
        let mut out = env.new_output();
        let actions = vec![2u8; max_vessels];
        for _ in 0..10_000 {
            env.step(&actions, &mut out, None).unwrap();
            if let Some(s) = out.finished.first() {
                return s.clone();
            }
        }
        panic!("episode did not end");
    }

    #[test]
    fn configured_generators_steer_their_scripted_vessels_with_the_given_controller() {
        let env = EnvConfig::default();
        let hr = configured("high-risk", Some(Controller::Vo)).unwrap();
        let s = hr.generate(&[0.5; 6], 3, &env).unwrap();
        assert!(s.vessels.iter().all(|v| v.controller == Controller::Policy));
        let hr = HighRisk::with_policy_vessels(1)
            .unwrap()
            .with_scripted_controller(Controller::Vo)
            .unwrap();
        let s = hr.generate(&[0.5; 6], 3, &env).unwrap();
        assert_eq!(
            s.vessels
                .iter()
                .filter(|v| v.controller == Controller::Vo)
                .count(),
            2
        );
        // Open water: the steering targets (a seeded quarter) become `vo`; none keeps
        // `goal-seeking`.
        let wa = configured("water-area-a", Some(Controller::Vo)).unwrap();
        let mut steering = 0;
        for seed in 0..40 {
            let s = wa.generate(&[1.0, 0.3, 0.5, 0.5, 0.5, 0.5, 0.0, 0.5, 0.5], seed, &env);
            for v in &s.unwrap().vessels {
                assert_ne!(v.controller, Controller::GoalSeeking);
                steering += usize::from(v.controller == Controller::Vo);
            }
        }
        assert!(steering > 0);
        assert!(configured("water-area-a", Some(Controller::KeepCourse)).is_err());
        assert!(configured("mixed", Some(Controller::Vo)).is_ok());
        assert_eq!(configured("long-range", None).unwrap().name(), "long-range");
    }

    #[test]
    fn by_name_knows_every_generator_and_rejects_others() {
        for name in GENERATOR_NAMES {
            assert_eq!(by_name(name).unwrap().name(), name);
        }
        let err = by_name("water-area-c").err().unwrap();
        assert!(
            matches!(
                err,
                SimError::UnknownName {
                    what: "generator",
                    ..
                }
            ),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("water-area-c") && msg.contains("high-risk"),
            "{msg}"
        );
    }

    #[test]
    fn generated_scenarios_are_always_valid() {
        let default_env = EnvConfig::default();
        let domain = domain_env();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for g in all_generators() {
            let dims = g.dims().len();
            let mut counts = [0usize; 5];
            for (k, z) in sweep(dims, 2000, &mut rng).into_iter().enumerate() {
                for seed in [k as u64, rng.random()] {
                    let s = g
                        .generate(&z, seed, &default_env)
                        .unwrap_or_else(|e| panic!("{} z={z:?} seed={seed}: {e}", g.name()));
                    s.validate(&default_env).unwrap();
                    s.validate(&domain).unwrap_or_else(|e| {
                        panic!("{} z={z:?} seed={seed} (domain): {e}", g.name())
                    });
                    let d = g.generate(&z, seed, &domain).unwrap();
                    d.validate(&domain).unwrap();
                    assert!(
                        s.vessels.len() <= g.max_vessels() && s.vessels.len() >= 2,
                        "{} vessels",
                        s.vessels.len()
                    );
                    assert!(
                        s.name.starts_with(g.name()) && s.name.ends_with(&format!("-s{seed}")),
                        "{}",
                        s.name
                    );
                    for v in &s.vessels {
                        let h = v.heading_deg;
                        assert!(
                            (0.0..360.0).contains(&h) && (h * 100.0).round() / 100.0 == h,
                            "{h}"
                        );
                    }
                    counts[s.vessels.len()] += 1;
                }
            }
            // Corners and random points reach every vessel count the generator offers.
            let offered: Vec<usize> = if matches!(g.name(), "high-risk" | "water-area-b") {
                vec![3]
            } else {
                vec![2, 3, 4]
            };
            assert!(
                offered.iter().all(|&n| counts[n] > 0),
                "{}: {counts:?}",
                g.name()
            );
        }
    }

    /// Share of 200 seeds in which the own ship (keep-course, like every target) collides or
    /// comes within 300 m of a target, and the number of groundings or area exits.
    fn water_area_a_close_share(dcpa_z: f64) -> (f64, usize) {
        let g = WaterAreaA::new();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut close, mut bad) = (0, 0);
        for seed in 0..200 {
            let mut z: Vec<f64> = (0..g.dims().len()).map(|_| rng.random()).collect();
            z[3] = dcpa_z;
            let s = g
                .generate(&z, seed, &EnvConfig::default())
                .unwrap()
                .with_policy_controller(Controller::KeepCourse);
            let n = s.vessels.len();
            let mut agents = vec![false; n];
            agents[0] = true;
            let sum = run_episode(s, &agents, g.max_vessels());
            let own = &sum.vessels[0];
            if own.outcome == Outcome::VesselCollision || own.min_separation_m < 300.0 {
                close += 1;
            }
            bad += sum
                .vessels
                .iter()
                .filter(|v| matches!(v.outcome, Outcome::ObstacleCollision | Outcome::OutOfArea))
                .count();
        }
        (f64::from(close) / 200.0, bad)
    }

    #[test]
    fn water_area_a_dcpa_dimension_controls_the_risk() {
        let (exact, bad_exact) = water_area_a_close_share(0.5);
        let (wide_port, bad_port) = water_area_a_close_share(0.0);
        let (wide_starboard, bad_starboard) = water_area_a_close_share(1.0);
        assert_eq!(
            (bad_exact, bad_port, bad_starboard),
            (0, 0, 0),
            "keep-course vessels ran aground or left the area"
        );
        assert!(exact >= 0.8, "exact collision course: only {exact} close");
        assert!(
            wide_port <= 0.5 * exact && wide_starboard <= 0.5 * exact,
            "{wide_port} {wide_starboard} vs {exact}"
        );
    }

    /// Mean over 100 seeds of the smallest separation in a high-risk episode with goal-seeking
    /// vessels, and the number of groundings.
    fn high_risk_mean_min_separation(width_z: f64) -> (f64, usize) {
        let g = HighRisk::new();
        let mut z = vec![0.5; g.dims().len()];
        z[0] = width_z;
        let (mut total, mut grounded) = (0.0, 0);
        for seed in 0..100 {
            let s = g
                .generate(&z, seed, &EnvConfig::default())
                .unwrap()
                .with_policy_controller(Controller::GoalSeeking);
            let sum = run_episode(s, &[true; 3], 3);
            total += sum
                .vessels
                .iter()
                .map(|v| v.min_separation_m)
                .fold(f64::INFINITY, f64::min);
            grounded += sum
                .vessels
                .iter()
                .filter(|v| matches!(v.outcome, Outcome::ObstacleCollision | Outcome::OutOfArea))
                .count();
        }
        (total / 100.0, grounded)
    }

    #[test]
    fn high_risk_narrow_passage_brings_vessels_closer() {
        let (narrow, g_narrow) = high_risk_mean_min_separation(0.0);
        let (wide, g_wide) = high_risk_mean_min_separation(1.0);
        assert_eq!(
            (g_narrow, g_wide),
            (0, 0),
            "goal-seeking vessels ran aground or left the area"
        );
        assert!(narrow < 0.6 * wide, "narrow {narrow} m vs wide {wide} m");
    }

    const WATER_AREA_B: &str = water_area_b::SCENARIO_TOML;

    fn water_area_b() -> Scenario {
        Scenario::from_toml_str(
            WATER_AREA_B,
            "configs/scenarios/water-area-b.toml",
            &EnvConfig::default(),
        )
        .unwrap()
    }

    #[test]
    fn water_area_b_parses_with_three_policy_vessels_and_named_targets() {
        let s = water_area_b();
        let names: Vec<_> = s
            .vessels
            .iter()
            .map(|v| (v.name.as_str(), v.goal_label()))
            .collect();
        assert_eq!(
            names,
            [
                ("R", "DR".to_string()),
                ("G", "DG".to_string()),
                ("W", "DW".to_string())
            ]
        );
        assert!(s.vessels.iter().all(|v| v.controller == Controller::Policy));
        assert!(
            s.obstacles.len() >= 2
                && s.obstacles
                    .iter()
                    .all(|o| o.name.as_deref().is_some_and(|n| n.contains("breakwater")))
        );
        s.validate(&domain_env()).unwrap();
    }

    /// Steering straight for their targets, the three vessels meet: some pair comes within
    /// 500 m (here they collide); nobody runs into a breakwater or leaves the area.
    #[test]
    fn water_area_b_goal_seeking_vessels_have_a_real_encounter() {
        let s = water_area_b().with_policy_controller(Controller::GoalSeeking);
        let sum = run_episode(s, &[true; 3], 3);
        let closest = sum
            .vessels
            .iter()
            .map(|v| v.min_separation_m)
            .fold(f64::INFINITY, f64::min);
        assert!(
            closest < 500.0
                || sum
                    .vessels
                    .iter()
                    .any(|v| v.outcome == Outcome::VesselCollision),
            "{sum:?}"
        );
        assert!(
            sum.vessels
                .iter()
                .all(|v| !matches!(v.outcome, Outcome::ObstacleCollision | Outcome::OutOfArea)),
            "{sum:?}"
        );
    }

    /// The perturbed generator keeps every straight route clear at every corner of its track
    /// dimensions (delays, lateral moves, slowest speeds): alone on the map, each vessel steering
    /// for its target arrives. With all three steering for their targets, the nominal draws
    /// still make an encounter: at least half of the episodes come within 500 m (all 40 did
    /// when written).
    #[test]
    fn perturbed_water_area_b_routes_are_clear_and_the_encounter_stays() {
        let g = WaterAreaB::new();
        let env = EnvConfig::default();
        for bits in 0..1u32 << 5 {
            let mut z = [0.0; 8];
            for (i, zi) in z.iter_mut().take(5).enumerate() {
                *zi = f64::from((bits >> i) & 1);
            }
            let s = g.generate(&z, u64::from(bits), &env).unwrap();
            for v in &s.vessels {
                let mut alone = s.with_policy_controller(Controller::GoalSeeking);
                alone.vessels.retain(|u| u.name == v.name);
                let sum = run_episode(alone, &[true], 1);
                assert_eq!(sum.vessels[0].outcome, Outcome::Goal, "z={z:?} {sum:?}");
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut close = 0;
        for seed in 0..40 {
            let z: Vec<f64> = (0..8).map(|_| rng.random()).collect();
            let s = g
                .generate(&z, seed, &env)
                .unwrap()
                .with_policy_controller(Controller::GoalSeeking);
            let sum = run_episode(s, &[true; 3], 3);
            let closest = sum
                .vessels
                .iter()
                .map(|v| v.min_separation_m)
                .fold(f64::INFINITY, f64::min);
            close += usize::from(closest < 500.0);
            assert!(
                sum.vessels
                    .iter()
                    .all(|v| !matches!(v.outcome, Outcome::ObstacleCollision | Outcome::OutOfArea)),
                "{sum:?}"
            );
        }
        assert!(close >= 20, "{close} of 40 within 500 m");
    }

    /// Each straight route is clear: alone on the map, every vessel reaches its target.
    #[test]
    fn water_area_b_routes_are_clear_of_the_breakwaters() {
        let s = water_area_b();
        for v in &s.vessels {
            let mut alone = s.with_policy_controller(Controller::GoalSeeking);
            alone.vessels.retain(|u| u.name == v.name);
            let sum = run_episode(alone, &[true], 1);
            assert_eq!(sum.vessels[0].outcome, Outcome::Goal, "{sum:?}");
        }
    }

    /// The map is solvable: with G first, R after one loop to port and W after two loops to
    /// starboard (the loops spread their passages of the meeting point by about 230 s each),
    /// then each steering for its target, all three arrive without a collision.
    #[test]
    fn water_area_b_is_solvable_by_giving_way_with_loops() {
        let s = water_area_b();
        let loops_deg: [f64; 3] = [-360.0, 0.0, 720.0]; // R, G, W; negative = to port
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 3, Arc::new(s.clone())).unwrap();
        let mut out = env.new_output();
        let mut turned = [0.0f64; 3];
        let mut looping = [true; 3];
        let mut last_heading: Vec<f64> = (0..3).map(|v| env.vessel(0, v).heading_deg).collect();
        let mut actions = [2u8; 3];
        for _ in 0..1000 {
            for v in 0..3 {
                let view = env.vessel(0, v);
                let d = (view.heading_deg - last_heading[v] + 540.0).rem_euclid(360.0) - 180.0;
                turned[v] += d;
                last_heading[v] = view.heading_deg;
                looping[v] &= turned[v].abs() < loops_deg[v].abs();
                actions[v] = if looping[v] {
                    if loops_deg[v] > 0.0 { 4 } else { 0 }
                } else {
                    let spec = &s.vessels[v];
                    let desired = (spec.goal_x_m - view.x_m)
                        .atan2(spec.goal_y_m - view.y_m)
                        .to_degrees();
                    let e = (desired - view.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
                    if e > 10.0 {
                        4
                    } else if e > 2.0 {
                        3
                    } else if e < -10.0 {
                        0
                    } else if e < -2.0 {
                        1
                    } else {
                        2
                    }
                };
            }
            env.step(&actions, &mut out, None).unwrap();
            if let Some(sum) = out.finished.first() {
                assert!(
                    sum.vessels.iter().all(|v| v.outcome == Outcome::Goal),
                    "{sum:?}"
                );
                assert!(
                    sum.vessels.iter().all(|v| v.min_separation_m > 300.0),
                    "{sum:?}"
                );
                return;
            }
        }
        panic!("episode did not end");
    }

    #[test]
    fn same_z_and_seed_give_the_same_scenario_and_other_seeds_differ() {
        let env = EnvConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for g in all_generators() {
            for _ in 0..50 {
                let z: Vec<f64> = (0..g.dims().len()).map(|_| rng.random()).collect();
                let seed: u64 = rng.random();
                let a = g.generate(&z, seed, &env).unwrap();
                assert_eq!(a, g.generate(&z, seed, &env).unwrap());
                let b = g.generate(&z, seed.wrapping_add(1), &env).unwrap();
                assert_ne!(a.vessels, b.vessels, "{} seed {seed}", g.name());
                // What `sacmrl scenario sample` writes reads back to the same scenario.
                let text = a.to_toml_string();
                assert_eq!(
                    Scenario::from_toml_str(&text, "sample.toml", &env).unwrap(),
                    a
                );
                for d in g.dims() {
                    assert!(a.description.contains(d.name), "{}", a.description);
                }
            }
        }
    }

    #[test]
    fn z_of_the_wrong_length_or_outside_the_unit_box_is_rejected() {
        let env = EnvConfig::default();
        for g in all_generators() {
            let d = g.dims().len();
            for z in [vec![0.5; d - 1], vec![0.5; d + 1], vec![]] {
                let err = g.generate(&z, 1, &env).unwrap_err();
                assert!(
                    matches!(&err, SimError::InvalidZ { generator, .. } if generator == g.name()),
                    "{err}"
                );
                assert!(err.to_string().contains(&format!("expected {d}")), "{err}");
            }
            for bad in [-0.01, 1.01, f64::NAN, f64::INFINITY] {
                let mut z = vec![0.5; d];
                z[d - 1] = bad;
                let err = g.generate(&z, 1, &env).unwrap_err();
                assert!(matches!(err, SimError::InvalidZ { .. }), "{err}");
                assert!(err.to_string().contains(g.dims()[d - 1].name), "{err}");
            }
        }
    }

    #[test]
    fn fallback_layouts_are_valid_too() {
        let env = EnvConfig::default();
        let domain = domain_env();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (a, h) = (WaterAreaA::new(), HighRisk::new());
        for (k, z) in sweep(a.dims().len(), 300, &mut rng).into_iter().enumerate() {
            let s = a.build(&z, k as u64, 0, &env, true).unwrap();
            assert_eq!((s.vessels.len(), s.obstacles.len()), (2, 0));
            s.validate(&env).unwrap();
            s.validate(&domain).unwrap();
        }
        for (k, z) in sweep(h.dims().len(), 300, &mut rng).into_iter().enumerate() {
            let s = h.build(&z, k as u64, 0, &env, true).unwrap();
            s.validate(&env).unwrap();
            s.validate(&domain).unwrap();
        }
    }

    /// The planned encounter is the one the main target really has: from the start positions
    /// and velocities, DCPA/TCPA of own ship and main target equal the z values up to the
    /// documented jitter (TCPA ±5%, DCPA ±25 m) and rounding, and the target is on the side
    /// the sign of the DCPA says. Crossing angles of at least 36° and TCPA ≥ 354 s keep the
    /// start separation above the repair threshold.
    #[test]
    fn water_area_a_main_target_has_the_planned_cpa() {
        use crate::risk::{Kinematics, cpa};
        let g = WaterAreaA::new();
        let env = EnvConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let kin = |v: &crate::scenario::VesselSpec| Kinematics {
            x_m: v.x_m,
            y_m: v.y_m,
            heading_deg: v.heading_deg,
            speed_mps: v.speed_mps.unwrap(),
        };
        for seed in 0..300 {
            let mut z: Vec<f64> = (0..g.dims().len()).map(|_| rng.random()).collect();
            z[0] = 0.0;
            z[1] = if rng.random_bool(0.5) {
                rng.random_range(0.1..0.4)
            } else {
                rng.random_range(0.6..0.9)
            };
            z[2] = rng.random_range(0.3..1.0);
            let s = g.generate(&z, seed, &env).unwrap();
            let (own, target) = (kin(&s.vessels[0]), kin(&s.vessels[1]));
            let c = cpa(&own, &target);
            let tcpa_z = g.dims()[2].value(z[2]);
            let dcpa_z = g.dims()[3].value(z[3]);
            assert!(
                c.tcpa_s > 0.95 * tcpa_z - 2.0 && c.tcpa_s < (1.05 * tcpa_z).min(900.0) + 2.0,
                "tcpa {} vs {tcpa_z}",
                c.tcpa_s
            );
            assert!(
                (c.dcpa_m - dcpa_z.abs()).abs() < 27.0,
                "dcpa {} vs {dcpa_z}",
                c.dcpa_m
            );
            if dcpa_z.abs() > 30.0 {
                let (vo, vt) = (own.velocity_mps(), target.velocity_mps());
                let rx = target.x_m - own.x_m + (vt.0 - vo.0) * c.tcpa_s;
                let ry = target.y_m - own.y_m + (vt.1 - vo.1) * c.tcpa_s;
                let (sin_psi, cos_psi) = own.heading_deg.to_radians().sin_cos();
                let starboard = rx * cos_psi - ry * sin_psi;
                assert_eq!(
                    starboard > 0.0,
                    dcpa_z > 0.0,
                    "seed {seed}: starboard offset {starboard} for dcpa {dcpa_z}"
                );
            }
        }
    }

    fn high_risk_collision_share(z_of: impl Fn(&mut ChaCha8Rng) -> Vec<f64>) -> f64 {
        let g = HighRisk::new();
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut collided = 0;
        for seed in 0..100 {
            let z = z_of(&mut rng);
            let s = g
                .generate(&z, seed, &EnvConfig::default())
                .unwrap()
                .with_policy_controller(Controller::GoalSeeking);
            let sum = run_episode(s, &[true; 3], 3);
            if sum
                .vessels
                .iter()
                .any(|v| v.outcome == Outcome::VesselCollision)
            {
                collided += 1;
            }
        }
        f64::from(collided) / 100.0
    }

    /// Everyone on the centreline at the same planned moment collides (the vessel from the far
    /// end meets the others head-on); lanes to starboard and spread arrivals avoid most of it.
    #[test]
    fn high_risk_lanes_and_timing_control_the_collisions() {
        let centred = high_risk_collision_share(|rng| {
            vec![
                rng.random(),
                rng.random(),
                0.0,
                rng.random(),
                rng.random(),
                0.0,
            ]
        });
        let laned = high_risk_collision_share(|rng| {
            vec![
                rng.random(),
                rng.random(),
                1.0,
                rng.random(),
                rng.random(),
                1.0,
            ]
        });
        assert!(centred >= 0.95, "centred {centred}");
        assert!(laned <= 0.5 * centred, "laned {laned} vs centred {centred}");
    }

    #[test]
    fn high_risk_policy_vessel_count_is_a_setting() {
        let env = EnvConfig::default();
        for n in 0..=3 {
            let g = HighRisk::with_policy_vessels(n).unwrap();
            for seed in 0..20 {
                let s = g.generate(&[0.5; 6], seed, &env).unwrap();
                assert_eq!(
                    s.vessels
                        .iter()
                        .filter(|v| v.controller == Controller::Policy)
                        .count(),
                    n
                );
                assert!(
                    s.vessels.iter().all(|v| matches!(
                        v.controller,
                        Controller::Policy | Controller::GoalSeeking
                    ))
                );
            }
        }
        assert_eq!(HighRisk::new().policy_vessels(), 3);
        assert!(HighRisk::with_policy_vessels(4).is_err());
    }

    /// The scripted controller of the non-policy vessels is a setting of both generators; it
    /// changes nothing else (the same z and seed give the same layout).
    #[test]
    fn scripted_controllers_are_a_setting() {
        let env = EnvConfig::default();
        let strip = |s: &Scenario| {
            let mut s = s.clone();
            for v in &mut s.vessels {
                v.controller = Controller::Policy;
            }
            s
        };
        let hr = HighRisk::with_policy_vessels(1)
            .unwrap()
            .with_scripted_controller(Controller::Vo)
            .unwrap();
        assert_eq!(hr.scripted_controller(), Controller::Vo);
        let wa = WaterAreaA::with_steering_controller(Controller::Vo).unwrap();
        assert_eq!(wa.steering_controller(), Controller::Vo);
        let mut vo_targets = 0;
        for seed in 0..40 {
            let z = [0.5; 6];
            let (a, b) = (
                hr.generate(&z, seed, &env).unwrap(),
                HighRisk::with_policy_vessels(1)
                    .unwrap()
                    .generate(&z, seed, &env)
                    .unwrap(),
            );
            assert_eq!(strip(&a), strip(&b));
            let kinds: Vec<Controller> = a.vessels.iter().map(|v| v.controller).collect();
            assert_eq!(kinds.iter().filter(|&&c| c == Controller::Vo).count(), 2);
            let z = [0.9, 0.3, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5];
            let (a, b) = (
                wa.generate(&z, seed, &env).unwrap(),
                WaterAreaA::new().generate(&z, seed, &env).unwrap(),
            );
            assert_eq!(strip(&a), strip(&b));
            for (va, vb) in a.vessels.iter().zip(&b.vessels) {
                let expected = match vb.controller {
                    Controller::GoalSeeking => Controller::Vo,
                    other => other,
                };
                assert_eq!(va.controller, expected);
            }
            vo_targets += a
                .vessels
                .iter()
                .filter(|v| v.controller == Controller::Vo)
                .count();
        }
        assert!(vo_targets > 0);
        assert!(
            HighRisk::new()
                .with_scripted_controller(Controller::Policy)
                .is_err()
        );
        assert!(WaterAreaA::with_steering_controller(Controller::KeepCourse).is_err());
    }

    /// Other env configs (short episodes, a large safety circle, a full-size domain, a wide
    /// obstacle clearance) still give valid scenarios.
    #[test]
    fn generated_scenarios_are_valid_under_other_env_configs() {
        let short = EnvConfig {
            max_steps: 60,
            ..EnvConfig::default()
        };
        let mut big_circle = EnvConfig::default();
        big_circle.collision.safety_distance_m = 500.0;
        let mut full_domain = domain_env();
        full_domain.collision.domain_scale = 1.0;
        let mut wide_clearance = EnvConfig::default();
        wide_clearance.collision.obstacle_clearance_m = Some(250.0);
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for g in all_generators() {
            for env in [&short, &big_circle, &full_domain, &wide_clearance] {
                for (k, z) in sweep(g.dims().len(), 300, &mut rng).into_iter().enumerate() {
                    let s = g
                        .generate(&z, k as u64, env)
                        .unwrap_or_else(|e| panic!("{} z={z:?}: {e}", g.name()));
                    s.validate(env).unwrap();
                    assert!(!s.description.contains("fallback"), "{}", s.description);
                }
            }
        }
    }
}
