//! Special functions the Beta family needs: ln Γ (densities) and the digamma ψ (the MLE condition).
//!
//! Both use the same scheme: the recurrence moves the argument up to `ASYMPTOTIC_FROM`, where the
//! asymptotic (Stirling / Bernoulli) series, kept to the B_12 term, is accurate to ~1e-15. Arguments
//! here are shape parameters κφ and κ(1−φ), always finite and positive; the callers check that.

/// Below this the recurrence is applied first. At x ≥ 10 the first omitted term of either series
/// (B_14) is below 1e-15.
const ASYMPTOTIC_FROM: f64 = 10.0;

/// ln Γ(x) for finite x > 0.
pub fn ln_gamma(x: f64) -> f64 {
    debug_assert!(
        x.is_finite() && x > 0.0,
        "ln_gamma needs finite x > 0, got {x}"
    );
    // lnΓ(x) = lnΓ(x + n) − ln(x (x+1) … (x+n−1)); one log of the product keeps rounding low.
    let mut shifted = x;
    let mut product = 1.0;
    while shifted < ASYMPTOTIC_FROM {
        product *= shifted;
        shifted += 1.0;
    }
    let inv = 1.0 / shifted;
    let inv2 = inv * inv;
    // Stirling: Σ B_2k / (2k (2k−1) x^(2k−1)), k = 1..6.
    let series = inv
        * (1.0 / 12.0
            + inv2
                * (-1.0 / 360.0
                    + inv2
                        * (1.0 / 1260.0
                            + inv2
                                * (-1.0 / 1680.0
                                    + inv2 * (1.0 / 1188.0 - inv2 * 691.0 / 360_360.0)))));
    let half_ln_two_pi = 0.918_938_533_204_672_8;
    (shifted - 0.5) * shifted.ln() - shifted + half_ln_two_pi + series - product.ln()
}

/// The digamma function ψ(x) = d/dx ln Γ(x) for finite x > 0.
pub fn digamma(x: f64) -> f64 {
    debug_assert!(
        x.is_finite() && x > 0.0,
        "digamma needs finite x > 0, got {x}"
    );
    // ψ(x) = ψ(x + 1) − 1/x.
    let mut shifted = x;
    let mut correction = 0.0;
    while shifted < ASYMPTOTIC_FROM {
        correction -= 1.0 / shifted;
        shifted += 1.0;
    }
    let inv = 1.0 / shifted;
    let inv2 = inv * inv;
    // ψ(x) ~ ln x − 1/(2x) − Σ B_2k / (2k x^2k), k = 1..6.
    let series = inv2
        * (1.0 / 12.0
            + inv2
                * (-1.0 / 120.0
                    + inv2
                        * (1.0 / 252.0
                            + inv2
                                * (-1.0 / 240.0
                                    + inv2 * (1.0 / 132.0 - inv2 * 691.0 / 32_760.0)))));
    shifted.ln() - 0.5 * inv - series + correction
}

#[cfg(test)]
mod tests {
    use super::*;

    const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;

    fn assert_close(actual: f64, expected: f64, tolerance: f64, what: &str) {
        assert!(
            (actual - expected).abs() <= tolerance,
            "{what}: got {actual:.17}, expected {expected:.17} (tolerance {tolerance:e})"
        );
    }

    #[test]
    fn digamma_matches_closed_forms() {
        // ψ(1) = −γ; ψ(1/2) = −γ − 2 ln 2; ψ(10) = H_9 − γ; ψ(1/4) = −γ − π/2 − 3 ln 2;
        // ψ(3/4) = −γ + π/2 − 3 ln 2 (Gauss's digamma theorem).
        assert_close(digamma(1.0), -0.577_215_664_901_532_9, 1e-14, "psi(1)");
        assert_close(digamma(0.5), -1.963_510_026_021_423_5, 1e-14, "psi(0.5)");
        assert_close(digamma(10.0), 2.251_752_589_066_721, 1e-14, "psi(10)");
        let harmonic_9: f64 = (1..=9).map(|k| 1.0 / f64::from(k)).sum();
        assert_close(
            digamma(10.0),
            harmonic_9 - EULER_GAMMA,
            1e-14,
            "psi(10) via H_9",
        );
        let pi_half = std::f64::consts::FRAC_PI_2;
        let three_ln_2 = 3.0 * std::f64::consts::LN_2;
        assert_close(
            digamma(0.25),
            -EULER_GAMMA - pi_half - three_ln_2,
            1e-13,
            "psi(1/4)",
        );
        assert_close(
            digamma(0.75),
            -EULER_GAMMA + pi_half - three_ln_2,
            1e-13,
            "psi(3/4)",
        );
        assert_close(digamma(2.0), 1.0 - EULER_GAMMA, 1e-14, "psi(2)");
    }

    #[test]
    fn digamma_obeys_its_recurrence_across_the_switch_point() {
        // ψ(x+1) − ψ(x) = 1/x, including arguments on both sides of ASYMPTOTIC_FROM and the small
        // shape parameters κ·φ_min = 0.04 that the default clip allows.
        for &x in &[0.04, 0.3, 1.7, 8.9, 9.5, 12.25, 55.0] {
            assert_close(
                digamma(x + 1.0) - digamma(x),
                1.0 / x,
                1e-12 * (1.0 / x).max(1.0),
                "rec",
            );
        }
    }

    #[test]
    fn ln_gamma_matches_known_values() {
        let ln_sqrt_pi = 0.5 * std::f64::consts::PI.ln();
        assert_close(ln_gamma(1.0), 0.0, 1e-14, "lnG(1)");
        assert_close(ln_gamma(2.0), 0.0, 1e-14, "lnG(2)");
        assert_close(ln_gamma(3.0), std::f64::consts::LN_2, 1e-14, "lnG(3)");
        assert_close(ln_gamma(0.5), ln_sqrt_pi, 1e-14, "lnG(1/2)");
        assert_close(
            ln_gamma(1.5),
            ln_sqrt_pi - std::f64::consts::LN_2,
            1e-14,
            "lnG(3/2)",
        );
        // ln Γ(10) = ln 9! = ln 362880; ln Γ(100) = ln 99!.
        assert_close(ln_gamma(10.0), 362_880f64.ln(), 1e-13, "lnG(10)");
        let ln_99_factorial: f64 = (2..=99).map(|k| f64::from(k).ln()).sum();
        assert_close(ln_gamma(100.0), ln_99_factorial, 1e-11, "lnG(100)");
        // Γ(0.1) = 9.513507698668731836…
        assert_close(
            ln_gamma(0.1),
            9.513_507_698_668_732f64.ln(),
            1e-14,
            "lnG(0.1)",
        );
    }
}
