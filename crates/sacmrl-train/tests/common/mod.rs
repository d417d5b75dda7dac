//! What the trainer's integration tests share: one test at a time, the repository root, and
//! the default config made small.

#![allow(dead_code)]

use std::path::Path;
use std::sync::Mutex;

use sacmrl_config::TrainConfig;

/// Runs one at a time: libtorch's random generator, which seeds a learner's initial weights,
/// is one per process.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

pub fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/<name> lives two levels down")
}

/// The default config made small: 4 meta-rollouts per update, a CEM round every 4 reports, a
/// checkpoint every `checkpoint_every_updates`.
pub fn small_config(updates: u64, checkpoint_every_updates: u64) -> TrainConfig {
    let mut c = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    c.run.updates = updates;
    c.run.checkpoint_every_updates = checkpoint_every_updates;
    c.learner.meta_rollouts_per_update = 4;
    c.learner.epochs = 1;
    c.worker.n_envs = 4;
    c.sampler
        .insert("batch_size".into(), toml::Value::Integer(4));
    c
}
