//! Errors of tensor construction and reshaping.

use crate::DType;

/// Why a tensor or view could not be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TensorError {
    /// The buffer holds a different number of elements than the shape needs.
    #[error("buffer of {found} {dtype} elements does not fit shape {dims:?} (needs {expected})")]
    LengthMismatch {
        /// The requested dimensions.
        dims: Vec<usize>,
        /// Element type.
        dtype: DType,
        /// Elements the shape (and strides) need.
        expected: usize,
        /// Elements the buffer holds.
        found: usize,
    },
    /// A byte buffer's length is not a whole number of elements.
    #[error(
        "byte buffer of {bytes} bytes is not a whole number of {dtype} elements ({size} bytes each)"
    )]
    PartialElement {
        /// Length of the buffer in bytes.
        bytes: usize,
        /// Element type.
        dtype: DType,
        /// Element size in bytes.
        size: usize,
    },
    /// A byte buffer's start is not aligned for the element type.
    #[error("byte buffer at address {address:#x} is not aligned to {required} bytes for {dtype}")]
    Misaligned {
        /// Start address of the buffer.
        address: usize,
        /// Required alignment in bytes.
        required: usize,
        /// Element type.
        dtype: DType,
    },
    /// More dimensions than [`crate::MAX_RANK`].
    #[error("rank {rank} exceeds the maximum of {max}")]
    RankTooHigh {
        /// Requested rank.
        rank: usize,
        /// Supported maximum.
        max: usize,
    },
    /// Dimensions and strides of different lengths.
    #[error("{dims} dimensions but {strides} strides")]
    StrideCount {
        /// Number of dimensions.
        dims: usize,
        /// Number of strides.
        strides: usize,
    },
    /// An axis index out of range.
    #[error("axis {axis} out of range for rank {rank}")]
    AxisOutOfRange {
        /// The axis asked for.
        axis: usize,
        /// The tensor's rank.
        rank: usize,
    },
    /// A range along an axis exceeds its extent.
    #[error("range {start}..{end} exceeds extent {extent} of axis {axis}")]
    RangeOutOfBounds {
        /// The axis.
        axis: usize,
        /// Range start.
        start: usize,
        /// Range end (exclusive).
        end: usize,
        /// The axis extent.
        extent: usize,
    },
    /// An operation that needs contiguous row-major data got a strided view.
    #[error("operation needs a contiguous row-major tensor, got dims {dims:?} strides {strides:?}")]
    NotContiguous {
        /// Dimensions of the view.
        dims: Vec<usize>,
        /// Strides of the view (elements).
        strides: Vec<usize>,
    },
    /// A reshape to a different number of elements.
    #[error("cannot reshape {from:?} ({from_len} elements) to {to:?} ({to_len} elements)")]
    ReshapeLength {
        /// Original dimensions.
        from: Vec<usize>,
        /// Its element count.
        from_len: usize,
        /// Requested dimensions.
        to: Vec<usize>,
        /// Its element count.
        to_len: usize,
    },
    /// An `ndarray` view with negative strides (not representable here).
    #[error("ndarray view has negative strides {strides:?}")]
    NegativeStride {
        /// The strides of the ndarray view.
        strides: Vec<isize>,
    },
    /// A permutation that is not a permutation of `0..rank`.
    #[error("{axes:?} is not a permutation of 0..{rank}")]
    BadPermutation {
        /// The axes given.
        axes: Vec<usize>,
        /// The tensor's rank.
        rank: usize,
    },
}
