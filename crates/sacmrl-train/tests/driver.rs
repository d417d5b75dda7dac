//! The update driver: what both `sacmrl train` modes share. Lockstep runs are bit-reproducible
//! and leave the documented run directory; a source that stops is checkpointed and resumed
//! from; stale meta-rollouts are dropped and counted; rows written after the last checkpoint
//! are cut on resume.

use std::path::Path;
use std::sync::{Arc, Mutex};

use sacmrl_config::TrainConfig;
use sacmrl_infer::PolicyWeights;
use sacmrl_rollout::{MetaRollout, RolloutWorker};
use sacmrl_scheduler::SchedulerState;
use sacmrl_train::checkpoint::{self, Manifest, Resume};
use sacmrl_train::driver::{
    DriverIo, MetaRolloutSource, ProgressSink, SchedulerLink, WeightsSink, drive,
};
use sacmrl_train::trainer::SharedScheduler;
use sacmrl_train::{Progress, TrainError, train};

mod common;
use common::{serial, small_config};

/// `training.csv` without the timing column (vessel_steps_per_sec).
fn csv_without_timing(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("training.csv")).unwrap();
    let header: Vec<&str> = sacmrl_train::driver::csv_base_columns().collect();
    let timing: Vec<usize> = ["vessel_steps_per_sec", "update_seconds"]
        .iter()
        .map(|name| header.iter().position(|h| h == name).unwrap())
        .collect();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !timing.contains(i))
                .map(|(_, f)| f.to_owned())
                .collect()
        })
        .collect()
}

