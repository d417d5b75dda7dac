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
//! calls; see `units::sin_cos_small`. `VesselBatch` advances many vessels at once, stage by
//! stage in loops over all of them (vector instructions, AVX2 where the CPU has it), with
//! exactly the scalar operations per vessel, so its results equal `integrate`'s bit for bit.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use multiversion::multiversion;

use crate::error::{Result, SimError};
use crate::units::{SIN_COS_SERIES_RANGE_RAD, deg_to_rad, sin_cos_series, sin_cos_small};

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

/// The vessel types shipped with sacmrl (Nomoto K, T from published manoeuvring data for ships
/// of these sizes; the figures below are the ones used).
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

/// Many vessels' states and constants, one array per quantity, and the integrator that advances
/// them together: [`integrate`] for every vessel `j < len`, bit for bit.
///
/// Each RK4 phase runs as three loops over all vessels (yaw-rate stages, the sines and cosines
/// of the heading increments, then position and heading), each with the exact operations of
/// the scalar code per vessel. Short loop bodies over independent vessels let the compiler use
/// vector registers (two or four vessels per instruction) and let the processor overlap many
/// vessels' dependency chains; one vessel's RK4 is a long chain of dependent operations. A
/// sub-step in which some rudder reaches its command gets a second phase over all vessels,
/// kept only where the rudder did; the rare vessel with a heading increment beyond the series'
/// range gets the library's sine and cosine in a separate pass, as in `sin_cos_small`.
#[derive(Debug, Clone, Default)]
pub(crate) struct VesselBatch {
    len: usize,
    // State (in and out).
    pub(crate) x_m: Vec<f64>,
    pub(crate) y_m: Vec<f64>,
    pub(crate) heading_rad: Vec<f64>,
    pub(crate) sin_psi: Vec<f64>,
    pub(crate) cos_psi: Vec<f64>,
    pub(crate) yaw_rate_rad_per_s: Vec<f64>,
    pub(crate) rudder_rad: Vec<f64>,
    // Constants of each vessel and its command for this step (in).
    pub(crate) gain_per_s: Vec<f64>,
    pub(crate) inv_time_constant_per_s: Vec<f64>,
    pub(crate) n3_s2: Vec<f64>,
    pub(crate) max_rudder_rad: Vec<f64>,
    pub(crate) rudder_rate_rad_per_s: Vec<f64>,
    pub(crate) max_yaw_rate_rad_per_s: Vec<f64>,
    pub(crate) speed_mps: Vec<f64>,
    pub(crate) command_rad: Vec<f64>,
    // Scratch of a sub-step.
    h1: Vec<f64>,
    h2: Vec<f64>,
    slope: Vec<f64>,
    /// All ones where the rudder reaches its command inside the sub-step, zero elsewhere (a bit
    /// mask, so that the second phase's selection stays vectorisable).
    split: Vec<u64>,
    angle: [Vec<f64>; 4],
    sin_a: [Vec<f64>; 4],
    cos_a: [Vec<f64>; 4],
    yaw_rate_new: Vec<f64>,
    rudder_new: Vec<f64>,
}

/// Which RK4 phase of a sub-step a pass computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// From the current rudder angle, moving at `slope`, for `h1`; every vessel takes it.
    First,
    /// From the commanded angle, held, for `h2`; only vessels whose rudder reached its command
    /// inside the sub-step (`split`) take it.
    Second,
}

impl VesselBatch {
    /// Room for `n` vessels.
    pub(crate) fn with_capacity(n: usize) -> Self {
        let v = || vec![0.0; n];
        Self {
            len: 0,
            x_m: v(),
            y_m: v(),
            heading_rad: v(),
            sin_psi: v(),
            cos_psi: v(),
            yaw_rate_rad_per_s: v(),
            rudder_rad: v(),
            gain_per_s: v(),
            inv_time_constant_per_s: v(),
            n3_s2: v(),
            max_rudder_rad: v(),
            rudder_rate_rad_per_s: v(),
            max_yaw_rate_rad_per_s: v(),
            speed_mps: v(),
            command_rad: v(),
            h1: v(),
            h2: v(),
            slope: v(),
            split: vec![0; n],
            angle: [v(), v(), v(), v()],
            sin_a: [v(), v(), v(), v()],
            cos_a: [v(), v(), v(), v()],
            yaw_rate_new: v(),
            rudder_new: v(),
        }
    }

