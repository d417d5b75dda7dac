//! Hostile calls to a real scheduler and learner on loopback (issue 12, items 2 and 4): other
//! workers' leases, replays, fabricated versions, oversized strings and lists, stalled and
//! oversized streams, floods of leases, streams and worker ids, bad `Act` inputs, and random
//! bytes to every RPC. Each case asserts its status code and that neither the scheduler's
//! state nor the learner's ingest counters moved; between cases an honest worker (this test,
//! running real meta-rollouts of its own leases) pushes and reports, and training goes on.
//!
//! The load test runs 8 gRPC worker processes while hostile clients hammer both services and
//! checks that memory stays flat and honest clients never see INTERNAL. The suite runs it for
//! 10 s; the 60-s run of the issue is
//! `cargo test -p sacmrl --test hostile -- --ignored --nocapture load_for_60_s`.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tonic::Code;

use common::*;
use sacmrl_proto::v1;
use sacmrl_rollout::MetaRollout;

/// What a hostile call may change: nothing of these.
#[derive(Debug, Clone, PartialEq)]
struct Observed {
    scheduler: v1::SchedulerState,
    ingested: u64,
    episodes: u64,
    vessel_steps: u64,
    agent_steps: u64,
}

fn observe(rt: &tokio::runtime::Runtime, saddr: &str, laddr: &str) -> Observed {
    let st = status(rt, laddr).expect("learner status");
    Observed {
        scheduler: scheduler_state(rt, saddr).expect("scheduler state"),
        ingested: st.meta_rollouts_ingested,
        episodes: st.episodes,
        vessel_steps: st.vessel_steps,
        agent_steps: st.agent_steps,
    }
}

type Call<'a> = Box<dyn Fn() -> Result<(), tonic::Status> + 'a>;

struct Case<'a> {
    what: String,
    /// The status the call must get (`Code::Ok`: it succeeds, and changes nothing).
    code: Code,
    call: Call<'a>,
}

fn case<'a>(what: &str, code: Code, call: impl Fn() -> Result<(), tonic::Status> + 'a) -> Case<'a> {
    Case {
        what: what.into(),
        code,
        call: Box::new(call),
    }
}

/// Bytes that are never a protobuf message: field number 0 with the invalid wire type 7,
/// then seeded random bytes.
fn garbage(seed: u64) -> Vec<u8> {
    // SplitMix64 bytes.
    let mut x = seed;
    let mut b = vec![0x07u8];
    b.extend((0..64).map(|_| {
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as u8
    }));
    b
}

const RPCS: [&str; 12] = [
    "/sacmrl.v1.Scheduler/Lease",
    "/sacmrl.v1.Scheduler/Report",
    "/sacmrl.v1.Scheduler/Abandon",
    "/sacmrl.v1.Scheduler/GetState",
    "/sacmrl.v1.Scheduler/CheckTask",
    "/sacmrl.v1.Scheduler/GetRunConfig",
    "/sacmrl.v1.Learner/PushTrajectories",
    "/sacmrl.v1.Learner/WatchPolicy",
    "/sacmrl.v1.Learner/GetPolicy",
    "/sacmrl.v1.Learner/Act",
    "/sacmrl.v1.Learner/GetStatus",
    "/sacmrl.v1.Learner/Heartbeat",
];

fn set_all(t: &mut Option<v1::Tensor>, value: f32) {
    let t = t.as_mut().unwrap();
    for i in 0..t.data.len() / 4 {
        t.data[i * 4..i * 4 + 4].copy_from_slice(&value.to_le_bytes());
    }
}

/// A valid `Act` request for `v` slots of one environment.
fn act_request(v: usize, o: usize, h: usize) -> v1::ActRequest {
    v1::ActRequest {
        n_envs: 1,
        n_vessels: v as u32,
        obs: Some(sacmrl_proto::f32_tensor(&[1, v, o], &vec![0.1; v * o])),
        prev_action: Some(sacmrl_proto::i64_tensor(&[1, v], &vec![-1; v])),
        prev_reward: Some(sacmrl_proto::f32_tensor(&[1, v], &vec![0.0; v])),
        prev_done: Some(sacmrl_proto::f32_tensor(&[1, v], &vec![0.0; v])),
        comm_mask: Some(sacmrl_proto::f32_tensor(&[1, v, v], &vec![0.0; v * v])),
        h: Some(sacmrl_proto::f32_tensor(&[1, v, h], &vec![0.0; v * h])),
        seed: 1,
        ..Default::default()
    }
}

