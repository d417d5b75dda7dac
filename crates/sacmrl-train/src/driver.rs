//! The update driver: the one training loop of every `sacmrl train`, in process
//! ([`crate::trainer`]) and in the learner service (`services/learner`).
//!
//! ```text
//! MetaRolloutSource ──meta-rollouts──▶ staleness (Learner::is_stale) ──batch──▶ Learner::update
//!                                                                                  │
//!   WeightsSink ◀── new policy version ──┬── progress ──▶ ProgressSink, training.csv │
//!   SchedulerLink ── CEM round, sampler state ──▶ checkpoint/ and figures (cadence) ◀┘
//! ```
//!
//! The driver owns what both loops share: batch assembly (meta-rollouts in arrival order,
//! stale ones dropped and counted, leftovers kept for the next batch), the update with the
//! training progress, publishing, the `training.csv` row, the checkpoint cadence
//! (`run.checkpoint_every_updates`, the last update, and a stop with updates not yet saved),
//! the figures (with every checkpoint and at the end) and the resume rules (through
//! [`crate::checkpoint`]). What differs between the two lives behind small traits: where
//! meta-rollouts come from ([`MetaRolloutSource`]), where weights go ([`WeightsSink`]), what
//! the scheduler says ([`SchedulerLink`]) and who watches ([`ProgressSink`]).

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use sacmrl_infer::PolicyWeights;
use sacmrl_learner::learner::{Learner, LearnerError, UpdateStats};
use sacmrl_rollout::MetaRollout;
use sacmrl_scheduler::SchedulerState;
use sacmrl_sim::generators::ScenarioGenerator;

use crate::TrainError;
use crate::checkpoint::{self, CHECKPOINT, LEARNER_WEIGHTS, Manifest, TRAINING_CSV, io_err};
use crate::figures::{CurvePoint, training_curves};
use sacmrl_config::TrainConfig;

/// What the driver reports after each update.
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
    /// The scheduler's CEM round after the update.
    pub cem_round: u64,
    /// Seconds of this update, publishing included.
    pub update_seconds: f64,
    /// Seconds spent updating (publishing included) and waiting for meta-rollouts since this
    /// process started driving.
    pub total_update_seconds: f64,
    pub total_wait_seconds: f64,
    pub stats: UpdateStats,
    /// Per task family of a multi-family generator (`mixed`), in the generator's order; empty
    /// for a single-family one.
    pub families: Vec<FamilyProgress>,
}

/// The batch figures of one task family.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FamilyProgress {
    pub family: String,
    pub meta_rollouts: u64,
    pub episodes: u64,
    /// NaN where the batch had no task of the family.
    pub collision_rate: f64,
    pub success_rate: f64,
}

/// [`batch_progress`] per family of `generator` (empty for a single-family generator).
pub fn family_progress(
    batch: &[MetaRollout],
    generator: &dyn ScenarioGenerator,
) -> Vec<FamilyProgress> {
    let families = generator.families();
    if families.len() < 2 {
        return Vec::new();
    }
    families
        .into_iter()
        .map(|family| {
            let of = || batch.iter().filter(|m| generator.family(&m.z) == family);
            let (episodes, collision_rate, success_rate) = progress_of(of());
            let meta_rollouts = of().count() as u64;
            let none = meta_rollouts == 0;
            FamilyProgress {
                family: family.to_string(),
                meta_rollouts,
                episodes,
                collision_rate: if none { f64::NAN } else { collision_rate },
                success_rate: if none { f64::NAN } else { success_rate },
            }
        })
        .collect()
}

/// `training.csv`'s header for a generator: the [`csv_base_columns`], then for a multi-family
/// generator `episodes_F,collision_rate_F,success_rate_F` per family F (hyphens as
/// underscores).
pub fn csv_header(generator: &dyn ScenarioGenerator) -> String {
    let mut header = csv_base_columns().collect::<Vec<_>>().join(",");
    let families = generator.families();
    if families.len() > 1 {
        for f in families {
            let f = f.replace('-', "_");
            header.push_str(&format!(
                ",episodes_{f},collision_rate_{f},success_rate_{f}"
            ));
        }
    }
    header.push('\n');
    header
}

