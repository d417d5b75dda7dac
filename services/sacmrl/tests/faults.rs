//! Faults against real processes on loopback: a learner killed with SIGKILL inside the
//! checkpoint swap (repeatedly), damaged and missing checkpoint files, a damaged or
//! self-contradicting scheduler state file, and a training thread that panics. Each ends with
//! the run resuming from the last good state or with a clear error — never a silent restart
//! from policy version 0, never a learner that looks healthy while it cannot train.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::*;
use sacmrl_train::checkpoint;

fn small_config(d: &Path) -> PathBuf {
    // A checkpoint after every update.
    let text = std::fs::read_to_string(fixture("cluster.toml"))
        .unwrap()
        .replace(
            "checkpoint_every_updates = 2",
            "checkpoint_every_updates = 1",
        );
    let cfg = d.join("faults.toml");
    std::fs::write(&cfg, text).unwrap();
    cfg
}

fn occurrences(text: &str, needle: &str) -> usize {
    text.matches(needle).count()
}

/// Waits for `proc` to exit; its exit status.
fn wait_exit(proc: &mut Proc, timeout: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    let child = proc.child.as_mut().expect("running");
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            start.elapsed() < timeout,
            "{} did not exit:\n{}",
            proc.name,
            proc.log_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The newest checkpoint that verifies and its policy version.
fn newest(run: &Path) -> (PathBuf, u64) {
    let dir = checkpoint::newest_verified(run)
        .unwrap()
        .expect("a checkpoint");
    let m = checkpoint::read_manifest(&dir).unwrap();
    (dir, m.policy_version)
}

fn flip_byte(file: &Path) {
    let mut bytes = std::fs::read(file).unwrap();
    let i = bytes.len() / 2;
    bytes[i] ^= 0x55;
    std::fs::write(file, bytes).unwrap();
}

#[test]
fn a_learner_killed_inside_the_checkpoint_swap_resumes_from_the_last_good_checkpoint() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let run = unique_run_id("swapkill");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let listen = format!("127.0.0.1:{}", free_port());
    // Every swap pauses 2 s between `checkpoint/` → `checkpoint.old/` and the new one's rename.
    let pause = [(checkpoint::SWAP_PAUSE_ENV, "2000")];
    let (mut learner, laddr) = start_learner_with_env(d, &cfg, &saddr, &run, &listen, &pause);
    let _worker = start_worker(d, &saddr, &laddr, "grpc", "w1");
    let run_dir = d.join("run");
    let marker = "pausing inside the checkpoint swap";
    let mut last_version = 0;
    for round in 0..3 {
        // Wait for a pause with a previous checkpoint already moved aside.
        let seen = occurrences(&learner.log_text(), marker);
        wait_for(
            &format!("round {round}: a checkpoint swap with a previous checkpoint"),
            Duration::from_secs(240),
            || {
                (occurrences(&learner.log_text(), marker) > seen
                    && run_dir.join(checkpoint::CHECKPOINT_OLD).is_dir()
                    && !run_dir.join(checkpoint::CHECKPOINT).exists()
                    && checkpoint::newest_verified(&run_dir)
                        .ok()
                        .flatten()
                        .and_then(|d| checkpoint::read_manifest(&d).ok())
                        .is_some_and(|m| m.policy_version > last_version))
                .then_some(())
            },
        );
        learner.kill9();
        // The window was hit: no `checkpoint/`, the previous one aside, the new one complete
        // in its temporary directory.
        assert!(
            !run_dir.join(checkpoint::CHECKPOINT).exists(),
            "round {round}"
        );
        let (from, version) = newest(&run_dir);
        assert!(version > last_version, "round {round}: version {version}");
        assert!(
            from.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".checkpoint.tmp"),
            "round {round}: resumes from {}",
            from.display()
        );
        let old = checkpoint::read_manifest(&run_dir.join(checkpoint::CHECKPOINT_OLD)).unwrap();
        assert_eq!(old.policy_version + 1, version, "round {round}");
        // Restarted on the same address (the worker reconnects): it resumes that version.
        let (l, _) = start_learner_with_env(d, &cfg, &saddr, &run, &listen, &pause);
        learner = l;
        let st = wait_for(
            "the restarted learner's status",
            Duration::from_secs(60),
            || status(&rt, &laddr),
        );
        assert!(
            st.policy_version >= version,
            "round {round}: resumed at {} instead of {version}:\n{}",
            st.policy_version,
            learner.log_text()
        );
        assert!(learner.log_text().contains("resumed from"), "round {round}");
        last_version = version;
    }
    assert!(terminate_driving(
        &rt,
        &mut learner,
        Duration::from_secs(60)
    ));
    // The last checkpoint is complete and verifies.
    let (from, version) = newest(&run_dir);
    assert_eq!(from, run_dir.join(checkpoint::CHECKPOINT));
    assert!(version >= last_version, "{version} < {last_version}");
}