    /// Sets the number of vessels, whose entries the caller has written or will write (at most
    /// the capacity).
    #[inline]
    pub(crate) fn set_len(&mut self, n: usize) {
        assert!(n <= self.x_m.len(), "batch capacity");
        self.len = n;
    }

    /// Appends a vessel; the batch must have room.
    #[cfg(test)]
    pub(crate) fn push(&mut self, d: &Dynamics, s: &VesselState, command_rad: f64, speed_mps: f64) {
        let j = self.len;
        self.x_m[j] = s.x_m;
        self.y_m[j] = s.y_m;
        self.heading_rad[j] = s.heading_rad;
        self.sin_psi[j] = s.sin_psi;
        self.cos_psi[j] = s.cos_psi;
        self.yaw_rate_rad_per_s[j] = s.yaw_rate_rad_per_s;
        self.rudder_rad[j] = s.rudder_rad;
        self.gain_per_s[j] = d.gain_per_s;
        self.inv_time_constant_per_s[j] = d.inv_time_constant_per_s;
        self.n3_s2[j] = d.n3_s2;
        self.max_rudder_rad[j] = d.max_rudder_rad;
        self.rudder_rate_rad_per_s[j] = d.rudder_rate_rad_per_s;
        self.max_yaw_rate_rad_per_s[j] = d.max_yaw_rate_rad_per_s;
        self.speed_mps[j] = speed_mps;
        self.command_rad[j] = command_rad;
        self.len = j + 1;
    }

    /// The state of vessel `j`.
    #[cfg(test)]
    pub(crate) fn state(&self, j: usize) -> VesselState {
        VesselState {
            x_m: self.x_m[j],
            y_m: self.y_m[j],
            heading_rad: self.heading_rad[j],
            sin_psi: self.sin_psi[j],
            cos_psi: self.cos_psi[j],
            yaw_rate_rad_per_s: self.yaw_rate_rad_per_s[j],
            rudder_rad: self.rudder_rad[j],
        }
    }

    /// [`integrate`] of every vessel in the batch by `dt_s` in `substeps` sub-steps.
    #[inline(always)]
    pub(crate) fn integrate(&mut self, dt_s: f64, substeps: u32) {
        let n = self.len;
        if n == 0 {
            return;
        }
        clamp_commands(&mut self.command_rad[..n], &self.max_rudder_rad[..n]);
        let h = dt_s / f64::from(substeps);
        for _ in 0..substeps {
            let splits = plan_substep(
                h,
                &self.command_rad[..n],
                &self.rudder_rad[..n],
                &self.rudder_rate_rad_per_s[..n],
                &mut self.h1[..n],
                &mut self.h2[..n],
                &mut self.slope[..n],
                &mut self.split[..n],
            );
            if splits {
                self.phase(Phase::First);
                self.phase(Phase::Second);
            } else {
                self.phase(Phase::First);
            }
        }
    }