/// Receives progress (the CLI draws a progress bar from it; the learner service keeps its
/// status and metrics with it).
pub trait ProgressSink {
    fn on_update(&mut self, progress: &Progress);
    /// A meta-rollout was dropped as stale; `dropped` counts them over the whole run.
    fn on_stale(&mut self, _dropped: u64) {}
    /// A checkpoint was written to `dir`.
    fn on_checkpoint(&mut self, _dir: &Path, _manifest: &Manifest) {}
    /// An update was undone because its loss, gradient or weights were not finite (its batch
    /// is dropped); `in_a_row` counts such updates since the last good one.
    fn on_non_finite(&mut self, _in_a_row: u32) {}
    /// Writing a checkpoint failed (the previous one is kept; training goes on).
    fn on_checkpoint_failed(&mut self, _error: &TrainError) {}
}

impl<F: FnMut(&Progress)> ProgressSink for F {
    fn on_update(&mut self, progress: &Progress) {
        self(progress)
    }
}

/// Where admitted meta-rollouts come from.
pub trait MetaRolloutSource {
    /// Waits for the next meta-rollouts: at least one, those that arrived together, in order;
    /// `None` when the source has stopped (the driver then saves what it has and returns).
    fn next_rollouts(&mut self) -> Result<Option<Vec<MetaRollout>>, TrainError>;
}

/// Where each new policy version goes.
pub trait WeightsSink {
    /// Publishes the policy after update number `updates` (of the whole run).
    fn publish(&mut self, weights: PolicyWeights, updates: u64) -> Result<(), TrainError>;
}

/// What the driver asks the scheduler role.
pub trait SchedulerLink {
    /// The scheduler's CEM round now.
    fn cem_round(&mut self) -> u64;
    /// The sampler state to checkpoint with the learner; `None` where the scheduler keeps its
    /// own state (the scheduler service).
    fn state(&mut self) -> Option<SchedulerState>;
}

/// The roles the driver talks to.
pub struct DriverIo<'a> {
    pub source: &'a mut dyn MetaRolloutSource,
    pub weights: &'a mut dyn WeightsSink,
    pub scheduler: &'a mut dyn SchedulerLink,
    pub progress: &'a mut dyn ProgressSink,
}

impl std::fmt::Debug for DriverIo<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DriverIo").finish_non_exhaustive()
    }
}

/// What a drive leaves.
#[derive(Debug, Clone)]
pub struct Driven {
    /// The run's counters: what `checkpoint/trainer.json` holds at the end.
    pub manifest: Manifest,
    /// The progress of the last update of this drive (default when there was none).
    pub last: Progress,
    /// The progress of every update of this drive.
    pub history: Vec<Progress>,
    /// `run.updates` were reached; false when the source stopped first.
    pub finished: bool,
    pub checkpoint_dir: PathBuf,
    pub seconds: f64,
}

/// Episodes, collision rate of policy vessels and success rate of a batch.
pub fn batch_progress(batch: &[MetaRollout]) -> (u64, f64, f64) {
    progress_of(batch)
}

