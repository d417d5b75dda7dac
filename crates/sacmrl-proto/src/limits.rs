//! The plausible ranges of every number in a pushed meta-rollout, in one place.
//!
//! [`crate::meta_rollout_from_proto`] holds each header field and each tensor element to these
//! bounds (besides being finite), so that no value a client sends can make the learner's
//! update overflow. They are deliberately generous — orders of magnitude above anything the
//! built-in simulator, reward presets and network produce — and tight enough that the
//! learner's arithmetic (squared value errors, `exp` of log-probability differences in `f32`,
//! weighted sums in `f64`) stays finite. The learner's own non-finite guard
//! (`sacmrl_learner::learner::Learner::update`) catches what gets through anyway.
//!
//! Exact rules that are not bounds (checked in the same gate): masks (`active`, `comm_mask`,
//! `prev_done`, `done`) are 0 or 1; `action` is in `0..N_ACTIONS`, `prev_action` in
//! `-1..N_ACTIONS`; `behaviour_log_prob` ≤ 0; every chunk has the run's vessel count
//! (`Expect::n_vessels`); `z` has the generator's length (`Expect::z_dim`) with every element
//! in [0, 1]; `meta_return` equals the sum over episodes of the mean policy-vessel return.

/// Largest |reward| of one vessel-step (`reward`, `prev_reward`). The built-in presets give at
/// most a collision penalty of 10 per step; 1e4 leaves room for configs with larger terms while
/// a return of `max_steps` such rewards (≤ 1e7 for 1,000 steps) squared stays far inside `f32`.
pub const MAX_ABS_STEP_REWARD: f32 = 1e4;

/// Largest |behaviour value| (the critic's estimate the worker recorded,
/// `behaviour_value`): a discounted sum of at most [`MAX_ABS_STEP_REWARD`] per step, with
/// γ ≤ 0.99 that is ≤ 1e6.
pub const MAX_ABS_VALUE: f32 = 1e6;

/// Smallest behaviour log-probability (`behaviour_log_prob`, which is ≤ 0). A sampled action of
/// probability below e^−50 ≈ 2e−22 does not happen in practice, and the PPO ratio
/// exp(log π − log μ) of anything lower can overflow `f32` (e^88.7 = `f32::MAX`).
pub const MIN_BEHAVIOUR_LOG_PROB: f32 = -50.0;

/// Largest |element| of the recurrent state at a chunk start (`h0`). A GRU's state is a convex
/// combination of tanh outputs, so it lies in [−1, 1]; the slack absorbs rounding.
pub const MAX_ABS_HIDDEN: f32 = 1.0 + 1e-3;

/// Largest |observation feature| (`obs`). The features are normalised (distances over ranges,
/// angles in radians, speeds over maximum speeds); 1e6 is far above any of them.
pub const MAX_ABS_OBS: f32 = 1e6;

/// Largest |return| of one vessel's episode (`episode_return`) and of a whole meta-rollout
/// (`meta_return`): K episodes of up to [`MAX_ABS_STEP_REWARD`] per step.
pub const MAX_ABS_RETURN: f64 = 1e9;

/// Largest importance weight p_φ0(z)/p_φ(z) of a task (`importance_weight`, which is > 0). The
/// learner sums weights of a batch in `f64`; 1e12 keeps those sums and the weighted quantile
/// exact enough.
pub const MAX_IMPORTANCE_WEIGHT: f64 = 1e12;

/// Largest episode duration (`duration_s`): 1e7 s is 115 days of simulated time.
pub const MAX_DURATION_S: f64 = 1e7;

/// Largest path length of one vessel's episode (`path_length_m`).
pub const MAX_PATH_LENGTH_M: f64 = 1e9;

/// Relative tolerance of the `meta_return` consistency check (worker and learner sum the same
/// `f64` values; other clients may sum in another order).
pub const META_RETURN_REL_TOLERANCE: f64 = 1e-6;

// ---------------------------------------------------------------------------------------------
// Per-client and per-call bounds of the services (issue 12, item 4). Each service applies them
// where the call arrives; the lease caps and the push-stream bounds are also command-line
// options with these defaults.
// ---------------------------------------------------------------------------------------------