    /// One RK4 phase ([`rk4_phase`]) of every vessel.
    #[inline(always)]
    fn phase(&mut self, phase: Phase) {
        let n = self.len;
        let second = phase == Phase::Second;
        let h = if second { &self.h2[..n] } else { &self.h1[..n] };
        let d_start = if second {
            &self.command_rad[..n]
        } else {
            &self.rudder_rad[..n]
        };
        let [a1, a2, a3, a4] = &mut self.angle;
        // 1. Yaw-rate stages: heading increments, new yaw rate and rudder angle.
        yaw_stages(
            second,
            &h[..n],
            &self.slope[..n],
            &d_start[..n],
            &self.yaw_rate_rad_per_s[..n],
            &self.gain_per_s[..n],
            &self.inv_time_constant_per_s[..n],
            &self.n3_s2[..n],
            &self.max_yaw_rate_rad_per_s[..n],
            [&mut a1[..n], &mut a2[..n], &mut a3[..n], &mut a4[..n]],
            &mut self.yaw_rate_new[..n],
            &mut self.rudder_new[..n],
        );
        // 2. Sines and cosines of the four increments by the series of `sin_cos_small`, then
        //    the library for any beyond its range.
        for k in 0..4 {
            let (a, sin, cos) = (
                &self.angle[k][..n],
                &mut self.sin_a[k][..n],
                &mut self.cos_a[k][..n],
            );
            if sin_cos_stage(a, sin, cos) {
                sin_cos_fixup(a, sin, cos);
            }
        }
        // 3. Position, heading (sine, cosine, angle), yaw rate and rudder; in the second phase
        //    only for vessels that split.
        let [sa, sb, sc, sd] = &self.sin_a;
        let [ca, cb, cc, cd] = &self.cos_a;
        let combine = if second {
            combine_second
        } else {
            combine_first
        };
        let wrap = combine(
            &h[..n],
            &self.split[..n],
            &self.speed_mps[..n],
            [&sa[..n], &sb[..n], &sc[..n], &sd[..n]],
            [&ca[..n], &cb[..n], &cc[..n], &cd[..n]],
            &self.angle[3][..n],
            &self.yaw_rate_new[..n],
            &self.rudder_new[..n],
            &mut self.x_m[..n],
            &mut self.y_m[..n],
            &mut self.heading_rad[..n],
            &mut self.sin_psi[..n],
            &mut self.cos_psi[..n],
            &mut self.yaw_rate_rad_per_s[..n],
            &mut self.rudder_rad[..n],
        );
        if wrap {
            wrap_all(&mut self.heading_rad[..n]);
        }
    }
}

/// `c.clamp(-m, m)` of every command, without `f64::clamp`'s check of its bounds (validated
/// positive).
#[multiversion(targets("x86_64+avx2"))]
fn clamp_commands(command: &mut [f64], max: &[f64]) {
    let max = &max[..command.len()];
    for (c, &m) in command.iter_mut().zip(max) {
        let v = if *c < -m { -m } else { *c };
        *c = if v > m { m } else { v };
    }
}

/// Per vessel, as in [`integrate`]: the first phase's length and rudder slope, and whether the
/// rudder reaches its command inside the sub-step (then a second phase follows). Branch-free:
/// the split is data-dependent and unpredictable. Returns whether any vessel splits.
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx2"))]
fn plan_substep(
    h: f64,
    command: &[f64],
    rudder: &[f64],
    rate: &[f64],
    h1: &mut [f64],
    h2: &mut [f64],
    slope: &mut [f64],
    split: &mut [u64],
) -> bool {
    let n = command.len();
    let (rudder, rate, h1, h2, slope, split) = (
        &rudder[..n],
        &rate[..n],
        &mut h1[..n],
        &mut h2[..n],
        &mut slope[..n],
        &mut split[..n],
    );
    let mut any = 0;
    for j in 0..n {
        let diff = command[j] - rudder[j];
        let t_reach = diff.abs() / rate[j];
        let moving = diff != 0.0;
        // As `integrate`: no split when `t_reach >= h` (a NaN splits there too).
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let splits = moving & !(t_reach >= h);
        slope[j] = if moving { rate[j].copysign(diff) } else { 0.0 };
        h1[j] = if splits { t_reach } else { h };
        h2[j] = if splits { h - t_reach } else { h };
        split[j] = if splits { u64::MAX } else { 0 };
        any |= split[j];
    }
    any != 0
}

