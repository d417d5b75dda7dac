//! Round trips through the wire format with a real rollout worker's meta-rollouts, and every
//! rejection of the learner's gate.

mod common;

use std::sync::OnceLock;

use prost::Message;

use sacmrl_proto::v1::trajectory_message::Kind;
use sacmrl_proto::{
    Expect, WireError, bundle_of, episode_from_proto, episode_to_proto, messages_of,
    meta_rollout_from_proto, snapshot_of, task_from_proto, task_to_proto, v1, weights_of,
};
use sacmrl_sim::EnvConfig;

use common::{Fixture, run_worker, without_env_index};

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| run_worker(3))
}

/// Header and chunks out of a stream of `TrajectoryMessage`s (what a learner's handler does).
fn split(
    messages: Vec<v1::TrajectoryMessage>,
) -> (v1::MetaRolloutHeader, Vec<v1::TrajectoryChunk>) {
    let mut it = messages.into_iter();
    let Some(Kind::Header(header)) = it.next().and_then(|m| m.kind) else {
        panic!("the first message is not a header");
    };
    let chunks = it
        .map(|m| match m.kind {
            Some(Kind::Chunk(c)) => c,
            _ => panic!("a message after the header is not a chunk"),
        })
        .collect();
    (header, chunks)
}

/// Through bytes and back, as gRPC and shared memory carry it.
fn through_bytes<M: Message + Default>(m: &M) -> M {
    M::decode(m.encode_to_vec().as_slice()).unwrap()
}

#[test]
fn meta_rollouts_round_trip_exactly_through_the_stream_and_the_bundle() {
    let fx = fixture();
    assert!(fx.rollouts.len() >= 2);
    assert!(
        fx.rollouts.iter().any(|m| m.chunks.len() >= 2),
        "the fixture should have a multi-chunk meta-rollout"
    );
    for (i, m) in fx.rollouts.iter().enumerate() {
        let sent_ns = 1_700_000_000_000_000_000 + i as u64;
        let messages: Vec<_> = messages_of(m, "worker-a", sent_ns)
            .iter()
            .map(through_bytes)
            .collect();
        assert_eq!(messages.len(), m.chunks.len() + 1);
        let (header, chunks) = split(messages);
        assert_eq!(header.n_chunks as usize, m.chunks.len());
        let got = meta_rollout_from_proto(header, chunks, &fx.expect).unwrap();
        assert_eq!(got.worker_id, "worker-a");
        assert_eq!(got.sent_unix_ns, sent_ns);
        assert_eq!(got.rollout, without_env_index(m));

        let bundle = through_bytes(&bundle_of(m, "worker-b", 42));
        let got =
            meta_rollout_from_proto(bundle.header.unwrap(), bundle.chunks, &fx.expect).unwrap();
        assert_eq!(got.worker_id, "worker-b");
        assert_eq!(got.rollout, without_env_index(m));
    }
}

#[test]
fn episodes_round_trip_and_keep_collisions_and_infinite_separation() {
    let fx = fixture();
    for m in &fx.rollouts {
        for e in &m.episodes {
            let back = episode_from_proto(&through_bytes(&episode_to_proto(e))).unwrap();
            let mut want = e.clone();
            want.env_index = 0;
            assert_eq!(back, want);
        }
    }
    // A lone vessel's min separation is +inf; a collision names its partner.
    let mut e = fx.rollouts[0].episodes[0].clone();
    e.env_index = 0;
    e.vessels[0].min_separation_m = f64::INFINITY;
    e.vessels[0].collided_with = Some("G".into());
    e.vessels[0].outcome = sacmrl_sim::Outcome::VesselCollision;
    e.vessels[0].controller = sacmrl_sim::Controller::GoalSeeking;
    assert_eq!(episode_from_proto(&episode_to_proto(&e)).unwrap(), e);
}

// ----------------------------------------------------------------------------------------------
// Rejections
// ----------------------------------------------------------------------------------------------

fn base() -> v1::MetaRolloutBundle {
    let fx = fixture();
    let m = fx
        .rollouts
        .iter()
        .find(|m| m.chunks.len() >= 2)
        .expect("a multi-chunk meta-rollout");
    bundle_of(m, "worker-a", 1)
}

fn check(bundle: v1::MetaRolloutBundle, expect: &Expect) -> Result<(), WireError> {
    meta_rollout_from_proto(bundle.header.unwrap(), bundle.chunks, expect).map(|_| ())
}

