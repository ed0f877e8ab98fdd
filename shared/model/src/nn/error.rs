//! Errors of building and running the networks.

use flowssc_kernels::attention::AttentionError;
use flowssc_kernels::conv::ConvError;
use flowssc_kernels::gemm::GemmError;
use flowssc_kernels::ops::OpsError;

use crate::WeightsError;

/// Building a network from weights, or running it, failed.
#[derive(Debug, thiserror::Error)]
pub enum ForwardError {
    /// A weight could not be read.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A GEMM was rejected (names the operand and shape).
    #[error("{layer}: {source}")]
    Gemm {
        /// The layer (weight-name prefix).
        layer: String,
        /// The kernel's error.
        source: GemmError,
    },
    /// A convolution was rejected.
    #[error("{layer}: {source}")]
    Conv {
        /// The layer (weight-name prefix).
        layer: String,
        /// The kernel's error.
        source: ConvError,
    },
    /// An attention call was rejected.
    #[error("{layer}: {source}")]
    Attention {
        /// The layer (weight-name prefix).
        layer: String,
        /// The kernel's error.
        source: AttentionError,
    },
    /// A memory-bound op was rejected.
    #[error("{layer}: {source}")]
    Ops {
        /// The layer or step.
        layer: String,
        /// The kernel's error.
        source: OpsError,
    },
    /// An input does not have the shape the config needs.
    #[error("{what}: expected {expected}, found {found}")]
    Input {
        /// Which input.
        what: &'static str,
        /// What the config needs.
        expected: String,
        /// What was given.
        found: String,
    },
}

impl ForwardError {
    /// Wraps a GEMM error with the layer name.
    pub fn gemm(layer: &str) -> impl FnOnce(GemmError) -> ForwardError + '_ {
        move |source| ForwardError::Gemm {
            layer: layer.to_string(),
            source,
        }
    }

    /// Wraps a convolution error with the layer name.
    pub fn conv(layer: &str) -> impl FnOnce(ConvError) -> ForwardError + '_ {
        move |source| ForwardError::Conv {
            layer: layer.to_string(),
            source,
        }
    }

    /// Wraps an attention error with the layer name.
    pub fn attention(layer: &str) -> impl FnOnce(AttentionError) -> ForwardError + '_ {
        move |source| ForwardError::Attention {
            layer: layer.to_string(),
            source,
        }
    }

    /// Wraps an op error with the layer or step name.
    pub fn ops(layer: &str) -> impl FnOnce(OpsError) -> ForwardError + '_ {
        move |source| ForwardError::Ops {
            layer: layer.to_string(),
            source,
        }
    }
}
