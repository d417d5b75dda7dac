//! Water Area B with its encounter perturbed (`water-area-b`): the fixed test map of the paper
//! (`configs/scenarios/water-area-b.toml`, embedded as [`SCENARIO_TOML`]) with the timing, the
//! tracks and the speeds of its three vessels moved by z, so that fine-tuning in Water Area B
//! (the paper's meta-testing) trains on a family of encounters around the map instead of one
//! deterministic episode.
//!
//! The map: a harbour with two breakwaters on the south shore; `R` leaves it northbound, `G`
//! crosses in front of it eastbound, `W` comes in from the north-east bound west-south-west.
//! The three straight tracks meet 1.6 km off the entrance at the same moment (see the file's
//! header for the sketch). What z moves:
//! - `*_delay_s`: each vessel starts further back along its own track (positive) or further
//!   ahead (negative), by the delay × its service speed, so it reaches the meeting point that
//!   much later or earlier: who meets whom, and in which order, changes.
//! - `g_lateral_m`, `w_lateral_m`: G's and W's tracks (start and target together) moved to
//!   their starboard side (positive) or port side. R's track stays: it leaves through the
//!   entrance, which is 600 m wide. The ranges keep every straight track clear of the
//!   breakwaters.
//! - `*_speed_factor`: each vessel's speed as a multiple of its service speed.
//!
//! The seed turns each start heading by up to ±3° off its target's bearing. At z = 0.5 in every
//! dimension the map is the shipped one but for that jitter. All three vessels are `policy`
//! vessels, as in the paper's test: the generator has no scripted vessels.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ScenarioGenerator, Vec2, ZDim, check_z, describe_z, round_scenario};
use crate::config::EnvConfig;
use crate::error::{Result, SimError};
use crate::scenario::{Controller, Scenario};

/// The shipped map, `configs/scenarios/water-area-b.toml`.
pub const SCENARIO_TOML: &str = include_str!("../../../../configs/scenarios/water-area-b.toml");

const R_DELAY: usize = 0;
const G_DELAY: usize = 1;
const W_DELAY: usize = 2;
const G_LATERAL: usize = 3;
const W_LATERAL: usize = 4;
const R_SPEED: usize = 5;
const G_SPEED: usize = 6;
const W_SPEED: usize = 7;

const DIMS: [ZDim; 8] = [
    ZDim {
        name: "r_delay_s",
        description: "R (leaving the harbour) starts this × its service speed further back \
                      along its track (negative: further ahead)",
        low: -90.0,
        high: 90.0,
        unit: "s",
    },
    ZDim {
        name: "g_delay_s",
        description: "G (crossing in front of the harbour) starts this × its service speed \
                      further back along its track",
        low: -120.0,
        high: 120.0,
        unit: "s",
    },
    ZDim {
        name: "w_delay_s",
        description: "W (coming in from the north-east) starts this × its service speed \
                      further back along its track",
        low: -120.0,
        high: 120.0,
        unit: "s",
    },
    ZDim {
        name: "g_lateral_m",
        description: "G's track, start and target, moved this far to its starboard side \
                      (negative: port)",
        low: -400.0,
        high: 400.0,
        unit: "m",
    },
    ZDim {
        name: "w_lateral_m",
        description: "W's track, start and target, moved this far to its starboard side \
                      (negative: port, toward the west breakwater)",
        low: -250.0,
        high: 250.0,
        unit: "m",
    },
    ZDim {
        name: "r_speed_factor",
        description: "R's speed as a multiple of its service speed",
        low: 0.85,
        high: 1.15,
        unit: "×",
    },
    ZDim {
        name: "g_speed_factor",
        description: "G's speed as a multiple of its service speed",
        low: 0.85,
        high: 1.15,
        unit: "×",
    },
    ZDim {
        name: "w_speed_factor",
        description: "W's speed as a multiple of its service speed",
        low: 0.85,
        high: 1.15,
        unit: "×",
    },
];

/// Largest seeded turn of a start heading off its target's bearing.
const HEADING_JITTER_DEG: f64 = 3.0;

/// The perturbed Water Area B generator (`water-area-b`).
#[derive(Debug, Clone)]
pub struct WaterAreaB {
    base: Scenario,
}

impl Default for WaterAreaB {
    fn default() -> Self {
        Self::new()
    }
}

impl WaterAreaB {
    pub fn new() -> Self {
        let base: Scenario =
            toml::from_str(SCENARIO_TOML).expect("the embedded Water Area B map parses");
        debug_assert_eq!(
            base.vessels
                .iter()
                .map(|v| v.name.as_str())
                .collect::<Vec<_>>(),
            ["R", "G", "W"]
        );
        Self { base }
    }

    /// The shipped map, unperturbed.
    pub fn base(&self) -> &Scenario {
        &self.base
    }
}