/// The error after `change`, with its reason and gRPC code checked.
fn rejected(change: impl FnOnce(&mut v1::MetaRolloutBundle), reason: &str) -> WireError {
    rejected_with(&fixture().expect, change, reason)
}

fn rejected_with(
    expect: &Expect,
    change: impl FnOnce(&mut v1::MetaRolloutBundle),
    reason: &str,
) -> WireError {
    let mut bundle = base();
    check(bundle.clone(), expect).expect("the unchanged bundle is accepted");
    change(&mut bundle);
    let err = check(bundle, expect).expect_err("the changed bundle is rejected");
    assert_eq!(err.reason(), reason, "{err}");
    let status = err.to_status();
    let code = if reason == "too_large" {
        tonic::Code::ResourceExhausted
    } else {
        tonic::Code::InvalidArgument
    };
    assert_eq!(status.code(), code, "{err}");
    assert_eq!(status.message(), err.to_string());
    err
}

fn header(b: &mut v1::MetaRolloutBundle) -> &mut v1::MetaRolloutHeader {
    b.header.as_mut().unwrap()
}

fn set_f32(t: &mut Option<v1::Tensor>, index: usize, x: f32) {
    t.as_mut().unwrap().data[index * 4..index * 4 + 4].copy_from_slice(&x.to_le_bytes());
}

fn set_i64(t: &mut Option<v1::Tensor>, index: usize, x: i64) {
    t.as_mut().unwrap().data[index * 8..index * 8 + 8].copy_from_slice(&x.to_le_bytes());
}

#[test]
fn wrong_shapes_and_lengths_are_rejected() {
    let err = rejected(
        |b| {
            let t = b.chunks[1].obs.as_mut().unwrap();
            let (s, v, o) = (t.shape[0], t.shape[1], t.shape[2]);
            t.shape = vec![s, v * o];
        },
        "shape",
    );
    assert!(
        matches!(&err, WireError::Shape { field, .. } if field == "chunks[1].obs"),
        "{err}"
    );
    // Shape and data consistent with each other, but not with the chunk's sizes.
    let err = rejected(
        |b| {
            let c = &mut b.chunks[0];
            let (s, v) = (c.steps as usize, c.n_vessels as usize);
            c.reward = Some(sacmrl_proto::f32_tensor(
                &[s, v + 1],
                &vec![0.0; s * (v + 1)],
            ));
        },
        "shape",
    );
    assert!(err.to_string().contains("chunks[0].reward"), "{err}");
    let err = rejected(
        |b| {
            b.chunks[0].done.as_mut().unwrap().data.truncate(4);
        },
        "shape",
    );
    assert!(
        matches!(err, WireError::DataLength { got_bytes: 4, .. }),
        "{err}"
    );
}

#[test]
fn wrong_dtypes_are_rejected() {
    let err = rejected(
        |b| {
            let c = &mut b.chunks[0];
            let n = (c.steps * c.n_vessels) as usize;
            c.action = Some(sacmrl_proto::f32_tensor(
                &[c.steps as usize, c.n_vessels as usize],
                &vec![0.0; n],
            ));
        },
        "dtype",
    );
    assert_eq!(
        err.to_string(),
        "tensor `chunks[0].action` has dtype f32, expected i64"
    );
    rejected(
        |b| b.chunks[1].h0.as_mut().unwrap().dtype = v1::DType::DtypeI64.into(),
        "dtype",
    );
}

#[test]
fn nan_and_infinities_are_rejected_with_their_index() {
    let err = rejected(|b| set_f32(&mut b.chunks[0].obs, 3, f32::NAN), "non_finite");
    assert_eq!(
        err,
        WireError::NonFinite {
            field: "chunks[0].obs".into(),
            index: 3
        }
    );
    let err = rejected(
        |b| set_f32(&mut b.chunks[1].reward, 1, f32::INFINITY),
        "non_finite",
    );
    assert_eq!(
        err,
        WireError::NonFinite {
            field: "chunks[1].reward".into(),
            index: 1
        }
    );
    rejected(
        |b| set_f32(&mut b.chunks[0].behaviour_value, 0, f32::NEG_INFINITY),
        "non_finite",
    );
    rejected(|b| set_f32(&mut b.chunks[0].h0, 0, f32::NAN), "non_finite");
    rejected(|b| header(b).meta_return = f64::NAN, "non_finite");
    rejected(
        |b| header(b).importance_weight = f64::INFINITY,
        "non_finite",
    );
    rejected(|b| header(b).z[0] = f64::NAN, "non_finite");
    rejected(
        |b| header(b).episodes[0].vessels[0].episode_return = f64::NAN,
        "non_finite",
    );
}

