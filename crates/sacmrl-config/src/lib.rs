//! The training config as data: one TOML file with a section per role (`TrainConfig`), the
//! `base` merging of presets, validation, and the roles' settings it is made of, the learner's
//! included (`LearnerConfig`, `InnerLossConfig`, `OuterCombination`, `Baseline`,
//! `DeviceChoice`).
//!
//! Design decisions:
//! - No libtorch: the scheduler service loads, validates and serves this config without linking
//!   tch. What needs tch (building the learner, the tch device of a `DeviceChoice`, combining
//!   loss tensors) lives in `sacmrl-learner` and `sacmrl-train`. `TrainConfig` is imported
//!   from here only; `sacmrl-learner` re-exports the learner's settings at their old paths
//!   (`sacmrl_learner::learner::LearnerConfig`, ...).
//! - Errors carry the messages the crates that re-export them show; `sacmrl_train::TrainError`
//!   converts from `ConfigError` variant by variant.

pub mod learner;
pub mod objectives;
mod train;

pub use learner::{
    Critic, DeviceChoice, LearnerConfig, LearnerConfigError, Ma2clConfig, PolicyUpdate,
};
pub use objectives::{
    Baseline, DEFAULT_SGMRA_COEF, InnerLossConfig, InvalidParameter, OuterCombination,
};
pub use train::{EvalSection, ModelSection, RunSection, TrainConfig};

/// Errors of loading and validating a training config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file or text (`path`) does not parse or does not validate.
    #[error("config `{path}`: {message}")]
    Config { path: String, message: String },
    /// A `[run]`, `[eval]` or `[model]` value out of range, or settings that do not go
    /// together (a centralised critic with communication, ...).
    #[error("invalid config: {0}")]
    Invalid(String),
    /// A config file (or a `base` it names) that cannot be read; `message` is the OS error's
    /// text.
    #[error("`{path}`: {message}")]
    Io { path: String, message: String },
    /// The `[env]` section, checked by the simulator's own validation.
    #[error(transparent)]
    Sim(#[from] sacmrl_sim::SimError),
    /// The `[task]` and `[sampler]` sections, checked by building the scheduler.
    #[error(transparent)]
    Scheduler(#[from] sacmrl_scheduler::SchedulerError),
    /// The `[learner]` section.
    #[error(transparent)]
    Learner(#[from] LearnerConfigError),
}
