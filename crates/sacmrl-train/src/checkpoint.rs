//! The run directory and the checkpoint format, in one place: what every `sacmrl train` (the
//! local cluster's learner service and `--in-process`) writes, and the rules for resuming.
//!
//! ```text
//! <out>/
//!   config.resolved.toml     the config as run
//!   training.csv             one row per update (`driver::CSV_HEADER`); on resume cut back to
//!                            the checkpoint's update count, so rows and weights agree
//!   training.png, .svg       mean meta-rollout return per update (at every checkpoint and at
//!   collision_rate.png, .svg the end), collision and success rate
//!   checkpoint/              written whole or not at all (`checkpoint.tmp/` renamed into place)
//!     learner.ot             weights and Adam moments (`Learner::save`)
//!     learner.json           the learner's policy version, update count, Adam step
//!     policy.sacmrlw         the policy alone (what workers and `sacmrl eval` read)
//!     trainer.json           the manifest: format, seed, counters, policy version, CEM round
//!     config.toml            the resolved config the checkpoint was written with
//!     scheduler.json         the sampler state (`SchedulerState`): at every checkpoint in
//!                            process; the local cluster copies the scheduler's own state in
//!                            when it stops
//!   eval/                    the final evaluation (`sacmrl train` without `--no-eval`)
//!   cluster.json, logs/,     the local cluster only: addresses, one log per process, and the
//!   scheduler-state.json     scheduler service's state file (what a restarted scheduler reads)
//! ```
//!
//! Resume rules ([`Resume`]): a fresh run refuses a directory that already holds one
//! (`training.csv`); a resumed run needs the same config apart from `run.updates` (the learner
//! service, which resumes its own directory whenever it restarts, also ignores `run.workers`:
//! a cluster's worker count is a number of processes that `sacmrl scale` changes).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use sacmrl_infer::PolicyWeights;
use sacmrl_learner::learner::Learner;
use sacmrl_scheduler::SchedulerState;

use crate::{BuildLearner as _, TrainConfig, TrainError};

/// The checkpoint directory inside a run directory.
pub const CHECKPOINT: &str = "checkpoint";
/// One row per update.
pub const TRAINING_CSV: &str = "training.csv";
/// The config as run, at the top of the run directory.
pub const RESOLVED_CONFIG: &str = "config.resolved.toml";
/// The local cluster's scheduler state file, at the top of the run directory.
pub const SCHEDULER_STATE_FILE: &str = "scheduler-state.json";
/// Files of a checkpoint directory.
pub const LEARNER_WEIGHTS: &str = "learner.ot";
pub const LEARNER_COUNTERS: &str = "learner.json";
pub const POLICY: &str = "policy.sacmrlw";
pub const MANIFEST: &str = "trainer.json";
pub const CONFIG: &str = "config.toml";
pub const SCHEDULER: &str = "scheduler.json";

/// The manifest format this build writes (and the newest it reads).
pub const FORMAT: u32 = 1;

/// The trainer's counters over the whole run (resumes included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    pub updates: u64,
    pub episodes: u64,
    pub agent_steps: u64,
    /// Vessel-steps of every meta-rollout that reached the driver, stale ones included.
    pub vessel_steps: u64,
    pub stale_dropped: u64,
}

/// `checkpoint/trainer.json`. Files written before the manifest had a format (plain counters
/// and the seed) read as format 1 with policy version and CEM round 0.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Manifest {
    #[serde(default = "first_format")]
    pub format: u32,
    pub seed: u64,
    #[serde(flatten)]
    pub counters: Counters,
    /// The learner's policy version at the checkpoint.
    #[serde(default)]
    pub policy_version: u64,
    /// The scheduler's CEM round at the checkpoint.
    #[serde(default)]
    pub cem_round: u64,
}

fn first_format() -> u32 {
    1
}

impl Manifest {
    /// The manifest of a run that has not updated yet.
    pub fn fresh(seed: u64) -> Self {
        Self {
            format: FORMAT,
            seed,
            counters: Counters::default(),
            policy_version: 0,
            cem_round: 0,
        }
    }
}

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn checkpoint_err(dir: &Path, message: impl Into<String>) -> TrainError {
    TrainError::Checkpoint {
        path: dir.display().to_string(),
        message: message.into(),
    }
}

/// The checkpoint directory of a run directory (or the directory itself if it is one).
pub fn checkpoint_dir(path: &Path) -> PathBuf {
    // A policy-only checkpoint (the shipped `policies/*`: policy, config, manifest) counts too.
    let policy_only = path.join(POLICY).exists() && !path.join(CHECKPOINT).is_dir();
    if path.join(LEARNER_WEIGHTS).exists() || policy_only {
        path.to_path_buf()
    } else {
        path.join(CHECKPOINT)
    }
}

