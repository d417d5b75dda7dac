//! The importance-weighted lower α-quantile, shared by the CEM elite threshold and the learner's
//! CVaR estimate (q̂_α of Eq. 10).

use crate::TshrError;

/// The importance-weighted lower α-quantile: the smallest `v` among `values` such that the
/// normalised weight of `{values ≤ v}` is at least `alpha`.
///
/// With equal weights this is the order statistic `values_(⌈αn⌉)`. `alpha = 1` gives the maximum;
/// an `alpha` below the smallest normalised weight gives the minimum. Ties need no special care:
/// tied values share one `v`.
///
/// Errors (nothing is computed): empty input, length mismatch, a non-finite value, a weight that is
/// not finite and strictly positive, `alpha` outside (0, 1] (NaN included). Weights that may
/// underflow (tiny p_φ0) should be formed as exp(ln w − max ln w) from `Task::ln_importance_weight`;
/// an entry whose weight is still 0 after that carries no mass and can be left out.
pub fn weighted_quantile(values: &[f64], weights: &[f64], alpha: f64) -> Result<f64, TshrError> {
    if values.is_empty() {
        return Err(TshrError::EmptyQuantileInput);
    }
    if values.len() != weights.len() {
        return Err(TshrError::QuantileLengthMismatch {
            values: values.len(),
            weights: weights.len(),
        });
    }
    if !(alpha > 0.0 && alpha <= 1.0) {
        return Err(TshrError::InvalidQuantileLevel { alpha });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(TshrError::NonFiniteQuantileValue { index, value });
    }
    if let Some((index, &weight)) = weights
        .iter()
        .enumerate()
        .find(|(_, w)| !(w.is_finite() && **w > 0.0))
    {
        return Err(TshrError::InvalidQuantileWeight { index, weight });
    }
    Ok(lower_quantile_unchecked(values, weights, alpha))
}