fn pushed_as(m: &MetaRollout, worker: &str) -> Vec<v1::TrajectoryMessage> {
    sacmrl_proto::messages_of(m, worker, 0)
}

/// Opens `n` push streams that send a header and stall, waits until the learner holds them,
/// then runs `then`; returns what the stalled streams got in the end.
async fn with_stalled_streams<T>(
    laddr: &str,
    header: v1::TrajectoryMessage,
    n: usize,
    then: impl std::future::Future<Output = T>,
) -> (T, Vec<Code>) {
    let mut senders = Vec::new();
    let mut calls = Vec::new();
    for _ in 0..n {
        let (tx, rx) = tokio::sync::mpsc::channel::<v1::TrajectoryMessage>(4);
        tx.send(header.clone()).await.unwrap();
        let mut c = learner_client(laddr);
        calls.push(tokio::spawn(async move {
            c.push_trajectories(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .map(|_| ())
        }));
        senders.push(tx);
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let out = then.await;
    let mut codes = Vec::new();
    for c in calls {
        codes.push(match c.await.unwrap() {
            Ok(()) => Code::Ok,
            Err(s) => s.code(),
        });
    }
    drop(senders);
    (out, codes)
}

#[test]
fn hostile_calls_are_refused_change_nothing_and_training_goes_on() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("hostile");
    let rt = rt();
    let _enter = rt.enter();
    let (s_proc, saddr) = start_scheduler_with_args(
        d,
        &cfg,
        600_000,
        &run,
        &["--max-leases-per-worker", "32", "--max-leases", "160"],
    );
    let (l_proc, laddr) = start_learner_with_args(
        d,
        &cfg,
        &saddr,
        &run,
        // A liveness window longer than the test, so the 1,024 fake heartbeats below stay
        // registered however slowly a loaded machine sends them.
        &[
            "--max-push-streams",
            "4",
            "--push-idle-timeout-ms",
            "1500",
            "--worker-timeout-ms",
            "600000",
            "--max-concurrent-acts",
            "2",
        ],
    );
    let (saddr, laddr) = (saddr.as_str(), laddr.as_str());

    // The honest worker: real meta-rollouts of its own leases ("test"), pushed and reported.
    let (first, rc) = make_rollouts(&rt, saddr, laddr, 6);
    let pending = std::cell::RefCell::new(first);
    let honest_pushes = std::cell::Cell::new(0u64);
    let honest_step = || {
        let m = {
            let mut p = pending.borrow_mut();
            if p.is_empty() {
                *p = make_rollouts(&rt, saddr, laddr, 4).0;
            }
            p.remove(0)
        };
        match push(&rt, laddr, msgs(&m)) {
            Ok(_) => {}
            // Made before an update and now too old: still reported, as a worker does.
            Err(s) if s.code() == Code::FailedPrecondition && s.message().contains("lags") => {}
            Err(s) => panic!("an honest push was refused: {s:?}"),
        }
        report(&rt, saddr, &m, "test").expect("an honest report");
        honest_pushes.set(honest_pushes.get() + 1);
        m
    };
    let admitted = honest_step();
    // A task leased to the honest worker and not reported yet: what others try to take over.
    // The honest worker pushes and reports it at the end.
    let victim = pending.borrow_mut().remove(0);
    let (v, o, h) = (
        rc.max_vessels as usize,
        rc.obs_dim as usize,
        victim.chunks[0].hidden,
    );
    let big = "x".repeat(1 << 20);

    let report_req = |task_id: u64, worker: &str| v1::ReportRequest {
        task_id,
        meta_return: victim.meta_return,
        worker_id: worker.into(),
        policy_version: 0,
        episodes: victim
            .episodes
            .iter()
            .map(sacmrl_proto::episode_to_proto)
            .collect(),
    };
    let sched_call = |f: &dyn Fn(
        &mut v1::scheduler_client::SchedulerClient<sacmrl_runtime::Channel>,
    ) -> Result<(), tonic::Status>| {
        let mut c = scheduler_client(saddr);
        f(&mut c)
    };
    let lease = |worker: String, n: u32| {
        let mut c = scheduler_client(saddr);
        rt.block_on(c.lease(v1::LeaseRequest {
            worker_id: worker,
            max_tasks: n,
        }))
        .map(|r| r.into_inner().tasks)
    };
    let push_msgs = |m: Vec<v1::TrajectoryMessage>| push(&rt, laddr, m).map(|_| ());
    let act = |req: v1::ActRequest| {
        let mut c = learner_client(laddr);
        rt.block_on(c.act(req)).map(|_| ())
    };
    let heartbeat = |id: String, transport: &str| {
        let mut c = learner_client(laddr);
        rt.block_on(c.heartbeat(v1::WorkerHeartbeat {
            worker_id: id,
            transport: transport.into(),
            ..Default::default()
        }))
        .map(|_| ())
    };

    let mut cases: Vec<Case<'_>> = vec![
        // --- Scheduler: identities, strings, lists ---
        case(
            "Lease with an empty worker id",
            Code::InvalidArgument,
            || lease(String::new(), 1).map(|_| ()),
        ),
        case(
            "Lease with a 1 MiB worker id",
            Code::InvalidArgument,
            || lease(big.clone(), 1).map(|_| ()),
        ),
        case(
            "Lease with a control character in the worker id",
            Code::InvalidArgument,
            || lease("a\nb".into(), 1).map(|_| ()),
        ),
        case("Lease of 65 tasks", Code::InvalidArgument, || {
            lease("greedy".into(), 65).map(|_| ())
        }),
        // --- Scheduler: ownership, versions, outcomes ---
        case(
            "Report of another worker's lease",
            Code::FailedPrecondition,
            || {
                sched_call(&|c| {
                    rt.block_on(c.report(report_req(victim.task_id, "mallory")))
                        .map(|_| ())
                })
            },
        ),
        case("Report of a task id never leased", Code::NotFound, || {
            sched_call(&|c| {
                rt.block_on(c.report(report_req(123_456_789, "test")))
                    .map(|_| ())
            })
        }),
        case("Report of an already reported task", Code::NotFound, || {
            report(&rt, saddr, &admitted, "test").map(|_| ())
        }),
        case(
            "Report with policy version 2^64-1",
            Code::FailedPrecondition,
            || {
                let mut r = report_req(victim.task_id, "test");
                r.policy_version = u64::MAX;
                sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
            },
        ),
        case("Report with meta_return NaN", Code::InvalidArgument, || {
            let mut r = report_req(victim.task_id, "test");
            r.meta_return = f64::NAN;
            sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
        }),
        case(
            "Report with meta_return 1e300",
            Code::InvalidArgument,
            || {
                let mut r = report_req(victim.task_id, "test");
                r.meta_return = 1e300;
                sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
            },
        ),
        case("Report with outcome 99", Code::InvalidArgument, || {
            let mut r = report_req(victim.task_id, "test");
            r.episodes[0].vessels[0].outcome = 99;
            sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
        }),
        case(
            "Report with a 1 MiB vessel name",
            Code::InvalidArgument,
            || {
                let mut r = report_req(victim.task_id, "test");
                r.episodes[0].vessels[0].name = big.clone();
                sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
            },
        ),
        case("Report with 1,000 episodes", Code::InvalidArgument, || {
            let mut r = report_req(victim.task_id, "test");
            r.episodes = vec![r.episodes[0].clone(); 1000];
            sched_call(&|c| rt.block_on(c.report(r.clone())).map(|_| ()))
        }),
        case(
            "Report with a 1 MiB worker id",
            Code::InvalidArgument,
            || {
                sched_call(&|c| {
                    rt.block_on(c.report(report_req(victim.task_id, &big)))
                        .map(|_| ())
                })
            },
        ),
        case(
            "Abandon of another worker's lease releases nothing",
            Code::Ok,
            || {
                sched_call(&|c| {
                    let r = rt
                        .block_on(c.abandon(v1::AbandonRequest {
                            task_ids: vec![victim.task_id],
                            worker_id: "mallory".into(),
                        }))?
                        .into_inner();
                    assert_eq!(r.released, 0);
                    Ok(())
                })
            },
        ),
        case(
            "Abandon with a 1 MiB worker id",
            Code::InvalidArgument,
            || {
                sched_call(&|c| {
                    rt.block_on(c.abandon(v1::AbandonRequest {
                        task_ids: vec![victim.task_id],
                        worker_id: big.clone(),
                    }))
                    .map(|_| ())
                })
            },
        ),
        case("Abandon of 100,000 task ids", Code::InvalidArgument, || {
            sched_call(&|c| {
                rt.block_on(c.abandon(v1::AbandonRequest {
                    task_ids: (0..100_000).collect(),
                    worker_id: "test".into(),
                }))
                .map(|_| ())
            })
        }),
        // --- Learner: ownership and idempotence of pushes ---
        case(
            "Push of another worker's lease",
            Code::FailedPrecondition,
            || push_msgs(pushed_as(&victim, "mallory")),
        ),
        case(
            "Push whose z is not the lease's",
            Code::FailedPrecondition,
            || {
                let mut m = msgs(&victim);
                let z = &mut header_mut(&mut m).z;
                let last = z.len() - 1;
                z[last] = if z[last] > 0.5 { 0.1 } else { 0.9 };
                push_msgs(m)
            },
        ),
        case(
            "Push whose importance weight is not the lease's",
            Code::FailedPrecondition,
            || {
                let mut m = msgs(&victim);
                header_mut(&mut m).importance_weight *= 7.0;
                push_msgs(m)
            },
        ),
        case(
            "Second push of an admitted task",
            Code::AlreadyExists,
            || push_msgs(msgs(&admitted)),
        ),
        case(
            "Push with policy version 2^64-1",
            Code::FailedPrecondition,
            || {
                let mut m = msgs(&victim);
                header_mut(&mut m).newest_policy_version = u64::MAX;
                push_msgs(m)
            },
        ),
        case(
            "Push whose chunk names another task",
            Code::InvalidArgument,
            || {
                let mut m = msgs(&victim);
                chunk_mut(&mut m, 0).task_id = admitted.task_id;
                push_msgs(m)
            },
        ),
        case("Push with a 1 MiB worker id", Code::InvalidArgument, || {
            push_msgs(pushed_as(&victim, &big))
        }),
        case(
            "Push with a 300-byte vessel name",
            Code::InvalidArgument,
            || {
                let mut m = msgs(&victim);
                header_mut(&mut m).episodes[0].vessels[0].name = "v".repeat(300);
                push_msgs(m)
            },
        ),
        case("Push with outcome 99", Code::InvalidArgument, || {
            let mut m = msgs(&victim);
            header_mut(&mut m).episodes[0].vessels[0].outcome = 99;
            push_msgs(m)
        }),
        case(
            "Push stream over the byte limit (1 MiB chunks)",
            Code::ResourceExhausted,
            || {
                let mut m = msgs(&victim);
                for i in 0..victim.chunks.len() {
                    chunk_mut(&mut m, i).obs.as_mut().unwrap().data = vec![0; 1 << 20];
                }
                let extra = m[1].clone();
                m.extend(std::iter::repeat_n(extra, 4));
                push_msgs(m)
            },
        ),
        case(
            "Push stream that sends a header and stalls",
            Code::DeadlineExceeded,
            || {
                let header = msgs(&victim).remove(0);
                let (_, codes) = rt.block_on(with_stalled_streams(laddr, header, 1, async {}));
                match codes[0] {
                    Code::Ok => Ok(()),
                    c => Err(tonic::Status::new(c, "stalled")),
                }
            },
        ),
        case(
            "A fifth concurrent push stream (limit 4)",
            Code::ResourceExhausted,
            || {
                let header = msgs(&victim).remove(0);
                let (fifth, codes) = rt.block_on(with_stalled_streams(laddr, header, 4, async {
                    let mut c = learner_client(laddr);
                    c.push_trajectories(tokio_stream::iter(msgs(&victim))).await
                }));
                assert!(
                    codes.iter().all(|&c| c == Code::DeadlineExceeded),
                    "the stalled streams are cancelled: {codes:?}"
                );
                fifth.map(|_| ())
            },
        ),
        // --- Learner: heartbeats, status, policy ---
        case(
            "Heartbeat with a 9 MiB worker id",
            Code::InvalidArgument,
            || heartbeat("h".repeat(9 << 20), "grpc"),
        ),
        case(
            "Heartbeat with an empty worker id",
            Code::InvalidArgument,
            || heartbeat(String::new(), "grpc"),
        ),
        case(
            "Heartbeat with an unknown transport",
            Code::InvalidArgument,
            || heartbeat("w1".into(), &"t".repeat(1000)),
        ),
        case("GetPolicy of version 2^64-1", Code::NotFound, || {
            let mut c = learner_client(laddr);
            rt.block_on(c.get_policy(v1::GetPolicyRequest {
                policy_version: u64::MAX,
            }))
            .map(|_| ())
        }),
        case(
            "WatchPolicy with a 1 MiB worker id",
            Code::InvalidArgument,
            || {
                let mut c = learner_client(laddr);
                rt.block_on(c.watch_policy(v1::WatchPolicyRequest {
                    after_version: 0,
                    worker_id: big.clone(),
                }))
                .map(|_| ())
            },
        ),
        // --- Learner: Act ---
        case("Act with h = 3e38", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.h, 3e38);
            act(r)
        }),
        case("Act with prev_done 0.5", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.prev_done, 0.5);
            act(r)
        }),
        case("Act with comm_mask 1e30", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.comm_mask, 1e30);
            act(r)
        }),
        case("Act with obs 1e30", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.obs, 1e30);
            act(r)
        }),
        case("Act with prev_reward -1e30", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.prev_reward, -1e30);
            act(r)
        }),
        case("Act with prev_action 7", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            r.prev_action = Some(sacmrl_proto::i64_tensor(&[1, v], &vec![7; v]));
            act(r)
        }),
        case(
            "Act with 8,192 vessels (the model has far fewer)",
            Code::InvalidArgument,
            || {
                let mut r = act_request(v, o, h);
                r.n_vessels = 8192;
                act(r)
            },
        ),
        case(
            "Act with 2^32-1 environments",
            Code::ResourceExhausted,
            || {
                let mut r = act_request(v, o, h);
                r.n_envs = u32::MAX;
                act(r)
            },
        ),
        case("Act with a NaN observation", Code::InvalidArgument, || {
            let mut r = act_request(v, o, h);
            set_all(&mut r.obs, f32::NAN);
            act(r)
        }),
    ];
    // Random bytes to every RPC.
    let rt_ref = &rt;
    for (i, &path) in RPCS.iter().enumerate() {
        let target = if path.contains("Scheduler") {
            saddr
        } else {
            laddr
        };
        cases.push(case(
            &format!("random bytes to {path}"),
            Code::InvalidArgument,
            move || {
                rt_ref
                    .block_on(raw_call(target, path, garbage(i as u64)))
                    .map(|_| ())
            },
        ));
    }

    let mut counted = 0;
    for (i, c) in cases.iter().enumerate() {
        let before = observe(&rt, saddr, laddr);
        let got = (c.call)();
        let code = match &got {
            Ok(()) => Code::Ok,
            Err(s) => s.code(),
        };
        assert_eq!(code, c.code, "{}: {got:?}", c.what);
        if let Err(s) = &got {
            assert!(!s.message().is_empty(), "{}: an empty message", c.what);
            assert!(
                s.message().len() < 2048,
                "{}: the message echoes the input ({} bytes)",
                c.what,
                s.message().len()
            );
        }
        let after = observe(&rt, saddr, laddr);
        assert_eq!(before, after, "{} changed the services' state", c.what);
        counted += 1;
        // The honest worker goes on between hostile calls.
        if i % 6 == 5 {
            honest_step();
        }
    }

    // Caps that need filling first: per worker, in total, and registered heartbeat workers.
    let greedy: Vec<v1::Task> = lease("greedy".into(), 32).unwrap();
    assert_eq!(greedy.len(), 32);
    let before = observe(&rt, saddr, laddr);
    let e = lease("greedy".into(), 1).unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("per worker"), "{}", e.message());
    assert_eq!(before, observe(&rt, saddr, laddr), "a refused lease");
    let mut fillers = Vec::new();
    for i in 0.. {
        match lease(format!("filler-{i}"), 32) {
            Ok(t) => fillers.push((format!("filler-{i}"), t)),
            Err(e) => {
                assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
                assert!(e.message().contains("outstanding"), "{}", e.message());
                break;
            }
        }
    }
    let outstanding = scheduler_state(&rt, saddr).unwrap().outstanding;
    assert_eq!(outstanding, 160, "the total cap");
    let before = observe(&rt, saddr, laddr);
    let e = lease("newcomer".into(), 1).unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert_eq!(before, observe(&rt, saddr, laddr), "a refused lease");
    counted += 2;
    // The hoarders give back; the honest worker leases again.
    let mut c = scheduler_client(saddr);
    for (id, tasks) in fillers
        .into_iter()
        .chain(std::iter::once(("greedy".to_string(), greedy)))
    {
        let r = rt
            .block_on(c.abandon(v1::AbandonRequest {
                task_ids: tasks.iter().map(|t| t.task_id).collect(),
                worker_id: id,
            }))
            .unwrap()
            .into_inner();
        assert_eq!(r.released as usize, tasks.len());
    }
    honest_step();

    // 1,024 fake heartbeat ids fill the table; the next is refused, the registered honest
    // worker stays, and GetStatus stays small.
    heartbeat("test".into(), "grpc").unwrap();
    rt.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        // One TLS channel for all of them (a handshake each would be 1,023 handshakes).
        let client = learner_client(laddr);
        for i in 0..1023 {
            let mut c = client.clone();
            set.spawn(async move {
                c.heartbeat(v1::WorkerHeartbeat {
                    worker_id: format!("fake-{i:04}-{}", "f".repeat(100)),
                    transport: "external".into(),
                    ..Default::default()
                })
                .await
            });
        }
        while let Some(r) = set.join_next().await {
            r.unwrap().expect("room for 1,024 workers");
        }
    });
    let e = heartbeat("fake-one-more".into(), "external").unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    heartbeat("test".into(), "grpc").expect("a registered worker keeps beating");
    let st = status(&rt, laddr).unwrap();
    assert_eq!(st.workers, 1024);
    assert!(st.worker_list.len() <= sacmrl_proto::limits::MAX_STATUS_WORKERS);
    let size = prost::Message::encoded_len(&st);
    assert!(size < 128 << 10, "GetStatus is {size} bytes");
    counted += 2;

    // A flood of valid Act calls from 8 connections at once: each is answered (OK) or refused
    // at once (RESOURCE_EXHAUSTED, over `--max-concurrent-acts 2` computing), never INTERNAL,
    // and the learner stays healthy.
    let version = status(&rt, laddr).unwrap().policy_version;
    let (ok, busy) = rt.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        for _ in 0..8 {
            let client = learner_client(laddr);
            for _ in 0..64 {
                let mut c = client.clone();
                let mut req = act_request(v, o, h);
                req.policy_version = version;
                set.spawn(async move { c.act(req).await.map(|_| ()) });
            }
        }
        let (mut ok, mut busy) = (0, 0);
        while let Some(r) = set.join_next().await {
            match r.unwrap() {
                Ok(()) => ok += 1,
                Err(s) if s.code() == Code::ResourceExhausted => busy += 1,
                Err(s) => panic!("a flooded Act: {s:?}"),
            }
        }
        (ok, busy)
    });
    assert!(ok > 0, "no Act of the flood was answered");
    assert!(busy > 0, "512 Act calls at once never found 2 computing");
    assert_eq!(health(&rt, laddr), Some(1));
    println!("Act flood: 512 calls, {ok} answered, {busy} refused as busy");
    counted += 1;

    // Training went on: honest pushes were taken and made updates, and the task others tried
    // to take over is still the honest worker's to push and report.
    honest_step();
    honest_step();
    match push(&rt, laddr, msgs(&victim)) {
        Ok(_) => {}
        Err(s) if s.code() == Code::FailedPrecondition && s.message().contains("lags") => {}
        Err(s) => panic!("the honest push of the contested task: {s:?}"),
    }
    report(&rt, saddr, &victim, "test").expect("the honest report of the contested task");
    let st = wait_for(
        "an update from the honest pushes",
        Duration::from_secs(120),
        || status(&rt, laddr).filter(|s| s.policy_version >= 1),
    );
    assert!(st.meta_rollouts_ingested >= 4, "{st:?}");
    assert_eq!(health(&rt, laddr), Some(1));
    assert_eq!(health(&rt, saddr), Some(1));
    for r in [
        "not_lease_owner",
        "lease_mismatch",
        "duplicate_task",
        "busy",
        "timeout",
    ] {
        assert!(rejected(&st, r) >= 1, "{r}: {:?}", st.rejected);
    }
    // No log line echoed the megabyte strings.
    for p in [&s_proc, &l_proc] {
        let len = std::fs::metadata(&p.log).unwrap().len();
        assert!(len < 512 << 10, "{} log is {len} bytes", p.name);
    }
    println!(
        "hostile cases: {counted}, honest meta-rollouts pushed: {}",
        honest_pushes.get()
    );
    assert!(counted >= 40, "{counted} cases");
}

