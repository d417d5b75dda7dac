//! Action selection from logits: log-softmax, seeded categorical sampling, greedy choice.

use rand::Rng;

/// `out[a] = logits[a] − log Σ_b exp(logits[b])`, computed stably (max subtracted first).
pub fn log_softmax(logits: &[f32], out: &mut [f32]) {
    assert_eq!(
        logits.len(),
        out.len(),
        "log_softmax: logits and out differ in length"
    );
    let normaliser = Normaliser::new(logits);
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = normaliser.log_prob(l);
    }
}

/// `log Σ exp(l)` kept as `max + ln Σ exp(l − max)` in two parts: adding them first would
/// round away the small part when logits are large.
struct Normaliser {
    max: f32,
    log_total: f32,
}

impl Normaliser {
    fn new(logits: &[f32]) -> Self {
        let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let total: f32 = logits.iter().map(|&l| (l - max).exp()).sum();
        Self {
            max,
            log_total: total.ln(),
        }
    }

    fn log_prob(&self, logit: f32) -> f32 {
        (logit - self.max) - self.log_total
    }
}

/// Draws an action from the categorical distribution `softmax(logits)` by inverse transform
/// of one uniform draw, so the result is a deterministic function of the RNG state. Returns
/// the action and its log-probability (what the learner's clipped surrogate needs).
pub fn sample_action<R: Rng + ?Sized>(logits: &[f32], rng: &mut R) -> (usize, f32) {
    assert!(!logits.is_empty(), "sample_action: no logits");
    let normaliser = Normaliser::new(logits);
    let u: f32 = rng.random();
    let mut cumulative = 0.0;
    let mut chosen = None;
    for (action, &l) in logits.iter().enumerate() {
        let p = normaliser.log_prob(l).exp();
        if p > 0.0 {
            // Rounding can leave the cumulative sum a hair below 1: then the last action with
            // positive probability is the one the draw fell into.
            chosen = Some(action);
        }
        cumulative += p;
        if u < cumulative && p > 0.0 {
            break;
        }
    }
    let action = chosen.expect("softmax gives at least one action positive probability");
    (action, normaliser.log_prob(logits[action]))
}

/// The most likely action (the lowest index among ties) and its log-probability.
pub fn greedy_action(logits: &[f32]) -> (usize, f32) {
    assert!(!logits.is_empty(), "greedy_action: no logits");
    let mut best = 0;
    for (action, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = action;
        }
    }
    (best, Normaliser::new(logits).log_prob(logits[best]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn log_softmax_matches_hand_values() {
        let mut out = [0.0; 3];
        log_softmax(&[0.0, 1.0, 2.0], &mut out);
        // log Σ e^l = log(1 + e + e²) = 2.407606.
        let expected = [-2.407606, -1.407606, -0.407606];
        for (o, e) in out.iter().zip(expected) {
            assert!((o - e).abs() < 1e-5, "{o} vs {e}");
        }
        // Large logits must not overflow.
        log_softmax(&[1000.0, 1000.0], &mut out[..2]);
        assert!((out[0] - (-std::f32::consts::LN_2)).abs() < 1e-6);
    }

    #[test]
    fn sampling_is_deterministic_for_a_seed() {
        let logits = [0.1, -0.3, 0.7, 0.0, -1.2];
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| sample_action(&logits, &mut rng).0)
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(11), draw(11));
        assert_ne!(draw(11), draw(12));
    }

    #[test]
    fn sampling_frequencies_follow_softmax() {
        let logits = [0.0, 1.0, 2.0, -1.0, 0.5];
        let mut log_probs = [0.0; 5];
        log_softmax(&logits, &mut log_probs);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let mut counts = [0usize; 5];
        for _ in 0..n {
            let (action, log_prob) = sample_action(&logits, &mut rng);
            assert_eq!(log_prob, log_probs[action]);
            counts[action] += 1;
        }
        for (count, lp) in counts.iter().zip(log_probs) {
            let p = lp.exp() as f64;
            let freq = *count as f64 / n as f64;
            // 5 standard errors of a binomial proportion.
            let tolerance = 5.0 * (p * (1.0 - p) / n as f64).sqrt();
            assert!((freq - p).abs() < tolerance, "{freq} vs {p}");
        }
    }

    #[test]
    fn impossible_actions_are_never_drawn() {
        let logits = [f32::NEG_INFINITY, 0.0, f32::NEG_INFINITY];
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..100 {
            assert_eq!(sample_action(&logits, &mut rng), (1, 0.0));
        }
    }

    #[test]
    fn greedy_picks_the_argmax_and_the_first_of_ties() {
        let (action, log_prob) = greedy_action(&[0.0, 2.0, 1.0]);
        assert_eq!(action, 1);
        assert!((log_prob - (-0.407606)).abs() < 1e-5);
        assert_eq!(greedy_action(&[1.0, 3.0, 3.0]).0, 1);
    }
}
