//! Poisoned pushes to a real learner process: well-formed meta-rollouts of leased tasks whose
//! numbers would break an update (rewards 1e30, behaviour values 1e30, log-probs −3e38,
//! `meta_return` 1e300, NaN, a vessel count other than the run's, ...) are each refused with
//! INVALID_ARGUMENT at admission. The learner stays up and healthy, its policy version does not
//! move, every weight it publishes and checkpoints stays finite, and honest pushes afterwards
//! are still taken and trained on.

mod common;

use std::time::Duration;

use tonic::Code;

use common::*;
use sacmrl_proto::v1;
use sacmrl_rollout::MetaRollout;

fn set_f32_at(t: &mut Option<v1::Tensor>, value: f32) {
    // Every element: an honest value left anywhere must not hide the poisoned ones.
    let t = t.as_mut().unwrap();
    for i in 0..t.data.len() / 4 {
        t.data[i * 4..i * 4 + 4].copy_from_slice(&value.to_le_bytes());
    }
}

/// The chunks of `m` with only vessel slot 0 (self-consistent tensors of another slot count).
fn one_slot_chunks(m: &MetaRollout, msgs: &mut [v1::TrajectoryMessage]) {
    for (i, c) in m.chunks.iter().enumerate() {
        let (s, v, o, h) = (c.steps, c.n_vessels, c.obs_dim, c.hidden);
        let slot0 = |x: &[f32], per: usize| -> Vec<f32> {
            (0..s)
                .flat_map(|t| x[t * v * per..t * v * per + per].to_vec())
                .collect()
        };
        let slot0_i = |x: &[i64]| -> Vec<i64> { (0..s).map(|t| x[t * v]).collect() };
        let w = chunk_mut(msgs, i);
        w.n_vessels = 1;
        w.h0 = Some(sacmrl_proto::f32_tensor(&[1, h], &c.h0[..h]));
        w.obs = Some(sacmrl_proto::f32_tensor(&[s, 1, o], &slot0(&c.obs, o)));
        w.prev_action = Some(sacmrl_proto::i64_tensor(&[s, 1], &slot0_i(&c.prev_action)));
        w.action = Some(sacmrl_proto::i64_tensor(&[s, 1], &slot0_i(&c.action)));
        for (field, src) in [
            (&mut w.prev_reward, &c.prev_reward),
            (&mut w.prev_done, &c.prev_done),
            (&mut w.active, &c.active),
            (&mut w.behaviour_log_prob, &c.behaviour_log_prob),
            (&mut w.behaviour_value, &c.behaviour_value),
            (&mut w.reward, &c.reward),
            (&mut w.done, &c.done),
        ] {
            *field = Some(sacmrl_proto::f32_tensor(&[s, 1], &slot0(src, 1)));
        }
        w.comm_mask = Some(sacmrl_proto::f32_tensor(&[s, 1, 1], &vec![0.0; s]));
    }
}

fn all_finite(w: &sacmrl_infer::PolicyWeights) -> bool {
    w.tensors
        .values()
        .all(|t| t.data.iter().all(|x| x.is_finite()))
}

