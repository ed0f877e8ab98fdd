//! Benchmark cases of the gemm kernels.

use super::Case;

/// The gemm cases at model shapes.
pub fn cases() -> Vec<Case> {
    Vec::new()
}
