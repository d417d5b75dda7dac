//! The mean-parameterised Beta(κφ, κ(1−φ)) family: log densities and the κ-fixed weighted MLE.

use crate::special::{digamma, ln_gamma};

/// z is clipped to [Z_CLIP, 1 − Z_CLIP] when drawn, so ln z and ln(1−z) are finite and the
/// density with a shape below 1 stays finite. The clip moves at most 1e-6 of probability mass.
pub const Z_CLIP: f64 = 1e-6;

/// Bisection stops when the bracket is this narrow; φ is then known to ~1e-14.
const MLE_BRACKET_WIDTH: f64 = 1e-14;
/// Safety bound: halving [0, 1] 200 times is far below f64 resolution.
const MLE_MAX_ITERATIONS: usize = 200;

pub fn clip_z(z: f64) -> f64 {
    z.clamp(Z_CLIP, 1.0 - Z_CLIP)
}

/// ln of the density of Beta(κφ, κ(1−φ)) at z ∈ (0, 1).
pub fn ln_density(z: f64, phi: f64, concentration: f64) -> f64 {
    let a = concentration * phi;
    let b = concentration * (1.0 - phi);
    let ln_beta_function = ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b);
    (a - 1.0) * z.ln() + (b - 1.0) * (-z).ln_1p() - ln_beta_function
}

/// ln of the product density Π_d Beta(z_d; κφ_d, κ(1−φ_d)).
pub fn ln_product_density(z: &[f64], phi: &[f64], concentration: f64) -> f64 {
    z.iter()
        .zip(phi)
        .map(|(&z_d, &phi_d)| ln_density(z_d, phi_d, concentration))
        .sum()
}

/// The sufficient statistic of the κ-fixed family: ln z − ln(1−z).
pub fn logit(z: f64) -> f64 {
    z.ln() - (-z).ln_1p()
}

/// Solves the weighted-MLE condition for one dimension, restricted to [phi_min, phi_max].
///
/// With κ fixed, d/dφ of Σ w_i ln p(z_i; φ) is κ Σ w_i [logit z_i − ψ(κφ) + ψ(κ(1−φ))], so the
/// maximiser solves ψ(κφ) − ψ(κ(1−φ)) = mean_logit, the weighted mean of logit z_i. The left side
/// is strictly increasing in φ (ψ is), so the root is unique and bisection cannot fail; outside
/// the clip range the constrained maximiser is the nearer end.
pub fn solve_mle_phi(mean_logit: f64, concentration: f64, phi_min: f64, phi_max: f64) -> f64 {
    let excess =
        |phi: f64| digamma(concentration * phi) - digamma(concentration * (1.0 - phi)) - mean_logit;
    if excess(phi_min) >= 0.0 {
        return phi_min;
    }
    if excess(phi_max) <= 0.0 {
        return phi_max;
    }
    let (mut low, mut high) = (phi_min, phi_max);
    for _ in 0..MLE_MAX_ITERATIONS {
        if high - low <= MLE_BRACKET_WIDTH {
            break;
        }
        let middle = 0.5 * (low + high);
        if excess(middle) < 0.0 {
            low = middle;
        } else {
            high = middle;
        }
    }
    0.5 * (low + high)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_and_hand_derived_densities() {
        // φ = 0.5, κ = 2 is Beta(1, 1): density 1 everywhere.
        for z in [Z_CLIP, 0.1, 0.5, 0.93] {
            assert!(ln_density(z, 0.5, 2.0).abs() < 1e-13, "z = {z}");
        }
        // φ = 0.75, κ = 2 is Beta(1.5, 0.5); B(1.5, 0.5) = Γ(1.5)Γ(0.5)/Γ(2) = π/2, so
        // p(z) = z^0.5 (1−z)^−0.5 · 2/π. At z = 0.5: 2/π.
        let expected = (2.0 / std::f64::consts::PI).ln();
        assert!((ln_density(0.5, 0.75, 2.0) - expected).abs() < 1e-13);
        // φ = 0.5, κ = 4 is Beta(2, 2) = 6 z (1−z): at z = 0.25, 1.125.
        assert!((ln_density(0.25, 0.5, 4.0) - 1.125f64.ln()).abs() < 1e-13);
        // The product density adds.
        let sum = ln_density(0.25, 0.5, 4.0) + ln_density(0.5, 0.75, 4.0);
        assert_eq!(ln_product_density(&[0.25, 0.5], &[0.5, 0.75], 4.0), sum);
    }

    #[test]
    fn density_stays_finite_at_the_clip_for_extreme_phi() {
        for phi in [0.02, 0.98] {
            for z in [Z_CLIP, 1.0 - Z_CLIP] {
                assert!(ln_density(z, phi, 2.0).is_finite(), "phi {phi} z {z}");
            }
        }
    }

    #[test]
    fn mle_solves_hand_derived_conditions() {
        // κ = 2, φ = 0.75: ψ(1.5) − ψ(0.5) = 1/0.5 = 2 exactly (the recurrence).
        assert!((solve_mle_phi(2.0, 2.0, 0.02, 0.98) - 0.75).abs() < 1e-12);
        assert!((solve_mle_phi(-2.0, 2.0, 0.02, 0.98) - 0.25).abs() < 1e-12);
        // κ = 4, φ = 0.75: ψ(3) − ψ(1) = 1 + 1/2.
        assert!((solve_mle_phi(1.5, 4.0, 0.02, 0.98) - 0.75).abs() < 1e-12);
        // Symmetric data gives the centre.
        assert!((solve_mle_phi(0.0, 2.0, 0.02, 0.98) - 0.5).abs() < 1e-13);
        // Beyond the clip the nearer end is returned.
        assert_eq!(solve_mle_phi(50.0, 2.0, 0.02, 0.98), 0.98);
        assert_eq!(solve_mle_phi(-50.0, 2.0, 0.02, 0.98), 0.02);
        // A point mass at z = logistic(2) fits φ = 0.75 at κ = 2 (not φ = z: with κ fixed the MLE
        // matches E[logit z], not E[z]).
        let z = 1.0 / (1.0 + (-2.0f64).exp());
        assert!((solve_mle_phi(logit(z), 2.0, 0.02, 0.98) - 0.75).abs() < 1e-12);
    }
}