#[test]
fn damaged_or_missing_checkpoint_files_fall_back_or_stop_with_a_clear_error() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let run = unique_run_id("damaged");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let (mut learner, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
    let (rollouts, _) = make_rollouts(&rt, &saddr, &laddr, 8);
    for r in &rollouts {
        push(&rt, &laddr, msgs(r)).unwrap();
    }
    wait_for("two updates", Duration::from_secs(120), || {
        status(&rt, &laddr).filter(|s| s.policy_version >= 2)
    });
    assert!(terminate_driving(
        &rt,
        &mut learner,
        Duration::from_secs(60)
    ));
    let run_dir = d.join("run");
    let ck = run_dir.join(checkpoint::CHECKPOINT);
    let old = run_dir.join(checkpoint::CHECKPOINT_OLD);
    let newest_version = checkpoint::read_manifest(&ck).unwrap().policy_version;
    let old_version = checkpoint::read_manifest(&old).unwrap().policy_version;
    assert_eq!(old_version + 1, newest_version);

    let restart_version = |learner: &mut Proc| -> u64 {
        let (l, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");
        *learner = l;
        let v = status(&rt, &laddr).unwrap().policy_version;
        assert!(terminate_driving(&rt, learner, Duration::from_secs(60)));
        v
    };
    // A flipped byte in the newest learner.ot: resumes the one before.
    flip_byte(&ck.join(checkpoint::LEARNER_WEIGHTS));
    assert_eq!(restart_version(&mut learner), old_version);
    assert!(learner.log_text().contains("does not match its checksum"));
    // That restart wrote its state as `checkpoint/` again; now remove learner.ot there.
    std::fs::remove_file(ck.join(checkpoint::LEARNER_WEIGHTS)).unwrap();
    let v = restart_version(&mut learner);
    assert_eq!(v, checkpoint::read_manifest(&old).unwrap().policy_version);
    assert!(v > 0);

    // Both damaged: the learner refuses to start (non-zero exit) and says why, instead of
    // starting again from version 0.
    for dir in [&ck, &old] {
        let file = dir.join(checkpoint::POLICY);
        let len = std::fs::metadata(&file).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&file)
            .unwrap()
            .set_len(len / 2)
            .unwrap();
    }
    let mut p = spawn(
        d,
        "learner-refused",
        &learner_args(d, &cfg, &saddr, &run, "127.0.0.1:0"),
    );
    let exit = wait_exit(&mut p, Duration::from_secs(60));
    assert!(!exit.success(), "{}", p.log_text());
    let log = p.log_text();
    assert!(
        log.contains("no complete checkpoint") && log.contains("refusing to start again"),
        "{log}"
    );
    // A resumed policy version that the checkpoint's own records contradict is refused too.
    std::fs::remove_dir_all(&old).unwrap();
    std::fs::remove_dir_all(&ck).unwrap();
    let mut p = spawn(
        d,
        "learner-no-checkpoint",
        &learner_args(d, &cfg, &saddr, &run, "127.0.0.1:0"),
    );
    assert!(!wait_exit(&mut p, Duration::from_secs(60)).success());
    assert!(p.log_text().contains("holds a run"), "{}", p.log_text());
}

