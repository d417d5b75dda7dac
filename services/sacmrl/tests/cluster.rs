//! The distributed actor-learner with real processes on loopback: the scheduler, the learner
//! and rollout workers of the `sacmrl` binary, over shared memory and gRPC.

mod common;

use std::time::Duration;

use common::*;

const T: Duration = Duration::from_secs(180);

#[test]
fn shm_and_grpc_workers_both_deliver_and_the_policy_version_advances() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("both");
    let (_s, saddr) = start_scheduler(d, &cfg, 60_000, &run);
    let (_l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let _w1 = start_worker(d, &saddr, &laddr, "shm", "shm-1");
    let _w2 = start_worker(d, &saddr, &laddr, "grpc", "grpc-1");
    let rt = rt();
    let _enter = rt.enter();
    let st = wait_for("both transports to deliver and 3 updates", T, || {
        status(&rt, &laddr).filter(|s| {
            s.meta_rollouts_by_shm > 0 && s.meta_rollouts_by_grpc > 0 && s.policy_version >= 3
        })
    });
    assert_eq!(st.workers, 2, "{st:?}");
    let transports: Vec<&str> = st
        .worker_list
        .iter()
        .map(|w| w.transport.as_str())
        .collect();
    assert!(
        transports.contains(&"shm") && transports.contains(&"grpc"),
        "{transports:?}"
    );
    assert!(st.vessel_steps > 0 && st.episodes > 0);
    assert!(
        st.rejected.is_empty(),
        "nothing was rejected: {:?}",
        st.rejected
    );
    // The CLI reads the same status.
    let o = command(&["status", "--learner", &laddr, "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "learner",
        "policy_version",
        "vessel_steps",
        "workers",
        "worker_list",
        "collision_rate",
        "rejected",
    ] {
        assert!(j.get(key).is_some(), "status --json lacks {key}: {j}");
    }
    assert!(j["policy_version"].as_u64().unwrap() >= 3);
    assert_eq!(j["learner"], laddr.as_str());
    assert_eq!(
        j["worker_list"].as_array().map(|w| w.len() as u64),
        j["workers"].as_u64(),
        "{j}"
    );
}

#[test]
fn a_killed_worker_has_its_lease_reissued_and_nothing_partial_is_ingested() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("kill");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 3_000, &run);
    let (_l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let mut victim = start_worker(d, &saddr, &laddr, "shm", "victim");
    let _other = start_worker(d, &saddr, &laddr, "grpc", "survivor");
    let before = wait_for("2 updates", T, || {
        status(&rt, &laddr).filter(|s| s.policy_version >= 2 && s.workers == 2)
    });
    // The victim is always mid-meta-rollout (it steps 4 environments at once).
    victim.kill9();
    let expired_before = scheduler_state(&rt, &saddr).unwrap().expired;
    let after = wait_for(
        "the victim's leases to be re-issued and training to go on",
        T,
        || {
            let sch = scheduler_state(&rt, &saddr)?;
            let st = status(&rt, &laddr)?;
            (sch.expired > expired_before && st.policy_version >= before.policy_version + 3)
                .then_some((sch, st))
        },
    );
    let (sch, st) = after;
    assert!(sch.expired >= 1, "{sch:?}");
    assert!(st.meta_rollouts_ingested > before.meta_rollouts_ingested);
    for reason in [
        "missing",
        "shape",
        "inconsistent",
        "decode",
        "non_finite",
        "dtype",
    ] {
        assert_eq!(
            rejected(&st, reason),
            0,
            "a partial meta-rollout reached the learner: {:?}",
            st.rejected
        );
    }
    // The dead worker drops out of the connected count.
    let st = wait_for("the dead worker to be counted out", T, || {
        status(&rt, &laddr).filter(|s| s.workers == 1)
    });
    assert_eq!(st.worker_list[0].worker_id, "survivor");
}