/// Longest worker id (`worker_id` of every request). A host name and a process id fit many
/// times over; ids are map keys and appear in logs and `GetStatus`.
pub const MAX_WORKER_ID_BYTES: usize = 128;

/// Longest name-like string a client sends: an episode's `scenario`, a vessel's `name`,
/// `controller` and `collided_with`. Scenario and vessel names of the built-in generators are
/// under 40 bytes.
pub const MAX_NAME_BYTES: usize = 256;

/// The heartbeat transports a learner lists (`WorkerHeartbeat.transport`).
pub const TRANSPORTS: [&str; 3] = ["shm", "grpc", "external"];

/// Default cap on the leases one worker id holds at once (`sacmrl scheduler
/// --max-leases-per-worker`). A worker holds its environments' tasks (`worker.n_envs`), its
/// prefetch (4) and the finished ones not yet reported; 256 is far above that, and bounds
/// what one client can take from the task distribution.
pub const DEFAULT_MAX_LEASES_PER_WORKER: usize = 256;

/// Default cap on the leases outstanding at once (`sacmrl scheduler --max-leases`): 64 workers
/// at the per-worker cap. Bounds the scheduler's memory and its state file (a few hundred
/// bytes per lease, rewritten every `--persist-every-ms`).
pub const DEFAULT_MAX_LEASES: usize = 16_384;

/// Most task ids one `Abandon` call may name (a worker abandons what it holds, at most
/// [`DEFAULT_MAX_LEASES_PER_WORKER`] by default).
pub const MAX_ABANDON_TASK_IDS: usize = 4096;

/// How far a reported `policy_version` may be ahead of the newest version the learner told
/// the scheduler (with every `CheckTask`). A worker reports the version it acted with, which
/// the learner published; a few updates may be published between the learner's last check and
/// the report (an update takes seconds), so 64 is generous, and 2^64 − 1 is refused.
pub const MAX_REPORT_VERSION_AHEAD: u64 = 64;

/// Most workers the learner keeps heartbeats of. A new id beyond this is refused
/// (RESOURCE_EXHAUSTED) while the table is full of live workers: an entry leaves only by its
/// own `leaving` heartbeat or by missing the liveness window, so new (possibly fake) ids
/// cannot push real workers out.
pub const MAX_HEARTBEAT_WORKERS: usize = 1024;

/// Most entries of `TrainingStatus.worker_list` (sorted by id; `workers` still counts all).
/// With [`MAX_WORKER_ID_BYTES`] ids this keeps `GetStatus` under 64 KiB of worker entries.
pub const MAX_STATUS_WORKERS: usize = 256;

/// Default most `PushTrajectories` streams the learner reads at once (`sacmrl learner
/// --max-push-streams`); more are refused with RESOURCE_EXHAUSTED (workers retry with
/// backoff). With the per-stream byte limit this bounds the memory pushes can hold.
pub const DEFAULT_MAX_PUSH_STREAMS: usize = 32;

/// Default longest wait for the next message of a `PushTrajectories` stream, in milliseconds
/// (`--push-idle-timeout-ms`). A worker sends a finished meta-rollout at once; a stream that
/// stalls longer is cancelled (DEADLINE_EXCEEDED) and its memory freed.
pub const DEFAULT_PUSH_IDLE_TIMEOUT_MS: u64 = 10_000;

/// Default longest time to receive a whole `PushTrajectories` stream, in milliseconds
/// (`--push-stream-timeout-ms`); the wait for room in the ingest queue (backpressure) comes
/// after it and is not counted.
pub const DEFAULT_PUSH_STREAM_TIMEOUT_MS: u64 = 60_000;

/// Default most `Act` calls (an external simulator's policy queries) the learner computes at
/// once (`--max-concurrent-acts`); a call beyond them is RESOURCE_EXHAUSTED at once (clients
/// retry with backoff) instead of queueing unbounded work on the blocking thread pool. Each
/// call is at most `MAX_ACT_SLOTS` slots, so this also bounds the memory Act can hold.
pub const DEFAULT_MAX_CONCURRENT_ACTS: usize = 64;

