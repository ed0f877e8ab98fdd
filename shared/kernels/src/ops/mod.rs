//! Memory-bound operators: LayerNorm (+ AdaLN modulate), GELU / SiLU, softmax, argmax over
//! classes, bilinear triplane sampling, and the sinusoidal / Fourier embeddings.
//!
//! Every operator takes the dispatch path ([`Isa`]) explicitly, writes into a caller-provided
//! buffer and allocates nothing. Row-wise operators are threaded with rayon over fixed blocks of
//! rows; each row is computed by the same code whatever block it lands in, so the output is
//! bit-identical for any thread count. Different paths ([`Isa::Scalar`] vs the SIMD ones) sum in
//! different orders and use different `exp` approximations, so they agree to a tolerance, not
//! bit for bit.
//!
//! Bad shapes (a buffer length that does not match the stated dimensions) return an [`OpsError`]
//! naming the operator, the buffer, and the expected and found lengths.

mod activation;
mod argmax;
mod blend;
mod convert;
mod embedding;
mod layernorm;
mod softmax;
mod triplane;
mod triplane_grid;
mod vmath;

pub use activation::{gelu_tanh_in_place, silu_in_place};
pub use argmax::{ClassLabel, argmax_rows};
pub use convert::f32_to_bf16;
pub use embedding::{fourier_embed, fourier_embed_dim, timestep_embedding};
pub use layernorm::{LAYER_NORM_BF16_MAX_DIM, LnAffine, layer_norm, layer_norm_bf16};
pub use softmax::softmax_rows;
pub use triplane::{Plane, Triplane, sample_plane_add, sample_triplane};
pub use triplane_grid::{sample_triplane_grid, triplane_grid_scratch_len};
pub use vmath::pow2_of_integer;

use crate::Isa;

/// Why an operator refused its arguments.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum OpsError {
    /// A buffer does not have the length its dimensions imply.
    #[error("{op}: buffer `{buffer}` has {found} elements, expected {expected}")]
    Length {
        /// The operator, e.g. `"layer_norm"`.
        op: &'static str,
        /// The argument name, e.g. `"out"`.
        buffer: &'static str,
        /// The length the dimensions imply.
        expected: usize,
        /// The length that was given.
        found: usize,
    },
    /// A dimension is out of the range the operator supports.
    #[error("{op}: `{dim}` = {found} is invalid, expected {expected}")]
    Dimension {
        /// The operator.
        op: &'static str,
        /// The dimension name, e.g. `"classes"`.
        dim: &'static str,
        /// What is allowed, in words.
        expected: &'static str,
        /// The value that was given.
        found: usize,
    },
    /// The requested dispatch path is not supported by this CPU.
    #[error("{op}: dispatch path {isa} is not supported by this CPU")]
    UnsupportedIsa {
        /// The operator.
        op: &'static str,
        /// The path that was asked for.
        isa: Isa,
    },
}

/// Checks that `buffer` of operator `op` has `expected` elements.
fn check_len(
    op: &'static str,
    buffer: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), OpsError> {
    if expected == found {
        Ok(())
    } else {
        Err(OpsError::Length {
            op,
            buffer,
            expected,
            found,
        })
    }
}

/// Checks that this CPU can run `isa`.
fn check_isa(op: &'static str, isa: Isa) -> Result<(), OpsError> {
    if isa.is_supported() {
        Ok(())
    } else {
        Err(OpsError::UnsupportedIsa { op, isa })
    }
}

/// `rows * cols`, or a [`OpsError::Dimension`] when it overflows `usize`.
fn checked_elems(op: &'static str, rows: usize, cols: usize) -> Result<usize, OpsError> {
    rows.checked_mul(cols).ok_or(OpsError::Dimension {
        op,
        dim: "rows * cols",
        expected: "a product that fits in usize",
        found: rows,
    })
}

/// Rows per rayon task so one task touches roughly `target_elems` elements (at least one row).
/// The split only decides which thread computes a row, never how, so results do not depend on it.
fn rows_per_task(row_len: usize, target_elems: usize) -> usize {
    (target_elems / row_len.max(1)).max(1)
}

/// Elements per rayon task for the elementwise operators (a multiple of every SIMD width).
const ELEMS_PER_TASK: usize = 1 << 15;
