//! Vessel types and their manoeuvring model: first-order Nomoto yaw dynamics with a Norrbin
//! cubic term, a rate-limited rudder, a yaw-rate bound and constant speed.
//!
//! Model (per vessel, SI units, r in rad/s, δ in rad):
//!
//! ```text
//! T·ṙ + r + n3·r³ = K·δ          (Nomoto, Norrbin term n3 in s²)
//! |δ̇| ≤ rudder rate,  |δ| ≤ δ_max,  |r| ≤ r_max
//! ẋ = U·sin ψ,  ẏ = U·cos ψ,  ψ̇ = r   (x east, y north, ψ compass heading)
//! ```
//!
//! Integration: classical RK4 on (x, y, ψ, r) over each sub-step, with the rudder following its
//! command along the exact rate-limited ramp inside the sub-step. The sines and cosines RK4 needs
//! at the intermediate headings are obtained by rotating the carried (sin ψ, cos ψ) by the small
//! heading increments (Taylor series, exact to 1e-13), which keeps a step free of library trig
//! calls; see `units::sin_cos_small`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::error::{Result, SimError};
use crate::units::{deg_to_rad, sin_cos_small};

/// Manoeuvring parameters of one vessel type, as written in config files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VesselType {
    /// Length over all, used for ship domains, obstacle clearance and drawing.
    pub length_m: f64,
    /// Beam, used by the four-quadrant ship domain.
    pub beam_m: f64,
    /// Speed used when a scenario does not give one.
    pub service_speed_mps: f64,
    /// Nomoto gain K (1/s): steady yaw rate per radian of rudder.
    pub nomoto_gain_per_s: f64,
    /// Nomoto time constant T (s).
    pub nomoto_time_constant_s: f64,
    /// Norrbin cubic coefficient n3 (s²); 0 gives the linear Nomoto model.
    #[serde(default)]
    pub norrbin_n3_s2: f64,
    /// Largest rudder angle; commands beyond it are clamped.
    pub max_rudder_deg: f64,
    /// Rudder rate limit (steering gear).
    pub rudder_rate_deg_per_s: f64,
    /// Yaw-rate bound; keeps hard-over turns physical.
    pub max_yaw_rate_deg_per_s: f64,
}

impl VesselType {
    /// Checks ranges; `name` is used in messages.
    pub fn validate(&self, name: &str) -> Result<()> {
        let positive = [
            ("length_m", self.length_m),
            ("beam_m", self.beam_m),
            ("service_speed_mps", self.service_speed_mps),
            ("nomoto_gain_per_s", self.nomoto_gain_per_s),
            ("nomoto_time_constant_s", self.nomoto_time_constant_s),
            ("max_rudder_deg", self.max_rudder_deg),
            ("rudder_rate_deg_per_s", self.rudder_rate_deg_per_s),
            ("max_yaw_rate_deg_per_s", self.max_yaw_rate_deg_per_s),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::InvalidConfig {
                    field: format!("vessel_types.{name}.{field}"),
                    value: value.to_string(),
                    message: "must be a positive finite number (course-unstable hulls with \
                              negative K and T are not supported by the first-order model)"
                        .into(),
                });
            }
        }
        if !(self.norrbin_n3_s2.is_finite() && self.norrbin_n3_s2 >= 0.0) {
            return Err(SimError::InvalidConfig {
                field: format!("vessel_types.{name}.norrbin_n3_s2"),
                value: self.norrbin_n3_s2.to_string(),
                message: "must be finite and ≥ 0".into(),
            });
        }
        Ok(())
    }

    /// The steady yaw rate (rad/s) for a constant rudder angle: the root of r + n3·r³ = K·δ,
    /// then bounded by the yaw-rate limit.
    pub fn steady_yaw_rate_rad_per_s(&self, rudder_rad: f64) -> f64 {
        let rhs = self.nomoto_gain_per_s * rudder_rad;
        let n3 = self.norrbin_n3_s2;
        let r = if n3 == 0.0 {
            rhs
        } else {
            // Newton on g(r) = r + n3 r³ − rhs, monotone and convex on each side of 0.
            let mut r = rhs;
            for _ in 0..60 {
                let g = r + n3 * r * r * r - rhs;
                let dg = 1.0 + 3.0 * n3 * r * r;
                let next = r - g / dg;
                if (next - r).abs() < 1e-16 {
                    r = next;
                    break;
                }
                r = next;
            }
            r
        };
        let r_max = deg_to_rad(self.max_yaw_rate_deg_per_s);
        r.clamp(-r_max, r_max)
    }
}