/// Runs the load for `seconds` and prints what it measured.
fn hostile_load(seconds: u64) {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("load");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let _enter = rt.enter();
    let (s_proc, saddr) = start_scheduler_with_args(d, &cfg, 60_000, &run, &[]);
    let (l_proc, laddr) =
        start_learner_with_args(d, &cfg, &saddr, &run, &["--push-idle-timeout-ms", "2000"]);
    let workers: Vec<Proc> = (0..8)
        .map(|i| start_worker(d, &saddr, &laddr, "grpc", &format!("honest-{i}")))
        .collect();
    wait_for("the first meta-rollouts", Duration::from_secs(120), || {
        status(&rt, &laddr).filter(|s| s.meta_rollouts_ingested >= 4)
    });
    let rss = || (rss_kib(l_proc.pid()), rss_kib(s_proc.pid()));
    let (l0, s0) = rss();
    let issued0 = scheduler_state(&rt, &saddr).unwrap().issued;
    let ingested0 = status(&rt, &laddr).unwrap().meta_rollouts_ingested;
    let started = Instant::now();
    let until = started + Duration::from_secs(seconds);
    let hostile_calls = Arc::new(AtomicU64::new(0));

    // Hostile clients: lease floods under many ids, reports and abandons of others' leases,
    // random bytes, stalled and oversized streams, fake heartbeats, bad Act calls.
    let mut hostile = Vec::new();
    for k in 0..4u64 {
        let (saddr, laddr, calls) = (saddr.clone(), laddr.clone(), hostile_calls.clone());
        hostile.push(rt.spawn(async move {
            let mut s = scheduler_client(&saddr);
            let mut l = learner_client(&laddr);
            let mut i = 0u64;
            while Instant::now() < until {
                i += 1;
                // 4 × 10 ids at the per-worker cap stay below the total cap.
                let id = format!("hostile-{k}-{}", i % 10);
                let _ = s
                    .lease(v1::LeaseRequest {
                        worker_id: id.clone(),
                        max_tasks: 64,
                    })
                    .await;
                let _ = s
                    .report(v1::ReportRequest {
                        task_id: i,
                        meta_return: 1.0,
                        worker_id: id.clone(),
                        policy_version: u64::MAX,
                        episodes: vec![],
                    })
                    .await;
                let _ = s
                    .abandon(v1::AbandonRequest {
                        task_ids: (i..i + 64).collect(),
                        worker_id: id.clone(),
                    })
                    .await;
                let _ = raw_call(&laddr, RPCS[6 + (i as usize % 6)], garbage(i)).await;
                let _ = raw_call(&saddr, RPCS[i as usize % 6], garbage(i)).await;
                let _ = l
                    .heartbeat(v1::WorkerHeartbeat {
                        worker_id: format!("fake-{k}-{i}"),
                        transport: "external".into(),
                        ..Default::default()
                    })
                    .await;
                let _ = l
                    .act(v1::ActRequest {
                        n_envs: 1,
                        n_vessels: 8192,
                        ..Default::default()
                    })
                    .await;
                // A stream of a header and 3.9 MiB chunks that stalls.
                let (tx, rx) = tokio::sync::mpsc::channel(4);
                let _ = tx
                    .send(v1::TrajectoryMessage {
                        kind: Some(v1::trajectory_message::Kind::Header(
                            v1::MetaRolloutHeader {
                                task_id: i,
                                n_chunks: 32,
                                worker_id: id.clone(),
                                ..Default::default()
                            },
                        )),
                    })
                    .await;
                let chunk = v1::TrajectoryMessage {
                    kind: Some(v1::trajectory_message::Kind::Chunk(v1::TrajectoryChunk {
                        task_id: i,
                        obs: Some(v1::Tensor {
                            data: vec![0; 3_900_000],
                            ..Default::default()
                        }),
                        ..Default::default()
                    })),
                };
                let mut lc = l.clone();
                let stalled = tokio::spawn(async move {
                    lc.push_trajectories(tokio_stream::wrappers::ReceiverStream::new(rx))
                        .await
                });
                for _ in 0..2 {
                    let _ = tx.send(chunk.clone()).await;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
                drop(tx);
                let _ = stalled.await;
                calls.fetch_add(9, Ordering::Relaxed);
            }
        }));
    }
    // An honest probe: leases and gives back, timing each lease; never INTERNAL.
    let probe = {
        let saddr = saddr.clone();
        rt.spawn(async move {
            let mut s = scheduler_client(&saddr);
            let mut latencies = Vec::new();
            let mut codes = Vec::new();
            while Instant::now() < until {
                let t = Instant::now();
                match s
                    .lease(v1::LeaseRequest {
                        worker_id: "probe".into(),
                        max_tasks: 1,
                    })
                    .await
                {
                    Ok(r) => {
                        latencies.push(t.elapsed().as_secs_f64() * 1e3);
                        let ids = r.into_inner().tasks.iter().map(|t| t.task_id).collect();
                        if let Err(e) = s
                            .abandon(v1::AbandonRequest {
                                task_ids: ids,
                                worker_id: "probe".into(),
                            })
                            .await
                        {
                            codes.push(e.code());
                        }
                    }
                    Err(e) => codes.push(e.code()),
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            (latencies, codes)
        })
    };
    let mut peak = (0u64, 0u64);
    while Instant::now() < until {
        std::thread::sleep(Duration::from_millis(500));
        let (l, s) = rss();
        peak = (peak.0.max(l), peak.1.max(s));
    }
    let (mut latencies, codes) = rt.block_on(probe).unwrap();
    for h in hostile {
        rt.block_on(h).unwrap();
    }
    let seconds_run = started.elapsed().as_secs_f64();
    let (l1, s1) = rss();
    let issued1 = scheduler_state(&rt, &saddr).unwrap().issued;
    let st = status(&rt, &laddr).unwrap();
    assert!(
        codes.iter().all(|&c| c != Code::Internal),
        "the honest probe got {codes:?}"
    );
    assert!(!latencies.is_empty(), "the honest probe never got a lease");
    latencies.sort_by(f64::total_cmp);
    for w in &workers {
        let log = w.log_text();
        assert!(
            !log.contains("Internal"),
            "{} saw INTERNAL:\n{}",
            w.name,
            log.lines()
                .filter(|l| l.contains("Internal"))
                .take(5)
                .collect::<Vec<_>>()
                .join("\n")
        );
    }
    assert!(
        st.meta_rollouts_ingested > ingested0,
        "the honest workers' training went on: {st:?}"
    );
    // Flat memory: the peak stays within 64 MiB (or half) of the start.
    for (what, start, top) in [("learner", l0, peak.0), ("scheduler", s0, peak.1)] {
        assert!(
            top <= start + (start / 2).max(64 << 10),
            "{what} RSS went from {start} KiB to a peak of {top} KiB"
        );
    }
    println!(
        "load figures ({seconds_run:.1} s, 8 gRPC workers + 4 hostile clients): \
         leases/s {:.1} (all callers), honest probe Lease latency median {:.2} ms, p99 {:.2} \
         ms ({} leases), meta-rollouts ingested {}, hostile calls {}, learner RSS {} -> {} KiB \
         (peak {}), scheduler RSS {} -> {} KiB (peak {})",
        (issued1 - issued0) as f64 / seconds_run,
        latencies[latencies.len() / 2],
        latencies[(latencies.len() * 99 / 100).min(latencies.len() - 1)],
        latencies.len(),
        st.meta_rollouts_ingested - ingested0,
        hostile_calls.load(Ordering::Relaxed),
        l0,
        l1,
        peak.0,
        s0,
        s1,
        peak.1
    );
    drop(workers);
}

#[test]
fn load_for_10_s_keeps_memory_flat_and_honest_clients_served() {
    hostile_load(10);
}

/// The 60-s load test (too slow for the suite's 2 cores):
/// `cargo test -p sacmrl --test hostile -- --ignored --nocapture load_for_60_s`.
#[test]
#[ignore]
fn load_for_60_s_keeps_memory_flat_and_honest_clients_served() {
    hostile_load(60);
}