#[test]
fn poisoned_pushes_are_refused_and_the_learner_trains_on() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A checkpoint after every update: whatever got in would be checkpointed at once.
    let text = std::fs::read_to_string(fixture("cluster.toml"))
        .unwrap()
        .replace(
            "checkpoint_every_updates = 2",
            "checkpoint_every_updates = 1",
        );
    let cfg = d.join("poison.toml");
    std::fs::write(&cfg, text).unwrap();
    let run = unique_run_id("poison");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let (mut learner, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let (rollouts, rc) = make_rollouts(&rt, &saddr, &laddr, 8);
    let good = &rollouts[0];
    assert_eq!(good.chunks[0].n_vessels, rc.max_vessels as usize);

    type Poison<'a> = Box<dyn Fn(&mut Vec<v1::TrajectoryMessage>) + 'a>;
    let poisons: Vec<(&str, Poison<'_>)> = vec![
        (
            "rewards 1e30",
            Box::new(|m| set_f32_at(&mut chunk_mut(m, 0).reward, 1e30)),
        ),
        (
            "behaviour values 1e30",
            Box::new(|m| set_f32_at(&mut chunk_mut(m, 0).behaviour_value, 1e30)),
        ),
        (
            "behaviour log-probs -3e38",
            Box::new(|m| set_f32_at(&mut chunk_mut(m, 0).behaviour_log_prob, -3e38)),
        ),
        (
            "previous rewards 1e30",
            Box::new(|m| set_f32_at(&mut chunk_mut(m, 1).prev_reward, 1e30)),
        ),
        (
            "h0 1e30",
            Box::new(|m| set_f32_at(&mut chunk_mut(m, 1).h0, 1e30)),
        ),
        (
            "a NaN reward",
            Box::new(|m| set_f32(&mut chunk_mut(m, 1).reward, 0, f32::NAN)),
        ),
        (
            "a NaN behaviour value",
            Box::new(|m| set_f32(&mut chunk_mut(m, 0).behaviour_value, 2, f32::NAN)),
        ),
        (
            "meta_return 1e300",
            Box::new(|m| header_mut(m).meta_return = 1e300),
        ),
        (
            "meta_return NaN",
            Box::new(|m| header_mut(m).meta_return = f64::NAN),
        ),
        (
            "meta_return not the episodes' sum",
            Box::new(|m| header_mut(m).meta_return += 50.0),
        ),
        (
            "an episode return 1e300",
            Box::new(|m| header_mut(m).episodes[0].vessels[0].episode_return = 1e300),
        ),
        (
            "importance weight 1e300",
            Box::new(|m| header_mut(m).importance_weight = 1e300),
        ),
        (
            "100,000 z values",
            Box::new(|m| header_mut(m).z = vec![0.5; 100_000]),
        ),
        (
            "a vessel count other than the run's",
            Box::new(|m| one_slot_chunks(&rollouts[0], m)),
        ),
    ];
    for (what, poison) in &poisons {
        let mut m = msgs(good);
        poison(&mut m);
        let err = push(&rt, &laddr, m).expect_err(what);
        assert_eq!(
            err.code(),
            Code::InvalidArgument,
            "{what}: {}",
            err.message()
        );
    }
    // One of each poisoned kind at once, several times over: still nothing gets in.
    for r in &rollouts[1..5] {
        let mut m = msgs(r);
        set_f32_at(&mut chunk_mut(&mut m, 0).reward, 1e30);
        assert_eq!(
            push(&rt, &laddr, m).unwrap_err().code(),
            Code::InvalidArgument
        );
    }

    // The learner is up and healthy, nothing was queued, the version did not move.
    assert!(
        learner
            .child
            .as_mut()
            .unwrap()
            .try_wait()
            .unwrap()
            .is_none(),
        "the learner exited:\n{}",
        learner.log_text()
    );
    assert_eq!(health(&rt, &laddr), Some(1), "health is not SERVING");
    let st = status(&rt, &laddr).unwrap();
    assert_eq!(st.policy_version, 0);
    assert_eq!(st.meta_rollouts_ingested, 0, "{st:?}");
    let refused: u64 = ["out_of_range", "non_finite", "inconsistent"]
        .iter()
        .map(|r| rejected(&st, r))
        .sum();
    assert_eq!(refused, poisons.len() as u64 + 4, "{:?}", st.rejected);

    // Honest pushes afterwards, of the same tasks, are taken and trained on.
    for r in &rollouts[..4] {
        push(&rt, &laddr, msgs(r)).expect("an honest meta-rollout is taken");
    }
    let st = wait_for("an update", Duration::from_secs(120), || {
        status(&rt, &laddr).filter(|s| s.policy_version >= 1)
    });
    assert_eq!(st.meta_rollouts_ingested, 4);
    // Every published weight is finite; so is every checkpointed one.
    let snap = rt
        .block_on(learner_client(&laddr).get_policy(v1::GetPolicyRequest { policy_version: 0 }))
        .unwrap()
        .into_inner();
    let published = sacmrl_proto::weights_of(&snap).unwrap();
    assert!(published.policy_version >= 1);
    assert!(all_finite(&published), "a published weight is not finite");
    let run_dir = d.join("run");
    let checkpointed = wait_for(
        "the checkpoint of update 1",
        Duration::from_secs(60),
        || {
            sacmrl_train::checkpoint::read_weights(&run_dir)
                .ok()
                .filter(|w| w.policy_version >= 1)
        },
    );
    assert!(
        all_finite(&checkpointed),
        "a checkpointed weight is not finite"
    );
    assert!(
        !learner.log_text().contains("update skipped"),
        "{}",
        learner.log_text()
    );
    assert!(
        terminate_driving(&rt, &mut learner, Duration::from_secs(60)),
        "unclean exit"
    );
}