/// Writes `out_dir/checkpoint/` atomically (a temporary directory renamed into place): the
/// learner (weights and optimiser), the policy file, the manifest, the resolved config and,
/// when given, the scheduler state. Returns the checkpoint directory.
pub fn write(
    out_dir: &Path,
    config: &TrainConfig,
    learner: &Learner,
    manifest: &Manifest,
    scheduler_state: Option<&SchedulerState>,
) -> Result<PathBuf, TrainError> {
    let tmp = out_dir.join(format!("{CHECKPOINT}.tmp"));
    let dst = out_dir.join(CHECKPOINT);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    learner.save(&tmp)?;
    learner.weights()?.write_to(&tmp.join(POLICY))?;
    if let Some(state) = scheduler_state {
        let json = serde_json::to_string(state).map_err(|e| io_err(&tmp, e))?;
        std::fs::write(tmp.join(SCHEDULER), json).map_err(|e| io_err(&tmp, e))?;
    }
    let json = serde_json::to_string_pretty(manifest).map_err(|e| io_err(&tmp, e))?;
    std::fs::write(tmp.join(MANIFEST), json).map_err(|e| io_err(&tmp, e))?;
    std::fs::write(tmp.join(CONFIG), config.to_toml_string()).map_err(|e| io_err(&tmp, e))?;
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| io_err(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| io_err(&dst, e))?;
    Ok(dst)
}

/// The manifest of checkpoint directory `dir`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, TrainError> {
    let file = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&file).map_err(|e| io_err(&file, e))?;
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| io_err(&file, e))?;
    if manifest.format > FORMAT {
        return Err(checkpoint_err(
            dir,
            format!(
                "manifest format {} is newer than this build's {FORMAT}",
                manifest.format
            ),
        ));
    }
    Ok(manifest)
}

/// The sampler state of checkpoint directory `dir`, if it holds one.
pub fn read_scheduler_state(dir: &Path) -> Result<Option<SchedulerState>, TrainError> {
    let file = dir.join(SCHEDULER);
    if !file.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&file).map_err(|e| io_err(&file, e))?;
    Ok(Some(
        serde_json::from_str(&text).map_err(|e| io_err(&file, e))?,
    ))
}

/// Adds (or replaces) the sampler state of an existing checkpoint directory, atomically (the
/// local cluster's supervisor, once the scheduler process has saved its final state).
pub fn write_scheduler_state(dir: &Path, state: &SchedulerState) -> Result<(), TrainError> {
    let file = dir.join(SCHEDULER);
    let tmp = dir.join(format!(".{SCHEDULER}.tmp"));
    let json = serde_json::to_string(state).map_err(|e| io_err(&tmp, e))?;
    std::fs::write(&tmp, json).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, &file).map_err(|e| io_err(&file, e))
}

/// Loads the config a checkpoint was written with (a run or checkpoint directory).
pub fn read_config(path: &Path) -> Result<TrainConfig, TrainError> {
    let file = checkpoint_dir(path).join(CONFIG);
    let text = std::fs::read_to_string(&file).map_err(|e| io_err(&file, e))?;
    Ok(TrainConfig::from_toml_str(
        &text,
        &file.display().to_string(),
    )?)
}

/// The policy weights of a checkpoint (a checkpoint or run directory, or a `.sacmrlw` file).
pub fn read_weights(path: &Path) -> Result<PolicyWeights, TrainError> {
    let file = if path.is_file() {
        path.to_path_buf()
    } else {
        checkpoint_dir(path).join(POLICY)
    };
    Ok(PolicyWeights::read_from(&file)?)
}

/// Where a run's learner comes from.
#[derive(Debug, Clone, Copy)]
pub enum Resume<'a> {
    /// A fresh run: an output directory that already holds a run is refused.
    Never,
    /// Continue from this run or checkpoint directory (`sacmrl train --resume`); the config
    /// must equal the checkpoint's apart from `run.updates`.
    From(&'a Path),
    /// The learner service: continue from the output directory's own checkpoint when there is
    /// one (a restarted process), else start fresh; the config must equal the checkpoint's
    /// apart from `run.updates` and `run.workers`.
    IfPresent,
}

/// A fresh or restored learner and what its checkpoint held besides.
pub struct Restored {
    pub learner: Learner,
    pub manifest: Manifest,
    /// The checkpoint's sampler state (absent in a fresh run, and in checkpoints of a learner
    /// service whose scheduler keeps its own state).
    pub scheduler_state: Option<SchedulerState>,
    /// The checkpoint directory resumed from.
    pub resumed_from: Option<PathBuf>,
}

impl std::fmt::Debug for Restored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Restored")
            .field("manifest", &self.manifest)
            .field("scheduler_state", &self.scheduler_state.is_some())
            .field("resumed_from", &self.resumed_from)
            .finish()
    }
}

/// Whether `out_dir` already holds a run.
pub fn holds_run(out_dir: &Path) -> bool {
    out_dir.join(TRAINING_CSV).exists()
}

/// Checks `out_dir` against the resume rule, creates it and writes `config.resolved.toml`.
pub fn prepare_run_dir(
    out_dir: &Path,
    config: &TrainConfig,
    resume: Resume<'_>,
) -> Result<(), TrainError> {
    if matches!(resume, Resume::Never) && holds_run(out_dir) {
        return Err(io_err(
            out_dir,
            "already holds a run: resume it (--resume) or choose another output directory",
        ));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| io_err(out_dir, e))?;
    let file = out_dir.join(RESOLVED_CONFIG);
    std::fs::write(&file, config.to_toml_string()).map_err(|e| io_err(&file, e))
}