#[test]
fn a_restarted_scheduler_keeps_phi_and_the_cem_round() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("sched");
    let rt = rt();
    let _enter = rt.enter();
    let (mut s, saddr) = start_scheduler(d, &cfg, 60_000, &run);
    let (_l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let mut w = start_worker(d, &saddr, &laddr, "grpc", "w");
    wait_for("two CEM rounds", T, || {
        scheduler_state(&rt, &saddr).filter(|st| st.round >= 2)
    });
    // Quiesce: the worker stops cleanly (it abandons its leases), then the scheduler is killed
    // hard, without a chance to save at exit.
    assert!(w.terminate(Duration::from_secs(30)), "{}", w.log_text());
    std::thread::sleep(Duration::from_millis(500));
    let before = scheduler_state(&rt, &saddr).unwrap();
    assert!(
        before.phi.iter().any(|&p| p != 0.5),
        "φ moved: {:?}",
        before.phi
    );
    s.kill9();
    // Same address: the learner checks task ids there.
    let (_s2, saddr2) = start_scheduler_at(d, &cfg, 60_000, &run, &saddr);
    assert_eq!(saddr2, saddr);
    let after = scheduler_state(&rt, &saddr2).unwrap();
    assert_eq!(after.round, before.round);
    assert_eq!(after.phi, before.phi);
    assert_eq!(after.completed, before.completed);
    assert_eq!(after.issued, before.issued);
    assert_eq!(after.outstanding, before.outstanding);
    // Training goes on against the restarted scheduler from where it stopped.
    let _w2 = start_worker(d, &saddr2, &laddr, "grpc", "w2");
    wait_for("the next CEM round", T, || {
        scheduler_state(&rt, &saddr2).filter(|st| st.round > before.round)
    });
}