/// The vessel types shipped with sacmrl (see `../shared/reference/ship-models.md`).
///
/// - `coastal` (default): a ~106 m coaster (K 0.05 1/s, T 50 s at 6.17 m/s), turns ≈1.75°/s at
///   35° rudder: agile enough for encounters in a few kilometres.
/// - `mariner`: Mariner-class cargo ship (L 160.93 m, U 7.72 m/s, K 0.185, T 107.3 s). Linear
///   Nomoto would turn 6.5°/s at 35°; the Norrbin term n3 = 18 000 s² brings that to ≈1°/s,
///   the order of real full-rudder turns.
/// - `container`: Son & Nomoto container ship (L 175 m, U 7 m/s, K 0.109, T 99 s, 10° max
///   rudder as in the MSS model: larger commands are clamped).
/// - `frigate`: 100 m frigate at 9 m/s (K 0.18, T 27 s, 30° rudder, 10°/s steering gear).
pub fn builtin_vessel_types() -> BTreeMap<String, VesselType> {
    let mut types = BTreeMap::new();
    types.insert(
        "coastal".to_string(),
        VesselType {
            length_m: 106.0,
            beam_m: 16.0,
            service_speed_mps: 6.17,
            nomoto_gain_per_s: 0.05,
            nomoto_time_constant_s: 50.0,
            norrbin_n3_s2: 0.0,
            max_rudder_deg: 35.0,
            rudder_rate_deg_per_s: 5.0,
            max_yaw_rate_deg_per_s: 2.0,
        },
    );
    types.insert(
        "mariner".to_string(),
        VesselType {
            length_m: 160.93,
            beam_m: 23.17,
            service_speed_mps: 7.72,
            nomoto_gain_per_s: 0.185,
            nomoto_time_constant_s: 107.3,
            norrbin_n3_s2: 18_000.0,
            max_rudder_deg: 40.0,
            rudder_rate_deg_per_s: 5.0,
            max_yaw_rate_deg_per_s: 1.5,
        },
    );
    types.insert(
        "container".to_string(),
        VesselType {
            length_m: 175.0,
            beam_m: 25.4,
            service_speed_mps: 7.0,
            nomoto_gain_per_s: 0.109,
            nomoto_time_constant_s: 99.0,
            norrbin_n3_s2: 0.0,
            max_rudder_deg: 10.0,
            rudder_rate_deg_per_s: 5.0,
            max_yaw_rate_deg_per_s: 1.5,
        },
    );
    types.insert(
        "frigate".to_string(),
        VesselType {
            length_m: 100.0,
            beam_m: 12.0,
            service_speed_mps: 9.0,
            nomoto_gain_per_s: 0.18,
            nomoto_time_constant_s: 27.0,
            norrbin_n3_s2: 0.6,
            max_rudder_deg: 30.0,
            rudder_rate_deg_per_s: 10.0,
            max_yaw_rate_deg_per_s: 3.0,
        },
    );
    types
}

/// The numbers one integration step needs, precomputed from a [`VesselType`] (radians, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    pub gain_per_s: f64,
    pub inv_time_constant_per_s: f64,
    pub n3_s2: f64,
    pub max_rudder_rad: f64,
    pub rudder_rate_rad_per_s: f64,
    pub max_yaw_rate_rad_per_s: f64,
}