#[test]
fn bad_actions_and_masks_are_rejected() {
    let err = rejected(|b| set_i64(&mut b.chunks[0].action, 2, 5), "out_of_range");
    assert!(err.to_string().contains("chunks[0].action"), "{err}");
    rejected(|b| set_i64(&mut b.chunks[0].action, 0, -1), "out_of_range");
    rejected(
        |b| set_i64(&mut b.chunks[1].prev_action, 0, -2),
        "out_of_range",
    );
    rejected(
        |b| set_i64(&mut b.chunks[1].prev_action, 0, 5),
        "out_of_range",
    );
    let err = rejected(|b| set_f32(&mut b.chunks[0].active, 1, 0.5), "out_of_range");
    assert!(err.to_string().contains("chunks[0].active"), "{err}");
    rejected(
        |b| set_f32(&mut b.chunks[1].comm_mask, 0, 2.0),
        "out_of_range",
    );
    rejected(|b| set_f32(&mut b.chunks[0].done, 0, -1.0), "out_of_range");
    rejected(
        |b| set_f32(&mut b.chunks[1].prev_done, 0, 0.25),
        "out_of_range",
    );
    rejected(
        |b| set_f32(&mut b.chunks[0].behaviour_log_prob, 0, 0.5),
        "out_of_range",
    );
}

#[test]
fn chunk_counts_and_ordering_are_checked() {
    let err = rejected(|b| header(b).n_chunks += 1, "inconsistent");
    assert!(err.to_string().contains("n_chunks"), "{err}");
    rejected(
        |b| {
            b.chunks.pop();
        },
        "inconsistent",
    );
    rejected(
        |b| {
            header(b).n_chunks = 0;
            b.chunks.clear();
        },
        "out_of_range",
    );
    let err = rejected(|b| b.chunks.swap(0, 1), "inconsistent");
    assert!(err.to_string().contains("chunk_index"), "{err}");
    let err = rejected(|b| b.chunks[1].task_id += 1, "inconsistent");
    assert!(err.to_string().contains("task_id"), "{err}");
}

#[test]
fn too_many_chunks_or_steps_are_too_large() {
    let n = base().chunks.len();
    let expect = Expect {
        max_chunks: n - 1,
        ..fixture().expect.clone()
    };
    // The unchanged bundle is over this limit too: check it directly.
    let b = base();
    let err = check(b, &expect).unwrap_err();
    assert_eq!(err.reason(), "too_large");
    assert_eq!(err.to_status().code(), tonic::Code::ResourceExhausted);
    assert_eq!(
        err,
        WireError::TooLarge {
            what: "chunks".into(),
            limit: (n - 1) as u64,
            got: n as u64
        }
    );
    // A header announcing more chunks than the limit is refused before any chunk is read.
    rejected(|b| header(b).n_chunks = 1_000_000, "too_large");
    let expect = Expect {
        max_chunk_steps: 8,
        ..fixture().expect.clone()
    };
    let err = check(base(), &expect).unwrap_err();
    assert_eq!(err.reason(), "too_large", "{err}");
}

#[test]
fn sizes_must_match_the_receiver() {
    rejected(|b| b.chunks[1].n_vessels += 1, "inconsistent");
    // Every chunk with another slot count than the run's (consistent among themselves) is
    // refused here, not at update time where it would stop the learner.
    let err = rejected(
        |b| {
            for c in &mut b.chunks {
                c.n_vessels -= 1;
            }
        },
        "inconsistent",
    );
    assert!(err.to_string().contains("vessel slots"), "{err}");
    rejected(
        |b| {
            for c in &mut b.chunks {
                c.n_vessels = 99;
            }
        },
        "inconsistent",
    );
    rejected(|b| b.chunks[0].obs_dim += 1, "inconsistent");
    rejected(|b| b.chunks[0].hidden -= 1, "inconsistent");
    rejected(|b| b.chunks[1].steps = 0, "out_of_range");
    let expect = Expect {
        obs_dim: fixture().expect.obs_dim + 1,
        ..fixture().expect.clone()
    };
    let err = check(base(), &expect).unwrap_err();
    assert_eq!(err.reason(), "inconsistent", "{err}");
}