/// The yaw-rate stages of [`rk4_phase`] for every vessel: the four heading increments (the
/// stages' ½h·k1p, ½h·k2p, h·k3p and the step's Δψ), the new yaw rate and rudder angle. In the
/// `second` phase the rudder starts at its command and holds (slope 0).
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx2"))]
fn yaw_stages(
    second: bool,
    h: &[f64],
    slope: &[f64],
    d_start: &[f64],
    r: &[f64],
    gain: &[f64],
    inv_t: &[f64],
    n3: &[f64],
    max_r: &[f64],
    angle: [&mut [f64]; 4],
    r_new: &mut [f64],
    d_new: &mut [f64],
) {
    let n = h.len();
    let [a1, a2, a3, a4] = angle;
    let (slope, d_start, r, gain, inv_t, n3, max_r) = (
        &slope[..n],
        &d_start[..n],
        &r[..n],
        &gain[..n],
        &inv_t[..n],
        &n3[..n],
        &max_r[..n],
    );
    let (a1, a2, a3, a4, r_new, d_new) = (
        &mut a1[..n],
        &mut a2[..n],
        &mut a3[..n],
        &mut a4[..n],
        &mut r_new[..n],
        &mut d_new[..n],
    );
    for j in 0..n {
        let h = h[j];
        let slope = if second { 0.0 } else { slope[j] };
        let d0 = d_start[j];
        let d_half = d0 + slope * 0.5 * h;
        let d_full = d0 + slope * h;
        let r0 = r[j];
        let (g, it, n3) = (gain[j], inv_t[j], n3[j]);
        let acc = |r: f64, rudder: f64| (g * rudder - r - n3 * r * r * r) * it;
        let k1r = acc(r0, d0);
        let k1p = r0;
        let r_a = r0 + 0.5 * h * k1r;
        let k2r = acc(r_a, d_half);
        let k2p = r_a;
        let r_b = r0 + 0.5 * h * k2r;
        let k3r = acc(r_b, d_half);
        let k3p = r_b;
        let r_c = r0 + h * k3r;
        let k4r = acc(r_c, d_full);
        let k4p = r_c;
        let h6 = h * (1.0 / 6.0);
        a1[j] = 0.5 * h * k1p;
        a2[j] = 0.5 * h * k2p;
        a3[j] = h * k3p;
        a4[j] = h6 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
        let r1 = r0 + h6 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r);
        // `f64::clamp` without its bounds check (the bound is validated positive).
        let m = max_r[j];
        let r1 = if r1 < -m { -m } else { r1 };
        r_new[j] = if r1 > m { m } else { r1 };
        d_new[j] = d_full;
    }
}

/// The series sine and cosine of every angle; returns whether some angle is beyond the series'
/// range (then [`sin_cos_fixup`] must follow).
#[multiversion(targets("x86_64+avx2"))]
fn sin_cos_stage(a: &[f64], sin: &mut [f64], cos: &mut [f64]) -> bool {
    let n = a.len();
    let (sin, cos) = (&mut sin[..n], &mut cos[..n]);
    let mut big = false;
    for j in 0..n {
        (sin[j], cos[j]) = sin_cos_series(a[j]);
        big |= a[j].abs() > SIN_COS_SERIES_RANGE_RAD;
    }
    big
}

