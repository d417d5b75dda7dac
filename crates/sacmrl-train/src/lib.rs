//! Training on one machine: the scheduler, rollout-worker and learner roles of the final system,
//! wired by bounded channels inside one process; evaluation; checkpoints; figures.
//!
//! Design decisions:
//! - The roles are the ones the distributed system runs (`sacmrl-scheduler`, `sacmrl-rollout`,
//!   `sacmrl-learner`); this crate only connects them, so the distributed version swaps the
//!   channels for transports and the threads for processes.
//! - `run.workers = 0` runs the roles in lockstep on one thread: bit-reproducible for a seed,
//!   what the tests use. With worker threads the learner consumes meta-rollouts in arrival order
//!   (results then vary slightly between runs); stale ones are dropped and counted.
//! - The learner thread owns the tch model (tch tensors are not `Sync`); workers get versioned
//!   weight snapshots through a shared slot.
//! - One training loop: [`driver::drive`] (batches, staleness, update, progress, CSV, figures,
//!   checkpoint cadence) serves this crate's in-process trainer and the learner service
//!   alike, through small source/sink traits; [`checkpoint`] is the one definition of the run
//!   directory, the checkpoint format and the resume rules.
//!
//! Non-goals: network transports and metrics endpoints (the services' business).

pub mod checkpoint;
pub mod config;
pub mod driver;
pub mod eval;
pub mod figures;
pub mod suite;
pub mod trainer;

pub use config::BuildLearner;
pub use driver::{Progress, ProgressSink};
pub use eval::{CheckpointPolicy, EvalController, EvalReport, evaluate, generate_maps};
pub use suite::{Family, FamilyMetrics, SuiteEntry, SuiteReport, run_suite};
pub use trainer::{TrainOutcome, train};

/// Errors of training and evaluation.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Loading or validating the training config (`sacmrl_config::ConfigError`, whose
    /// messages these are).
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// A request that cannot be run as asked: a policy whose observation size the env config
    /// does not give, an unknown suite family, a suite report that does not serialise.
    #[error("invalid config: {0}")]
    Invalid(String),
    /// Reading or writing a file of the run directory (`training.csv`, figures, the run's
    /// config); `message` is the OS error's text.
    #[error("`{path}`: {message}")]
    Io { path: String, message: String },
    /// The simulator: a scenario or env config it refuses, or a step that failed.
    #[error(transparent)]
    Sim(#[from] sacmrl_sim::SimError),
    /// The in-process scheduler role (TSHR sampling, leases, its saved state).
    #[error(transparent)]
    Scheduler(#[from] sacmrl_scheduler::SchedulerError),
    /// The in-process rollout workers.
    #[error(transparent)]
    Rollout(#[from] sacmrl_rollout::RolloutError),
    /// The tch learner: building it, an update, saving or loading its state.
    #[error(transparent)]
    Learner(#[from] sacmrl_learner::learner::LearnerError),
    /// A policy file (`policy.sacmrlw`) that does not read back.
    #[error(transparent)]
    Infer(#[from] sacmrl_infer::InferError),
    /// Drawing a figure (path diagrams, training curves).
    #[error(transparent)]
    Render(#[from] sacmrl_render::RenderError),
    /// A checkpoint directory that cannot be written, verified or restored (missing or
    /// damaged files, a config that contradicts the run's).
    #[error("checkpoint `{path}`: {message}")]
    Checkpoint { path: String, message: String },
    /// A worker thread of `sacmrl train --in-process` ended with an error or a panic.
    #[error("a rollout worker thread stopped: {0}")]
    Worker(String),
    /// A [`driver::WeightsSink`] could not publish a policy version.
    #[error("publishing the policy: {0}")]
    Publish(String),
    /// `learner.max_non_finite_updates` updates in a row were undone for a non-finite loss,
    /// gradient or weight: training stops (the checkpoint holds the last good weights).
    #[error(
        "training stopped: {in_a_row} updates in a row were not finite (the last: {what}); \
         the checkpoint holds the last good weights"
    )]
    NonFinite { in_a_row: u32, what: String },
}
