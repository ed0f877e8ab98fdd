//! Error types of the model crate, one per operation.

use std::path::PathBuf;

/// Loading or validating a model config failed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The name is neither a preset nor an existing file.
    #[error(
        "unknown model config `{name}`: expected a preset (tiny, edge, paper) or a TOML file path"
    )]
    UnknownPreset {
        /// The name given.
        name: String,
    },
    /// The file could not be read.
    #[error("cannot read model config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown / missing fields.
    #[error("cannot parse model config {origin}: {message}")]
    Parse {
        /// Where the text came from.
        origin: String,
        /// The parser's message (names the field and line).
        message: String,
    },
    /// The config parses but breaks rules (all listed).
    #[error("invalid model config {origin}:\n  - {}", problems.join("\n  - "))]
    Invalid {
        /// Where the text came from.
        origin: String,
        /// Every violated rule.
        problems: Vec<String>,
    },
}

/// One problem found with one tensor of a weight file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TensorProblem {
    /// An expected tensor is absent.
    Missing {
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
    },
    /// The file holds a tensor the config does not expect.
    Unexpected {
        /// Tensor name.
        name: String,
        /// Shape found.
        found: Vec<usize>,
    },
    /// The shape differs.
    Shape {
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Shape found.
        found: Vec<usize>,
    },
    /// The element type is not f32, bf16 or f16.
    Dtype {
        /// Tensor name.
        name: String,
        /// Dtype found.
        found: String,
    },
    /// Some elements are NaN or infinite.
    NonFinite {
        /// Tensor name.
        name: String,
        /// How many elements are not finite.
        count: usize,
        /// Flat index of the first one.
        first: usize,
    },
}

impl std::fmt::Display for TensorProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Missing { name, expected } => {
                write!(f, "`{name}`: missing (expected shape {expected:?})")
            }
            Self::Unexpected { name, found } => {
                write!(f, "`{name}`: not expected by this config (shape {found:?})")
            }
            Self::Shape {
                name,
                expected,
                found,
            } => {
                write!(f, "`{name}`: expected shape {expected:?}, found {found:?}")
            }
            Self::Dtype { name, found } => write!(
                f,
                "`{name}`: expected dtype F32, BF16 or F16, found {found}"
            ),
            Self::NonFinite { name, count, first } => {
                write!(
                    f,
                    "`{name}`: {count} non-finite value(s), first at flat index {first}"
                )
            }
        }
    }
}

/// Opening, validating or writing a weight file failed.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be opened or mapped.
    #[error("cannot open weight file {path}: {source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid safetensors file (truncated, corrupt header, bad offsets).
    #[error("weight file {path} is not a valid safetensors file ({size} bytes): {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// File size in bytes.
        size: usize,
        /// What is wrong.
        reason: String,
    },
    /// The file is well formed but does not match the config (every problem listed).
    #[error(
        "weight file {path} does not match model config `{config}` ({} problem(s)):\n  - {}",
        problems.len(),
        problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("\n  - ")
    )]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// The config name.
        config: String,
        /// Every problem found.
        problems: Vec<TensorProblem>,
    },
    /// A tensor was asked for that the file does not hold.
    #[error("weight file {path} has no tensor `{name}`")]
    NoSuchTensor {
        /// The file.
        path: PathBuf,
        /// The tensor asked for.
        name: String,
    },
    /// Writing the file failed.
    #[error("cannot write weight file {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}