/// [`batch_progress`] of any selection of meta-rollouts (a family's, without copying them).
fn progress_of<'a>(rollouts: impl IntoIterator<Item = &'a MetaRollout>) -> (u64, f64, f64) {
    let (mut episodes, mut agent_eps, mut collisions, mut successes) = (0u64, 0u64, 0u64, 0u64);
    for m in rollouts {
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

/// The columns of `training.csv` before the per-family ones: each name beside the value it
/// writes, so header and rows cannot drift apart.
type Column = (&'static str, fn(&Progress) -> String);

const COLUMNS: &[Column] = &[
    ("update", |p| p.update.to_string()),
    ("policy_version", |p| p.policy_version.to_string()),
    ("episodes", |p| p.episodes.to_string()),
    ("agent_steps", |p| p.agent_steps.to_string()),
    ("vessel_steps", |p| p.vessel_steps.to_string()),
    ("mean_return", |p| format!("{:.5}", p.mean_return)),
    ("collision_rate", |p| format!("{:.5}", p.collision_rate)),
    ("success_rate", |p| format!("{:.5}", p.success_rate)),
    ("alpha", |p| format!("{:.4}", p.stats.alpha)),
    ("quantile", |p| format!("{:.5}", p.stats.quantile)),
    ("cvar", |p| format!("{:.5}", p.stats.cvar)),
    ("policy_loss", |p| format!("{:.6}", p.stats.policy_loss)),
    ("value_loss", |p| format!("{:.6}", p.stats.value_loss)),
    ("entropy", |p| format!("{:.6}", p.stats.entropy)),
    ("approx_kl", |p| format!("{:.6}", p.stats.approx_kl)),
    ("clip_fraction", |p| format!("{:.5}", p.stats.clip_fraction)),
    ("sgmra_loss", |p| format!("{:.6}", p.stats.sgmra_loss)),
    ("gate_loss", |p| format!("{:.6}", p.stats.gate_loss)),
    ("grad_norm", |p| format!("{:.5}", p.stats.grad_norm)),
    ("vessel_steps_per_sec", |p| {
        format!("{:.1}", p.vessel_steps_per_sec)
    }),
    ("stale_dropped", |p| p.stale_dropped.to_string()),
    ("cem_round", |p| p.cem_round.to_string()),
    ("policy_lag_mean", |p| {
        format!("{:.3}", p.stats.policy_lag_mean)
    }),
    ("is_weight_mean", |p| {
        format!("{:.4}", p.stats.is_weight_mean)
    }),
    ("is_weight_truncated_share", |p| {
        format!("{:.4}", p.stats.is_weight_truncated_share)
    }),
    ("update_seconds", |p| {
        format!("{:.4}", p.stats.seconds.total)
    }),
];

/// The names of `training.csv`'s columns before the per-family ones, in order.
pub fn csv_base_columns() -> impl Iterator<Item = &'static str> {
    COLUMNS.iter().map(|(name, _)| *name)
}

/// One row of `training.csv`: the [`csv_base_columns`], then per family of `p.families` its
/// episodes, collision rate and success rate (rates empty without episodes).
pub fn csv_row(p: &Progress) -> String {
    let mut fields: Vec<String> = COLUMNS.iter().map(|(_, value)| value(p)).collect();
    let rate = |r: f64| {
        if r.is_finite() {
            format!("{r:.5}")
        } else {
            String::new()
        }
    };
    for f in &p.families {
        fields.extend([
            f.episodes.to_string(),
            rate(f.collision_rate),
            rate(f.success_rate),
        ]);
    }
    let mut row = fields.join(",");
    row.push('\n');
    row
}

/// Opens `out_dir/training.csv` for appending (a new file gets the header first) after cutting
/// it back to the rows of updates `1..=keep_updates` (rows a stopped or killed learner wrote
/// after its last checkpoint describe updates that resuming repeats). Returns the file and the
/// curve points of the rows kept.
pub fn open_training_csv(
    out_dir: &Path,
    keep_updates: u64,
    header: &str,
) -> Result<(std::fs::File, Vec<CurvePoint>), TrainError> {
    let path = out_dir.join(TRAINING_CSV);
    let mut curve = Vec::new();
    if let Ok(text) = std::fs::read_to_string(&path) {
        let (kept, dropped) = cut_csv(&text, keep_updates, &mut curve);
        if dropped > 0 {
            sacmrl_fs::write_atomic(&path, kept.as_bytes()).map_err(|e| io_err(&path, e))?;
            tracing::info!(
                rows = dropped,
                "dropped the rows of {} after update {keep_updates} (not in the checkpoint)",
                path.display()
            );
        }
    }
    let mut csv = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| io_err(&path, e))?;
    if csv.metadata().map(|m| m.len() == 0).unwrap_or(true) {
        csv.write_all(header.as_bytes())
            .map_err(|e| io_err(&path, e))?;
    }
    Ok((csv, curve))
}

/// The largest backlog of `training.csv` text held in memory while the disk refuses it
/// (~50k rows); rows beyond it are dropped, counted and logged.
const CSV_BACKLOG_MAX_BYTES: usize = 16 << 20;

/// `training.csv` open for appending. A row the disk refuses (full, or a flaky network mount)
/// stays in memory and is written ahead of the next row, so training goes on, as it does when a
/// checkpoint cannot be written, and the file is whole again once there is room; only a process
/// that dies while rows are held (or a backlog past [`CSV_BACKLOG_MAX_BYTES`]) loses rows.
struct CsvLog<W: Write = std::fs::File> {
    file: W,
    path: PathBuf,
    /// Bytes not yet written, oldest first (a partly written row continues where it stopped).
    backlog: Vec<u8>,
    /// Rows dropped because the backlog was full.
    dropped_rows: u64,
}

impl<W: Write> CsvLog<W> {
    fn new(file: W, path: PathBuf) -> Self {
        Self {
            file,
            path,
            backlog: Vec::new(),
            dropped_rows: 0,
        }
    }

    /// Whether the last write failed: what it did not take is still held (so an outage is
    /// logged once, and its end once).
    fn failing(&self) -> bool {
        !self.backlog.is_empty()
    }

    /// Queues `row` and writes as much of the backlog as the file takes.
    fn append(&mut self, row: &str) {
        let was_failing = self.failing();
        if self.backlog.len() + row.len() > CSV_BACKLOG_MAX_BYTES {
            self.dropped_rows += 1;
        } else {
            self.backlog.extend_from_slice(row.as_bytes());
        }
        self.flush(was_failing);
    }

    /// Writes the backlog; what the file does not take stays queued. Whether it is empty.
    /// `was_failing`: whether an outage was already logged.
    fn flush(&mut self, was_failing: bool) -> bool {
        while !self.backlog.is_empty() {
            let error = match self.file.write(&self.backlog) {
                Ok(0) => std::io::Error::from(std::io::ErrorKind::WriteZero),
                Ok(n) => {
                    self.backlog.drain(..n);
                    continue;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => e,
            };
            if !was_failing {
                tracing::warn!(
                    path = %self.path.display(),
                    %error,
                    "writing training.csv failed; its rows are held in memory and written once it \
                     can be, training goes on"
                );
            }
            return false;
        }
        if was_failing {
            tracing::info!(
                path = %self.path.display(),
                dropped_rows = self.dropped_rows,
                "training.csv written again; the rows held while it could not be are in it"
            );
        }
        true
    }
}

impl<W: Write> Drop for CsvLog<W> {
    fn drop(&mut self) {
        let was_failing = self.failing();
        if !self.flush(was_failing) || self.dropped_rows > 0 {
            tracing::error!(
                path = %self.path.display(),
                unwritten_bytes = self.backlog.len(),
                dropped_rows = self.dropped_rows,
                "training.csv is missing rows: the disk refused them until the run ended"
            );
        }
    }
}

/// The rows of `text` up to update `keep` (the header and unreadable lines are kept), the
/// number of rows dropped, and the curve points of the rows kept.
fn cut_csv(text: &str, keep: u64, curve: &mut Vec<CurvePoint>) -> (String, usize) {
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return (String::new(), 0);
    };
    let names: Vec<&str> = header.split(',').collect();
    let col = |name: &str| names.iter().position(|n| *n == name);
    let cols = (
        col("update"),
        col("episodes"),
        col("mean_return"),
        col("collision_rate"),
        col("success_rate"),
    );
    // Family columns: `collision_rate_F` and `success_rate_F`, in their order.
    let families: Vec<(String, usize, Option<usize>)> = names
        .iter()
        .enumerate()
        .filter_map(|(i, n)| {
            let f = n.strip_prefix("collision_rate_")?;
            Some((f.replace('_', "-"), i, col(&format!("success_rate_{f}"))))
        })
        .collect();
    let mut kept = format!("{header}\n");
    let mut dropped = 0;
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        let get = |i: Option<usize>| i.and_then(|i| fields.get(i)).map(|f| f.trim());
        if let Some(update) = get(cols.0).and_then(|f| f.parse::<u64>().ok())
            && update > keep
        {
            dropped += 1;
            continue;
        }
        kept.push_str(line);
        kept.push('\n');
        let num = |i| get(i).and_then(|f| f.parse::<f64>().ok());
        if let (Some(episodes), Some(mean_return), Some(collision_rate), Some(success_rate)) =
            (num(cols.1), num(cols.2), num(cols.3), num(cols.4))
        {
            let rate = |i: Option<usize>| num(i).unwrap_or(f64::NAN);
            curve.push(CurvePoint {
                episodes,
                mean_return,
                collision_rate,
                success_rate,
                families: families
                    .iter()
                    .map(|(f, c, s)| (f.clone(), rate(Some(*c)), rate(*s)))
                    .collect(),
            });
        }
    }
    (kept, dropped)
}

