//! The run directory and the checkpoint format, in one place: what every `sacmrl train` (the
//! local cluster's learner service and `--in-process`) writes, and the rules for resuming.
//!
//! ```text
//! <out>/
//!   config.resolved.toml     the config as run
//!   training.csv             one row per update (`driver::csv_header`); on resume cut back to
//!                            the checkpoint's update count, so rows and weights agree
//!   training.png, .svg       mean meta-rollout return per update (at every checkpoint and at
//!   collision_rate.png, .svg the end), collision and success rate
//!   checkpoint/              the newest checkpoint, written whole or not at all (see below)
//!     checksums.json         SHA-256 of every other file of the checkpoint
//!     learner.ot             weights and Adam moments (`Learner::save`)
//!     learner.json           the learner's policy version, update count, Adam step
//!     policy.sacmrlw         the policy alone (what workers and `sacmrl eval` read)
//!     trainer.json           the manifest: format, seed, counters, policy version, CEM round
//!     config.toml            the resolved config the checkpoint was written with
//!     scheduler.json         the sampler state (`SchedulerState`): at every checkpoint in
//!                            process; the local cluster copies the scheduler's own state in
//!                            when it stops
//!   checkpoint.old/          the checkpoint before it (the fallback of a resume)
//!   eval/                    the final evaluation (`sacmrl train` without `--no-eval`)
//!   cluster.json, logs/,     the local cluster only: addresses, one log per process, and the
//!   scheduler-state.json     scheduler service's state file (what a restarted scheduler reads)
//! ```
//!
//! Crash safety ([`write()`]): a checkpoint is written into a fresh `.checkpoint.tmp*/`, every
//! file through `sacmrl_fs::write_atomic` (fsynced), then `checksums.json` and an fsync of the
//! directory; only then is the previous `checkpoint/` renamed to `checkpoint.old/` (replacing
//! the one before it) and the new one renamed into place, each rename fsynced. At no instant
//! is there no complete checkpoint on disk: a kill in the swap window leaves
//! `checkpoint.old/` and the complete temporary directory. A failed write (a full disk)
//! changes nothing but removing its temporary directory; the driver logs and counts it and
//! trains on.
//!
//! Resume rules ([`Resume`], [`restore`]): a fresh run refuses a directory that already holds
//! one (`training.csv`); a resumed run needs the same config apart from `run.updates` (the
//! learner service, which resumes its own directory whenever it restarts, also ignores
//! `run.workers`: a cluster's worker count is a number of processes that `sacmrl scale`
//! changes). Resuming a run directory takes the newest ([`Counters::updates`]) of
//! `checkpoint/`, `checkpoint.old/` and complete temporary directories that verifies
//! ([`verify`]: every file present with its checksum, the manifest, `learner.json` and the
//! policy file agreeing on policy version and update count). A run directory that shows a run
//! happened (`training.csv` or a checkpoint directory) but has no checkpoint that verifies is
//! an error that names what is wrong with each, never a silent fresh start.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use sacmrl_infer::PolicyWeights;
use sacmrl_learner::learner::Learner;
use sacmrl_scheduler::SchedulerState;

use crate::{BuildLearner as _, TrainError};
use sacmrl_config::TrainConfig;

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
/// SHA-256 of every other file of a checkpoint directory.
pub const CHECKSUMS: &str = "checksums.json";
/// The checkpoint before the newest, inside a run directory.
pub const CHECKPOINT_OLD: &str = "checkpoint.old";
/// Prefix of the temporary directories checkpoints are written into.
const TMP_PREFIX: &str = ".checkpoint.tmp";
/// Test hook: milliseconds to pause inside the swap window of [`write()`] (after the previous
/// checkpoint became `checkpoint.old/`, before the new one is renamed into place), so that
/// fault tests can kill the process exactly there.
pub const SWAP_PAUSE_ENV: &str = "SACMRL_TEST_CHECKPOINT_SWAP_PAUSE_MS";

/// `checksums.json`: file name → SHA-256 (lowercase hex).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Checksums {
    pub files: std::collections::BTreeMap<String, String>,
}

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