impl Dynamics {
    pub fn from_type(t: &VesselType) -> Self {
        Self {
            gain_per_s: t.nomoto_gain_per_s,
            inv_time_constant_per_s: 1.0 / t.nomoto_time_constant_s,
            n3_s2: t.norrbin_n3_s2,
            max_rudder_rad: deg_to_rad(t.max_rudder_deg),
            rudder_rate_rad_per_s: deg_to_rad(t.rudder_rate_deg_per_s),
            max_yaw_rate_rad_per_s: deg_to_rad(t.max_yaw_rate_deg_per_s),
        }
    }

    #[inline]
    fn yaw_acceleration(&self, r: f64, rudder: f64) -> f64 {
        (self.gain_per_s * rudder - r - self.n3_s2 * r * r * r) * self.inv_time_constant_per_s
    }
}

/// The kinematic state of one vessel; `sin_psi`/`cos_psi` are kept equal to the sine and cosine
/// of `heading_rad` (renormalised every step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VesselState {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub sin_psi: f64,
    pub cos_psi: f64,
    pub yaw_rate_rad_per_s: f64,
    pub rudder_rad: f64,
}

impl VesselState {
    pub fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        let (sin_psi, cos_psi) = heading_rad.sin_cos();
        Self {
            x_m,
            y_m,
            heading_rad,
            sin_psi,
            cos_psi,
            yaw_rate_rad_per_s: 0.0,
            rudder_rad: 0.0,
        }
    }
}

/// Advances one vessel by `dt_s` in `substeps` RK4 sub-steps at constant `speed_mps`, with the
/// rudder moving toward `rudder_command_rad` (clamped to the type's limit) at the rudder rate.
/// A sub-step in which the rudder reaches its command is split at that instant, so RK4 never
/// integrates across the kink of the ramp and stays fourth order.
#[inline]
pub fn integrate(
    d: &Dynamics,
    s: &mut VesselState,
    rudder_command_rad: f64,
    speed_mps: f64,
    dt_s: f64,
    substeps: u32,
) {
    let command = rudder_command_rad.clamp(-d.max_rudder_rad, d.max_rudder_rad);
    let h = dt_s / f64::from(substeps);
    for _ in 0..substeps {
        let diff = command - s.rudder_rad;
        if diff == 0.0 {
            rk4_phase(d, s, speed_mps, h, 0.0);
            continue;
        }
        let slope = d.rudder_rate_rad_per_s.copysign(diff);
        let t_reach = diff.abs() / d.rudder_rate_rad_per_s;
        if t_reach >= h {
            rk4_phase(d, s, speed_mps, h, slope);
        } else {
            rk4_phase(d, s, speed_mps, t_reach, slope);
            s.rudder_rad = command;
            rk4_phase(d, s, speed_mps, h - t_reach, 0.0);
        }
    }
}

