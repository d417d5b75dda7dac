//! Fixed scenarios used by benchmarks and tests.

use crate::scenario::{Controller, Obstacle, Scenario, VesselSpec, WaterArea};

/// `n` policy vessels evenly spaced on a circle of `radius_m`, each heading for the opposite
/// point, so that every pair meets near the centre; three small islands off the centre. The
/// standard load of `sacmrl bench sim`.
pub fn ring_crossing(n: usize, radius_m: f64) -> Scenario {
    let vessels = (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let (s, c) = a.sin_cos();
            VesselSpec {
                name: format!("V{k}"),
                vessel_type: "coastal".into(),
                controller: Controller::Policy,
                x_m: radius_m * s,
                y_m: radius_m * c,
                heading_deg: crate::units::wrap_360_deg(a.to_degrees() + 180.0),
                speed_mps: None,
                goal_x_m: -radius_m * s,
                goal_y_m: -radius_m * c,
                goal_name: None,
                goal_radius_m: 150.0,
            }
        })
        .collect();
    let r = radius_m * 1.3;
    Scenario {
        name: format!("ring-{n}"),
        description: "benchmark: vessels on a ring crossing at the centre".into(),
        max_duration_s: None,
        area: WaterArea {
            x_min_m: -r,
            x_max_m: r,
            y_min_m: -r,
            y_max_m: r,
        },
        obstacles: vec![
            Obstacle {
                name: None,
                x_m: 0.45 * radius_m,
                y_m: 0.1 * radius_m,
                radius_m: 0.06 * radius_m,
            },
            Obstacle {
                name: None,
                x_m: -0.35 * radius_m,
                y_m: 0.4 * radius_m,
                radius_m: 0.05 * radius_m,
            },
            Obstacle {
                name: None,
                x_m: -0.1 * radius_m,
                y_m: -0.5 * radius_m,
                radius_m: 0.07 * radius_m,
            },
        ],
        vessels,
    }
}

/// Uniform draws in [0, 1) from a seeded ChaCha8 stream: the random inputs of the tests that
/// compare the batched step code with the scalar formulas.
#[cfg(test)]
pub(crate) fn uniform_draws(seed: u64) -> impl FnMut() -> f64 {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    move || rng.random::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EnvConfig;

    #[test]
    fn ring_is_valid_for_common_sizes() {
        for n in [1, 2, 3, 4, 8, 16] {
            ring_crossing(n, 3000.0)
                .validate(&EnvConfig::default())
                .unwrap();
        }
    }
}