#[test]
fn a_damaged_or_contradicting_scheduler_state_file_is_refused_at_start() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let run = unique_run_id("badstate");
    let rt = rt();
    let _enter = rt.enter();
    let state_file = d.join("scheduler-state.json");
    let (mut s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    // Two leases, one reported: the state names one outstanding lease and one scored task.
    let mut c = scheduler_client(&saddr);
    let tasks = rt
        .block_on(c.lease(sacmrl_proto::v1::LeaseRequest {
            worker_id: "t".into(),
            max_tasks: 2,
        }))
        .unwrap()
        .into_inner()
        .tasks;
    rt.block_on(c.report(sacmrl_proto::v1::ReportRequest {
        task_id: tasks[1].task_id,
        meta_return: -1.0,
        worker_id: "t".into(),
        ..Default::default()
    }))
    .unwrap();
    // An implausible score is refused and changes nothing (the lease stays outstanding: see
    // the restored state below).
    let err = rt
        .block_on(c.report(sacmrl_proto::v1::ReportRequest {
            task_id: tasks[0].task_id,
            meta_return: 1e300,
            worker_id: "t".into(),
            ..Default::default()
        }))
        .unwrap_err();
    assert_eq!(
        err.code(),
        tonic::Code::InvalidArgument,
        "{}",
        err.message()
    );
    assert!(terminate_driving(&rt, &mut s, Duration::from_secs(30)));
    let good = std::fs::read_to_string(&state_file).unwrap();
    let argv = |listen: &str| scheduler_args(&cfg, listen, &state_file, &run);
    // A lease that names the already-scored task.
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    let leases = v["scheduler"]["leases"].as_array_mut().unwrap();
    let mut dup = leases[0].clone();
    dup["task_id"] = tasks[1].task_id.into();
    leases.push(dup);
    std::fs::write(&state_file, v.to_string()).unwrap();
    let mut p = spawn(d, "scheduler-contradicting", &argv("127.0.0.1:0"));
    assert!(!wait_exit(&mut p, Duration::from_secs(30)).success());
    let log = p.log_text();
    assert!(
        log.contains("contradicts itself")
            && log.contains(&tasks[1].task_id.to_string())
            && log.contains("scheduler-state.json"),
        "{log}"
    );
    // Truncated bytes.
    std::fs::write(&state_file, &good[..good.len() / 2]).unwrap();
    let mut p = spawn(d, "scheduler-truncated", &argv("127.0.0.1:0"));
    assert!(!wait_exit(&mut p, Duration::from_secs(30)).success());
    assert!(
        p.log_text().contains("scheduler-state.json"),
        "{}",
        p.log_text()
    );
    // The good file still starts, with its lease.
    std::fs::write(&state_file, &good).unwrap();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let st = scheduler_state(&rt, &saddr).unwrap();
    assert_eq!(st.outstanding, 1);
    assert_eq!(st.completed, 1);
}

#[test]
fn a_panicking_training_thread_turns_health_not_serving_and_exits_non_zero() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let run = unique_run_id("panic");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let hook = [(sacmrl_learner_svc::train_loop::PANIC_AFTER_UPDATES_ENV, "1")];
    let (mut learner, laddr) = start_learner_with_env(d, &cfg, &saddr, &run, "127.0.0.1:0", &hook);
    assert_eq!(health(&rt, &laddr), Some(1));
    // Watch the health before the failure: the stream reports NOT_SERVING.
    let mut hc = tonic_health::pb::health_client::HealthClient::new(channel(&laddr));
    let mut watch = rt
        .block_on(hc.watch(tonic_health::pb::HealthCheckRequest {
            service: "sacmrl.v1.Learner".into(),
        }))
        .unwrap()
        .into_inner();
    let first = rt.block_on(watch.message()).unwrap().unwrap();
    assert_eq!(first.status, 1);
    let (rollouts, _) = make_rollouts(&rt, &saddr, &laddr, 4);
    for r in &rollouts {
        push(&rt, &laddr, msgs(r)).unwrap();
    }
    let next = rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(120), watch.message()).await })
        .expect("a health change within 120 s")
        .expect("the watch stream");
    assert_eq!(next.map(|m| m.status), Some(2), "not NOT_SERVING");
    let exit = wait_exit(&mut learner, Duration::from_secs(60));
    assert!(!exit.success(), "exit {exit}");
    assert!(
        learner.log_text().contains("the training thread panicked"),
        "{}",
        learner.log_text()
    );
}

