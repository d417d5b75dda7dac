//! Seed derivation: the one mix of a seed and a stream number into a new seed, for every place
//! that derives the seed of a sub-stream (a task's scenario from the run seed and the task id,
//! a generator's retry from the map seed, a worker's episodes from the run seed and its id).
//! Fixed and documented, because derived seeds are recorded: a scenario is reproduced from the
//! run seed and its task id.

/// SplitMix64's finaliser over `seed ^ stream · φ` (φ = 2⁶⁴ / golden ratio): neighbouring
/// streams of one seed, and one stream of neighbouring seeds, give unrelated seeds.
pub fn mix_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a of a name (a worker id, say) as a stream number for [`mix_seed`]: stable across
/// builds and platforms, unlike `std`'s hasher.
pub fn name_stream(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The values are part of what a recorded run reproduces: they must not change.
    #[test]
    fn mix_seed_is_fixed() {
        assert_eq!(mix_seed(0, 0), 0);
        // SplitMix64's first output from state 0.
        assert_eq!(mix_seed(0, 1), 0xe220_a839_7b1d_cdaf);
        assert_eq!(name_stream(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(name_stream("a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn neighbouring_streams_and_seeds_differ() {
        let mut seen = std::collections::HashSet::new();
        for seed in 0..32 {
            for stream in 0..32 {
                assert!(seen.insert(mix_seed(seed, stream)), "{seed} {stream}");
            }
        }
    }
}