/// The rest of [`rk4_phase`] for every vessel: position, heading (sine, cosine, angle), yaw rate
/// and rudder angle, from the stages' increments and their sines and cosines. In the `SECOND`
/// phase only vessels that `split` take the result. Returns whether some new heading is outside
/// (−π, π] (then [`wrap_all`] must follow).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn combine_stage<const SECOND: bool>(
    h: &[f64],
    split: &[u64],
    speed: &[f64],
    sin_a: [&[f64]; 4],
    cos_a: [&[f64]; 4],
    dpsi: &[f64],
    r_new: &[f64],
    d_new: &[f64],
    x: &mut [f64],
    y: &mut [f64],
    psi: &mut [f64],
    sin: &mut [f64],
    cos: &mut [f64],
    r: &mut [f64],
    d: &mut [f64],
) -> bool {
    let n = h.len();
    let [sa, sb, sc, sd] = sin_a;
    let [ca, cb, cc, cd] = cos_a;
    let (split, speed, sa, sb, sc, sd, ca, cb, cc, cd, dpsi, r_new, d_new) = (
        &split[..n],
        &speed[..n],
        &sa[..n],
        &sb[..n],
        &sc[..n],
        &sd[..n],
        &ca[..n],
        &cb[..n],
        &cc[..n],
        &cd[..n],
        &dpsi[..n],
        &r_new[..n],
        &d_new[..n],
    );
    let (x, y, psi, sin, cos, r, d) = (
        &mut x[..n],
        &mut y[..n],
        &mut psi[..n],
        &mut sin[..n],
        &mut cos[..n],
        &mut r[..n],
        &mut d[..n],
    );
    let mut wrap = false;
    for j in 0..n {
        let (s0, c0) = (sin[j], cos[j]);
        let sin_sum = s0
            + 2.0 * (s0 * ca[j] + c0 * sa[j])
            + 2.0 * (s0 * cb[j] + c0 * sb[j])
            + (s0 * cc[j] + c0 * sc[j]);
        let cos_sum = c0
            + 2.0 * (c0 * ca[j] - s0 * sa[j])
            + 2.0 * (c0 * cb[j] - s0 * sb[j])
            + (c0 * cc[j] - s0 * sc[j]);
        let h6 = h[j] * (1.0 / 6.0);
        let x1 = x[j] + speed[j] * h6 * sin_sum;
        let y1 = y[j] + speed[j] * h6 * cos_sum;
        let sin1 = s0 * cd[j] + c0 * sd[j];
        let cos1 = c0 * cd[j] - s0 * sd[j];
        // One Newton step toward unit length keeps (sin, cos) on the circle.
        let k = 1.5 - 0.5 * (sin1 * sin1 + cos1 * cos1);
        let psi1 = psi[j] + dpsi[j];
        // `wrap_pi` returns its argument when it is in range.
        wrap |= !(psi1 > -std::f64::consts::PI && psi1 <= std::f64::consts::PI);
        if SECOND {
            // Bitwise selection by the mask, not a branch or a select: every element is
            // stored, which keeps the loop in vector registers.
            let m = split[j];
            let take =
                |new: f64, old: f64| f64::from_bits((new.to_bits() & m) | (old.to_bits() & !m));
            x[j] = take(x1, x[j]);
            y[j] = take(y1, y[j]);
            sin[j] = take(sin1 * k, s0);
            cos[j] = take(cos1 * k, c0);
            psi[j] = take(psi1, psi[j]);
            r[j] = take(r_new[j], r[j]);
            d[j] = take(d_new[j], d[j]);
        } else {
            x[j] = x1;
            y[j] = y1;
            sin[j] = sin1 * k;
            cos[j] = cos1 * k;
            psi[j] = psi1;
            r[j] = r_new[j];
            d[j] = d_new[j];
        }
    }
    wrap
}

/// [`combine_stage`] of the first phase (every vessel takes it).
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx2"))]
fn combine_first(
    h: &[f64],
    split: &[u64],
    speed: &[f64],
    sin_a: [&[f64]; 4],
    cos_a: [&[f64]; 4],
    dpsi: &[f64],
    r_new: &[f64],
    d_new: &[f64],
    x: &mut [f64],
    y: &mut [f64],
    psi: &mut [f64],
    sin: &mut [f64],
    cos: &mut [f64],
    r: &mut [f64],
    d: &mut [f64],
) -> bool {
    combine_stage::<false>(
        h, split, speed, sin_a, cos_a, dpsi, r_new, d_new, x, y, psi, sin, cos, r, d,
    )
}

