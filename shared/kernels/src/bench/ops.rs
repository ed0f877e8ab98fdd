//! Benchmark cases of the ops kernels.

use super::Case;

/// The ops cases at model shapes.
pub fn cases() -> Vec<Case> {
    Vec::new()
}