/// Runs updates of `learner` until `config.run.updates` are done (counted over the whole run,
/// from `manifest`) or `io.source` stops, writing into run directory `out_dir`.
///
/// Per update: meta-rollouts from the source until a batch of
/// `learner.meta_rollouts_per_update` fresh ones is pending (stale ones are counted and
/// dropped; the rest of what arrived together waits for the next batch); the update with
/// training progress `updates / run.updates`; the new weights to `io.weights`; the progress
/// (with the scheduler's CEM round) as a `training.csv` row and to `io.progress`; a checkpoint
/// (with the scheduler's state where it gives one) and the figures every
/// `run.checkpoint_every_updates` and after the last update. When the source stops, what the
/// checkpoint does not hold yet (updates, counts of meta-rollouts that arrived since) is
/// checkpointed and the figures are drawn; meta-rollouts still waiting for a batch are dropped.
pub fn drive(
    config: &TrainConfig,
    out_dir: &Path,
    learner: &mut Learner,
    manifest: Manifest,
    io: DriverIo<'_>,
) -> Result<Driven, TrainError> {
    let DriverIo {
        source,
        weights,
        scheduler,
        progress,
    } = io;
    let mut manifest = Manifest {
        format: checkpoint::FORMAT,
        ..manifest
    };
    let csv_path = out_dir.join(TRAINING_CSV);
    let generator = config.task.generator()?;
    let checkpoint_dir = out_dir.join(CHECKPOINT);
    // A run directory with rows in training.csv always has a checkpoint: the state this
    // drive starts from is saved first unless `checkpoint/` already holds it (it does not
    // after a fresh start, or after a resume that fell back to `checkpoint.old/` or to an
    // interrupted swap), so a restart that finds rows but no checkpoint knows something was
    // lost (`checkpoint::newest_verified`) and a damaged `checkpoint/` is replaced at once.
    let holds_start = checkpoint::verify(&checkpoint_dir).is_ok_and(|m| {
        m.counters == manifest.counters && m.policy_version == manifest.policy_version
    });
    if !holds_start {
        checkpoint::write(
            out_dir,
            config,
            learner,
            &manifest,
            scheduler.state().as_ref(),
        )?;
    }
    let (csv, mut curve) = open_training_csv(
        out_dir,
        manifest.counters.updates,
        &csv_header(generator.as_ref()),
    )?;
    let mut csv = CsvLog::new(csv, csv_path);
    let started = Instant::now();
    let start_vessel_steps = manifest.counters.vessel_steps;
    let total = config.run.updates;
    let n_batch = config.learner.meta_rollouts_per_update;
    let every = config.run.checkpoint_every_updates;
    // What checkpoint/ holds (None: nothing of this run).
    let mut saved = checkpoint_dir
        .join(LEARNER_WEIGHTS)
        .exists()
        .then(|| manifest.clone());
    let mut drawn = false;
    let mut pending: Vec<MetaRollout> = Vec::new();
    let mut history = Vec::new();
    let mut last = Progress::default();
    let (mut total_update_seconds, mut total_wait_seconds) = (0.0, 0.0);
    let mut non_finite_in_a_row = 0u32;

    'updates: while manifest.counters.updates < total {
        let wait_started = Instant::now();
        while pending.len() < n_batch {
            let Some(incoming) = source.next_rollouts()? else {
                break 'updates;
            };
            for m in incoming {
                manifest.counters.vessel_steps += m.vessel_steps;
                if learner.is_stale(&m) {
                    manifest.counters.stale_dropped += 1;
                    progress.on_stale(manifest.counters.stale_dropped);
                } else {
                    pending.push(m);
                }
            }
        }
        total_wait_seconds += wait_started.elapsed().as_secs_f64();
        let update_started = Instant::now();
        let batch: Vec<MetaRollout> = pending.drain(..n_batch).collect();
        let stats = match learner.update(&batch, manifest.counters.updates as f64 / total as f64) {
            Ok(stats) => stats,
            Err(LearnerError::NonFinite { what }) => {
                // The learner put its last good weights back: nothing is published or saved,
                // the batch is dropped.
                non_finite_in_a_row += 1;
                progress.on_non_finite(non_finite_in_a_row);
                let limit = config.learner.max_non_finite_updates;
                tracing::warn!(
                    in_a_row = non_finite_in_a_row,
                    limit,
                    "update skipped: {what} is not finite (its {} meta-rollouts are dropped)",
                    batch.len()
                );
                if non_finite_in_a_row >= limit {
                    // Stop loudly, with the last good state saved.
                    if saved.as_ref() != Some(&manifest) {
                        let _ = save(
                            out_dir, config, learner, &manifest, &curve, scheduler, progress,
                        );
                    }
                    return Err(TrainError::NonFinite {
                        in_a_row: non_finite_in_a_row,
                        what,
                    });
                }
                continue 'updates;
            }
            Err(e) => return Err(e.into()),
        };
        non_finite_in_a_row = 0;
        manifest.counters.updates += 1;
        let (episodes, collision_rate, success_rate) = batch_progress(&batch);
        let families = family_progress(&batch, generator.as_ref());
        manifest.counters.episodes += episodes;
        manifest.counters.agent_steps += batch.iter().map(|m| m.agent_steps).sum::<u64>();
        weights.publish(learner.weights()?, manifest.counters.updates)?;
        let update_seconds = update_started.elapsed().as_secs_f64();
        total_update_seconds += update_seconds;
        let elapsed = started.elapsed().as_secs_f64().max(1e-9);
        let c = manifest.counters;
        last = Progress {
            update: c.updates,
            updates_total: total,
            policy_version: learner.policy_version(),
            episodes: c.episodes,
            agent_steps: c.agent_steps,
            vessel_steps: c.vessel_steps,
            mean_return: stats.mean_return,
            collision_rate,
            success_rate,
            vessel_steps_per_sec: (c.vessel_steps - start_vessel_steps) as f64 / elapsed,
            stale_dropped: c.stale_dropped,
            cem_round: scheduler.cem_round(),
            update_seconds,
            total_update_seconds,
            total_wait_seconds,
            stats,
            families,
        };
        manifest.policy_version = last.policy_version;
        manifest.cem_round = last.cem_round;
        csv.append(&csv_row(&last));
        progress.on_update(&last);
        tracing::debug!(
            update = c.updates,
            version = last.policy_version,
            "update done"
        );
        curve.push(CurvePoint::from(&last));
        history.push(last.clone());
        drawn = false;
        if (c.updates.is_multiple_of(every) || c.updates == total)
            && save(
                out_dir, config, learner, &manifest, &curve, scheduler, progress,
            )
        {
            saved = Some(manifest.clone());
            drawn = true;
        }
    }
    // A stop leaves the checkpoint holding every update and every count.
    if saved.as_ref() != Some(&manifest) {
        save(
            out_dir, config, learner, &manifest, &curve, scheduler, progress,
        );
    } else if !drawn {
        draw_curves(&curve, out_dir);
    }
    Ok(Driven {
        finished: manifest.counters.updates >= total,
        manifest,
        last,
        history,
        checkpoint_dir,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The training-curve figures. A figure that cannot be drawn (no font in a slim container, a
/// full disk) is worth a warning, never a stopped training run: the checkpoint and
/// `training.csv` hold everything the figure shows.
fn draw_curves(curve: &[CurvePoint], out_dir: &Path) {
    static WARNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    if let Err(error) = training_curves(curve, out_dir)
        && !WARNED.swap(true, std::sync::atomic::Ordering::Relaxed)
    {
        tracing::warn!(%error, "training-curve figures not drawn (training goes on; warned once)");
    }
}

/// A checkpoint (with the scheduler's state where it gives one) and the figures; whether the
/// checkpoint was written. A failed write (a full disk) keeps the previous checkpoint, is
/// logged and reported to `progress`, and training goes on: the next cadence tries again.
fn save(
    out_dir: &Path,
    config: &TrainConfig,
    learner: &Learner,
    manifest: &Manifest,
    curve: &[CurvePoint],
    scheduler: &mut dyn SchedulerLink,
    progress: &mut dyn ProgressSink,
) -> bool {
    let state = scheduler.state();
    let dir = match checkpoint::write(out_dir, config, learner, manifest, state.as_ref()) {
        Ok(dir) => dir,
        Err(error) => {
            tracing::error!(
                update = manifest.counters.updates,
                "writing the checkpoint failed, the previous one is kept and training goes \
                 on: {error}"
            );
            progress.on_checkpoint_failed(&error);
            return false;
        }
    };
    draw_curves(curve, out_dir);
    tracing::debug!(
        update = manifest.counters.updates,
        version = manifest.policy_version,
        "checkpoint written"
    );
    progress.on_checkpoint(&dir, manifest);
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header `training.csv` has always had: the file format that readers (the report,
    /// the figures, users' scripts) rely on.
    const CSV_HEADER: &str = "update,policy_version,episodes,agent_steps,vessel_steps,mean_return,collision_rate,success_rate,alpha,quantile,cvar,policy_loss,value_loss,entropy,approx_kl,clip_fraction,sgmra_loss,gate_loss,grad_norm,vessel_steps_per_sec,stale_dropped,cem_round,policy_lag_mean,is_weight_mean,is_weight_truncated_share,update_seconds\n";

    #[test]
    fn the_columns_and_their_formats_are_the_files_format() {
        let p = Progress {
            update: 7,
            policy_version: 8,
            episodes: 96,
            agent_steps: 1000,
            vessel_steps: 3000,
            mean_return: -1.234567,
            collision_rate: 0.25,
            success_rate: 0.5,
            vessel_steps_per_sec: 12345.678,
            stale_dropped: 2,
            cem_round: 3,
            stats: UpdateStats {
                alpha: 0.123456,
                entropy: 1.5,
                grad_norm: 0.75,
                ..UpdateStats::default()
            },
            ..Progress::default()
        };
        assert_eq!(
            csv_row(&p),
            "7,8,96,1000,3000,-1.23457,0.25000,0.50000,0.1235,0.00000,0.00000,0.000000,0.000000,\
             1.500000,0.000000,0.00000,0.000000,0.000000,0.75000,12345.7,2,3,0.000,0.0000,0.0000,\
             0.0000\n"
        );
    }

    fn row(update: u64, episodes: u64) -> String {
        csv_row(&Progress {
            update,
            episodes,
            mean_return: -(update as f64),
            collision_rate: 0.25,
            success_rate: 0.5,
            ..Progress::default()
        })
    }

    /// A file that takes at most `room` bytes, then refuses every write as a full disk does.
    struct Disk {
        written: std::rc::Rc<std::cell::RefCell<Vec<u8>>>,
        room: std::rc::Rc<std::cell::Cell<usize>>,
    }

    impl Write for Disk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room.get());
            if n == 0 {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.room.set(self.room.get() - n);
            self.written.borrow_mut().extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn csv_rows_a_full_disk_refuses_are_held_and_written_in_order_once_there_is_room() {
        let written = std::rc::Rc::default();
        let room = std::rc::Rc::new(std::cell::Cell::new(usize::MAX));
        let disk = Disk {
            written: std::rc::Rc::clone(&written),
            room: std::rc::Rc::clone(&room),
        };
        let rows: Vec<String> = (1..=6).map(|u| row(u, 4 * u)).collect();
        let mut log = CsvLog::new(disk, PathBuf::from("training.csv"));
        log.append(&rows[0]);
        // The disk fills in the middle of the second row: its tail and two more rows wait.
        room.set(rows[1].len() / 2);
        log.append(&rows[1]);
        log.append(&rows[2]);
        log.append(&rows[3]);
        assert!(log.failing());
        assert_eq!(written.borrow().len(), rows[0].len() + rows[1].len() / 2);
        // Space again: the next row goes out behind the held ones, byte for byte in order.
        room.set(usize::MAX);
        log.append(&rows[4]);
        assert!(!log.failing() && log.backlog.is_empty());
        log.append(&rows[5]);
        drop(log);
        assert_eq!(
            String::from_utf8(written.borrow().clone()).unwrap(),
            rows.concat()
        );
    }

    #[test]
    fn a_mixed_generator_gets_family_columns_that_read_back_as_curve_points() {
        let mixed = sacmrl_sim::generators::by_name("mixed").unwrap();
        let header = csv_header(mixed.as_ref());
        assert!(header.starts_with(CSV_HEADER.trim_end()));
        assert!(
            header
                .trim_end()
                .ends_with("episodes_high_risk,collision_rate_high_risk,success_rate_high_risk"),
            "{header}"
        );
        let plain = sacmrl_sim::generators::by_name("high-risk").unwrap();
        assert_eq!(csv_header(plain.as_ref()), CSV_HEADER);
        let family = |name: &str, episodes, c, s| FamilyProgress {
            family: name.into(),
            meta_rollouts: episodes / 2,
            episodes,
            collision_rate: c,
            success_rate: s,
        };
        let p = Progress {
            update: 1,
            episodes: 32,
            families: vec![
                family("water-area-a", 20, 0.1, 0.9),
                family("long-range", 12, 0.5, 0.25),
                family("high-risk", 0, f64::NAN, f64::NAN),
            ],
            ..Progress::default()
        };
        let row = csv_row(&p);
        assert_eq!(
            row.split(',').count(),
            header.split(',').count(),
            "{header}{row}"
        );
        assert!(row.trim_end().ends_with(",0,,"), "{row}");
        let mut curve = Vec::new();
        cut_csv(&format!("{header}{row}"), 10, &mut curve);
        let f = &curve[0].families;
        assert_eq!(f.len(), 3);
        assert_eq!((f[1].0.as_str(), f[1].1, f[1].2), ("long-range", 0.5, 0.25));
        assert!(f[2].1.is_nan() && f[2].0 == "high-risk");
    }

    #[test]
    fn the_csv_is_cut_back_to_the_checkpoint_and_read_as_curve_points() {
        let text = format!("{CSV_HEADER}{}{}{}", row(1, 16), row(2, 32), row(3, 48));
        let mut curve = Vec::new();
        let (kept, dropped) = cut_csv(&text, 2, &mut curve);
        assert_eq!(dropped, 1);
        assert_eq!(kept, format!("{CSV_HEADER}{}{}", row(1, 16), row(2, 32)));
        assert_eq!(
            curve,
            vec![
                CurvePoint {
                    episodes: 16.0,
                    mean_return: -1.0,
                    collision_rate: 0.25,
                    success_rate: 0.5,
                    families: Vec::new(),
                },
                CurvePoint {
                    episodes: 32.0,
                    mean_return: -2.0,
                    collision_rate: 0.25,
                    success_rate: 0.5,
                    families: Vec::new(),
                },
            ]
        );
        let mut curve = Vec::new();
        assert_eq!(cut_csv(&text, 3, &mut curve), (text.clone(), 0));
        assert_eq!(curve.len(), 3);
        assert_eq!(
            cut_csv(&text, 0, &mut Vec::new()),
            (CSV_HEADER.to_string(), 3)
        );
    }

    #[test]
    fn opening_the_csv_writes_the_header_once_and_cuts_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let (mut f, curve) = open_training_csv(dir.path(), 0, CSV_HEADER).unwrap();
        assert!(curve.is_empty());
        f.write_all(row(1, 16).as_bytes()).unwrap();
        f.write_all(row(2, 32).as_bytes()).unwrap();
        drop(f);
        let (_, curve) = open_training_csv(dir.path(), 1, CSV_HEADER).unwrap();
        assert_eq!(curve.len(), 1);
        let text = std::fs::read_to_string(dir.path().join(TRAINING_CSV)).unwrap();
        assert_eq!(text, format!("{CSV_HEADER}{}", row(1, 16)));
    }
}