/// [`combine_stage`] of the second phase (only vessels that split take it).
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx2"))]
fn combine_second(
    h: &[f64],
    split: &[u64],
    speed: &[f64],
    sin_a: [&[f64]; 4],
    cos_a: [&[f64]; 4],
    dpsi: &[f64],
    r_new: &[f64],
    d_new: &[f64],
    x: &mut [f64],
    y: &mut [f64],
    psi: &mut [f64],
    sin: &mut [f64],
    cos: &mut [f64],
    r: &mut [f64],
    d: &mut [f64],
) -> bool {
    combine_stage::<true>(
        h, split, speed, sin_a, cos_a, dpsi, r_new, d_new, x, y, psi, sin, cos, r, d,
    )
}

/// The library's sine and cosine where an angle is beyond the series' range. Out of line and
/// cold: the compiler must not speculate the (pure) library call for every vessel.
#[cold]
#[inline(never)]
fn sin_cos_fixup(a: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    for ((&a, s), c) in a.iter().zip(sin).zip(cos) {
        if a.abs() > SIN_COS_SERIES_RANGE_RAD {
            (*s, *c) = a.sin_cos();
        }
    }
}

/// `wrap_pi` on every angle (out of line: once per half turn of some vessel).
#[cold]
#[inline(never)]
fn wrap_all(a: &mut [f64]) {
    for a in a {
        *a = crate::units::wrap_pi(*a);
    }
}

