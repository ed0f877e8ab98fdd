//! Layers of the FlowSSC networks over the `flowssc-kernels` kernels: weights are read from a
//! validated [`WeightFile`](crate::WeightFile), packed once for the kernels, then run on
//! caller-owned buffers.

mod error;
mod layers;
mod loader;
mod scratch;

pub use error::ForwardError;
pub use layers::{Conv, ConvTranspose, Head, LayerNorm, Linear};
pub use loader::Loader;
pub use scratch::grow;
