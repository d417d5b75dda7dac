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
//! calls; see `units::sin_cos_small`. `integrate_pair` advances two vessels at once in the two
//! lanes of SSE2 registers with exactly the scalar operations, so its results equal `integrate`'s
//! bit for bit.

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

/// Two lanes of `f64` with element-wise arithmetic: the two vessels of [`integrate_pair`]. Each
/// lane performs exactly the operations of the scalar code in the same order (no fused or
/// reassociated arithmetic), so results are bit-identical to [`integrate`]; the compiler turns
/// the pairs into SSE2 vector instructions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct F2([f64; 2]);

impl F2 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Self([x, x])
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Self([self.0[0].abs(), self.0[1].abs()])
    }
}

macro_rules! f2_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl std::ops::$tr for F2 {
            type Output = F2;
            #[inline(always)]
            fn $f(self, o: F2) -> F2 {
                F2([self.0[0] $op o.0[0], self.0[1] $op o.0[1]])
            }
        }
    };
}
f2_op!(Add, add, +);
f2_op!(Sub, sub, -);
f2_op!(Mul, mul, *);

/// The per-lane numbers one RK4 phase needs, gathered from two [`Dynamics`].
#[derive(Debug, Clone, Copy)]
struct Dynamics2 {
    gain_per_s: F2,
    inv_time_constant_per_s: F2,
    n3_s2: F2,
    max_yaw_rate_rad_per_s: F2,
}

impl Dynamics2 {
    #[inline(always)]
    fn yaw_acceleration(&self, r: F2, rudder: F2) -> F2 {
        (self.gain_per_s * rudder - r - self.n3_s2 * r * r * r) * self.inv_time_constant_per_s
    }
}

/// Two [`VesselState`]s, lane by lane.
#[derive(Debug, Clone, Copy)]
struct State2 {
    x_m: F2,
    y_m: F2,
    heading_rad: F2,
    sin_psi: F2,
    cos_psi: F2,
    yaw_rate_rad_per_s: F2,
    rudder_rad: F2,
}

impl State2 {
    #[inline(always)]
    fn gather(a: &VesselState, b: &VesselState) -> Self {
        Self {
            x_m: F2([a.x_m, b.x_m]),
            y_m: F2([a.y_m, b.y_m]),
            heading_rad: F2([a.heading_rad, b.heading_rad]),
            sin_psi: F2([a.sin_psi, b.sin_psi]),
            cos_psi: F2([a.cos_psi, b.cos_psi]),
            yaw_rate_rad_per_s: F2([a.yaw_rate_rad_per_s, b.yaw_rate_rad_per_s]),
            rudder_rad: F2([a.rudder_rad, b.rudder_rad]),
        }
    }

    #[inline(always)]
    fn lane(&self, l: usize) -> VesselState {
        VesselState {
            x_m: self.x_m.0[l],
            y_m: self.y_m.0[l],
            heading_rad: self.heading_rad.0[l],
            sin_psi: self.sin_psi.0[l],
            cos_psi: self.cos_psi.0[l],
            yaw_rate_rad_per_s: self.yaw_rate_rad_per_s.0[l],
            rudder_rad: self.rudder_rad.0[l],
        }
    }

    #[inline(always)]
    fn set_lane(&mut self, l: usize, s: &VesselState) {
        self.x_m.0[l] = s.x_m;
        self.y_m.0[l] = s.y_m;
        self.heading_rad.0[l] = s.heading_rad;
        self.sin_psi.0[l] = s.sin_psi;
        self.cos_psi.0[l] = s.cos_psi;
        self.yaw_rate_rad_per_s.0[l] = s.yaw_rate_rad_per_s;
        self.rudder_rad.0[l] = s.rudder_rad;
    }
}