/// One classical RK4 step of length `h` with the rudder moving linearly at `slope` (rad/s)
/// from its current angle.
#[inline(always)]
fn rk4_phase(d: &Dynamics, s: &mut VesselState, speed_mps: f64, h: f64, slope: f64) {
    let d0 = s.rudder_rad;
    let d_half = d0 + slope * 0.5 * h;
    let d_full = d0 + slope * h;
    let r0 = s.yaw_rate_rad_per_s;

    // RK4 stages; ψ̇ = r, ṙ = f(r, δ(τ)).
    let k1r = d.yaw_acceleration(r0, d0);
    let k1p = r0;
    let r_a = r0 + 0.5 * h * k1r;
    let k2r = d.yaw_acceleration(r_a, d_half);
    let k2p = r_a;
    let r_b = r0 + 0.5 * h * k2r;
    let k3r = d.yaw_acceleration(r_b, d_half);
    let k3p = r_b;
    let r_c = r0 + h * k3r;
    let k4r = d.yaw_acceleration(r_c, d_full);
    let k4p = r_c;

    // Heading at the stages relative to ψ0: 0, h/2·k1p, h/2·k2p, h·k3p.
    let (s0, c0) = (s.sin_psi, s.cos_psi);
    let (sa, ca) = sin_cos_small(0.5 * h * k1p);
    let (sb, cb) = sin_cos_small(0.5 * h * k2p);
    let (sc, cc) = sin_cos_small(h * k3p);
    // sin(ψ0 + a) = s0 ca + c0 sa;  cos(ψ0 + a) = c0 ca − s0 sa.
    let sin_sum = s0 + 2.0 * (s0 * ca + c0 * sa) + 2.0 * (s0 * cb + c0 * sb) + (s0 * cc + c0 * sc);
    let cos_sum = c0 + 2.0 * (c0 * ca - s0 * sa) + 2.0 * (c0 * cb - s0 * sb) + (c0 * cc - s0 * sc);
    let h6 = h * (1.0 / 6.0);
    s.x_m += speed_mps * h6 * sin_sum;
    s.y_m += speed_mps * h6 * cos_sum;

    let dpsi = h6 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
    let (sd, cd) = sin_cos_small(dpsi);
    let mut sin1 = s0 * cd + c0 * sd;
    let mut cos1 = c0 * cd - s0 * sd;
    // One Newton step toward unit length keeps (sin, cos) on the circle without a sqrt.
    let k = 1.5 - 0.5 * (sin1 * sin1 + cos1 * cos1);
    sin1 *= k;
    cos1 *= k;
    s.sin_psi = sin1;
    s.cos_psi = cos1;
    s.heading_rad = crate::units::wrap_pi(s.heading_rad + dpsi);

    let r1 = r0 + h6 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r);
    s.yaw_rate_rad_per_s = r1.clamp(-d.max_yaw_rate_rad_per_s, d.max_yaw_rate_rad_per_s);
    s.rudder_rad = d_full;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::rad_to_deg;

    fn linear_type() -> VesselType {
        VesselType {
            length_m: 100.0,
            beam_m: 15.0,
            service_speed_mps: 6.0,
            nomoto_gain_per_s: 0.05,
            nomoto_time_constant_s: 50.0,
            norrbin_n3_s2: 0.0,
            max_rudder_deg: 35.0,
            rudder_rate_deg_per_s: 5.0,
            max_yaw_rate_deg_per_s: 10.0,
        }
    }

    fn run(t: &VesselType, rudder_deg: f64, seconds: f64, dt: f64) -> VesselState {
        let d = Dynamics::from_type(t);
        let mut s = VesselState::new(0.0, 0.0, 0.0);
        let steps = (seconds / dt).round() as usize;
        for _ in 0..steps {
            integrate(
                &d,
                &mut s,
                deg_to_rad(rudder_deg),
                t.service_speed_mps,
                dt,
                1,
            );
        }
        s
    }

    /// Linear Nomoto: r_ss = K·δ. K = 0.05, δ = 15° = 0.261799 rad → r = 0.0130900 rad/s
    /// = 0.75°/s; turning radius U / r = 6 / 0.01309 = 458.37 m.
    #[test]
    fn steady_turn_rate_and_radius_match_hand_values() {
        let t = linear_type();
        let s = run(&t, 15.0, 1500.0, 1.0); // 30 time constants: transient is e^-30
        let r = s.yaw_rate_rad_per_s;
        assert!(
            (rad_to_deg(r) - 0.75).abs() < 1e-9,
            "steady yaw rate {} deg/s",
            rad_to_deg(r)
        );
        let radius = t.service_speed_mps / r;
        assert!((radius - 458.366).abs() < 0.01, "radius {radius}");
        assert!((t.steady_yaw_rate_rad_per_s(deg_to_rad(15.0)) - r).abs() < 1e-12);
    }

    /// Once the turn is steady the vessel moves on a circle of radius U/r: sample the position
    /// over one more revolution and check its distance from the circle's centre.
    #[test]
    fn steady_turn_follows_a_circle_of_radius_u_over_r() {
        let t = linear_type();
        let d = Dynamics::from_type(&t);
        let mut s = run(&t, 15.0, 1500.0, 1.0);
        let radius = t.service_speed_mps / s.yaw_rate_rad_per_s;
        // Centre lies to starboard, perpendicular to the heading.
        let cx = s.x_m + radius * s.cos_psi;
        let cy = s.y_m - radius * s.sin_psi;
        for _ in 0..500 {
            integrate(&d, &mut s, deg_to_rad(15.0), t.service_speed_mps, 1.0, 1);
            let dist = ((s.x_m - cx).powi(2) + (s.y_m - cy).powi(2)).sqrt();
            assert!(
                (dist - radius).abs() < 1e-6,
                "off the circle by {}",
                dist - radius
            );
        }
    }

    /// Norrbin: r + n3 r³ = Kδ. With K = 0.05, n3 = 2000 s², δ = 35°: Kδ = 0.0305433; the root is
    /// r ≈ 0.0204745 rad/s (check: 0.0204745 + 2000·0.0204745³ = 0.0204745 + 0.0171656 ≈ 0.03764? no)
    /// — so instead of a hand root we check the defining equation at the simulated steady state.
    #[test]
    fn norrbin_term_reduces_the_steady_turn_rate() {
        let mut t = linear_type();
        t.norrbin_n3_s2 = 2000.0;
        let s = run(&t, 35.0, 2000.0, 1.0);
        let r = s.yaw_rate_rad_per_s;
        let residual = r + 2000.0 * r * r * r - 0.05 * deg_to_rad(35.0);
        assert!(residual.abs() < 1e-9, "residual {residual}");
        assert!(r < 0.05 * deg_to_rad(35.0));
        assert!((t.steady_yaw_rate_rad_per_s(deg_to_rad(35.0)) - r).abs() < 1e-10);
    }

    #[test]
    fn yaw_rate_bound_and_rudder_rate_limit_hold() {
        let mut t = linear_type();
        t.max_yaw_rate_deg_per_s = 1.0;
        let d = Dynamics::from_type(&t);
        let mut s = VesselState::new(0.0, 0.0, 0.0);
        integrate(&d, &mut s, deg_to_rad(35.0), 6.0, 1.0, 1);
        assert!(
            (rad_to_deg(s.rudder_rad) - 5.0).abs() < 1e-12,
            "rudder moves 5°/s"
        );
        for _ in 0..600 {
            integrate(&d, &mut s, deg_to_rad(35.0), 6.0, 1.0, 1);
            assert!(rad_to_deg(s.yaw_rate_rad_per_s) <= 1.0 + 1e-12);
        }
        assert!((rad_to_deg(s.rudder_rad) - 35.0).abs() < 1e-12);
        assert!((rad_to_deg(s.yaw_rate_rad_per_s) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn zero_rudder_keeps_a_straight_course() {
        let t = linear_type();
        let s = run(&t, 0.0, 100.0, 5.0);
        assert_eq!(s.heading_rad, 0.0);
        assert!((s.y_m - 600.0).abs() < 1e-9 && s.x_m.abs() < 1e-12);
    }

    /// A coarse step (5 s) must agree with a fine one (0.05 s) to well under a metre after a
    /// two-minute hard-over manoeuvre: RK4 is fourth order.
    #[test]
    fn coarse_and_fine_steps_agree() {
        let t = linear_type();
        let coarse = run(&t, 35.0, 120.0, 5.0);
        let fine = run(&t, 35.0, 120.0, 0.05);
        let err = ((coarse.x_m - fine.x_m).powi(2) + (coarse.y_m - fine.y_m).powi(2)).sqrt();
        assert!(err < 0.5, "position error {err} m");
        let heading_err = (coarse.heading_rad - fine.heading_rad).abs();
        assert!(heading_err < 1e-4, "heading error {heading_err} rad");
    }

    #[test]
    fn builtin_types_are_valid_and_mariner_turns_about_one_degree_per_second() {
        for (name, t) in builtin_vessel_types() {
            t.validate(&name).unwrap();
        }
        let mariner = &builtin_vessel_types()["mariner"];
        let r = rad_to_deg(mariner.steady_yaw_rate_rad_per_s(deg_to_rad(35.0)));
        assert!((0.8..1.2).contains(&r), "mariner steady turn {r} deg/s");
    }
}