fn column(rows: &[Vec<String>], name: &str) -> Vec<String> {
    let i = rows[0].iter().position(|h| h == name).unwrap();
    rows[1..].iter().map(|r| r[i].clone()).collect()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn lockstep_runs_are_bit_reproducible_and_leave_the_documented_run_directory() {
    let _g = serial();
    let config = small_config(4, 2);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for dir in [&a, &b] {
        train(&config, dir.path(), None, &mut |_: &Progress| {}).unwrap();
    }
    let (a, b) = (a.path(), b.path());
    let rows = csv_without_timing(a);
    assert_eq!(rows.len(), 1 + 4);
    assert_eq!(rows, csv_without_timing(b), "same seed, same rows");
    for f in [
        checkpoint::POLICY,
        checkpoint::SCHEDULER,
        checkpoint::MANIFEST,
    ] {
        assert_eq!(
            read(&a.join("checkpoint").join(f)),
            read(&b.join("checkpoint").join(f)),
            "{f} differs between two runs of one seed"
        );
    }
    // The run directory of crate::checkpoint's layout.
    for f in [
        checkpoint::RESOLVED_CONFIG,
        checkpoint::TRAINING_CSV,
        "training.png",
        "training.svg",
        "collision_rate.png",
        "collision_rate.svg",
    ] {
        assert!(a.join(f).is_file(), "{f} missing");
    }
    let ck = a.join(checkpoint::CHECKPOINT);
    for f in [
        checkpoint::LEARNER_WEIGHTS,
        checkpoint::LEARNER_COUNTERS,
        checkpoint::POLICY,
        checkpoint::MANIFEST,
        checkpoint::CONFIG,
        checkpoint::SCHEDULER,
    ] {
        assert!(ck.join(f).is_file(), "checkpoint/{f} missing");
    }
    let leftovers: Vec<String> = std::fs::read_dir(a)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    // The manifest agrees with the last row; the CEM round is the scheduler's (16 reports at 4
    // per round: it moved).
    let m = checkpoint::read_manifest(&ck).unwrap();
    assert_eq!(m.counters.updates, 4);
    assert_eq!(m.policy_version, 4);
    assert_eq!(m.seed, config.seed);
    let rounds = column(&rows, "cem_round");
    assert_eq!(rounds.last().unwrap(), &m.cem_round.to_string());
    assert!(m.cem_round >= 2, "CEM round {}", m.cem_round);
    assert_eq!(
        column(&rows, "episodes").last().unwrap(),
        &m.counters.episodes.to_string()
    );
    let state = checkpoint::read_scheduler_state(&ck).unwrap().unwrap();
    assert_eq!(state.sampler.round, m.cem_round);
}

/// A lockstep worker as a source that stops after `limit` meta-rollouts.
struct Stopping {
    worker: Arc<Mutex<RolloutWorker>>,
    supplier: SharedScheduler,
    delivered: usize,
    limit: usize,
}

impl MetaRolloutSource for Stopping {
    fn next_rollouts(&mut self) -> Result<Option<Vec<MetaRollout>>, TrainError> {
        if self.delivered >= self.limit {
            return Ok(None);
        }
        loop {
            let done = self
                .worker
                .lock()
                .unwrap()
                .step(&mut self.supplier)
                .unwrap();
            for m in &done {
                self.supplier
                    .0
                    .lock()
                    .unwrap()
                    .report(m.task_id, m.meta_return)
                    .unwrap();
            }
            if !done.is_empty() {
                self.delivered += done.len();
                return Ok(Some(done));
            }
        }
    }
}

struct ToWorker(Arc<Mutex<RolloutWorker>>, Vec<u64>);

impl WeightsSink for ToWorker {
    fn publish(&mut self, weights: PolicyWeights, updates: u64) -> Result<(), TrainError> {
        self.1.push(updates);
        self.0.lock().unwrap().set_policy(&weights)?;
        Ok(())
    }
}

/// A scheduler that keeps its own state (as the scheduler service does).
struct Remote(SharedScheduler);

impl SchedulerLink for Remote {
    fn cem_round(&mut self) -> u64 {
        self.0.0.lock().unwrap().stats().round
    }
    fn state(&mut self) -> Option<SchedulerState> {
        None
    }
}

#[derive(Default)]
struct Watch {
    updates: Vec<u64>,
    stale: Vec<u64>,
    checkpoints: Vec<u64>,
}

impl ProgressSink for Watch {
    fn on_update(&mut self, p: &Progress) {
        self.updates.push(p.update);
    }
    fn on_stale(&mut self, dropped: u64) {
        self.stale.push(dropped);
    }
    fn on_checkpoint(&mut self, _dir: &Path, m: &Manifest) {
        self.checkpoints.push(m.counters.updates);
    }
}

/// Drives `restored` with a stopping lockstep source and a remote-style scheduler.
fn drive_until(
    config: &TrainConfig,
    out: &Path,
    scheduler: &SharedScheduler,
    restored: checkpoint::Restored,
    limit: usize,
) -> (sacmrl_train::driver::Driven, Watch, Vec<u64>) {
    let checkpoint::Restored {
        mut learner,
        manifest,
        ..
    } = restored;
    let mut supplier = scheduler.clone();
    let max_vessels = scheduler.0.lock().unwrap().max_vessels();
    let worker = Arc::new(Mutex::new(
        RolloutWorker::new(
            config.worker.clone(),
            config.env.clone(),
            max_vessels,
            &learner.weights().unwrap(),
            config.seed,
            &mut supplier,
        )
        .unwrap(),
    ));
    let mut watch = Watch::default();
    let mut sink = ToWorker(worker.clone(), Vec::new());
    let driven = drive(
        config,
        out,
        &mut learner,
        manifest,
        DriverIo {
            source: &mut Stopping {
                worker,
                supplier,
                delivered: 0,
                limit,
            },
            weights: &mut sink,
            scheduler: &mut Remote(scheduler.clone()),
            progress: &mut watch,
        },
    )
    .unwrap();
    (driven, watch, sink.1)
}

#[test]
fn a_stopped_source_is_checkpointed_and_the_service_rule_resumes_from_it() {
    let _g = serial();
    let mut config = small_config(5, 2);
    config.learner.max_policy_lag = 0;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    checkpoint::prepare_run_dir(out, &config, Resume::IfPresent).unwrap();
    let scheduler = SharedScheduler(Arc::new(Mutex::new(config.build_scheduler().unwrap())));
    let restored = checkpoint::restore(&config, out, Resume::IfPresent).unwrap();
    assert!(restored.resumed_from.is_none());
    // The source stops once 12 meta-rollouts reached the driver: during update 3 or 4
    // depending on how many were stale.
    let (first, watch, published) = drive_until(&config, out, &scheduler, restored, 12);
    assert!(!first.finished);
    let done = first.manifest.counters.updates;
    assert!((1..5).contains(&done), "{done} updates");
    assert_eq!(watch.updates, (1..=done).collect::<Vec<_>>());
    assert_eq!(published, watch.updates, "every version published");
    // Stale meta-rollouts (max_policy_lag 0: what was in flight at an update) are counted,
    // reported one by one and written down.
    let stale = first.manifest.counters.stale_dropped;
    assert!(stale > 0, "nothing was stale");
    assert_eq!(watch.stale, (1..=stale).collect::<Vec<_>>());
    assert!(
        first.last.stale_dropped <= stale,
        "counted after the last update too"
    );
    // Checkpoints at the cadence (update 2) and at the stop (unsaved updates or counts).
    let cadence: Vec<u64> = (2..=done).step_by(2).collect();
    assert_eq!(watch.checkpoints[..cadence.len()], cadence[..]);
    assert!(watch.checkpoints.len() <= cadence.len() + 1);
    assert_eq!(*watch.checkpoints.last().unwrap(), done);
    let ck = out.join("checkpoint");
    assert_eq!(checkpoint::read_manifest(&ck).unwrap(), first.manifest);
    assert!(
        !ck.join(checkpoint::SCHEDULER).exists(),
        "a remote scheduler keeps its own state"
    );
    assert!(out.join("training.png").exists() || done < 2);

    // A row written after the checkpoint (a learner killed mid-way) is cut on resume.
    let rows_before = std::fs::read_to_string(out.join("training.csv")).unwrap();
    let mut bogus = rows_before.lines().last().unwrap().to_string();
    bogus.replace_range(..bogus.find(',').unwrap(), &(done + 1).to_string());
    std::fs::write(out.join("training.csv"), format!("{rows_before}{bogus}\n")).unwrap();

    // The service's rule: resume the directory's own checkpoint; the worker count may differ.
    config.run.workers = 3;
    let restored = checkpoint::restore(&config, out, Resume::IfPresent).unwrap();
    assert_eq!(restored.resumed_from.as_deref(), Some(ck.as_path()));
    assert_eq!(restored.learner.policy_version(), done);
    assert_eq!(restored.manifest, first.manifest);
    let (second, watch, _) = drive_until(&config, out, &scheduler, restored, usize::MAX);
    assert!(second.finished);
    assert_eq!(second.manifest.counters.updates, 5);
    assert_eq!(watch.updates, (done + 1..=5).collect::<Vec<_>>());
    assert!(second.manifest.counters.stale_dropped >= stale);
    let text = std::fs::read_to_string(out.join("training.csv")).unwrap();
    let updates: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(updates, (1..=5).collect::<Vec<_>>(), "one row per update");
    assert!(out.join("training.png").exists() && out.join("collision_rate.png").exists());

    // The in-process rule is stricter: a different worker count (the checkpoint was written
    // with 3) is a different config.
    config.run.workers = 0;
    let err = train(&config, out, Some(out), &mut |_: &Progress| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("different config"), "{err}");
    // And it needs the sampler state that this checkpoint does not hold.
    config.run.workers = 3;
    config.run.updates = 6;
    let err = train(&config, out, Some(out), &mut |_: &Progress| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("no sampler state"), "{err}");
}