/// [`sin_cos_small`] on both lanes: the series on both, then the library for a lane whose
/// angle is beyond the series' range (rare: the check is one predictable branch).
#[inline(always)]
fn sin_cos_small2(a: F2) -> (F2, F2) {
    const S3: f64 = 1.0 / 6.0;
    const S5: f64 = 1.0 / 20.0;
    const S7: f64 = 1.0 / 42.0;
    const C2: f64 = 1.0 / 2.0;
    const C4: f64 = 1.0 / 12.0;
    const C6: f64 = 1.0 / 30.0;
    const C8: f64 = 1.0 / 56.0;
    let one = F2::splat(1.0);
    let a2 = a * a;
    let mut sin =
        a * (one - a2 * F2::splat(S3) * (one - a2 * F2::splat(S5) * (one - a2 * F2::splat(S7))));
    let mut cos = one
        - a2 * F2::splat(C2)
            * (one - a2 * F2::splat(C4) * (one - a2 * F2::splat(C6) * (one - a2 * F2::splat(C8))));
    let big = a.abs();
    if big.0[0] > 0.3 || big.0[1] > 0.3 {
        for l in 0..2 {
            if big.0[l] > 0.3 {
                (sin.0[l], cos.0[l]) = sin_cos_small(a.0[l]);
            }
        }
    }
    (sin, cos)
}

/// [`rk4_phase`] on two vessels at once, lane by lane.
#[inline(always)]
fn rk4_phase2(d: &Dynamics2, s: &mut State2, speed_mps: F2, h: F2, slope: F2) {
    let half = F2::splat(0.5);
    let two = F2::splat(2.0);
    let d0 = s.rudder_rad;
    let d_half = d0 + slope * half * h;
    let d_full = d0 + slope * h;
    let r0 = s.yaw_rate_rad_per_s;

    let k1r = d.yaw_acceleration(r0, d0);
    let k1p = r0;
    let r_a = r0 + half * h * k1r;
    let k2r = d.yaw_acceleration(r_a, d_half);
    let k2p = r_a;
    let r_b = r0 + half * h * k2r;
    let k3r = d.yaw_acceleration(r_b, d_half);
    let k3p = r_b;
    let r_c = r0 + h * k3r;
    let k4r = d.yaw_acceleration(r_c, d_full);
    let k4p = r_c;

    let (s0, c0) = (s.sin_psi, s.cos_psi);
    let (sa, ca) = sin_cos_small2(half * h * k1p);
    let (sb, cb) = sin_cos_small2(half * h * k2p);
    let (sc, cc) = sin_cos_small2(h * k3p);
    let sin_sum = s0 + two * (s0 * ca + c0 * sa) + two * (s0 * cb + c0 * sb) + (s0 * cc + c0 * sc);
    let cos_sum = c0 + two * (c0 * ca - s0 * sa) + two * (c0 * cb - s0 * sb) + (c0 * cc - s0 * sc);
    let h6 = h * F2::splat(1.0 / 6.0);
    s.x_m = s.x_m + speed_mps * h6 * sin_sum;
    s.y_m = s.y_m + speed_mps * h6 * cos_sum;

    let dpsi = h6 * (k1p + two * k2p + two * k3p + k4p);
    let (sd, cd) = sin_cos_small2(dpsi);
    let mut sin1 = s0 * cd + c0 * sd;
    let mut cos1 = c0 * cd - s0 * sd;
    let k = F2::splat(1.5) - half * (sin1 * sin1 + cos1 * cos1);
    sin1 = sin1 * k;
    cos1 = cos1 * k;
    s.sin_psi = sin1;
    s.cos_psi = cos1;
    let heading = s.heading_rad + dpsi;
    s.heading_rad = F2([
        crate::units::wrap_pi(heading.0[0]),
        crate::units::wrap_pi(heading.0[1]),
    ]);

    let r1 = r0 + h6 * (k1r + two * k2r + two * k3r + k4r);
    let max = d.max_yaw_rate_rad_per_s;
    let mut r = r1.0;
    for (r, &max) in r.iter_mut().zip(&max.0) {
        // `f64::clamp` without its bounds check (the bound is validated positive).
        if *r < -max {
            *r = -max;
        }
        if *r > max {
            *r = max;
        }
    }
    s.yaw_rate_rad_per_s = F2(r);
    s.rudder_rad = d_full;
}

