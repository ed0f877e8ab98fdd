//! Benchmark cases of the conv kernels.

use super::Case;

/// The conv cases at model shapes.
pub fn cases() -> Vec<Case> {
    Vec::new()
}