/// Leases one task at a time and reports it at once, `n` times; the errors of the reports.
async fn lease_and_report(addr: String, worker: String, n: usize) -> Vec<tonic::Status> {
    let mut c = scheduler_client(&addr);
    let mut errors = Vec::new();
    for _ in 0..n {
        let tasks = c
            .lease(sacmrl_proto::v1::LeaseRequest {
                worker_id: worker.clone(),
                max_tasks: 1,
            })
            .await
            .expect("a lease")
            .into_inner()
            .tasks;
        for t in tasks {
            if let Err(e) = c
                .report(sacmrl_proto::v1::ReportRequest {
                    task_id: t.task_id,
                    meta_return: -((t.task_id % 7) as f64),
                    worker_id: worker.clone(),
                    ..Default::default()
                })
                .await
            {
                errors.push(e);
            }
        }
    }
    errors
}

#[test]
fn reports_that_complete_rounds_never_fail_while_the_persister_writes() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let run = unique_run_id("persist");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
        .unwrap();
    let _enter = rt.enter();
    // The harness persists every 100 ms; 8 clients complete a round (8 reports) about every
    // few milliseconds, each round-completing report writing the same state file.
    let (mut s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let per_client = 75;
    let handles: Vec<_> = (0..8)
        .map(|i| rt.spawn(lease_and_report(saddr.clone(), format!("w{i}"), per_client)))
        .collect();
    let mut errors = Vec::new();
    for h in handles {
        errors.extend(rt.block_on(h).unwrap());
    }
    assert!(
        errors.is_empty(),
        "{} reports failed, e.g. {:?}",
        errors.len(),
        errors.first()
    );
    let st = wait_for("the scheduler state", Duration::from_secs(10), || {
        scheduler_state(&rt, &saddr)
    });
    assert_eq!(st.completed, 8 * per_client as u64);
    assert_eq!(st.round, st.completed / 8, "a round every 8 reports");
    // The state file on disk is the newest state (no older write landed over it).
    assert!(terminate_driving(&rt, &mut s, Duration::from_secs(30)));
    let saved = sacmrl_scheduler_svc::StateFile::read(&d.join("scheduler-state.json")).unwrap();
    assert_eq!(saved.scheduler.completed, st.completed);
    assert_eq!(saved.scheduler.sampler.round, st.round);
    let log = s.log_text();
    assert!(
        !log.contains("saving the scheduler state") && !log.contains("persisting scheduler state"),
        "{log}"
    );
}

/// A small tmpfs mounted at `dir` (root only), unmounted when the guard drops; `None`, after
/// saying the test is skipped, where it cannot be mounted.
fn mount_tmpfs(dir: &Path, size: &str) -> Option<Unmount> {
    std::fs::create_dir_all(dir).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("SKIPPED: cannot mount a tmpfs here (needs root)");
    }
    mounted.then(|| Unmount(dir.to_path_buf()))
}

struct Unmount(PathBuf);

