//! Payloads that check themselves: a header (sender, sequence number, body length), a body
//! derived from both, and an FNV-1a checksum over all of it.

#![allow(dead_code)]

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use sacmrl_shm::{ShmConfig, TrajectoryReceiver};

const HEADER_BYTES: usize = 12;
const CHECKSUM_BYTES: usize = 8;

/// A run id no other test (in this or another test process) uses.
pub fn unique_run_id(name: &str) -> String {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    format!(
        "test-{}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed),
        name
    )
}

/// A small-memory config for tests.
pub fn test_config(name: &str, max_workers: usize) -> ShmConfig {
    let mut cfg = ShmConfig::new(&unique_run_id(name), max_workers);
    cfg.initial_trajectory_bytes = 256 << 10;
    cfg.initial_policy_bytes = 64 << 10;
    cfg
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut hash = 0xcbf2_9ce4_8422_2325_u64;
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    hash
}

/// The payload number `seq` of `sender`, with a body of `body_bytes` bytes.
pub fn make_payload(sender: u32, seq: u32, body_bytes: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_BYTES + body_bytes + CHECKSUM_BYTES);
    out.extend_from_slice(&sender.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&u32::try_from(body_bytes).unwrap().to_le_bytes());
    let mut state = (u64::from(sender) << 32 | u64::from(seq)).wrapping_add(0x9e37_79b9_7f4a_7c15);
    for _ in 0..body_bytes {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        out.push(state as u8);
    }
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// A body size between 1 byte and about `max` bytes that differs from payload to payload.
pub fn body_size(sender: u32, seq: u32, max: usize) -> usize {
    let x = (sender as usize * 7919 + seq as usize * 104_729) % max;
    x.max(1)
}

/// Checks a payload made by [`make_payload`] (length, checksum, and the body itself) and
/// returns (sender, seq).
pub fn check_payload(bytes: &[u8]) -> (u32, u32) {
    assert!(
        bytes.len() >= HEADER_BYTES + CHECKSUM_BYTES,
        "payload too short: {}",
        bytes.len()
    );
    let sender = u32::from_le_bytes(bytes[0..4].try_into().unwrap());
    let seq = u32::from_le_bytes(bytes[4..8].try_into().unwrap());
    let body = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    assert_eq!(
        bytes.len(),
        HEADER_BYTES + body + CHECKSUM_BYTES,
        "length of {sender}/{seq}"
    );
    let (data, sum) = bytes.split_at(bytes.len() - CHECKSUM_BYTES);
    assert_eq!(
        fnv1a(data),
        u64::from_le_bytes(sum.try_into().unwrap()),
        "checksum of {sender}/{seq}"
    );
    assert_eq!(
        bytes,
        make_payload(sender, seq, body).as_slice(),
        "content of {sender}/{seq}"
    );
    (sender, seq)
}

/// Polls the receiver until `n` payloads arrived; panics (naming what arrived) when that takes
/// longer than `patience` — a hang guard, not a speed check.
pub fn receive_n(rx: &mut TrajectoryReceiver, n: usize, patience: Duration) -> Vec<(u32, u32)> {
    let deadline = Instant::now() + patience;
    let mut got = Vec::with_capacity(n);
    while got.len() < n {
        match rx.try_recv(check_payload).expect("try_recv") {
            Some(id) => got.push(id),
            None => {
                assert!(
                    Instant::now() < deadline,
                    "only {} of {n} payloads arrived: {got:?}",
                    got.len()
                );
                std::thread::sleep(Duration::from_micros(200));
            }
        }
    }
    got
}
