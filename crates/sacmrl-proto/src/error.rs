//! [`WireError`]: everything that can be wrong with a message that arrived.

/// What is wrong with a message that arrived on the wire.
///
/// `field` names the offending field as a path (`chunks[2].obs`,
/// `episodes[0].vessels[1].outcome`), so a rejected worker sees exactly what it sent wrong.
/// [`WireError::reason`] gives a bounded label for metrics, [`WireError::to_status`] the gRPC
/// status to answer with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// A required field, tensor or list is absent or empty.
    #[error("field `{field}` is missing")]
    Missing {
        /// The field's path.
        field: String,
    },
    /// A tensor has the wrong element type.
    #[error("tensor `{field}` has dtype {got}, expected {expected}")]
    DType {
        /// The field's path.
        field: String,
        /// The dtype the protocol requires (`f32`, `i64`).
        expected: &'static str,
        /// The dtype that arrived (`unspecified`, `i64`, `unknown value 9`, ...).
        got: String,
    },
    /// A tensor has the wrong shape.
    #[error("tensor `{field}` has shape {got:?}, expected {expected:?}")]
    Shape {
        /// The field's path.
        field: String,
        /// The shape the protocol and the header's sizes require.
        expected: Vec<usize>,
        /// The shape that arrived.
        got: Vec<u32>,
    },
    /// A tensor's data length does not match its shape and dtype.
    #[error("tensor `{field}` holds {got_bytes} bytes of data, its shape needs {expected_bytes}")]
    DataLength {
        /// The field's path.
        field: String,
        /// product(shape) × the dtype's size.
        expected_bytes: usize,
        /// The length of `data`.
        got_bytes: usize,
    },
    /// A float is NaN or infinite.
    #[error("field `{field}` holds a non-finite value at flat index {index}")]
    NonFinite {
        /// The field's path.
        field: String,
        /// The row-major flat index of the first offending element (0 for a scalar).
        index: usize,
    },
    /// A value is outside the range the protocol allows.
    #[error("field `{field}` is out of range: {message}")]
    OutOfRange {
        /// The field's path.
        field: String,
        /// What is wrong, with the value.
        message: String,
    },
    /// Something is over a size limit.
    #[error("{what} is too large: {got} is over the limit of {limit}")]
    TooLarge {
        /// What is counted (`chunks`, `chunks[0].steps`, ...).
        what: String,
        /// The largest accepted value.
        limit: u64,
        /// The value that arrived.
        got: u64,
    },
    /// Fields that must agree with each other (or with the receiver's configuration) do not.
    #[error("inconsistent message: {message}")]
    Inconsistent {
        /// What disagrees with what, with the values.
        message: String,
    },
    /// A task's scenario TOML does not parse or validate.
    #[error("bad scenario: {message}")]
    Scenario {
        /// The scenario error (it names the task, the line and the field).
        message: String,
    },
}

impl WireError {
    /// A bounded label for metrics and reject counters: `missing`, `dtype`, `shape`,
    /// `non_finite`, `out_of_range`, `too_large`, `inconsistent` or `scenario`.
    pub fn reason(&self) -> &'static str {
        match self {
            Self::Missing { .. } => "missing",
            Self::DType { .. } => "dtype",
            Self::Shape { .. } | Self::DataLength { .. } => "shape",
            Self::NonFinite { .. } => "non_finite",
            Self::OutOfRange { .. } => "out_of_range",
            Self::TooLarge { .. } => "too_large",
            Self::Inconsistent { .. } => "inconsistent",
            Self::Scenario { .. } => "scenario",
        }
    }

    /// The gRPC status to answer with: RESOURCE_EXHAUSTED for [`WireError::TooLarge`],
    /// INVALID_ARGUMENT for everything else; the message is the error's `Display`.
    pub fn to_status(&self) -> tonic::Status {
        match self {
            Self::TooLarge { .. } => tonic::Status::resource_exhausted(self.to_string()),
            _ => tonic::Status::invalid_argument(self.to_string()),
        }
    }

    /// The same error with its field path (or message) put under `prefix`: `obs` becomes
    /// `chunks[2].obs`.
    pub(crate) fn under(self, prefix: &str) -> Self {
        let join = |field: String| format!("{prefix}.{field}");
        match self {
            Self::Missing { field } => Self::Missing { field: join(field) },
            Self::DType {
                field,
                expected,
                got,
            } => Self::DType {
                field: join(field),
                expected,
                got,
            },
            Self::Shape {
                field,
                expected,
                got,
            } => Self::Shape {
                field: join(field),
                expected,
                got,
            },
            Self::DataLength {
                field,
                expected_bytes,
                got_bytes,
            } => Self::DataLength {
                field: join(field),
                expected_bytes,
                got_bytes,
            },
            Self::NonFinite { field, index } => Self::NonFinite {
                field: join(field),
                index,
            },
            Self::OutOfRange { field, message } => Self::OutOfRange {
                field: join(field),
                message,
            },
            Self::TooLarge { what, limit, got } => Self::TooLarge {
                what: join(what),
                limit,
                got,
            },
            Self::Inconsistent { message } => Self::Inconsistent {
                message: format!("{prefix}: {message}"),
            },
            Self::Scenario { message } => Self::Scenario {
                message: format!("{prefix}: {message}"),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_and_status_codes() {
        let too_large = WireError::TooLarge {
            what: "chunks".into(),
            limit: 4,
            got: 9,
        };
        assert_eq!(too_large.reason(), "too_large");
        let status = too_large.to_status();
        assert_eq!(status.code(), tonic::Code::ResourceExhausted);
        assert_eq!(
            status.message(),
            "chunks is too large: 9 is over the limit of 4"
        );

        let shape = WireError::Shape {
            field: "obs".into(),
            expected: vec![2, 3],
            got: vec![3, 2],
        };
        assert_eq!(shape.reason(), "shape");
        assert_eq!(shape.to_status().code(), tonic::Code::InvalidArgument);
        assert_eq!(
            shape.to_string(),
            "tensor `obs` has shape [3, 2], expected [2, 3]"
        );
    }

    #[test]
    fn under_prefixes_the_field_path() {
        let e = WireError::NonFinite {
            field: "obs".into(),
            index: 7,
        }
        .under("chunks[2]");
        assert_eq!(
            e.to_string(),
            "field `chunks[2].obs` holds a non-finite value at flat index 7"
        );
        let e = WireError::Inconsistent {
            message: "x".into(),
        }
        .under("chunks[1]");
        assert_eq!(e.to_string(), "inconsistent message: chunks[1]: x");
    }
}