/// Writes `out_dir/checkpoint/` crash-safely (see the module docs): the learner (weights and
/// optimiser), the policy file, the manifest, the resolved config, when given the scheduler
/// state, and their checksums. Returns the checkpoint directory. On error the previous
/// checkpoint is untouched.
pub fn write(
    out_dir: &Path,
    config: &TrainConfig,
    learner: &Learner,
    manifest: &Manifest,
    scheduler_state: Option<&SchedulerState>,
) -> Result<PathBuf, TrainError> {
    std::fs::create_dir_all(out_dir).map_err(|e| io_err(out_dir, e))?;
    remove_stale_temporaries(out_dir);
    let tmp = tempfile::Builder::new()
        .prefix(TMP_PREFIX)
        .tempdir_in(out_dir)
        .map_err(|e| io_err(out_dir, e))?;
    let t = tmp.path();
    let put = |name: &str, bytes: &[u8]| {
        let file = t.join(name);
        sacmrl_fs::write_atomic(&file, bytes).map_err(|e| io_err(&file, e))
    };
    learner.save(t)?;
    learner.weights()?.write_to(&t.join(POLICY))?;
    if let Some(state) = scheduler_state {
        put(
            SCHEDULER,
            &serde_json::to_vec(state).map_err(|e| io_err(t, e))?,
        )?;
    }
    put(
        MANIFEST,
        &serde_json::to_vec_pretty(manifest).map_err(|e| io_err(t, e))?,
    )?;
    put(CONFIG, config.to_toml_string().as_bytes())?;
    seal_and_swap(tmp, &out_dir.join(CHECKPOINT))
}

/// Writes `checksums.json` of the files in `tmp`, fsyncs it, and swaps it in as `dst`: the
/// previous `dst` (if it verifies; a damaged one is removed) becomes `<dst>.old`, replacing
/// the one before it, then `tmp` is renamed to `dst`.
fn seal_and_swap(tmp: tempfile::TempDir, dst: &Path) -> Result<PathBuf, TrainError> {
    let t = tmp.path().to_path_buf();
    let mut files = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(&t).map_err(|e| io_err(&t, e))? {
        let entry = entry.map_err(|e| io_err(&t, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let sum = sacmrl_fs::sha256_file(&entry.path()).map_err(|e| io_err(&entry.path(), e))?;
        files.insert(name, sum);
    }
    let sums = serde_json::to_vec_pretty(&Checksums { files }).map_err(|e| io_err(&t, e))?;
    let file = t.join(CHECKSUMS);
    sacmrl_fs::write_atomic(&file, &sums).map_err(|e| io_err(&file, e))?;
    sacmrl_fs::sync_dir(&t).map_err(|e| io_err(&t, e))?;

    let parent = dst.parent().unwrap_or(Path::new("."));
    let old = old_of(dst);
    if dst.exists() {
        match verify(dst) {
            Ok(_) => {
                if old.exists() {
                    std::fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
                }
                sacmrl_fs::rename_durably(dst, &old).map_err(|e| io_err(dst, e))?;
            }
            Err(e) => {
                tracing::warn!(
                    "replacing {} that does not verify ({e}); {} stays",
                    dst.display(),
                    old.display()
                );
                std::fs::remove_dir_all(dst).map_err(|e| io_err(dst, e))?;
            }
        }
    }
    if let Some(ms) = std::env::var(SWAP_PAUSE_ENV)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        tracing::info!(ms, "test hook: pausing inside the checkpoint swap");
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
    let t = tmp.keep();
    sacmrl_fs::rename_durably(&t, dst).map_err(|e| {
        let _ = std::fs::remove_dir_all(&t);
        io_err(dst, e)
    })?;
    sacmrl_fs::sync_dir(parent).map_err(|e| io_err(parent, e))?;
    Ok(dst.to_path_buf())
}

/// `<dir>.old` beside `dir`.
fn old_of(dir: &Path) -> PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".old");
    dir.with_file_name(name)
}

/// Temporary checkpoint directories of `out_dir` (complete or not).
fn temporaries(out_dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(out_dir) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .filter(|e| {
            let n = e.file_name();
            let n = n.to_string_lossy();
            // `checkpoint.tmp` is what builds before checksums left.
            n.starts_with(TMP_PREFIX) || n == "checkpoint.tmp"
        })
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    found.sort();
    found
}

/// Removes what interrupted writes left (a resume has already looked at them).
fn remove_stale_temporaries(out_dir: &Path) {
    for t in temporaries(out_dir) {
        if let Err(e) = std::fs::remove_dir_all(&t) {
            tracing::warn!("removing {}: {e}", t.display());
        }
    }
}