/// Two vessels through [`VesselBatch`] (what the bit-identity test exercises).
#[cfg(test)]
pub(crate) fn integrate_pair(
    d: [&Dynamics; 2],
    s: [&mut VesselState; 2],
    rudder_command_rad: [f64; 2],
    speed_mps: [f64; 2],
    dt_s: f64,
    substeps: u32,
) {
    let mut batch = VesselBatch::with_capacity(2);
    for l in 0..2 {
        batch.push(d[l], s[l], rudder_command_rad[l], speed_mps[l]);
    }
    batch.integrate(dt_s, substeps);
    let [a, b] = s;
    *a = batch.state(0);
    *b = batch.state(1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::rad_to_deg;

    /// Every field of a state as bits, for bit-for-bit comparisons.
    fn bits(s: &VesselState) -> [u64; 7] {
        [
            s.x_m.to_bits(),
            s.y_m.to_bits(),
            s.heading_rad.to_bits(),
            s.sin_psi.to_bits(),
            s.cos_psi.to_bits(),
            s.yaw_rate_rad_per_s.to_bits(),
            s.rudder_rad.to_bits(),
        ]
    }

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

    /// The two-lane integrator gives bit-for-bit the results of two scalar calls, whatever the
    /// mix of lanes: rudder at its command, ramping through the whole step, reaching it inside
    /// the step (split phases), Norrbin or linear types, one or several sub-steps, and heading
    /// increments beyond the series' range (library fallback).
    #[test]
    fn integrate_pair_is_bit_identical_to_integrate() {
        let types = builtin_vessel_types();
        let names: Vec<&String> = types.keys().collect();
        let mut next = crate::fixtures::uniform_draws(0x9e37_79b9_7f4a_7c15);
        let mut splits = 0;
        for case in 0..4000 {
            let ta = &types[names[case % names.len()]];
            let tb = &types[names[(case / names.len()) % names.len()]];
            let (da, db) = (Dynamics::from_type(ta), Dynamics::from_type(tb));
            let mut state = |d: &Dynamics| {
                let mut s = VesselState::new(
                    (next() - 0.5) * 1e4,
                    (next() - 0.5) * 1e4,
                    (next() - 0.5) * std::f64::consts::TAU,
                );
                s.yaw_rate_rad_per_s = (next() - 0.5) * 2.0 * d.max_yaw_rate_rad_per_s;
                s.rudder_rad = match case % 3 {
                    0 => 0.0,
                    _ => (next() - 0.5) * 2.0 * d.max_rudder_rad,
                };
                s
            };
            let (mut a, mut b) = (state(&da), state(&db));
            let actions = [-35.0, -15.0, 0.0, 15.0, 35.0];
            let mut command = |s: &VesselState| {
                if case % 5 == 0 {
                    s.rudder_rad
                } else {
                    deg_to_rad(actions[(next() * 5.0) as usize % 5])
                }
            };
            let (ca, cb) = (command(&a), command(&b));
            let dt = [1.0, 5.0, 10.0, 40.0][case % 4];
            let substeps = [1, 1, 2, 3][(case / 4) % 4];
            let (mut ea, mut eb) = (a, b);
            integrate(&da, &mut ea, ca, ta.service_speed_mps, dt, substeps);
            integrate(&db, &mut eb, cb, tb.service_speed_mps, dt, substeps);
            let h = dt / f64::from(substeps);
            if (ca.clamp(-da.max_rudder_rad, da.max_rudder_rad) - a.rudder_rad).abs()
                < da.rudder_rate_rad_per_s * h
            {
                splits += 1;
            }
            integrate_pair(
                [&da, &db],
                [&mut a, &mut b],
                [ca, cb],
                [ta.service_speed_mps, tb.service_speed_mps],
                dt,
                substeps,
            );
            assert_eq!(bits(&a), bits(&ea), "lane 0, case {case}");
            assert_eq!(bits(&b), bits(&eb), "lane 1, case {case}");
        }
        assert!(splits > 500, "the split path must be exercised ({splits})");
    }

    /// The batch integrator over any number of vessels (the vector loops' remainders included)
    /// gives bit-for-bit the results of one scalar call per vessel: mixed types, rudders at,
    /// ramping to and reaching their commands, several sub-steps, heading increments beyond the
    /// series' range (library) and headings that wrap.
    #[test]
    fn vessel_batch_is_bit_identical_to_integrate_for_any_count() {
        let types = builtin_vessel_types();
        let names: Vec<&String> = types.keys().collect();
        let mut next = crate::fixtures::uniform_draws(0x2545_f491_4f6c_dd1d);
        let actions = [-35.0, -15.0, 0.0, 15.0, 35.0];
        for case in 0..600 {
            let n = [1, 2, 3, 4, 5, 7, 8, 13, 31][case % 9];
            let dt = [1.0, 5.0, 10.0, 40.0][case % 4];
            let substeps = [1, 1, 2, 3][(case / 4) % 4];
            let mut batch = VesselBatch::with_capacity(n);
            let mut expected = Vec::new();
            for v in 0..n {
                let t = &types[names[(case + v) % names.len()]];
                let d = Dynamics::from_type(t);
                // Near ±π now and then, so that some headings wrap.
                let heading = if v % 3 == 0 {
                    std::f64::consts::PI - 0.01 * next()
                } else {
                    (next() - 0.5) * std::f64::consts::TAU
                };
                let mut s = VesselState::new((next() - 0.5) * 1e4, (next() - 0.5) * 1e4, heading);
                s.yaw_rate_rad_per_s = (next() - 0.5) * 2.0 * d.max_yaw_rate_rad_per_s;
                s.rudder_rad = match (case + v) % 3 {
                    0 => 0.0,
                    _ => (next() - 0.5) * 2.0 * d.max_rudder_rad,
                };
                let command = if (case + v) % 5 == 0 {
                    s.rudder_rad
                } else {
                    deg_to_rad(actions[(next() * 5.0) as usize % 5])
                };
                let mut e = s;
                integrate(&d, &mut e, command, t.service_speed_mps, dt, substeps);
                expected.push(e);
                batch.push(&d, &s, command, t.service_speed_mps);
            }
            batch.integrate(dt, substeps);
            for (v, e) in expected.iter().enumerate() {
                assert_eq!(
                    bits(&batch.state(v)),
                    bits(e),
                    "case {case}, vessel {v} of {n}"
                );
            }
        }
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