/// The same quantile for inputs the caller has checked: finite values, finite weights ≥ 0 with a
/// positive sum, alpha in (0, 1]. The sampler uses it on weights normalised by their maximum,
/// where a far-below-maximum weight may underflow to exactly 0; such an entry then carries no mass.
pub(crate) fn lower_quantile_unchecked(values: &[f64], weights: &[f64], alpha: f64) -> f64 {
    let mut order: Vec<usize> = (0..values.len()).collect();
    // Stable sort on the value alone: the result depends only on the multiset of (value, weight)
    // pairs sharing a value, not on the order they were reported in.
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    // The total is summed in the same (sorted) order as the running sum, so at alpha = 1 the last
    // running sum equals the target exactly and the maximum is returned.
    let total: f64 = order.iter().map(|&i| weights[i]).sum();
    let target = alpha * total;
    let mut running = 0.0;
    for &i in &order {
        running += weights[i];
        if running >= target && weights[i] > 0.0 {
            return values[i];
        }
    }
    // Unreachable for valid input (the last positive-weight entry meets the target); return the
    // largest positive-weight value rather than panic in release builds.
    debug_assert!(
        false,
        "lower_quantile_unchecked: target {target} not reached, total {total}"
    );
    order
        .iter()
        .rev()
        .find(|&&i| weights[i] > 0.0)
        .map_or(values[order[order.len() - 1]], |&i| values[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(values: &[f64], weights: &[f64], alpha: f64) -> f64 {
        weighted_quantile(values, weights, alpha).expect("valid input")
    }

    #[test]
    fn equal_weights_give_order_statistics() {
        let values = [3.0, 1.0, 2.0];
        let ones = [1.0; 3];
        // Cumulative normalised weights over sorted values 1, 2, 3: 1/3, 2/3, 1.
        assert_eq!(q(&values, &ones, 0.30), 1.0);
        assert_eq!(q(&values, &ones, 0.34), 2.0);
        assert_eq!(q(&values, &ones, 0.5), 2.0);
        assert_eq!(q(&values, &ones, 0.67), 3.0);
        assert_eq!(q(&values, &ones, 1.0), 3.0);
    }

    #[test]
    fn unequal_weights_move_the_quantile() {
        // Sorted: 1 (w 8), 5 (w 0.5), 9 (w 1.5); total 10; cumulative 0.8, 0.85, 1.0.
        let values = [5.0, 1.0, 9.0];
        let weights = [0.5, 8.0, 1.5];
        assert_eq!(q(&values, &weights, 0.5), 1.0);
        assert_eq!(q(&values, &weights, 0.79), 1.0);
        assert_eq!(q(&values, &weights, 0.84), 5.0);
        assert_eq!(q(&values, &weights, 0.86), 9.0);
        // Same values with the heavy weight on the largest: cumulative 0.05, 0.10, 1.0 over 1, 5, 9.
        let heavy_top = [0.5, 0.5, 9.0];
        assert_eq!(q(&values, &heavy_top, 0.04), 1.0);
        assert_eq!(q(&values, &heavy_top, 0.06), 5.0);
        assert_eq!(q(&values, &heavy_top, 0.2), 9.0);
        // Scaling all weights changes nothing.
        let scaled: Vec<f64> = weights.iter().map(|w| w * 1e-200).collect();
        assert_eq!(q(&values, &scaled, 0.84), 5.0);
    }

    #[test]
    fn ties_share_one_value() {
        // Sorted: 1, 2, 2, 3, equal weights: cumulative 0.25, 0.5, 0.75, 1.0.
        let values = [2.0, 2.0, 1.0, 3.0];
        let ones = [1.0; 4];
        assert_eq!(q(&values, &ones, 0.25), 1.0);
        assert_eq!(q(&values, &ones, 0.3), 2.0);
        assert_eq!(q(&values, &ones, 0.5), 2.0);
        assert_eq!(q(&values, &ones, 0.75), 2.0);
        assert_eq!(q(&values, &ones, 0.76), 3.0);
        // All tied.
        assert_eq!(q(&[4.0; 5], &[1.0, 2.0, 3.0, 4.0, 5.0], 0.01), 4.0);
    }

    #[test]
    fn extreme_levels_give_minimum_and_maximum() {
        let values = [0.5, -2.0, 7.0, 3.0];
        // The maximum has a tiny weight; alpha = 1 still reaches it.
        let weights = [0.3, 0.1, 1e-9, 0.7];
        assert_eq!(q(&values, &weights, 1.0), 7.0);
        assert_eq!(q(&values, &weights, 1e-12), -2.0);
        assert_eq!(q(&values, &weights, f64::MIN_POSITIVE), -2.0);
        assert_eq!(q(&[42.0], &[3.0], 1e-9), 42.0);
        assert_eq!(q(&[42.0], &[3.0], 1.0), 42.0);
    }

    #[test]
    fn bad_input_is_rejected() {
        let values = [1.0, 2.0];
        assert_eq!(
            weighted_quantile(&[], &[], 0.5),
            Err(TshrError::EmptyQuantileInput)
        );
        assert_eq!(
            weighted_quantile(&values, &[1.0], 0.5),
            Err(TshrError::QuantileLengthMismatch {
                values: 2,
                weights: 1
            })
        );
        for bad_weight in [0.0, -1.0, f64::INFINITY] {
            assert_eq!(
                weighted_quantile(&values, &[1.0, bad_weight], 0.5),
                Err(TshrError::InvalidQuantileWeight {
                    index: 1,
                    weight: bad_weight
                })
            );
        }
        assert!(matches!(
            weighted_quantile(&values, &[f64::NAN, 1.0], 0.5),
            Err(TshrError::InvalidQuantileWeight { index: 0, .. })
        ));
        assert!(matches!(
            weighted_quantile(&[1.0, f64::NAN], &[1.0, 1.0], 0.5),
            Err(TshrError::NonFiniteQuantileValue { index: 1, .. })
        ));
        for bad_alpha in [0.0, -0.1, 1.0 + 1e-12] {
            assert_eq!(
                weighted_quantile(&values, &[1.0, 1.0], bad_alpha),
                Err(TshrError::InvalidQuantileLevel { alpha: bad_alpha })
            );
        }
        assert!(matches!(
            weighted_quantile(&values, &[1.0, 1.0], f64::NAN),
            Err(TshrError::InvalidQuantileLevel { .. })
        ));
    }

    #[test]
    fn zero_weight_entries_carry_no_mass_internally() {
        // The internal variant accepts underflowed weights; a zero-weight minimum is skipped.
        assert_eq!(
            lower_quantile_unchecked(&[0.0, 1.0, 2.0], &[0.0, 1.0, 1.0], 1e-9),
            1.0
        );
        assert_eq!(
            lower_quantile_unchecked(&[0.0, 1.0, 2.0], &[1.0, 1.0, 0.0], 1.0),
            1.0
        );
    }
}