impl Drop for Unmount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_does_not_fail_applied_reports_and_the_rounds_survive_a_kill() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let disk = d.join("disk");
    let Some(_unmount) = mount_tmpfs(&disk, "1m") else {
        return;
    };
    let cfg = small_config(d);
    let run = unique_run_id("fulldisk");
    let rt = rt();
    let _enter = rt.enter();
    let state_file = disk.join("scheduler-state.json");
    let ready = d.join("scheduler.ready");
    let args = |listen: &str| -> Vec<String> {
        let mut a = scheduler_args(&cfg, listen, &state_file, &run);
        a.extend([
            "--persist-every-ms".into(),
            "100".into(),
            "--ready-file".into(),
            ready.display().to_string(),
        ]);
        a
    };
    let listen = format!("127.0.0.1:{}", free_port());
    let mut s = spawn(d, "scheduler", &args(&listen));
    let addr = wait_for("the scheduler", Duration::from_secs(60), || {
        std::fs::read_to_string(&ready)
            .ok()
            .filter(|t| !t.is_empty())
    });
    assert!(addr.contains("127.0.0.1"));
    assert!(
        rt.block_on(lease_and_report(listen.clone(), "a".into(), 8))
            .is_empty()
    );
    // Fill the disk: every state write now fails with ENOSPC.
    let filler = disk.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    let _ = std::io::Write::write_all(&mut f, &vec![0u8; 4 << 20]);
    drop(f);
    let errors = rt.block_on(lease_and_report(listen.clone(), "a".into(), 16));
    assert!(errors.is_empty(), "applied reports failed: {errors:?}");
    let reached = scheduler_state(&rt, &listen).unwrap().round;
    assert_eq!(reached, 3);
    assert!(
        s.log_text()
            .contains("saving the scheduler state after a completed CEM round failed"),
        "the write failures are logged:\n{}",
        s.log_text()
    );
    // The disk frees up; the persister catches up; then SIGKILL.
    std::fs::remove_file(&filler).unwrap();
    wait_for("the state file of round 3", Duration::from_secs(10), || {
        sacmrl_scheduler_svc::StateFile::read(&state_file)
            .ok()
            .filter(|f| f.scheduler.sampler.round == reached)
    });
    s.kill9();
    let _ = std::fs::remove_file(&ready);
    let _s = spawn(d, "scheduler-restarted", &args(&listen));
    wait_for("the restarted scheduler", Duration::from_secs(60), || {
        std::fs::read_to_string(&ready)
            .ok()
            .filter(|t| !t.is_empty())
    });
    assert_eq!(scheduler_state(&rt, &listen).unwrap().round, reached);
}

/// The sum of a metric's samples on a `/metrics` page, or None.
fn scraped(metrics_addr: &str, name: &str) -> Option<f64> {
    let mut resp = ureq::get(format!("http://{metrics_addr}/metrics"))
        .call()
        .ok()?;
    let text = resp.body_mut().read_to_string().ok()?;
    let values: Vec<f64> = text
        .lines()
        .filter(|l| l.split(['{', ' ']).next() == Some(name))
        .filter_map(|l| l.rsplit(' ').next()?.parse().ok())
        .collect();
    (!values.is_empty()).then(|| values.iter().sum())
}

