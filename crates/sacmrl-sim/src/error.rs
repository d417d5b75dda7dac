//! The simulator's error type: every failure names the thing, the field and the value.

/// Errors of the simulator crate.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A scenario or configuration text is not valid TOML or does not match the schema
    /// (unknown key, wrong type). The message of `toml` already names line and column.
    #[error("{source_name}: {message}")]
    Parse {
        source_name: String,
        message: String,
    },

    /// A scenario parsed but describes an impossible situation.
    #[error("{source_name}{}: {field}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
    InvalidScenario {
        source_name: String,
        line: Option<usize>,
        field: String,
        message: String,
    },

    /// A configuration value is out of its allowed range.
    #[error("config field `{field}` = {value}: {message}")]
    InvalidConfig {
        field: String,
        value: String,
        message: String,
    },

    /// A vessel refers to a vessel type that is not defined.
    #[error("vessel `{vessel}` has unknown type `{vessel_type}` (known: {known})")]
    UnknownVesselType {
        vessel: String,
        vessel_type: String,
        known: String,
    },

    /// A generator was given a parameter vector of the wrong size or outside [0, 1].
    #[error("generator `{generator}`: {message}")]
    InvalidZ { generator: String, message: String },

    /// An unknown generator or controller name.
    #[error("unknown {what} `{name}` (known: {known})")]
    UnknownName {
        what: &'static str,
        name: String,
        known: String,
    },

    /// A batched-environment call with mismatched sizes.
    #[error("{what}: expected length {expected}, got {actual}")]
    Shape {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
}

/// Short alias used across the crate.
pub type Result<T, E = SimError> = std::result::Result<T, E>;
