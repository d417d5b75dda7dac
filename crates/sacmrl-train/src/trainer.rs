//! Training in one process: the three roles connected by channels, driven by the one update
//! driver ([`crate::driver`]) that the learner service uses too.
//!
//! ```text
//! scheduler (Mutex) ◀─ lease / report ─ worker thread ×W ── bounded channel (meta-rollouts) ──▶ driver (this thread)
//!                                              ▲                                                   │
//!                                              └──────── versioned weight snapshot (RwLock) ◀──────┘
//! ```
//!
//! With `run.workers = 0` one worker is stepped on the learner's thread between updates
//! (lockstep), which makes a run bit-reproducible for a seed. The trajectory channel holds at
//! most `run.queue_capacity` meta-rollouts: a full channel blocks the workers (backpressure).
//! The driver writes `training.csv`, the figures and `checkpoint/` (with the sampler state);
//! the run directory and the checkpoint format are [`crate::checkpoint`]'s.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use sacmrl_infer::PolicyWeights;
use sacmrl_rollout::{MetaRollout, RolloutError, RolloutWorker, TaskSupplier};
use sacmrl_scheduler::{Scheduler, SchedulerState, TaskSpec};

use crate::TrainError;
pub use crate::checkpoint::{
    Counters, checkpoint_dir, read_config as checkpoint_config, read_weights as checkpoint_weights,
};
use crate::checkpoint::{Restored, Resume};
use crate::driver::{DriverIo, MetaRolloutSource, SchedulerLink, WeightsSink, drive};
pub use crate::driver::{Progress, ProgressSink};
use sacmrl_config::TrainConfig;

/// The result of a run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    pub out_dir: PathBuf,
    pub checkpoint_dir: PathBuf,
    pub final_progress: Progress,
    pub history: Vec<Progress>,
    pub seconds: f64,
}

/// The scheduler role shared by the workers of one process: leases never expire in process.
#[derive(Debug, Clone)]
pub struct SharedScheduler(pub Arc<Mutex<Scheduler>>);

impl TaskSupplier for SharedScheduler {
    fn next_task(&mut self) -> Result<TaskSpec, RolloutError> {
        // In one process no lease expires: the deadline is "never".
        Ok(self.0.lock().expect("scheduler lock").lease(u64::MAX)?)
    }
}

impl SchedulerLink for SharedScheduler {
    fn cem_round(&mut self) -> u64 {
        self.0.lock().expect("scheduler lock").stats().round
    }

    fn state(&mut self) -> Option<SchedulerState> {
        Some(self.0.lock().expect("scheduler lock").state())
    }
}

fn report_outcome(scheduler: &Mutex<Scheduler>, m: &MetaRollout) -> Result<(), TrainError> {
    scheduler
        .lock()
        .expect("scheduler lock")
        .report(m.task_id, m.meta_return)?;
    Ok(())
}

/// Lockstep: one worker stepped on the driver's thread until meta-rollouts finish; each is
/// reported to the scheduler as it finishes.
struct Lockstep {
    worker: Rc<RefCell<RolloutWorker>>,
    supplier: SharedScheduler,
}

impl MetaRolloutSource for Lockstep {
    fn next_rollouts(&mut self) -> Result<Option<Vec<MetaRollout>>, TrainError> {
        loop {
            let done = self.worker.borrow_mut().step(&mut self.supplier)?;
            for m in &done {
                report_outcome(&self.supplier.0, m)?;
            }
            if !done.is_empty() {
                return Ok(Some(done));
            }
        }
    }
}

/// Lockstep: the new policy goes straight into the worker.
struct LockstepWeights(Rc<RefCell<RolloutWorker>>);

impl WeightsSink for LockstepWeights {
    fn publish(&mut self, weights: PolicyWeights, _updates: u64) -> Result<(), TrainError> {
        Ok(self.0.borrow_mut().set_policy(&weights)?)
    }
}

/// Worker threads: the bounded channel they send finished meta-rollouts into.
struct Channel(Receiver<Result<MetaRollout, TrainError>>);

impl MetaRolloutSource for Channel {
    fn next_rollouts(&mut self) -> Result<Option<Vec<MetaRollout>>, TrainError> {
        match self.0.recv_timeout(Duration::from_secs(600)) {
            Ok(m) => Ok(Some(vec![m?])),
            Err(RecvTimeoutError::Timeout) => {
                Err(TrainError::Worker("no meta-rollout for 600 s".into()))
            }
            Err(RecvTimeoutError::Disconnected) => {
                Err(TrainError::Worker("all workers exited".into()))
            }
        }
    }
}

/// Worker threads: a versioned slot they poll between steps.
struct Slot {
    weights: Arc<RwLock<Arc<PolicyWeights>>>,
    version: Arc<AtomicU64>,
}

impl WeightsSink for Slot {
    fn publish(&mut self, weights: PolicyWeights, _updates: u64) -> Result<(), TrainError> {
        let version = weights.policy_version;
        *self.weights.write().expect("policy slot") = Arc::new(weights);
        self.version.store(version, Ordering::Release);
        Ok(())
    }
}