#[test]
fn missing_fields_and_tensors_are_rejected() {
    let err = rejected(|b| b.chunks[1].h0 = None, "missing");
    assert_eq!(
        err,
        WireError::Missing {
            field: "chunks[1].h0".into()
        }
    );
    rejected(|b| b.chunks[0].comm_mask = None, "missing");
    rejected(|b| header(b).worker_id.clear(), "missing");
    rejected(|b| header(b).z.clear(), "missing");
    rejected(|b| header(b).episodes.clear(), "missing");
    let err = rejected(
        |b| header(b).episodes[1].vessels[0].outcome = v1::Outcome::Unspecified.into(),
        "missing",
    );
    assert_eq!(
        err,
        WireError::Missing {
            field: "episodes[1].vessels[0].outcome".into()
        }
    );
    rejected(
        |b| header(b).episodes[0].vessels[0].outcome = 77,
        "out_of_range",
    );
    rejected(
        |b| header(b).episodes[0].vessels[0].controller = "autopilot".into(),
        "out_of_range",
    );
}

#[test]
fn header_values_are_checked() {
    rejected(|b| header(b).importance_weight = 0.0, "out_of_range");
    rejected(|b| header(b).importance_weight = -1.0, "out_of_range");
    rejected(|b| header(b).z[0] = 1.5, "out_of_range");
    rejected(|b| header(b).z[0] = -0.1, "out_of_range");
    let err = rejected(
        |b| {
            let newest = b.chunks[0].policy_version;
            header(b).newest_policy_version = newest - 1;
        },
        "inconsistent",
    );
    assert!(err.to_string().contains("newest_policy_version"), "{err}");
    rejected(|b| header(b).agent_steps += 1, "inconsistent");
    rejected(|b| header(b).vessel_steps -= 1, "inconsistent");
    rejected(|b| header(b).episodes[0].steps += 1, "inconsistent");
}

#[test]
fn values_outside_their_plausible_range_are_rejected() {
    use sacmrl_proto::limits::*;
    // Finite but absurd values of every kind the learner computes with.
    for (what, value) in [
        ("reward", 1e30f32),
        ("reward", MAX_ABS_STEP_REWARD * 1.01),
        ("prev_reward", -1e30),
        ("behaviour_value", 1e30),
        ("behaviour_value", -MAX_ABS_VALUE * 1.01),
        ("behaviour_log_prob", -3e38),
        ("behaviour_log_prob", MIN_BEHAVIOUR_LOG_PROB * 1.01),
        ("h0", 1.5),
        ("obs", 1e30),
    ] {
        let err = rejected(
            |b| {
                let c = &mut b.chunks[1];
                let t = match what {
                    "reward" => &mut c.reward,
                    "prev_reward" => &mut c.prev_reward,
                    "behaviour_value" => &mut c.behaviour_value,
                    "behaviour_log_prob" => &mut c.behaviour_log_prob,
                    "h0" => &mut c.h0,
                    _ => &mut c.obs,
                };
                set_f32(t, 1, value);
            },
            "out_of_range",
        );
        assert!(
            err.to_string().contains(&format!("chunks[1].{what}"))
                && err.to_string().contains("flat index 1"),
            "{what} = {value}: {err}"
        );
    }
    // The bounds themselves are accepted.
    let mut b = base();
    set_f32(&mut b.chunks[0].reward, 0, -MAX_ABS_STEP_REWARD);
    set_f32(&mut b.chunks[0].behaviour_value, 0, MAX_ABS_VALUE);
    check(b, &fixture().expect).expect("values at the bounds are accepted");

    // Header values.
    rejected(|b| header(b).importance_weight = 1e300, "out_of_range");
    rejected(
        |b| header(b).importance_weight = MAX_IMPORTANCE_WEIGHT * 2.0,
        "out_of_range",
    );
    rejected(|b| header(b).meta_return = 1e300, "out_of_range");
    let err = rejected(|b| header(b).meta_return += 1.0, "inconsistent");
    assert!(err.to_string().contains("meta_return"), "{err}");
    rejected(
        |b| header(b).episodes[0].vessels[0].episode_return = 1e300,
        "out_of_range",
    );
    rejected(|b| header(b).episodes[0].duration_s = 1e300, "out_of_range");
    rejected(
        |b| header(b).episodes[0].vessels[0].path_length_m = 1e300,
        "out_of_range",
    );
    // z of another length than the generator's.
    let err = rejected(|b| header(b).z.push(0.5), "inconsistent");
    assert!(err.to_string().contains("dimensions"), "{err}");
    rejected(|b| header(b).z = vec![0.5; 100_000], "inconsistent");
    rejected(|b| header(b).z.pop().map(|_| ()).unwrap(), "inconsistent");
    // More episodes than a task has.
    rejected(
        |b| {
            let e = header(b).episodes[0].clone();
            let n = fixture().expect.max_episodes;
            header(b).episodes = vec![e; n + 1];
        },
        "too_large",
    );
    // An episode with more vessels than the run's slots.
    rejected(
        |b| {
            let v = header(b).episodes[0].vessels[0].clone();
            let n = fixture().expect.n_vessels;
            header(b).episodes[0].vessels = vec![v; n + 1];
        },
        "inconsistent",
    );
}

