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
    if a.abs() > 0.3 {
        return a.sin_cos();
    }
    let a2 = a * a;
    let sin = a * (1.0 - a2 / 6.0 * (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0)));
    let cos = 1.0 - a2 / 2.0 * (1.0 - a2 / 12.0 * (1.0 - a2 / 30.0 * (1.0 - a2 / 56.0)));
    (sin, cos)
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