/// Trains `config` into `out_dir` (created). With `resume`, continues from that checkpoint
/// (whose config must equal `config` apart from `run.updates`).
pub fn train(
    config: &TrainConfig,
    out_dir: &Path,
    resume: Option<&Path>,
    sink: &mut dyn ProgressSink,
) -> Result<TrainOutcome, TrainError> {
    let resume = match resume {
        Some(path) => Resume::From(path),
        None => Resume::Never,
    };
    crate::checkpoint::prepare_run_dir(out_dir, config, resume)?;
    let scheduler = config.build_scheduler()?;
    let max_vessels = scheduler.max_vessels();
    let scheduler = SharedScheduler(Arc::new(Mutex::new(scheduler)));
    let Restored {
        mut learner,
        manifest,
        scheduler_state,
        resumed_from,
    } = crate::checkpoint::restore(config, out_dir, resume)?;
    if let Some(dir) = &resumed_from {
        let state = scheduler_state.ok_or_else(|| TrainError::Checkpoint {
            path: dir.display().to_string(),
            message: format!(
                "holds no sampler state ({}): resume it with the local cluster, whose scheduler \
                 keeps its own",
                crate::checkpoint::SCHEDULER
            ),
        })?;
        scheduler.0.lock().expect("scheduler lock").restore(state)?;
    }

    // Worker threads share the cores with libtorch (lockstep steps the worker in between).
    sacmrl_learner::learner::set_torch_threads(config.learner.threads_for(
        sacmrl_learner::learner::available_cores(),
        config.run.workers,
    ));
    let started = Instant::now();
    let weights0 = learner.weights()?;
    let mut link = scheduler.clone();
    let driven = if config.run.workers == 0 {
        let mut supplier = scheduler.clone();
        let worker = Rc::new(RefCell::new(RolloutWorker::new(
            config.worker.clone(),
            config.env.clone(),
            max_vessels,
            &weights0,
            config.seed,
            &mut supplier,
        )?));
        drive(
            config,
            out_dir,
            &mut learner,
            manifest,
            DriverIo {
                source: &mut Lockstep {
                    worker: worker.clone(),
                    supplier,
                },
                weights: &mut LockstepWeights(worker),
                scheduler: &mut link,
                progress: sink,
            },
        )
    } else {
        let policy_slot = Arc::new(RwLock::new(Arc::new(weights0.clone())));
        let policy_version = Arc::new(AtomicU64::new(weights0.policy_version));
        let (tx, rx) = sync_channel(config.run.queue_capacity);
        let stop = Arc::new(AtomicBool::new(false));
        let mut handles = Vec::new();
        for w in 0..config.run.workers {
            let tx = tx.clone();
            let stop = stop.clone();
            let scheduler = scheduler.clone();
            let slot = policy_slot.clone();
            let version = policy_version.clone();
            let cfg = config.clone();
            // Not `sacmrl_sim::seed::mix_seed`: in-process training is bit-reproducible for a
            // seed, and every recorded result (the shipped policies, docs/results) was trained
            // with these worker seeds.
            let seed = config
                .seed
                .wrapping_add(1 + w as u64)
                .wrapping_mul(0x9E37_79B9);
            handles.push(std::thread::spawn(move || {
                let run = || -> Result<(), TrainError> {
                    let mut supplier = scheduler.clone();
                    let weights = slot.read().expect("policy slot").clone();
                    let mut worker = RolloutWorker::new(
                        cfg.worker.clone(),
                        cfg.env.clone(),
                        max_vessels,
                        &weights,
                        seed,
                        &mut supplier,
                    )?;
                    let mut have = weights.policy_version;
                    while !stop.load(Ordering::Relaxed) {
                        let v = version.load(Ordering::Acquire);
                        if v != have {
                            let w = slot.read().expect("policy slot").clone();
                            worker.set_policy(&w)?;
                            have = w.policy_version;
                        }
                        for m in worker.step(&mut supplier)? {
                            report_outcome(&scheduler.0, &m)?;
                            if tx.send(Ok(m)).is_err() {
                                return Ok(());
                            }
                        }
                    }
                    Ok(())
                };
                if let Err(e) = run() {
                    let _ = tx.send(Err(e));
                }
            }));
        }
        drop(tx);
        let mut source = Channel(rx);
        let driven = drive(
            config,
            out_dir,
            &mut learner,
            manifest,
            DriverIo {
                source: &mut source,
                weights: &mut Slot {
                    weights: policy_slot,
                    version: policy_version,
                },
                scheduler: &mut link,
                progress: sink,
            },
        );
        stop.store(true, Ordering::Relaxed);
        drop(source);
        for h in handles {
            let _ = h.join();
        }
        driven
    }?;
    Ok(TrainOutcome {
        out_dir: out_dir.to_path_buf(),
        checkpoint_dir: driven.checkpoint_dir,
        final_progress: driven.last,
        history: driven.history,
        seconds: started.elapsed().as_secs_f64(),
    })
}