impl ScenarioGenerator for WaterAreaB {
    fn name(&self) -> &'static str {
        "water-area-b"
    }

    fn dims(&self) -> &[ZDim] {
        &DIMS
    }

    fn max_vessels(&self) -> usize {
        3
    }

    fn generate(&self, z: &[f64], seed: u64, env: &EnvConfig) -> Result<Scenario> {
        check_z(self, z)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = self.base.clone();
        let per_vessel = [
            (R_DELAY, None, R_SPEED),
            (G_DELAY, Some(G_LATERAL), G_SPEED),
            (W_DELAY, Some(W_LATERAL), W_SPEED),
        ];
        for (v, (delay, lateral, speed)) in s.vessels.iter_mut().zip(per_vessel) {
            let vessel_type = env.vessel_type_of(&v.name, &v.vessel_type)?;
            let start = Vec2::new(v.x_m, v.y_m);
            let goal = Vec2::new(v.goal_x_m, v.goal_y_m);
            let track = goal.sub(start);
            let along = track.scale(1.0 / track.norm());
            let shift_back_m = DIMS[delay].value(z[delay]) * vessel_type.service_speed_mps;
            let side_m = lateral.map_or(0.0, |i| DIMS[i].value(z[i]));
            let offset = along.starboard().scale(side_m);
            let start = start.sub(along.scale(shift_back_m)).add(offset);
            let goal = goal.add(offset);
            v.x_m = start.x;
            v.y_m = start.y;
            v.goal_x_m = goal.x;
            v.goal_y_m = goal.y;
            let bearing_deg = along.x.atan2(along.y).to_degrees();
            let jitter_deg = HEADING_JITTER_DEG * (2.0 * rng.random::<f64>() - 1.0);
            v.heading_deg = bearing_deg + jitter_deg;
            v.speed_mps = Some(DIMS[speed].value(z[speed]) * vessel_type.service_speed_mps);
        }
        s.name = format!("water-area-b-s{seed}");
        s.description = format!(
            "Water Area B perturbed: {} (seed {seed})",
            describe_z(&DIMS, z)
        );
        round_scenario(&mut s);
        s.validate(env)?;
        Ok(s)
    }
}

/// `water-area-b` with a scripted controller: an error, since its vessels are all `policy`.
pub(super) fn refuse_scripted(controller: Controller) -> SimError {
    SimError::InvalidConfig {
        field: "water-area-b scripted controller".into(),
        value: controller.name().into(),
        message: "Water Area B has no scripted vessels: all three are policy vessels".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_middle_of_z_is_the_shipped_map_but_for_the_heading_jitter() {
        let g = WaterAreaB::new();
        let env = EnvConfig::default();
        let base = Scenario::from_toml_str(SCENARIO_TOML, "water-area-b.toml", &env).unwrap();
        for seed in 0..20 {
            let s = g.generate(&[0.5; 8], seed, &env).unwrap();
            assert_eq!(s.obstacles, base.obstacles);
            assert_eq!(s.area, base.area);
            for (v, b) in s.vessels.iter().zip(&base.vessels) {
                assert_eq!(v.name, b.name);
                assert_eq!(v.controller, Controller::Policy);
                assert!((v.x_m - b.x_m).abs() < 0.11 && (v.y_m - b.y_m).abs() < 0.11);
                assert!((v.goal_x_m - b.goal_x_m).abs() < 0.11);
                assert!((v.goal_y_m - b.goal_y_m).abs() < 0.11);
                let dh = (v.heading_deg - b.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
                assert!(dh.abs() <= HEADING_JITTER_DEG + 0.5, "{} {dh}", v.name);
                assert_eq!(v.speed_mps, Some(6.17));
            }
        }
    }

    #[test]
    fn z_moves_starts_tracks_and_speeds_as_its_dimensions_say() {
        let g = WaterAreaB::new();
        let env = EnvConfig::default();
        let mid = g.generate(&[0.5; 8], 3, &env).unwrap();
        let mut z = [0.5; 8];
        z[G_DELAY] = 1.0; // G 120 s further back
        z[W_LATERAL] = 0.0; // W 250 m to port
        z[R_SPEED] = 1.0;
        let s = g.generate(&z, 3, &env).unwrap();
        let dist = |a: &crate::scenario::VesselSpec, b: &crate::scenario::VesselSpec| {
            (a.x_m - b.x_m).hypot(a.y_m - b.y_m)
        };
        assert!((dist(&s.vessels[1], &mid.vessels[1]) - 120.0 * 6.17).abs() < 1.0);
        let g_route =
            |v: &crate::scenario::VesselSpec| (v.goal_x_m - v.x_m).hypot(v.goal_y_m - v.y_m);
        assert!((g_route(&s.vessels[1]) - g_route(&mid.vessels[1]) - 740.4).abs() < 1.0);
        // W's start and target both moved 250 m, perpendicular to its track.
        assert!((dist(&s.vessels[2], &mid.vessels[2]) - 250.0).abs() < 1.0);
        assert!((g_route(&s.vessels[2]) - g_route(&mid.vessels[2])).abs() < 1.0);
        assert_eq!(s.vessels[0].speed_mps, Some(7.1));
        assert_eq!(
            (s.vessels[0].x_m, s.vessels[0].y_m),
            (mid.vessels[0].x_m, mid.vessels[0].y_m)
        );
    }
}
