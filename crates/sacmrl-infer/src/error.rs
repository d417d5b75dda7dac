//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong reading weights or running the policy.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    #[error("weights file starts with bytes {found:02x?}, expected the magic `SACMRLW\\0`")]
    BadMagic { found: Vec<u8> },
    #[error(
        "weights format version {found} is not supported, this build reads version {supported}"
    )]
    UnsupportedFormatVersion { found: u32, supported: u32 },
    #[error("weights are truncated: the {section} needs {needed} bytes, only {available} remain")]
    Truncated {
        section: &'static str,
        needed: usize,
        available: usize,
    },
    #[error("weights header is not valid: {source}")]
    Header {
        #[source]
        source: serde_json::Error,
    },
    #[error("tensor `{name}` is listed twice")]
    DuplicateTensor { name: String },
    #[error("tensor `{name}` starts at byte offset {found} of the data, expected {expected}")]
    TensorOffset {
        name: String,
        found: usize,
        expected: usize,
    },
    #[error("weights have {found} bytes of tensor data, the header describes {expected}")]
    DataLength { expected: usize, found: usize },
    #[error("tensor `{name}` has shape {shape:?} ({expected} values) but holds {found} values")]
    TensorLength {
        name: String,
        shape: Vec<usize>,
        expected: usize,
        found: usize,
    },
    #[error("tensor `{name}` is missing from the weights")]
    MissingTensor { name: String },
    #[error("tensor `{name}` is not part of the network")]
    UnexpectedTensor { name: String },
    #[error("tensor `{name}` has shape {found:?}, the config needs {expected:?}")]
    ShapeMismatch {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("model config field `{field}` is {value}: {reason}")]
    InvalidConfig {
        field: &'static str,
        value: usize,
        reason: &'static str,
    },
    #[error("input `{input}` has {found} values, expected {expected}")]
    InputLength {
        input: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("previous action {action} of slot {slot} is outside -1..{n_actions}")]
    InvalidPrevAction {
        slot: usize,
        action: i64,
        n_actions: usize,
    },
    #[error("{operation} `{}`: {source}", path.display())]
    Io {
        operation: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
