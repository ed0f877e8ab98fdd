//! The errors of [`Attention::run`](super::Attention::run).

use crate::Isa;

/// Why an attention call was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AttentionError {
    /// `heads` or `head_dim` is zero.
    #[error(
        "attention: heads and head_dim must be at least 1, found heads={heads} head_dim={head_dim}"
    )]
    EmptyHeads {
        /// Heads given.
        heads: usize,
        /// Head dimension given.
        head_dim: usize,
    },
    /// The softmax scale is not finite.
    #[error("attention: scale must be finite, found {0}")]
    Scale(f32),
    /// A row stride is smaller than a row.
    #[error(
        "attention: {matrix} row_stride must be at least heads*head_dim = {expected}, found {found}"
    )]
    RowStride {
        /// `"q"`, `"k"`, `"v"` or `"out"`.
        matrix: &'static str,
        /// Minimum stride.
        expected: usize,
        /// Stride given.
        found: usize,
    },
    /// A matrix slice is too short for its rows.
    #[error(
        "attention: {matrix} must hold at least {expected} elements for {rows} rows, found {found}"
    )]
    TooShort {
        /// `"q"`, `"k"`, `"v"` or `"out"`.
        matrix: &'static str,
        /// Rows expected.
        rows: usize,
        /// Minimum length.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// The validity mask does not have one entry per key.
    #[error("attention: key mask has {found} entries, expected one per key ({expected})")]
    MaskLength {
        /// Keys.
        expected: usize,
        /// Entries given.
        found: usize,
    },
    /// The key length exceeds the number of keys.
    #[error("attention: key length {found} exceeds the number of keys {keys}")]
    KeyLength {
        /// Keys.
        keys: usize,
        /// Length given.
        found: usize,
    },
    /// The workspace is too small.
    #[error(
        "attention: workspace holds {found} f32 words, needs {expected} (Attention::workspace_len)"
    )]
    Workspace {
        /// Words needed.
        expected: usize,
        /// Words given.
        found: usize,
    },
    /// This CPU cannot run the requested path.
    #[error("attention: dispatch path {0} is not supported by this CPU")]
    Unsupported(Isa),
}
