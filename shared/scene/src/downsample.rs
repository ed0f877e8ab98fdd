//! Downsampling of label grids by the SSCNet rule (MonoScene `_downsample_label`), used for the
//! 1:2, 1:4 and 1:8 ground truths.
//!
//! Per `f x f x f` block: if `count(0) + count(255) > 0.95 * f^3`, the block is 0 when
//! `count(0) > count(255)` and 255 otherwise (a tie gives 255); else it is the most frequent
//! label among the values 1..=254, ties going to the lowest value (numpy `argmax(bincount)`).

use crate::grid::LabelGrid;
use crate::labels::EMPTY;

/// Downsamples `grid` by `factor` along every axis; `None` unless `factor` divides each axis.
pub fn downsample(grid: &LabelGrid, factor: usize) -> Option<LabelGrid> {
    let small = grid.dims().downsampled(factor)?;
    let mut out = LabelGrid::filled(small, EMPTY);
    downsample_into(grid, factor, &mut out)?;
    Some(out)
}

/// [`downsample`] into a caller-provided grid of the downsampled dims; `None` (and nothing
/// written) when the dims do not match. The rule itself is [`crate::grid_map::downsample`]'s
/// (one implementation for the ground truths and the model grids).
pub fn downsample_into(grid: &LabelGrid, factor: usize, out: &mut LabelGrid) -> Option<()> {
    let dims = grid.dims();
    let small = dims.downsampled(factor)?;
    if out.dims() != small {
        return None;
    }
    crate::grid_map::downsample(
        grid.as_slice(),
        [dims.nx, dims.ny, dims.nz],
        out.as_mut_slice(),
        [small.nx, small.ny, small.nz],
    )
    .ok()
}