/// [`integrate`] for two vessels at once with the same `dt_s` and `substeps`: bit-for-bit the
/// same results as two calls of [`integrate`], in about the time of one. Both lanes run the
/// first RK4 phase of a sub-step together; the second phase (after the rudder reaches its
/// command) runs only when a lane needs it, and only that lane takes its result.
pub(crate) fn integrate_pair(
    d: [&Dynamics; 2],
    s: [&mut VesselState; 2],
    rudder_command_rad: [f64; 2],
    speed_mps: [f64; 2],
    dt_s: f64,
    substeps: u32,
) {
    let [sa, sb] = s;
    let d2 = Dynamics2 {
        gain_per_s: F2([d[0].gain_per_s, d[1].gain_per_s]),
        inv_time_constant_per_s: F2([d[0].inv_time_constant_per_s, d[1].inv_time_constant_per_s]),
        n3_s2: F2([d[0].n3_s2, d[1].n3_s2]),
        max_yaw_rate_rad_per_s: F2([d[0].max_yaw_rate_rad_per_s, d[1].max_yaw_rate_rad_per_s]),
    };
    let command = [
        rudder_command_rad[0].clamp(-d[0].max_rudder_rad, d[0].max_rudder_rad),
        rudder_command_rad[1].clamp(-d[1].max_rudder_rad, d[1].max_rudder_rad),
    ];
    let speed = F2(speed_mps);
    let h = dt_s / f64::from(substeps);
    let mut st = State2::gather(sa, sb);
    for _ in 0..substeps {
        // Per lane, as in `integrate`: the first phase's length and rudder slope, and whether
        // the rudder reaches its command inside the sub-step (then a second phase follows).
        let mut h1 = [h; 2];
        let mut slope = [0.0; 2];
        let mut h2 = [h; 2];
        let mut split = [false; 2];
        for l in 0..2 {
            let diff = command[l] - st.rudder_rad.0[l];
            if diff == 0.0 {
                continue;
            }
            slope[l] = d[l].rudder_rate_rad_per_s.copysign(diff);
            let t_reach = diff.abs() / d[l].rudder_rate_rad_per_s;
            if t_reach < h {
                h1[l] = t_reach;
                h2[l] = h - t_reach;
                split[l] = true;
            }
        }
        rk4_phase2(&d2, &mut st, speed, F2(h1), F2(slope));
        if split[0] || split[1] {
            let mut second = st;
            for ((rudder, &command), &split) in
                second.rudder_rad.0.iter_mut().zip(&command).zip(&split)
            {
                if split {
                    *rudder = command;
                }
            }
            rk4_phase2(&d2, &mut second, speed, F2(h2), F2::splat(0.0));
            for (l, &split) in split.iter().enumerate() {
                if split {
                    st.set_lane(l, &second.lane(l));
                }
            }
        }
    }
    *sa = st.lane(0);
    *sb = st.lane(1);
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

    /// The two-lane integrator gives bit-for-bit the results of two scalar calls, whatever the
    /// mix of lanes: rudder at its command, ramping through the whole step, reaching it inside
    /// the step (split phases), Norrbin or linear types, one or several sub-steps, and heading
    /// increments beyond the series' range (library fallback).
    #[test]
    fn integrate_pair_is_bit_identical_to_integrate() {
        let types = builtin_vessel_types();
        let names: Vec<&String> = types.keys().collect();
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let bits = |s: &VesselState| {
            [
                s.x_m.to_bits(),
                s.y_m.to_bits(),
                s.heading_rad.to_bits(),
                s.sin_psi.to_bits(),
                s.cos_psi.to_bits(),
                s.yaw_rate_rad_per_s.to_bits(),
                s.rudder_rad.to_bits(),
            ]
        };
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
