//! The training loop: the three roles connected inside one process.
//!
//! ```text
//! scheduler (Mutex) ◀─ lease / report ─ worker thread ×W ── bounded channel (meta-rollouts) ──▶ learner (this thread)
//!                                              ▲                                                   │
//!                                              └──────── versioned weight snapshot (RwLock) ◀──────┘
//! ```
//!
//! With `run.workers = 0` one worker is stepped on the learner's thread between updates
//! (lockstep), which makes a run bit-reproducible for a seed. The trajectory channel holds at
//! most `run.queue_capacity` meta-rollouts: a full channel blocks the workers (backpressure).
//! Every update appends a row to `training.csv`; checkpoints go to `checkpoint/` (weights,
//! optimiser moments, counters, sampler state, resolved config, seed) and a run resumes from one.

use std::fs::OpenOptions;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use sacmrl_infer::PolicyWeights;
use sacmrl_learner::learner::{Learner, UpdateStats};
use sacmrl_rollout::{MetaRollout, RolloutError, RolloutWorker, TaskSupplier};
use sacmrl_scheduler::{Scheduler, SchedulerState, TaskSpec};

use crate::{BuildLearner as _, TrainConfig, TrainError};

/// What the learner reports after each update.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Progress {
    pub update: u64,
    pub updates_total: u64,
    pub policy_version: u64,
    pub episodes: u64,
    pub agent_steps: u64,
    pub vessel_steps: u64,
    /// Mean meta-rollout return of the update's batch.
    pub mean_return: f64,
    /// Share of the batch's policy-vessel episodes that ended in a collision (vessel, obstacle
    /// or leaving the area).
    pub collision_rate: f64,
    /// Share of the batch's episodes in which every policy vessel reached its goal.
    pub success_rate: f64,
    /// Vessel-steps simulated per second since the start of this run.
    pub vessel_steps_per_sec: f64,
    pub stale_dropped: u64,
    pub cem_round: u64,
    pub stats: UpdateStats,
}

/// Receives progress (the CLI draws a progress bar from it).
pub trait ProgressSink {
    fn on_update(&mut self, progress: &Progress);
}

impl<F: FnMut(&Progress)> ProgressSink for F {
    fn on_update(&mut self, progress: &Progress) {
        self(progress)
    }
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    pub out_dir: PathBuf,
    pub checkpoint_dir: PathBuf,
    pub final_progress: Progress,
    pub history: Vec<Progress>,
    pub seconds: f64,
}

/// The trainer's counters, checkpointed as `trainer.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Counters {
    pub seed: u64,
    pub updates: u64,
    pub episodes: u64,
    pub agent_steps: u64,
    pub vessel_steps: u64,
    pub stale_dropped: u64,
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

fn report_outcome(scheduler: &Mutex<Scheduler>, m: &MetaRollout) -> Result<(), TrainError> {
    scheduler
        .lock()
        .expect("scheduler lock")
        .report(m.task_id, m.meta_return)?;
    Ok(())
}

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The checkpoint directory of a run directory (or the directory itself if it is one).
pub fn checkpoint_dir(path: &Path) -> PathBuf {
    if path.join("learner.ot").exists() {
        path.to_path_buf()
    } else {
        path.join("checkpoint")
    }
}

fn write_checkpoint(
    out_dir: &Path,
    config: &TrainConfig,
    learner: &Learner,
    scheduler: &Mutex<Scheduler>,
    counters: &Counters,
) -> Result<PathBuf, TrainError> {
    let state = scheduler.lock().expect("scheduler lock").state();
    write_checkpoint_with(out_dir, config, learner, Some(&state), counters)
}

