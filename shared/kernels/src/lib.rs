//! Hand-optimised f32 / bf16 / f16 CPU kernels for FlowSSC.
//!
//! Every kernel has a portable scalar reference and SIMD paths chosen at run time
//! ([`dispatch::Isa`]). Kernels write into caller-provided buffers and take caller-owned
//! workspaces, so the hot path allocates nothing. Threaded kernels split work by output tiles, so
//! results are bit-identical whatever the thread count.

pub mod attention;
pub mod bench;
pub mod conv;
pub mod dispatch;
pub mod gemm;
pub mod ops;

pub use dispatch::{Isa, cpu_model};
