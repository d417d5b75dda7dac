//! Bad input to a real learner process: every malformed, unknown, oversized or stale
//! meta-rollout gets a clear gRPC status, is counted by reason, and changes nothing else.

mod common;

use std::time::Duration;

use tonic::Code;

use common::*;
use sacmrl_proto::v1;

#[test]
fn each_bad_input_is_rejected_counted_and_changes_nothing() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // max_policy_lag = 0: after one update, a meta-rollout of version 0 is stale.
    let text = std::fs::read_to_string(fixture("cluster.toml"))
        .unwrap()
        .replace("max_policy_lag = 8", "max_policy_lag = 0");
    let cfg = d.join("bad-input.toml");
    std::fs::write(&cfg, text).unwrap();
    let run = unique_run_id("bad");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let (_l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");

    // Real meta-rollouts of leased tasks, made here with the learner's policy.
    let (rollouts, rc) = make_rollouts(&rt, &saddr, &laddr, 6);
    let good = &rollouts[0];
    assert!(
        good.chunks.len() >= 2,
        "the test needs a multi-chunk meta-rollout"
    );

    let expect_code = |what: &str, msgs: Vec<v1::TrajectoryMessage>, code: Code| {
        let err = push(&rt, &laddr, msgs).expect_err(what);
        assert_eq!(err.code(), code, "{what}: {}", err.message());
        assert!(!err.message().is_empty());
        err
    };

    // Wrong shape: obs with one step too few.
    let mut m = msgs(good);
    let c = chunk_mut(&mut m, 0);
    let obs = c.obs.as_mut().unwrap();
    let row = (obs.shape[1] * obs.shape[2] * 4) as usize;
    obs.shape[0] -= 1;
    obs.data.truncate(obs.data.len() - row);
    let e = expect_code("wrong shape", m, Code::InvalidArgument);
    assert!(e.message().contains("obs"), "{}", e.message());
    // A tensor of the wrong type.
    let mut m = msgs(good);
    chunk_mut(&mut m, 0).reward.as_mut().unwrap().dtype = v1::DType::DtypeI64 as i32;
    expect_code("wrong dtype", m, Code::InvalidArgument);
    // NaN and inf.
    let mut m = msgs(good);
    set_f32(&mut chunk_mut(&mut m, 1).obs, 3, f32::NAN);
    expect_code("NaN", m, Code::InvalidArgument);
    let mut m = msgs(good);
    set_f32(&mut chunk_mut(&mut m, 0).reward, 0, f32::INFINITY);
    expect_code("inf", m, Code::InvalidArgument);
    // The chunk count of the header disagrees (a truncated stream: nothing partial gets in).
    let mut m = msgs(good);
    m.pop();
    expect_code("truncated meta-rollout", m, Code::InvalidArgument);
    // An unknown task id.
    let mut m = msgs(good);
    header_mut(&mut m).task_id = 987_654_321;
    for i in 0..good.chunks.len() {
        chunk_mut(&mut m, i).task_id = 987_654_321;
    }
    expect_code("unknown task", m, Code::NotFound);
    // An oversized message.
    let mut m = msgs(good);
    chunk_mut(&mut m, 0).obs.as_mut().unwrap().data = vec![0; 5 << 20];
    expect_code("oversized", m, Code::ResourceExhausted);
    // A policy version from the future.
    let mut m = msgs(good);
    header_mut(&mut m).newest_policy_version = 1_000;
    expect_code("future version", m, Code::FailedPrecondition);
    // Bad Act input and an unknown policy version.
    let mut lc = learner_client(&laddr);
    let bad_act = rt.block_on(lc.act(v1::ActRequest {
        n_envs: 1,
        n_vessels: 2,
        obs: Some(sacmrl_proto::f32_tensor(&[1, 2, 3], &[0.0; 6])),
        ..Default::default()
    }));
    assert_eq!(bad_act.unwrap_err().code(), Code::InvalidArgument);
    let gone = rt.block_on(lc.get_policy(v1::GetPolicyRequest { policy_version: 77 }));
    assert_eq!(gone.unwrap_err().code(), Code::NotFound);

    // Nothing of that reached the queue.
    let st = status(&rt, &laddr).unwrap();
    assert_eq!(st.meta_rollouts_ingested, 0, "{st:?}");
    assert_eq!(st.policy_version, 0);
    for (reason, n) in [
        ("shape", 2), // the chunk above and the Act call
        ("dtype", 1),
        ("non_finite", 2),
        ("inconsistent", 1),
        ("unknown_task", 1),
        ("too_large", 1),
        ("future_policy_version", 1),
    ] {
        assert_eq!(rejected(&st, reason), n, "{reason}: {:?}", st.rejected);
    }

    // Four good ones make an update.
    for r in &rollouts[..4] {
        push(&rt, &laddr, msgs(r)).expect("a valid meta-rollout is taken");
    }
    wait_for("the first update", Duration::from_secs(120), || {
        status(&rt, &laddr).filter(|s| s.policy_version >= 1)
    });
    // A meta-rollout of version 0 now lags by 1 > max_policy_lag 0.
    let e = expect_code("stale", msgs(&rollouts[5]), Code::FailedPrecondition);
    assert!(e.message().contains("lags"), "{}", e.message());
    let st = status(&rt, &laddr).unwrap();
    assert_eq!(st.meta_rollouts_ingested, 4);
    assert_eq!(rejected(&st, "stale_policy_version"), 1);

    // Act with good input answers for every slot.
    let v = rc.max_vessels as usize;
    let o = rc.obs_dim as usize;
    let reply = rt
        .block_on(lc.act(v1::ActRequest {
            n_envs: 2,
            n_vessels: v as u32,
            obs: Some(sacmrl_proto::f32_tensor(&[2, v, o], &vec![0.1; 2 * v * o])),
            prev_action: Some(sacmrl_proto::i64_tensor(&[2, v], &vec![-1; 2 * v])),
            prev_reward: Some(sacmrl_proto::f32_tensor(&[2, v], &vec![0.0; 2 * v])),
            prev_done: Some(sacmrl_proto::f32_tensor(&[2, v], &vec![0.0; 2 * v])),
            seed: 3,
            ..Default::default()
        }))
        .unwrap()
        .into_inner();
    assert_eq!(reply.policy_version, st.policy_version);
    let actions = sacmrl_proto::read_i64(reply.action.as_ref(), "action", &[2, v]).unwrap();
    assert!(actions.iter().all(|a| (0..5).contains(a)));
}
