//! Angle conventions and helpers.
//!
//! The plane is x = east, y = north, metres. Headings are compass headings: 0 = north,
//! 90° = east, clockwise positive, so a positive rudder angle and a positive yaw rate turn the
//! vessel to starboard. Velocity of a vessel with heading ψ and speed U is (U sin ψ, U cos ψ).
//! Inside the crate every angle is in radians; configs and files carry `_deg` fields.

use std::f64::consts::{PI, TAU};

/// Degrees to radians.
#[inline]
pub fn deg_to_rad(deg: f64) -> f64 {
    deg * (PI / 180.0)
}

/// Radians to degrees.
#[inline]
pub fn rad_to_deg(rad: f64) -> f64 {
    rad * (180.0 / PI)
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_pi(angle_rad: f64) -> f64 {
    // Fast path: already in range (the common case inside a step).
    if angle_rad > -PI && angle_rad <= PI {
        return angle_rad;
    }
    let mut a = angle_rad % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// Wraps an angle in degrees to [0, 360).
#[inline]
pub fn wrap_360_deg(angle_deg: f64) -> f64 {
    let a = angle_deg % 360.0;
    if a < 0.0 { a + 360.0 } else { a }
}

/// Compass bearing (radians, clockwise from north) of the vector (dx east, dy north).
#[inline]
pub fn bearing_rad(dx_m: f64, dy_m: f64) -> f64 {
    dx_m.atan2(dy_m)
}

/// (sin, cos) of a small angle by its Taylor series (to a⁷ and a⁸); exact to < 1e-10 for
/// |a| ≤ 0.3 rad (a heading change of 17° in one sub-step), with a fallback to the library for
/// larger angles. The series is odd/even, so mirrored inputs give exactly mirrored outputs, which
/// keeps the mirror symmetry of the dynamics exact.
#[inline]
pub fn sin_cos_small(a: f64) -> (f64, f64) {
    if a.abs() > SIN_COS_SERIES_RANGE_RAD {
        return a.sin_cos();
    }
    sin_cos_series(a)
}

/// The largest |angle| for which [`sin_cos_series`] is exact to < 1e-10.
pub(crate) const SIN_COS_SERIES_RANGE_RAD: f64 = 0.3;

/// The series of [`sin_cos_small`] without its range check, for loops that check the range
/// once for a whole batch (the vessel integrator).
#[inline(always)]
pub(crate) fn sin_cos_series(a: f64) -> (f64, f64) {
    // Reciprocal factorial ratios as constants: multiplications, not divisions, in the hot path.
    const S3: f64 = 1.0 / 6.0;
    const S5: f64 = 1.0 / 20.0;
    const S7: f64 = 1.0 / 42.0;
    const C2: f64 = 1.0 / 2.0;
    const C4: f64 = 1.0 / 12.0;
    const C6: f64 = 1.0 / 30.0;
    const C8: f64 = 1.0 / 56.0;
    let a2 = a * a;
    let sin = a * (1.0 - a2 * S3 * (1.0 - a2 * S5 * (1.0 - a2 * S7)));
    let cos = 1.0 - a2 * C2 * (1.0 - a2 * C4 * (1.0 - a2 * C6 * (1.0 - a2 * C8)));
    (sin, cos)
}

/// Near-minimax odd polynomial for atan(t) on [0, 1] (iteratively reweighted least squares,
/// max error 2.5e-7 rad): the coefficients of t, t³, …, t¹³.
const FAST_ATAN2_COEFFS: [f64; 7] = [
    0.999_996_112_550_805_7,
    -0.333_173_713_685_502_75,
    0.198_078_460_350_879_56,
    -0.132_334_597_733_279_7,
    0.079_625_848_500_438_69,
    -0.033_606_129_638_878_13,
    0.006_812_431_438_601_795,
];

/// atan2 by a minimax polynomial on [0, 1] after octant reduction: absolute error below 3e-7
/// rad (2e-5 degrees), several times faster than the library call. Odd in `y`, so mirrored
/// inputs give exactly mirrored angles. Used where the simulator needs an angle for a reward
/// term, not for dynamics.
#[inline]
pub fn fast_atan2(y: f64, x: f64) -> f64 {
    match fast_atan2_lane(y, x) {
        // Both zero: the library's conventions (±0 or ±π by the signs).
        (_, true) => y.atan2(x),
        (r, false) => r,
    }
}

/// [`fast_atan2`] without branches (selects, so that a loop over it vectorises), and whether
/// both arguments are zero: then the value is not `fast_atan2`'s and the caller must take the
/// library's.
#[inline(always)]
pub(crate) fn fast_atan2_lane(y: f64, x: f64) -> (f64, bool) {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let num = if swap { ax } else { ay };
    let den = if swap { ay } else { ax };
    let t = num / den;
    let t2 = t * t;
    const C: [f64; 7] = FAST_ATAN2_COEFFS;
    let r = t
        * (C[0] + t2 * (C[1] + t2 * (C[2] + t2 * (C[3] + t2 * (C[4] + t2 * (C[5] + t2 * C[6]))))));
    let r = if swap { FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { PI - r } else { r };
    (r.copysign(y), den == 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_pi_is_in_range_and_preserves_angle() {
        for k in -20..=20 {
            let a = k as f64 * 0.7;
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!((w.sin() - a.sin()).abs() < 1e-12 && (w.cos() - a.cos()).abs() < 1e-12);
        }
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
    }

    #[test]
    fn bearing_follows_compass_convention() {
        assert!((bearing_rad(0.0, 1.0) - 0.0).abs() < 1e-15); // north
        assert!((bearing_rad(1.0, 0.0) - PI / 2.0).abs() < 1e-15); // east
        assert!((bearing_rad(-1.0, 0.0) + PI / 2.0).abs() < 1e-15); // west
    }

    #[test]
    fn fast_atan2_matches_the_library_everywhere() {
        let mut worst = 0.0f64;
        for i in 0..2000 {
            let a = -PI + TAU * (i as f64 + 0.5) / 2000.0;
            for r in [1e-3, 1.0, 1e4] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let err = (fast_atan2(y, x) - y.atan2(x)).abs();
                worst = worst.max(err);
                assert_eq!(fast_atan2(-y, x), -fast_atan2(y, x));
            }
        }
        assert!(worst < 3e-7, "worst error {worst}");
        assert_eq!(fast_atan2(0.0, 1.0), 0.0);
        assert!((fast_atan2(1.0, 0.0) - PI / 2.0).abs() < 1e-12);
        assert!((fast_atan2(0.0, -1.0) - PI).abs() < 1e-12);
    }

    #[test]
    fn small_angle_sin_cos_matches_library() {
        for i in -300..=300 {
            let a = i as f64 * 0.001;
            let (s, c) = sin_cos_small(a);
            assert!((s - a.sin()).abs() < 1e-10, "sin {a}");
            assert!((c - a.cos()).abs() < 1e-10, "cos {a}");
            let (sm, cm) = sin_cos_small(-a);
            assert_eq!(sm, -s);
            assert_eq!(cm, c);
        }
        let (s, c) = sin_cos_small(1.2);
        assert_eq!((s, c), 1.2f64.sin_cos());
    }
}