#[test]
fn a_learner_on_a_full_disk_keeps_its_checkpoint_trains_on_and_resumes_after_a_kill() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The learner's run directory is a 16 MiB tmpfs of its own (a checkpoint is ~100 KB).
    let run_dir = d.join("run");
    let Some(_unmount) = mount_tmpfs(&run_dir, "16m") else {
        return;
    };
    let cfg = small_config(d);
    let run = unique_run_id("learnerdisk");
    let rt = rt();
    let _enter = rt.enter();
    let (_s, saddr) = start_scheduler(d, &cfg, 600_000, &run);
    let listen = format!("127.0.0.1:{}", free_port());
    let metrics = format!("127.0.0.1:{}", free_port());
    let args = ["--listen", &listen, "--metrics-listen", &metrics];
    let (mut learner, laddr) = start_learner_with_args(d, &cfg, &saddr, &run, &args);
    let worker = start_worker(d, &saddr, &laddr, "grpc", "w1");
    wait_for(
        "a checkpoint of an update",
        Duration::from_secs(240),
        || {
            checkpoint::newest_verified(&run_dir)
                .ok()
                .flatten()
                .filter(|dir| dir.ends_with(checkpoint::CHECKPOINT))
                .and_then(|dir| checkpoint::read_manifest(&dir).ok())
                .filter(|m| m.policy_version >= 1)
        },
    );

    // The disk fills up: every write to the run directory now fails with ENOSPC.
    let filler = run_dir.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    let full = std::io::Write::write_all(&mut f, &vec![0u8; 32 << 20]);
    assert!(full.is_err(), "the tmpfs took 32 MiB");
    drop(f);
    // Checkpoints are written one after another by the training thread: once one has failed,
    // the one before it is complete, and every later one fails while the disk stays full.
    let failed = "writing the checkpoint failed";
    wait_for(
        "a failed checkpoint write",
        Duration::from_secs(120),
        || learner.log_text().contains(failed).then_some(()),
    );
    let (kept, kept_version) = newest(&run_dir);
    let version_when_full = status(&rt, &laddr).unwrap().policy_version;
    // Training goes on, each checkpoint cadence fails, is logged and counted, and the
    // checkpoint on disk stays the one written before the disk filled. The filler takes back
    // every page a failed checkpoint frees, so training.csv, which grows by a row per update,
    // runs out of its last page within 20 updates (a page holds about 13 rows) and must be held
    // in memory from then on: the learner trains on without it.
    let top_up = || {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&filler)
            .unwrap();
        while std::io::Write::write_all(&mut f, &[0u8; 4096]).is_ok() {}
    };
    let csv_failed = "writing training.csv failed";
    let st = wait_for_logged(
        "twenty updates on a full disk",
        Duration::from_secs(300),
        &[&learner, &worker],
        || {
            top_up();
            status(&rt, &laddr).filter(|s| s.policy_version >= version_when_full + 20)
        },
    );
    assert!(
        learner.log_text().contains(csv_failed),
        "{}",
        learner.log_text()
    );
    let failures = wait_for(
        "failed checkpoint writes counted",
        Duration::from_secs(30),
        || scraped(&metrics, "sacmrl_checkpoint_failures_total").filter(|&n| n >= 2.0),
    );
    // SERVING on a full disk. Polled: one health call has a 3 s deadline, which a loaded
    // machine can miss while the learner trains; NOT_SERVING (2) would still fail here.
    wait_for("SERVING on a full disk", Duration::from_secs(30), || {
        (health(&rt, &laddr) == Some(1)).then_some(())
    });
    assert_eq!(newest(&run_dir), (kept.clone(), kept_version));
    assert!(kept_version <= version_when_full && st.policy_version > kept_version);
    eprintln!(
        "full disk: checkpoint at version {kept_version} kept while training reached version \
         {}, {failures} failed checkpoint writes",
        st.policy_version
    );

    // Space again: the next cadence writes a checkpoint; then SIGKILL and a restart resume it.
    std::fs::remove_file(&filler).unwrap();
    let (_, saved) = wait_for(
        "a checkpoint after the disk freed up",
        Duration::from_secs(240),
        || {
            checkpoint::newest_verified(&run_dir)
                .ok()
                .flatten()
                .and_then(|dir| {
                    checkpoint::read_manifest(&dir)
                        .ok()
                        .map(|m| (dir, m.policy_version))
                })
                .filter(|(_, v)| *v > st.policy_version)
        },
    );
    // training.csv held the rows the full disk refused and wrote them once it had room: one
    // row per update, none missing, none torn.
    let csv = std::fs::read_to_string(run_dir.join("training.csv")).unwrap();
    let updates: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().expect(l))
        .collect();
    assert!(updates.len() >= 4, "{csv}");
    assert!(
        updates.iter().zip(1..).all(|(&u, want)| u == want),
        "rows missing or out of order:\n{csv}"
    );
    learner.kill9();
    let (mut learner, laddr) = start_learner_with_args(d, &cfg, &saddr, &run, &args);
    let resumed = wait_for(
        "the restarted learner's status",
        Duration::from_secs(60),
        || status(&rt, &laddr),
    );
    assert!(
        resumed.policy_version >= saved,
        "resumed at {} instead of {saved}:\n{}",
        resumed.policy_version,
        learner.log_text()
    );
    assert!(learner.log_text().contains("resumed from"));
    let stopped = terminate_driving(&rt, &mut learner, Duration::from_secs(60));
    assert!(stopped, "{}", learner.log_text());
}