/// Builds the learner of `config` and, as `resume` says, restores it (weights, optimiser,
/// version), the manifest and the sampler state from a checkpoint.
pub fn restore(
    config: &TrainConfig,
    out_dir: &Path,
    resume: Resume<'_>,
) -> Result<Restored, TrainError> {
    let mut learner = config.build_learner()?;
    let (dir, ignore_workers) = match resume {
        Resume::Never => None,
        Resume::From(path) => Some((checkpoint_dir(path), false)),
        Resume::IfPresent => {
            let dir = checkpoint_dir(out_dir);
            dir.join(LEARNER_WEIGHTS).exists().then_some((dir, true))
        }
    }
    .unzip();
    let Some(dir) = dir else {
        return Ok(Restored {
            learner,
            manifest: Manifest::fresh(config.seed),
            scheduler_state: None,
            resumed_from: None,
        });
    };
    ensure_same_config(
        &read_config(&dir)?,
        config,
        ignore_workers.unwrap_or(false),
        &dir,
    )?;
    learner.load(&dir)?;
    let manifest = read_manifest(&dir)?;
    let scheduler_state = read_scheduler_state(&dir)?;
    Ok(Restored {
        learner,
        manifest,
        scheduler_state,
        resumed_from: Some(dir),
    })
}

/// The resume rule on configs: equal apart from `run.updates` (and `run.workers`).
fn ensure_same_config(
    saved: &TrainConfig,
    config: &TrainConfig,
    ignore_workers: bool,
    dir: &Path,
) -> Result<(), TrainError> {
    let (mut a, mut b) = (saved.clone(), config.clone());
    a.run.updates = 0;
    b.run.updates = 0;
    if ignore_workers {
        a.run.workers = 0;
        b.run.workers = 0;
    }
    if a == b {
        return Ok(());
    }
    let (ta, tb) = (a.to_toml_string(), b.to_toml_string());
    let first = ta
        .lines()
        .zip(tb.lines())
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!(" (`{}` there, `{}` here)", x.trim(), y.trim()))
        .unwrap_or_default();
    Err(checkpoint_err(
        dir,
        format!("was written with a different config{first}"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_config() -> TrainConfig {
        TrainConfig::from_toml_str(
            include_str!("../../../configs/train.toml"),
            "configs/train.toml",
        )
        .unwrap()
    }

    #[test]
    fn a_manifest_reads_the_counters_file_of_older_checkpoints() {
        let old = r#"{"seed": 7, "updates": 3, "episodes": 48, "agent_steps": 900,
            "vessel_steps": 1800, "stale_dropped": 1}"#;
        let m: Manifest = serde_json::from_str(old).unwrap();
        assert_eq!(
            m,
            Manifest {
                format: 1,
                seed: 7,
                counters: Counters {
                    updates: 3,
                    episodes: 48,
                    agent_steps: 900,
                    vessel_steps: 1800,
                    stale_dropped: 1,
                },
                policy_version: 0,
                cem_round: 0,
            }
        );
        let back: Manifest = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn a_manifest_from_a_newer_format_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Manifest::fresh(1);
        m.format = FORMAT + 1;
        std::fs::write(
            dir.path().join(MANIFEST),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        let err = read_manifest(dir.path()).unwrap_err().to_string();
        assert!(err.contains("newer than this build"), "{err}");
    }

    #[test]
    fn the_resume_rule_ignores_updates_and_for_the_service_workers() {
        let dir = Path::new("ck");
        let a = default_config();
        let mut b = a.clone();
        b.run.updates += 10;
        assert!(ensure_same_config(&a, &b, false, dir).is_ok());
        b.run.workers += 2;
        let err = ensure_same_config(&a, &b, false, dir)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("different config") && err.contains("workers"),
            "{err}"
        );
        assert!(ensure_same_config(&a, &b, true, dir).is_ok());
        b.learner.gamma = 0.5;
        assert!(ensure_same_config(&a, &b, true, dir).is_err());
    }

    #[test]
    fn a_fresh_run_refuses_a_directory_that_holds_one() {
        let dir = tempfile::tempdir().unwrap();
        let config = default_config();
        prepare_run_dir(dir.path(), &config, Resume::Never).unwrap();
        assert!(dir.path().join(RESOLVED_CONFIG).exists());
        std::fs::write(dir.path().join(TRAINING_CSV), "update\n").unwrap();
        let err = prepare_run_dir(dir.path(), &config, Resume::Never)
            .unwrap_err()
            .to_string();
        assert!(err.contains("already holds a run"), "{err}");
        prepare_run_dir(dir.path(), &config, Resume::IfPresent).unwrap();
        prepare_run_dir(dir.path(), &config, Resume::From(dir.path())).unwrap();
    }
}
