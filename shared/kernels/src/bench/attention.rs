//! Benchmark cases of the attention kernels.

use super::Case;

/// The attention cases at model shapes.
pub fn cases() -> Vec<Case> {
    Vec::new()
}