/// Checks checkpoint directory `dir`: `checksums.json` and every file it lists present with
/// its SHA-256, the required files present, and the checkpoint's own records agreeing (the
/// manifest's policy version and update count equal `learner.json`'s and the policy file's
/// version). A directory without `checksums.json` (written by an older build) is checked for
/// completeness and agreement only. Returns the manifest.
pub fn verify(dir: &Path) -> Result<Manifest, TrainError> {
    let bad = |m: String| checkpoint_err(dir, m);
    let sums_file = dir.join(CHECKSUMS);
    if sums_file.exists() {
        let text = std::fs::read_to_string(&sums_file).map_err(|e| io_err(&sums_file, e))?;
        let sums: Checksums = serde_json::from_str(&text)
            .map_err(|e| bad(format!("{CHECKSUMS} does not parse: {e}")))?;
        for (name, want) in &sums.files {
            let file = dir.join(name);
            if !file.is_file() {
                return Err(bad(format!("{name} is missing")));
            }
            let got = sacmrl_fs::sha256_file(&file).map_err(|e| io_err(&file, e))?;
            if &got != want {
                return Err(bad(format!(
                    "{name} does not match its checksum (damaged or changed since it was written)"
                )));
            }
        }
    }
    for name in [LEARNER_WEIGHTS, LEARNER_COUNTERS, POLICY, MANIFEST, CONFIG] {
        if !dir.join(name).is_file() {
            return Err(bad(format!("{name} is missing")));
        }
    }
    let manifest = read_manifest(dir)?;
    let counters_file = dir.join(LEARNER_COUNTERS);
    let text = std::fs::read_to_string(&counters_file).map_err(|e| io_err(&counters_file, e))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| bad(format!("{LEARNER_COUNTERS} does not parse: {e}")))?;
    let field = |k: &str| v.get(k).and_then(serde_json::Value::as_u64);
    let (version, updates) = (field("policy_version"), field("updates"));
    // Manifests from before the policy version was recorded read it as 0: not comparable.
    let recorded = manifest.policy_version > 0 || manifest.counters.updates == 0;
    if recorded && version != Some(manifest.policy_version) {
        return Err(bad(format!(
            "{LEARNER_COUNTERS} says policy version {version:?}, {MANIFEST} {}",
            manifest.policy_version
        )));
    }
    if updates != Some(manifest.counters.updates) {
        return Err(bad(format!(
            "{LEARNER_COUNTERS} says {updates:?} updates, {MANIFEST} {}",
            manifest.counters.updates
        )));
    }
    if let Some(version) = version
        && version > manifest.counters.updates
    {
        return Err(bad(format!(
            "policy version {version} is more than the {} updates made (each makes one)",
            manifest.counters.updates
        )));
    }
    let weights = PolicyWeights::read_from(&dir.join(POLICY))?;
    if recorded && weights.policy_version != manifest.policy_version {
        return Err(bad(format!(
            "{POLICY} holds policy version {}, {MANIFEST} {}",
            weights.policy_version, manifest.policy_version
        )));
    }
    Ok(manifest)
}

/// The checkpoint directories a run directory holds, newest first by [`Counters::updates`],
/// each with what [`verify`] said: `checkpoint/`, `checkpoint.old/` and the complete temporary
/// directories of an interrupted swap.
pub fn candidates(out_dir: &Path) -> Vec<(PathBuf, Result<Manifest, TrainError>)> {
    let mut dirs = vec![out_dir.join(CHECKPOINT), out_dir.join(CHECKPOINT_OLD)];
    dirs.extend(
        temporaries(out_dir)
            .into_iter()
            .filter(|t| t.join(CHECKSUMS).is_file()),
    );
    let mut found: Vec<(PathBuf, Result<Manifest, TrainError>)> = dirs
        .into_iter()
        .filter(|d| d.is_dir())
        .map(|d| {
            let v = verify(&d);
            (d, v)
        })
        .collect();
    found.sort_by_key(|(_, v)| {
        std::cmp::Reverse(v.as_ref().map(|m| m.counters.updates).unwrap_or(0))
    });
    found
}

/// Whether `out_dir` shows that a run happened there: `training.csv`, or a checkpoint
/// directory (complete or not).
pub fn shows_run(out_dir: &Path) -> bool {
    holds_run(out_dir)
        || out_dir.join(CHECKPOINT).exists()
        || out_dir.join(CHECKPOINT_OLD).exists()
        || !temporaries(out_dir).is_empty()
}

