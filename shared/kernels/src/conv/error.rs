//! Errors of the convolution kernels.

/// Why a convolution could not be packed or run.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConvError {
    /// A buffer has the wrong number of elements for the shapes given.
    #[error("{op}: {what} has {found} elements, expected {expected}")]
    Length {
        /// The operation that checked the buffer, e.g. `"conv forward"`.
        op: &'static str,
        /// Which buffer, e.g. `"input"`, `"weights"`, `"bias"`.
        what: &'static str,
        /// The element count the shapes require.
        expected: usize,
        /// The element count that was given.
        found: usize,
    },
    /// The dispatch path asked for is not supported by this CPU.
    #[error("{op}: dispatch path {isa} is not supported by this CPU")]
    UnsupportedIsa {
        /// The operation that was asked to run.
        op: &'static str,
        /// The path that was asked for.
        isa: crate::Isa,
    },
    /// A convolution parameter is out of its supported range.
    #[error("{op}: {what} is {found}, expected {expected}")]
    Parameter {
        /// The operation that checked the parameter.
        op: &'static str,
        /// Which parameter, e.g. `"stride[1]"`.
        what: &'static str,
        /// What is supported.
        expected: &'static str,
        /// The value that was given.
        found: usize,
    },
}

/// Checks a buffer length, naming the operation and the buffer in the error.
pub(crate) fn check_len(
    op: &'static str,
    what: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), ConvError> {
    if expected == found {
        Ok(())
    } else {
        Err(ConvError::Length {
            op,
            what,
            expected,
            found,
        })
    }
}

/// Checks that this CPU can run `isa` (running SIMD code it lacks would be undefined behaviour).
pub(crate) fn check_isa(op: &'static str, isa: crate::Isa) -> Result<(), ConvError> {
    if isa.is_supported() {
        Ok(())
    } else {
        Err(ConvError::UnsupportedIsa { op, isa })
    }
}