/// Writes `out_dir/checkpoint/` atomically (a temporary directory renamed into place): the
/// learner (weights and optimiser), the policy file, the trainer counters, the resolved config
/// and, when given, the scheduler state (the distributed scheduler keeps its own state file).
pub fn write_checkpoint_with(
    out_dir: &Path,
    config: &TrainConfig,
    learner: &Learner,
    scheduler_state: Option<&SchedulerState>,
    counters: &Counters,
) -> Result<PathBuf, TrainError> {
    let tmp = out_dir.join("checkpoint.tmp");
    let dst = out_dir.join("checkpoint");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    learner.save(&tmp)?;
    learner.weights()?.write_to(&tmp.join("policy.sacmrlw"))?;
    if let Some(state) = scheduler_state {
        let json = serde_json::to_string(state).map_err(|e| io_err(&tmp, e))?;
        std::fs::write(tmp.join("scheduler.json"), json).map_err(|e| io_err(&tmp, e))?;
    }
    std::fs::write(
        tmp.join("trainer.json"),
        serde_json::to_string_pretty(counters).map_err(|e| io_err(&tmp, e))?,
    )
    .map_err(|e| io_err(&tmp, e))?;
    std::fs::write(tmp.join("config.toml"), config.to_toml_string())
        .map_err(|e| io_err(&tmp, e))?;
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| io_err(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| io_err(&dst, e))?;
    Ok(dst)
}

/// Restores `learner` (weights, optimiser, version) from checkpoint directory `dir` and returns
/// the trainer counters saved with it. The caller checks the config first.
pub fn load_learner_checkpoint(dir: &Path, learner: &mut Learner) -> Result<Counters, TrainError> {
    learner.load(dir)?;
    let text = std::fs::read_to_string(dir.join("trainer.json")).map_err(|e| io_err(dir, e))?;
    serde_json::from_str(&text).map_err(|e| io_err(dir, e))
}

/// Opens `out_dir/training.csv` for appending; a new file gets the header first.
pub fn open_training_csv(out_dir: &Path) -> Result<std::fs::File, TrainError> {
    let path = out_dir.join("training.csv");
    let mut csv = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| io_err(&path, e))?;
    if csv.metadata().map(|m| m.len() == 0).unwrap_or(true) {
        csv.write_all(CSV_HEADER.as_bytes())
            .map_err(|e| io_err(&path, e))?;
    }
    Ok(csv)
}

/// Loads the config a checkpoint was written with.
pub fn checkpoint_config(path: &Path) -> Result<TrainConfig, TrainError> {
    let dir = checkpoint_dir(path);
    let file = dir.join("config.toml");
    let text = std::fs::read_to_string(&file).map_err(|e| io_err(&file, e))?;
    Ok(TrainConfig::from_toml_str(
        &text,
        &file.display().to_string(),
    )?)
}

/// The policy weights of a checkpoint (a checkpoint or run directory, or a `.sacmrlw` file).
pub fn checkpoint_weights(path: &Path) -> Result<PolicyWeights, TrainError> {
    let file = if path.is_file() {
        path.to_path_buf()
    } else {
        checkpoint_dir(path).join("policy.sacmrlw")
    };
    Ok(PolicyWeights::read_from(&file)?)
}

/// Episodes, collision rate of policy vessels and success rate of a batch.
pub fn batch_progress(batch: &[MetaRollout]) -> (u64, f64, f64) {
    let (mut episodes, mut agent_eps, mut collisions, mut successes) = (0u64, 0u64, 0u64, 0u64);
    for m in batch {
        for ep in &m.episodes {
            episodes += 1;
            if ep.success() {
                successes += 1;
            }
            for v in ep.vessels.iter().filter(|v| v.is_agent) {
                agent_eps += 1;
                if v.outcome.is_collision() {
                    collisions += 1;
                }
            }
        }
    }
    (
        episodes,
        collisions as f64 / agent_eps.max(1) as f64,
        successes as f64 / episodes.max(1) as f64,
    )
}

/// The header of `training.csv`.
pub const CSV_HEADER: &str = "update,policy_version,episodes,agent_steps,vessel_steps,mean_return,collision_rate,success_rate,alpha,quantile,cvar,policy_loss,value_loss,entropy,approx_kl,clip_fraction,sgmra_loss,gate_loss,grad_norm,vessel_steps_per_sec,stale_dropped,cem_round\n";