/// The checkpoint a run directory resumes from: the newest that verifies; `None` for a
/// directory where no run happened; an error naming what is wrong with each checkpoint where
/// one did but none verifies.
pub fn newest_verified(out_dir: &Path) -> Result<Option<PathBuf>, TrainError> {
    let found = candidates(out_dir);
    let mut problems = Vec::new();
    for (dir, v) in found {
        match v {
            Ok(_) => {
                for p in &problems {
                    tracing::warn!("not resuming from a damaged checkpoint: {p}");
                }
                return Ok(Some(dir));
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    if !shows_run(out_dir) {
        return Ok(None);
    }
    let what = if problems.is_empty() {
        "no checkpoint directory".to_string()
    } else {
        problems.join("; ")
    };
    Err(checkpoint_err(
        out_dir,
        format!(
            "holds a run (training.csv or a checkpoint directory) but no complete checkpoint to \
             resume from ({what}); refusing to start again from version 0: restore the \
             checkpoint, or start a new run in another directory"
        ),
    ))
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

/// Adds (or replaces) the sampler state of an existing checkpoint directory (the local
/// cluster's supervisor, once the scheduler process has saved its final state): a copy of the
/// checkpoint with the new `scheduler.json` and checksums, swapped in as [`write()`] does.
pub fn write_scheduler_state(dir: &Path, state: &SchedulerState) -> Result<(), TrainError> {
    verify(dir)?;
    let parent = dir.parent().unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(TMP_PREFIX)
        .tempdir_in(parent)
        .map_err(|e| io_err(parent, e))?;
    for entry in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') || name == CHECKSUMS || name == SCHEDULER {
            continue;
        }
        let bytes = std::fs::read(entry.path()).map_err(|e| io_err(&entry.path(), e))?;
        let file = tmp.path().join(&name);
        sacmrl_fs::write_atomic(&file, &bytes).map_err(|e| io_err(&file, e))?;
    }
    let file = tmp.path().join(SCHEDULER);
    let json = serde_json::to_vec(state).map_err(|e| io_err(&file, e))?;
    sacmrl_fs::write_atomic(&file, &json).map_err(|e| io_err(&file, e))?;
    seal_and_swap(tmp, dir)?;
    Ok(())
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
/// version), the manifest and the sampler state from a checkpoint: for a run directory the
/// newest one that [`verify`] accepts ([`newest_verified`]), so a damaged or half-swapped
/// checkpoint falls back to the one before, and a run directory with none is an error.
pub fn restore(
    config: &TrainConfig,
    out_dir: &Path,
    resume: Resume<'_>,
) -> Result<Restored, TrainError> {
    let mut learner = config.build_learner()?;
    let (dir, ignore_workers) = match resume {
        Resume::Never => None,
        Resume::From(path) => {
            let dir = checkpoint_dir(path);
            // A run directory: its newest checkpoint that verifies.
            let dir = if dir == path.join(CHECKPOINT) {
                newest_verified(path)?
                    .ok_or_else(|| checkpoint_err(path, "holds no checkpoint to resume from"))?
            } else {
                dir
            };
            Some((dir, false))
        }
        Resume::IfPresent => newest_verified(out_dir)?.map(|dir| (dir, true)),
    }
    .unzip();
    let Some(dir) = dir else {
        if let Some(source) = &config.run.init_from {
            init_from(&mut learner, config, source)?;
        }
        return Ok(Restored {
            learner,
            manifest: Manifest::fresh(config.seed),
            scheduler_state: None,
            resumed_from: None,
        });
    };
    if dir.join(LEARNER_WEIGHTS).exists() {
        verify(&dir)?;
    }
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

/// `run.init_from`: the policy weights of `source` (a run or checkpoint directory, or a policy
/// file) into a fresh learner. Where `source` carries its training config, the model and the
/// observation must equal `config`'s (the same network reading the same features); a bare
/// policy file is checked on its model config alone.
fn init_from(learner: &mut Learner, config: &TrainConfig, source: &Path) -> Result<(), TrainError> {
    let weights = read_weights(source).map_err(|e| {
        checkpoint_err(
            source,
            format!("run.init_from: no policy weights to start from ({e})"),
        )
    })?;
    if !source.is_file() {
        let saved = read_config(source)?;
        for (section, same) in [
            ("model", saved.model == config.model),
            (
                "env.observation",
                saved.env.observation == config.env.observation,
            ),
        ] {
            if !same {
                return Err(checkpoint_err(
                    source,
                    format!(
                        "run.init_from: its [{section}] differs from this config's; base the \
                         fine-tuning config on the config it was trained with"
                    ),
                ));
            }
        }
    }
    learner
        .load_policy_weights(&weights)
        .map_err(|e| checkpoint_err(source, format!("run.init_from: {e}")))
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
