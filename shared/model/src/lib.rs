//! FlowSSC models: configs, weight files, deterministic noise and cost estimates.
//!
//! The networks (VecSet VAE, coarse predictor, triplane DiT, Shortcut sampler) are specified in
//! `docs/model-spec.md` and implemented in PyTorch in `reference/flowssc_ref/`; weight names are
//! that reference's state-dict keys, so checkpoints load unchanged.
//!
//! - [`config`]: [`ModelConfig`] and the presets `tiny`, `edge`, `paper` (`config/models/`).
//! - [`weights`]: the expected tensor list, memory-mapped validated loading, writing.
//! - [`init`]: deterministic random weights (`flowssc init-weights`).
//! - [`noise`]: the seeded Gaussian generator shared bit-exactly with the reference.
//! - [`identity`] and [`LoadedModel`]: the model id of a config and weights file, and the
//!   loading every stage and `infer` share.
//! - [`flops`]: parameters, FLOPs and activation memory per stage (`flowssc model-info`).
//! - The networks, on the `flowssc-kernels` kernels: [`coarse`] (built-in coarse predictor),
//!   [`vae`] (VecSet encoder and triplane decoder), [`dit`] (triplane DiT), [`sampler`]
//!   (Shortcut sampler), [`refiner`] (encoder + DiT + sampler: the refinement stage),
//!   [`canvas`] (roll-out canvas); [`nn`] holds the layer wrappers over the kernels.
//! - [`FlowSsc`]: the chain of those networks, written once; `flowssc infer` runs all of it,
//!   each pipeline stage its own [`Parts`].

pub mod canvas;
pub mod coarse;
pub mod config;
pub mod dit;
pub mod error;
pub mod flops;
pub mod identity;
pub mod init;
mod loaded;
pub mod nn;
pub mod noise;
mod pipeline;
pub mod refiner;
pub mod sampler;
pub mod vae;
mod validate;
pub mod weights;

pub use config::ModelConfig;
pub use error::{ConfigError, TensorProblem, WeightsError};
pub use identity::{IdentityError, MODEL_ID_LEN, ModelId, model_id_hex, model_identity};
pub use loaded::{LoadError, LoadedModel};
pub use noise::NoiseStream;
pub use pipeline::{BuildError, ChainError, FlowSsc, Parts};
pub use weights::{StoredDtype, TensorRef, WeightFile};
