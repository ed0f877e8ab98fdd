//! Downsampling of label grids by the SSCNet rule (MonoScene `_downsample_label`), used for the
//! 1:2, 1:4 and 1:8 ground truths.
//!
//! Per `f x f x f` block: if `count(0) + count(255) > 0.95 * f^3`, the block is 0 when
//! `count(0) > count(255)` and 255 otherwise (a tie gives 255); else it is the most frequent
//! label among the values 1..=254, ties going to the lowest value (numpy `argmax(bincount)`).

use crate::grid::LabelGrid;
use crate::labels::{EMPTY, IGNORE};

/// Downsamples `grid` by `factor` along every axis; `None` unless `factor` divides each axis.
pub fn downsample(grid: &LabelGrid, factor: usize) -> Option<LabelGrid> {
    let small = grid.dims().downsampled(factor)?;
    let mut out = LabelGrid::filled(small, EMPTY);
    downsample_into(grid, factor, &mut out)?;
    Some(out)
}

/// [`downsample`] into a caller-provided grid of the downsampled dims; `None` (and nothing
/// written) when the dims do not match.
pub fn downsample_into(grid: &LabelGrid, factor: usize, out: &mut LabelGrid) -> Option<()> {
    let dims = grid.dims();
    let small = dims.downsampled(factor)?;
    if out.dims() != small {
        return None;
    }
    let block = factor * factor * factor;
    // count > 0.95 * block, in integers: 20 * count > 19 * block.
    let values = grid.as_slice();
    let out_values = out.as_mut_slice();
    let mut counts = [0u32; 256];
    for si in 0..small.nx {
        for sj in 0..small.ny {
            for sk in 0..small.nz {
                counts.fill(0);
                for i in si * factor..(si + 1) * factor {
                    for j in sj * factor..(sj + 1) * factor {
                        let row = dims.index(i, j, sk * factor);
                        for &v in &values[row..row + factor] {
                            counts[v as usize] += 1;
                        }
                    }
                }
                out_values[small.index(si, sj, sk)] = block_label(&counts, block);
            }
        }
    }
    Some(())
}

fn block_label(counts: &[u32; 256], block: usize) -> u8 {
    let empty = counts[EMPTY as usize] as usize;
    let ignore = counts[IGNORE as usize] as usize;
    if 20 * (empty + ignore) > 19 * block {
        return if empty > ignore { EMPTY } else { IGNORE };
    }
    let mut best = 1usize;
    for v in 2..255 {
        if counts[v] > counts[best] {
            best = v;
        }
    }
    best as u8
}