/// One row of `training.csv`.
pub fn csv_row(p: &Progress) -> String {
    let s = &p.stats;
    format!(
        "{},{},{},{},{},{:.5},{:.5},{:.5},{:.4},{:.5},{:.5},{:.6},{:.6},{:.6},{:.6},{:.5},{:.6},{:.6},{:.5},{:.1},{},{}\n",
        p.update,
        p.policy_version,
        p.episodes,
        p.agent_steps,
        p.vessel_steps,
        p.mean_return,
        p.collision_rate,
        p.success_rate,
        s.alpha,
        s.quantile,
        s.cvar,
        s.policy_loss,
        s.value_loss,
        s.entropy,
        s.approx_kl,
        s.clip_fraction,
        s.sgmra_loss,
        s.gate_loss,
        s.grad_norm,
        p.vessel_steps_per_sec,
        p.stale_dropped,
        p.cem_round
    )
}

/// Trains `config` into `out_dir` (created). With `resume`, continues from that checkpoint
/// (whose config must equal `config` apart from `run.updates`).
pub fn train(
    config: &TrainConfig,
    out_dir: &Path,
    resume: Option<&Path>,
    sink: &mut dyn ProgressSink,
) -> Result<TrainOutcome, TrainError> {
    if resume.is_none() && out_dir.join("training.csv").exists() {
        return Err(TrainError::Io {
            path: out_dir.display().to_string(),
            message: "already holds a run: resume it (--resume) or choose another output directory"
                .into(),
        });
    }
    std::fs::create_dir_all(out_dir).map_err(|e| io_err(out_dir, e))?;
    std::fs::write(
        out_dir.join("config.resolved.toml"),
        config.to_toml_string(),
    )
    .map_err(|e| io_err(out_dir, e))?;
    let scheduler = config.build_scheduler()?;
    let max_vessels = scheduler.max_vessels();
    let scheduler = Arc::new(Mutex::new(scheduler));
    let mut learner = config.build_learner()?;
    let mut counters = Counters {
        seed: config.seed,
        ..Counters::default()
    };
    if let Some(path) = resume {
        let dir = checkpoint_dir(path);
        let saved = checkpoint_config(&dir)?;
        let mut a = saved.clone();
        let mut b = config.clone();
        a.run.updates = 0;
        b.run.updates = 0;
        if a != b {
            return Err(TrainError::Checkpoint {
                path: dir.display().to_string(),
                message: "was written with a different config".into(),
            });
        }
        counters = load_learner_checkpoint(&dir, &mut learner)?;
        let text =
            std::fs::read_to_string(dir.join("scheduler.json")).map_err(|e| io_err(&dir, e))?;
        let state: SchedulerState = serde_json::from_str(&text).map_err(|e| io_err(&dir, e))?;
        scheduler.lock().expect("scheduler lock").restore(state)?;
    }
    let csv_path = out_dir.join("training.csv");
    let mut csv = open_training_csv(out_dir)?;

    let started = Instant::now();
    let start_vessel_steps = counters.vessel_steps;
    let total = config.run.updates;
    let n_batch = config.learner.meta_rollouts_per_update;
    let mut history = Vec::new();
    let mut last = Progress::default();
    let mut checkpoint = out_dir.join("checkpoint");

    // The meta-rollout source: lockstep worker or worker threads.
    enum Source {
        Lockstep(Box<RolloutWorker>, SharedScheduler),
        Threads {
            rx: Receiver<Result<MetaRollout, TrainError>>,
            stop: Arc<AtomicBool>,
            handles: Vec<std::thread::JoinHandle<()>>,
        },
    }
    let weights0 = learner.weights()?;
    let policy_slot = Arc::new(RwLock::new(Arc::new(weights0.clone())));
    let policy_version = Arc::new(AtomicU64::new(weights0.policy_version));
    let mut source = if config.run.workers == 0 {
        let mut supplier = SharedScheduler(scheduler.clone());
        let worker = RolloutWorker::new(
            config.worker.clone(),
            config.env.clone(),
            max_vessels,
            &weights0,
            config.seed,
            &mut supplier,
        )?;
        Source::Lockstep(Box::new(worker), supplier)
    } else {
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
            let seed = config
                .seed
                .wrapping_add(1 + w as u64)
                .wrapping_mul(0x9E37_79B9);
            handles.push(std::thread::spawn(move || {
                let run = || -> Result<(), TrainError> {
                    let mut supplier = SharedScheduler(scheduler.clone());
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
                            report_outcome(&scheduler, &m)?;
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
        Source::Threads { rx, stop, handles }
    };

    let mut pending: Vec<MetaRollout> = Vec::new();
    let result = (|| -> Result<(), TrainError> {
        while counters.updates < total {
            // Collect a batch of fresh meta-rollouts.
            while pending.len() < n_batch {
                let incoming: Vec<MetaRollout> = match &mut source {
                    Source::Lockstep(worker, supplier) => {
                        let done = worker.step(supplier)?;
                        for m in &done {
                            report_outcome(&scheduler, m)?;
                        }
                        done
                    }
                    Source::Threads { rx, .. } => match rx.recv_timeout(Duration::from_secs(600)) {
                        Ok(m) => vec![m?],
                        Err(RecvTimeoutError::Timeout) => {
                            return Err(TrainError::Worker("no meta-rollout for 600 s".into()));
                        }
                        Err(RecvTimeoutError::Disconnected) => {
                            return Err(TrainError::Worker("all workers exited".into()));
                        }
                    },
                };
                for m in incoming {
                    counters.vessel_steps += m.vessel_steps;
                    if learner.is_stale(&m) {
                        counters.stale_dropped += 1;
                    } else {
                        pending.push(m);
                    }
                }
            }
            let batch: Vec<MetaRollout> = pending.drain(..n_batch).collect();
            let progress_frac = counters.updates as f64 / total as f64;
            let stats = learner.update(&batch, progress_frac)?;
            counters.updates += 1;
            let (episodes, collision_rate, success_rate) = batch_progress(&batch);
            counters.episodes += episodes;
            counters.agent_steps += batch.iter().map(|m| m.agent_steps).sum::<u64>();
            let weights = learner.weights()?;
            match &mut source {
                Source::Lockstep(worker, _) => worker.set_policy(&weights)?,
                Source::Threads { .. } => {
                    *policy_slot.write().expect("policy slot") = Arc::new(weights);
                    policy_version.store(learner.policy_version(), Ordering::Release);
                }
            }
            let elapsed = started.elapsed().as_secs_f64().max(1e-9);
            last = Progress {
                update: counters.updates,
                updates_total: total,
                policy_version: learner.policy_version(),
                episodes: counters.episodes,
                agent_steps: counters.agent_steps,
                vessel_steps: counters.vessel_steps,
                mean_return: stats.mean_return,
                collision_rate,
                success_rate,
                vessel_steps_per_sec: (counters.vessel_steps - start_vessel_steps) as f64 / elapsed,
                stale_dropped: counters.stale_dropped,
                cem_round: scheduler.lock().expect("scheduler lock").stats().round,
                stats,
            };
            csv.write_all(csv_row(&last).as_bytes())
                .map_err(|e| io_err(&csv_path, e))?;
            sink.on_update(&last);
            history.push(last.clone());
            if counters
                .updates
                .is_multiple_of(config.run.checkpoint_every_updates)
                || counters.updates == total
            {
                checkpoint = write_checkpoint(out_dir, config, &learner, &scheduler, &counters)?;
            }
        }
        Ok(())
    })();
    if let Source::Threads { rx, stop, handles } = source {
        stop.store(true, Ordering::Relaxed);
        drop(rx);
        for h in handles {
            let _ = h.join();
        }
    }
    result?;
    if !checkpoint.join("learner.ot").exists() {
        checkpoint = write_checkpoint(out_dir, config, &learner, &scheduler, &counters)?;
    }
    crate::figures::training_curves(&history, out_dir)?;
    Ok(TrainOutcome {
        out_dir: out_dir.to_path_buf(),
        checkpoint_dir: checkpoint,
        final_progress: last,
        history,
        seconds: started.elapsed().as_secs_f64(),
    })
}
