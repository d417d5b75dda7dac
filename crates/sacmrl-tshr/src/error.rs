//! The crate's one error type. Every error leaves the sampler unchanged.

use crate::TaskId;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TshrError {
    /// A config field is out of range; `value` is the offending value as written.
    #[error("tshr config field `{field}` = {value} is invalid: {expected}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        expected: &'static str,
    },

    /// A saved state does not fit its own config or is internally inconsistent.
    #[error("tshr state is inconsistent: {reason}")]
    InvalidState { reason: String },

    /// The id was never issued by this sampler.
    #[error("task {id} was never drawn (next task id is {next_task_id})")]
    UnknownTask { id: TaskId, next_task_id: u64 },

    /// The task was scored already in the round still being collected.
    #[error("task {id} was already reported with score {previous_score}")]
    DuplicateReport { id: TaskId, previous_score: f64 },

    /// The task was issued but is no longer outstanding: reported in an earlier round, or
    /// forgotten.
    #[error("task {id} is not outstanding (reported in an earlier round, or forgotten)")]
    NotOutstanding { id: TaskId },

    #[error("score {score} reported for task {id} is not finite")]
    NonFiniteScore { id: TaskId, score: f64 },

    #[error("weighted quantile needs at least one value")]
    EmptyQuantileInput,

    #[error("weighted quantile got {values} values but {weights} weights")]
    QuantileLengthMismatch { values: usize, weights: usize },

    #[error("weighted quantile value {value} at index {index} is not finite")]
    NonFiniteQuantileValue { index: usize, value: f64 },

    #[error("weighted quantile weight {weight} at index {index} is not finite and > 0")]
    InvalidQuantileWeight { index: usize, weight: f64 },

    #[error("quantile level alpha = {alpha} is not in (0, 1]")]
    InvalidQuantileLevel { alpha: f64 },
}
