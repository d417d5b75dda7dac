//! Collision geometry: closest approach within a step (so that fast vessels cannot tunnel
//! through each other or an obstacle between two decision points) and the four-quadrant domain.

use crate::vessel::VesselType;

/// Closest approach of a relative position that moves linearly from `p0` to `p0 + d` over the
/// step. Returns (squared minimum distance, the fraction τ ∈ [0, 1] of the step where it occurs).
///
/// τ = clamp(−(p0·d)/|d|², 0, 1); the division is skipped where the clamp decides (opening, or
/// closest beyond the end of the step: most calls), which gives the same squared distance.
#[inline]
pub fn segment_min_distance_sq(p0x: f64, p0y: f64, dx: f64, dy: f64) -> (f64, f64) {
    let dd = dx * dx + dy * dy;
    let tau = if dd > 0.0 {
        let num = -(p0x * dx + p0y * dy);
        if num <= 0.0 {
            0.0
        } else if num >= dd {
            // The correctly rounded quotient of num ≥ dd > 0 is ≥ 1.
            1.0
        } else {
            (num / dd).clamp(0.0, 1.0)
        }
    } else {
        0.0
    };
    let (mx, my) = (p0x + tau * dx, p0y + tau * dy);
    (mx * mx + my * my, tau)
}

/// Whether a point at (dx east, dy north) from a vessel with compass heading `heading_rad`
/// lies inside its four-quadrant ship domain scaled by `scale`: semi-axes fore 3.5L, aft 1.5L,
/// starboard 3L + B/2, port L + B/2.
pub fn in_domain(t: &VesselType, scale: f64, heading_rad: f64, dx: f64, dy: f64) -> bool {
    let (s, c) = heading_rad.sin_cos();
    in_domain_sc(t.length_m, t.beam_m, scale, s, c, dx, dy)
}

/// [`in_domain`] with the heading given as (sin, cos).
#[inline]
pub fn in_domain_sc(
    length_m: f64,
    beam_m: f64,
    scale: f64,
    sin_psi: f64,
    cos_psi: f64,
    dx: f64,
    dy: f64,
) -> bool {
    // Body frame: ahead = (sin ψ, cos ψ), starboard = (cos ψ, −sin ψ).
    let ahead = dx * sin_psi + dy * cos_psi;
    let starboard = dx * cos_psi - dy * sin_psi;
    let a = scale
        * if ahead >= 0.0 {
            3.5 * length_m
        } else {
            1.5 * length_m
        };
    let b = scale
        * if starboard >= 0.0 {
            3.0 * length_m + 0.5 * beam_m
        } else {
            length_m + 0.5 * beam_m
        };
    (ahead / a).powi(2) + (starboard / b).powi(2) < 1.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vessel::builtin_vessel_types;

    #[test]
    fn closest_approach_inside_and_at_the_ends_of_the_step() {
        // Passing from (−100, 30) to (100, 30): closest 30 m at the middle.
        let (d2, tau) = segment_min_distance_sq(-100.0, 30.0, 200.0, 0.0);
        assert!((d2 - 900.0).abs() < 1e-9 && (tau - 0.5).abs() < 1e-12);
        // Opening: closest at the start.
        let (d2, tau) = segment_min_distance_sq(50.0, 0.0, 10.0, 0.0);
        assert_eq!((d2, tau), (2500.0, 0.0));
        // Closing but not reaching: closest at the end, (3,4) → 5 m.
        let (d2, tau) = segment_min_distance_sq(13.0, 4.0, -10.0, 0.0);
        assert!((d2 - 25.0).abs() < 1e-9 && tau == 1.0);
        // No relative motion.
        assert_eq!(segment_min_distance_sq(3.0, 4.0, 0.0, 0.0), (25.0, 0.0));
    }

    /// Skipping the division where the clamp decides changes no squared distance: the same bits
    /// as the plain clamped formula, over approaching, opening and passing relative motions.
    #[test]
    fn closest_approach_equals_the_plain_clamped_formula() {
        let plain = |p0x: f64, p0y: f64, dx: f64, dy: f64| {
            let dd = dx * dx + dy * dy;
            let tau = if dd > 0.0 {
                (-(p0x * dx + p0y * dy) / dd).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (mx, my) = (p0x + tau * dx, p0y + tau * dy);
            mx * mx + my * my
        };
        let mut unit = crate::fixtures::uniform_draws(0x9e37_79b9_7f4a_7c15);
        let mut next = move || unit() - 0.5;
        for i in 0..100_000 {
            let scale = [1.0, 100.0, 5000.0][i % 3];
            let (p0x, p0y) = (next() * scale, next() * scale);
            let (dx, dy) = match i % 4 {
                // Straight at the other and beyond, or exactly onto it.
                0 => (-p0x * (1.0 + next()), -p0y * (1.0 + next())),
                1 => (-p0x, -p0y),
                _ => (next() * scale, next() * scale),
            };
            let (d2, _) = segment_min_distance_sq(p0x, p0y, dx, dy);
            assert_eq!(d2.to_bits(), plain(p0x, p0y, dx, dy).to_bits(), "case {i}");
        }
    }

    #[test]
    fn domain_is_larger_ahead_and_to_starboard() {
        let t = &builtin_vessel_types()["coastal"]; // L 106, B 16
        // Heading north. Ahead: 3.5L = 371 m; astern 1.5L = 159 m.
        assert!(in_domain(t, 1.0, 0.0, 0.0, 360.0));
        assert!(!in_domain(t, 1.0, 0.0, 0.0, -170.0));
        assert!(in_domain(t, 1.0, 0.0, 0.0, -150.0));
        // Starboard (east) 3L + B/2 = 326 m; port L + B/2 = 114 m.
        assert!(in_domain(t, 1.0, 0.0, 320.0, 0.0));
        assert!(!in_domain(t, 1.0, 0.0, -120.0, 0.0));
        // Heading east: ahead is +x, starboard is −y.
        let east = std::f64::consts::FRAC_PI_2;
        assert!(in_domain(t, 1.0, east, 360.0, 0.0));
        assert!(in_domain(t, 1.0, east, 0.0, -320.0));
        assert!(!in_domain(t, 1.0, east, 0.0, 120.0));
        // Scale shrinks it.
        assert!(!in_domain(t, 0.25, 0.0, 0.0, 360.0));
    }
}