/// HTTP/2 streams one client connection may have open at once on every sacmrl server
/// (SETTINGS_MAX_CONCURRENT_STREAMS): a worker needs a few (its policy watch, a push, unary
/// calls); tonic clients queue calls beyond it, other clients are refused by HTTP/2 itself.
pub const MAX_STREAMS_PER_CONNECTION: u32 = 128;

/// Largest HTTP/2 header list a server accepts, in bytes: a request's headers are a path,
/// a content type and a bearer token; hyper's default is 16 MiB.
pub const MAX_HEADER_LIST_BYTES: u32 = 16 * 1024;

/// Streams a client may open and reset before the server answers them (the HTTP/2 rapid
/// reset attack, CVE-2023-44487) before its connection is closed.
pub const MAX_PENDING_RESET_STREAMS: usize = 64;

/// A server pings an idle client connection this often and drops it when the ping goes
/// unanswered for [`HTTP2_KEEPALIVE_TIMEOUT_S`]: connections of vanished peers do not pile up.
pub const HTTP2_KEEPALIVE_INTERVAL_S: u64 = 30;
/// See [`HTTP2_KEEPALIVE_INTERVAL_S`].
pub const HTTP2_KEEPALIVE_TIMEOUT_S: u64 = 20;

/// Task ids whose meta-rollout the learner remembers as admitted (a second push of one is
/// ALREADY_EXISTS). Four times the scheduler's `CheckTask` memory of reported ids (65,536),
/// so a task the scheduler still knows has not been forgotten here in an honest run; 2 MiB of
/// ids plus the set.
pub const MAX_SEEN_TASK_IDS: usize = 262_144;

/// How much of a client-chosen string a log line shows ([`for_log`]).
pub const MAX_LOGGED_BYTES: usize = 64;

/// `s` cut to at most [`MAX_LOGGED_BYTES`] bytes at a character boundary, with `…` when cut:
/// what log lines show of strings a client chose, so no call can grow a log by its input size.
pub fn for_log(s: &str) -> std::borrow::Cow<'_, str> {
    if s.len() <= MAX_LOGGED_BYTES {
        return std::borrow::Cow::Borrowed(s);
    }
    let mut end = MAX_LOGGED_BYTES;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    std::borrow::Cow::Owned(format!("{}… ({} bytes)", &s[..end], s.len()))
}

/// A client's `worker_id`: 1 to [`MAX_WORKER_ID_BYTES`] bytes, no control characters.
pub fn check_worker_id(id: &str) -> Result<(), crate::WireError> {
    if id.is_empty() {
        return Err(crate::WireError::Missing {
            field: "worker_id".into(),
        });
    }
    check_name(id, "worker_id", MAX_WORKER_ID_BYTES)
}

/// A client's string of at most `max` bytes without control characters. Over-long is
/// INVALID_ARGUMENT (not RESOURCE_EXHAUSTED, which clients retry): no retry makes it shorter.
pub fn check_name(s: &str, field: &str, max: usize) -> Result<(), crate::WireError> {
    if s.len() > max {
        return Err(crate::WireError::OutOfRange {
            field: field.into(),
            message: format!("{} bytes is over the limit of {max}", s.len()),
        });
    }
    if s.chars().any(char::is_control) {
        return Err(crate::WireError::OutOfRange {
            field: field.into(),
            message: "contains a control character".into(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_excerpts_are_bounded_and_cut_at_char_boundaries() {
        assert_eq!(for_log("worker-1"), "worker-1");
        let long = "é".repeat(1000);
        let cut = for_log(&long);
        assert!(cut.len() < MAX_LOGGED_BYTES + 20, "{cut}");
        assert!(cut.ends_with("(2000 bytes)"), "{cut}");
    }

    #[test]
    fn worker_ids_are_checked() {
        assert!(check_worker_id("host-12").is_ok());
        assert!(check_worker_id("").is_err());
        assert!(check_worker_id(&"x".repeat(129)).is_err());
        assert!(check_worker_id("a\nb").is_err());
    }
}