// ----------------------------------------------------------------------------------------------
// Tasks and policy snapshots
// ----------------------------------------------------------------------------------------------

#[test]
fn tasks_round_trip_with_an_equal_scenario() {
    let env = EnvConfig::default();
    let mut sched = common::scheduler(&env);
    let names: Vec<String> = sched
        .generator()
        .dims()
        .iter()
        .map(|d| d.name.to_string())
        .collect();
    for _ in 0..5 {
        let spec = sched.lease(0).unwrap();
        let t = through_bytes(&task_to_proto(&spec, "water-area-a", &names, 7, 123_456));
        assert_eq!(t.task_id, spec.task_id);
        assert_eq!(t.generator, "water-area-a");
        assert_eq!(t.z_names, names);
        assert_eq!(t.policy_version, 7);
        assert_eq!(t.lease_deadline_unix_ms, 123_456);
        let back = task_from_proto(&t, &env).unwrap();
        assert_eq!(back, spec);
        assert_eq!(*back.scenario, *spec.scenario);
    }
}

#[test]
fn bad_tasks_are_rejected() {
    let env = EnvConfig::default();
    let mut sched = common::scheduler(&env);
    let spec = sched.lease(0).unwrap();
    let good = task_to_proto(&spec, "water-area-a", &[], 0, 0);
    let reject = |change: &dyn Fn(&mut v1::Task)| {
        let mut t = good.clone();
        change(&mut t);
        task_from_proto(&t, &env).unwrap_err()
    };
    let err = reject(&|t| t.scenario_toml = "name = 3\n[area\n".into());
    assert_eq!(err.reason(), "scenario");
    assert_eq!(err.to_status().code(), tonic::Code::InvalidArgument);
    assert!(
        err.to_string().contains(&format!("task {}", spec.task_id)),
        "{err}"
    );
    // Parses, but does not validate: a vessel type the env config does not know.
    let err = reject(&|t| {
        assert!(t.scenario_toml.lines().any(|l| l.starts_with("type = ")));
        t.scenario_toml = t
            .scenario_toml
            .lines()
            .map(|l| {
                if l.starts_with("type = ") {
                    "type = \"submarine\""
                } else {
                    l
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
    });
    assert_eq!(err.reason(), "scenario", "{err}");
    assert_eq!(reject(&|t| t.scenario_toml.clear()).reason(), "missing");
    assert_eq!(reject(&|t| t.z[0] = 2.0).reason(), "out_of_range");
    assert_eq!(reject(&|t| t.z[1] = f64::NAN).reason(), "non_finite");
    assert_eq!(
        reject(&|t| t.importance_weight = 0.0).reason(),
        "out_of_range"
    );
    assert_eq!(reject(&|t| t.episodes = 0).reason(), "out_of_range");
    assert_eq!(
        reject(&|t| t.z_names = vec!["only-one".into()]).reason(),
        "inconsistent"
    );
}

#[test]
fn snapshots_round_trip_and_check_their_version() {
    let env = EnvConfig::default();
    let w = common::weights(&env);
    let s = through_bytes(&snapshot_of(&w, 12, 1_700_000_000_000));
    assert_eq!(s.policy_version, common::POLICY_VERSION);
    assert_eq!(s.updates, 12);
    assert_eq!(s.published_unix_ms, 1_700_000_000_000);
    assert_eq!(weights_of(&s).unwrap(), w);

    let mut wrong = s.clone();
    wrong.policy_version += 1;
    let err = weights_of(&wrong).unwrap_err();
    assert_eq!(err.reason(), "inconsistent");
    assert!(err.to_string().contains("version"), "{err}");

    let mut corrupt = s.clone();
    corrupt.weights[0] ^= 0xFF;
    assert_eq!(weights_of(&corrupt).unwrap_err().reason(), "inconsistent");
    let mut truncated = s.clone();
    truncated.weights.truncate(truncated.weights.len() - 1);
    assert!(weights_of(&truncated).is_err());
    let mut empty = s;
    empty.weights.clear();
    assert_eq!(weights_of(&empty).unwrap_err().reason(), "missing");
}
