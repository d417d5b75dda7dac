//! What the service processes share about the network and time: the default addresses, the
//! wall clock as the wire carries it (`*_unix_ms`, `*_unix_ns` fields), and reconnect backoff.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Where the scheduler listens by default.
pub const DEFAULT_SCHEDULER_ADDR: &str = "127.0.0.1:50051";
/// Where the learner listens by default.
pub const DEFAULT_LEARNER_ADDR: &str = "127.0.0.1:50052";
/// Where a local training's supervisor (the Control service) listens by default.
pub const DEFAULT_CONTROL_ADDR: &str = "127.0.0.1:50053";

fn since_epoch() -> Duration {
    // A clock before 1970 is a broken host; report 0 rather than fail.
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
}

/// Milliseconds since the Unix epoch (wall clock).
pub fn unix_ms() -> u64 {
    u64::try_from(since_epoch().as_millis()).unwrap_or(u64::MAX)
}

/// Nanoseconds since the Unix epoch (wall clock).
pub fn unix_ns() -> u64 {
    u64::try_from(since_epoch().as_nanos()).unwrap_or(u64::MAX)
}

/// Exponential reconnect backoff: the delay starts at `initial`, doubles after each
/// [`Backoff::next_delay`] up to `max`, and every delay is jittered by ±20% (then capped at
/// `max`) so that workers which lost the same server do not come back in lockstep.
///
/// The jitter comes from SplitMix64, seeded from the clock and the process id by
/// [`Backoff::new`] or explicitly by [`Backoff::with_seed`] (tests).
#[derive(Debug, Clone)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    current: Duration,
    state: u64,
}

impl Backoff {
    /// A backoff from `initial` to `max` (an `initial` above `max` is lowered to `max`).
    pub fn new(initial: Duration, max: Duration) -> Self {
        let seed = unix_ns() ^ (u64::from(std::process::id()) << 32);
        Self::with_seed(initial, max, seed)
    }

    /// The same with a fixed jitter seed: the delays are then deterministic.
    pub fn with_seed(initial: Duration, max: Duration, seed: u64) -> Self {
        let initial = initial.min(max);
        Self {
            initial,
            max,
            current: initial,
            state: seed,
        }
    }

    /// SplitMix64's next output.
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// The delay to wait before the next attempt; the one after it is twice as long (capped).
    pub fn next_delay(&mut self) -> Duration {
        let base = self.current;
        self.current = self.current.saturating_mul(2).min(self.max);
        // A uniform factor in [0.8, 1.2) from the top 53 bits.
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        base.mul_f64(0.8 + 0.4 * unit).min(self.max)
    }

    /// Back to the initial delay (after a successful connection).
    pub fn reset(&mut self) {
        self.current = self.initial;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_with_bounded_jitter_and_resets() {
        let ms = Duration::from_millis;
        let mut b = Backoff::with_seed(ms(100), ms(1000), 7);
        let bases = [100u64, 200, 400, 800, 1000, 1000, 1000];
        let mut first = Vec::new();
        for &base in &bases {
            let d = b.next_delay();
            first.push(d);
            let low = ms(base).mul_f64(0.8);
            let high = ms(base).mul_f64(1.2).min(ms(1000));
            assert!(d >= low && d <= high, "{d:?} outside [{low:?}, {high:?}]");
        }
        // Jitter is really there: not every delay is exactly its base.
        assert!(first.iter().zip(&bases).any(|(d, &b)| *d != ms(b)));
        b.reset();
        let d = b.next_delay();
        assert!(d >= ms(80) && d <= ms(120), "{d:?}");
        // Same seed, same delays.
        let mut again = Backoff::with_seed(ms(100), ms(1000), 7);
        let replay: Vec<_> = bases.iter().map(|_| again.next_delay()).collect();
        assert_eq!(replay, first);
        // An initial delay above the cap starts at the cap.
        let mut capped = Backoff::with_seed(ms(5000), ms(1000), 1);
        assert!(capped.next_delay() <= ms(1000));
    }

    #[test]
    fn clocks_agree() {
        let ms = unix_ms();
        let ns = unix_ns();
        // Both read the wall clock in their unit; 2020-01-01 is a safe lower bound for any host
        // and 2200-01-01 a safe upper one (a unit mix-up lands far outside).
        assert!((1_577_836_800_000..7_258_118_400_000).contains(&ms), "{ms}");
        assert!(
            (1_577_836_800_000_000_000..7_258_118_400_000_000_000).contains(&ns),
            "{ns}"
        );
    }
}