#[test]
fn a_restarted_learner_resumes_from_its_checkpoint_and_workers_reconnect() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("learner");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 60_000, &run);
    let (mut l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let _ws = start_worker(d, &saddr, &laddr, "shm", "shm-w");
    let _wg = start_worker(d, &saddr, &laddr, "grpc", "grpc-w");
    wait_for("a checkpoint at version ≥ 4", T, || {
        let text = std::fs::read_to_string(d.join("run/checkpoint/learner.json")).ok()?;
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        (v["policy_version"].as_u64()? >= 4).then_some(())
    });
    l.kill9();
    let text = std::fs::read_to_string(d.join("run/checkpoint/learner.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let restored = v["policy_version"].as_u64().unwrap();
    // Same address: the workers reconnect to it.
    let (_l2, laddr2) = start_learner(d, &cfg, &saddr, &run, &laddr);
    assert_eq!(laddr2, laddr);
    let first = wait_for("the restarted learner's status", T, || status(&rt, &laddr));
    assert!(
        first.policy_version >= restored,
        "{} < {restored}",
        first.policy_version
    );
    // Both workers deliver to the restarted learner and take its policy. The learner makes
    // several updates a second, so it may pass restored + 2 before a worker's reconnect
    // backoff has fetched the restored policy: wait for both, do not race them.
    let st = wait_for(
        "both workers to deliver to the restarted learner and run its policy",
        T,
        || {
            status(&rt, &laddr).filter(|s| {
                s.meta_rollouts_by_shm > 0
                    && s.meta_rollouts_by_grpc > 0
                    && s.policy_version >= restored + 2
                    && s.workers == 2
                    && s.worker_list.iter().all(|w| w.policy_version >= restored)
            })
        },
    );
    assert_eq!(st.worker_list.len(), 2, "{:?}", st.worker_list);
}

#[test]
fn train_scales_its_worker_processes_1_to_3_to_1_while_training() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("run");
    let mut sup = spawn(
        d,
        "supervisor",
        &[
            "train".into(),
            "--config".into(),
            fixture("cluster.toml").display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--workers".into(),
            "1".into(),
            "--no-eval".into(),
            "--scheduler-listen".into(),
            "127.0.0.1:0".into(),
            "--learner-listen".into(),
            "127.0.0.1:0".into(),
            "--control-listen".into(),
            "127.0.0.1:0".into(),
        ],
    );
    let cluster: serde_json::Value = wait_for("cluster.json", T, || {
        let t = std::fs::read_to_string(out.join("cluster.json")).ok()?;
        serde_json::from_str(&t).ok()
    });
    let laddr = cluster["learner_addr"].as_str().unwrap().to_string();
    let rt = rt();
    let _enter = rt.enter();
    // The run's own CA and worker token.
    let sec = train_client_security(&out);
    let status = |rt: &tokio::runtime::Runtime, laddr: &str| status_with(rt, laddr, &sec);
    // `sacmrl status` without an address finds this training (TMPDIR is the test's).
    let status_cli = || {
        let o = std::process::Command::new(bin())
            .args(["status", "--json"])
            .env("TMPDIR", d)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    wait_for("one worker and an update", T, || {
        status(&rt, &laddr).filter(|s| s.workers == 1 && s.policy_version >= 1)
    });
    assert_eq!(status_cli()["workers"].as_u64(), Some(1));
    let scale = |n: &str| {
        let o = std::process::Command::new(bin())
            .args(["scale", "--workers", n])
            .env("TMPDIR", d)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    scale("3");
    let three = wait_for("three workers", T, || {
        status(&rt, &laddr).filter(|s| s.workers == 3)
    });
    assert_eq!(three.worker_list.len(), 3);
    let v3 = three.policy_version;
    wait_for("training to go on with three workers", T, || {
        status(&rt, &laddr).filter(|s| s.policy_version >= v3 + 2)
    });
    scale("1");
    wait_for("one worker again", T, || {
        status(&rt, &laddr).filter(|s| s.workers == 1)
    });
    assert_eq!(status_cli()["workers"].as_u64(), Some(1));
    // Ctrl-C (SIGTERM) stops the whole training cleanly.
    assert!(sup.terminate(Duration::from_secs(60)), "{}", sup.log_text());
    assert!(out.join("checkpoint/learner.ot").exists());
}

/// Runs `sacmrl <args>` to its end (at most `T`), panicking with its log if it fails.
fn run_to_end(dir: &std::path::Path, name: &str, args: &[String]) {
    let mut p = spawn(dir, name, args);
    let status = wait_for(&format!("`sacmrl {}` to finish", args[0]), T, || {
        p.child.as_mut().unwrap().try_wait().unwrap()
    });
    assert!(status.success(), "{name}: {status}\n{}", p.log_text());
}

/// The file names in `dir`, sorted.
fn names(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn train_leaves_the_same_run_directory_in_the_cluster_and_in_process() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml").display().to_string();
    let (cluster, in_process) = (d.join("cluster"), d.join("in-process"));
    let common = |out: &std::path::Path| -> Vec<String> {
        [
            "train",
            "--config",
            &cfg,
            "--out",
            &out.display().to_string(),
            "--updates",
            "6",
            "--no-eval",
        ]
        .map(String::from)
        .to_vec()
    };
    let mut args = common(&cluster);
    args.extend(
        [
            "--workers",
            "1",
            "--scheduler-listen",
            "127.0.0.1:0",
            "--learner-listen",
            "127.0.0.1:0",
            "--control-listen",
            "127.0.0.1:0",
            "--scheduler-metrics-listen",
            "off",
            "--learner-metrics-listen",
            "off",
        ]
        .map(String::from),
    );
    run_to_end(d, "train-cluster", &args);
    let mut args = common(&in_process);
    args.push("--in-process".into());
    run_to_end(d, "train-in-process", &args);

    let checkpoint_files = [
        "checksums.json",
        "config.toml",
        "learner.json",
        "learner.ot",
        "policy.sacmrlw",
        "scheduler.json",
        "trainer.json",
    ];
    for out in [&cluster, &in_process] {
        let top = names(out);
        for f in [
            "checkpoint",
            "collision_rate.png",
            "collision_rate.svg",
            "config.resolved.toml",
            "training.csv",
            "training.png",
            "training.svg",
        ] {
            assert!(
                top.contains(&f.to_string()),
                "{}: no {f} in {top:?}",
                out.display()
            );
        }
        assert!(
            !top.iter().any(|n| n.contains("tmp")),
            "{}: temporary files left: {top:?}",
            out.display()
        );
        assert_eq!(names(&out.join("checkpoint")), checkpoint_files);
        let csv = std::fs::read_to_string(out.join("training.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        let updates: Vec<u64> = rows
            .iter()
            .map(|r| r[col("update")].parse().unwrap())
            .collect();
        assert_eq!(updates, (1..=6).collect::<Vec<_>>(), "{}", out.display());
        // The scheduler's CEM round (8 reports a round; 24 meta-rollouts were learned from).
        let rounds: Vec<u64> = rows
            .iter()
            .map(|r| r[col("cem_round")].parse().unwrap())
            .collect();
        assert!(
            rounds.windows(2).all(|w| w[0] <= w[1]) && *rounds.last().unwrap() >= 1,
            "{}: cem_round {rounds:?}",
            out.display()
        );
        let manifest: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("checkpoint/trainer.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(manifest["updates"], 6, "{manifest}");
        assert_eq!(manifest["policy_version"], 6, "{manifest}");
        assert_eq!(manifest["cem_round"], *rounds.last().unwrap(), "{manifest}");
        let sampler: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("checkpoint/scheduler.json")).unwrap(),
        )
        .unwrap();
        assert!(
            sampler["sampler"]["round"].as_u64().unwrap() >= *rounds.last().unwrap(),
            "{sampler}"
        );
    }
    // The cluster's own extras.
    let top = names(&cluster);
    for f in ["cluster.json", "logs", "scheduler-state.json"] {
        assert!(top.contains(&f.to_string()), "no {f} in {top:?}");
    }
}
