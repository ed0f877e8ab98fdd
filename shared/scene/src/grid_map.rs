//! Maps label grids between the dataset grid (SemanticKITTI: 256 x 256 x 32) and a model
//! config's grid when they differ (the `tiny` test config predicts at 32 x 32 x 8).
//!
//! Down: each model voxel covers a block of `fx x fy x fz` dataset voxels, reduced with the
//! SSCNet rule (as `_downsample_label`): if empty (0) and ignore (255) voxels make up more than
//! 95% of the block, the result is 0 if empty outnumbers ignore, else 255; otherwise the most
//! frequent class in 1..=254 (ties to the lowest). Up: nearest neighbour (each model voxel's label
//! fills its block).

/// Why two grids cannot be mapped onto each other.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "grid {from:?} cannot be mapped to {to:?}: every axis of the larger must be a whole multiple of the smaller"
)]
pub struct GridMapError {
    /// Source dims.
    pub from: [usize; 3],
    /// Target dims.
    pub to: [usize; 3],
}

fn factors(large: [usize; 3], small: [usize; 3]) -> Option<[usize; 3]> {
    let mut f = [0; 3];
    for a in 0..3 {
        if small[a] == 0 || !large[a].is_multiple_of(small[a]) {
            return None;
        }
        f[a] = large[a] / small[a];
    }
    Some(f)
}

/// Which grid is the larger one.
enum Direction {
    /// `src` is the larger grid.
    Down,
    /// `dst` is the larger grid.
    Up,
}

/// The per-axis factors between the two grids, after checking that every axis divides and that
/// both slices hold their dims' voxels.
fn checked_factors(
    src: &[u8],
    src_dims: [usize; 3],
    dst: &[u8],
    dst_dims: [usize; 3],
    direction: Direction,
) -> Result<[usize; 3], GridMapError> {
    let err = GridMapError {
        from: src_dims,
        to: dst_dims,
    };
    let (large, small) = match direction {
        Direction::Down => (src_dims, dst_dims),
        Direction::Up => (dst_dims, src_dims),
    };
    let f = factors(large, small).ok_or(err.clone())?;
    if src.len() != src_dims.iter().product::<usize>()
        || dst.len() != dst_dims.iter().product::<usize>()
    {
        return Err(err);
    }
    Ok(f)
}

/// Reduces `src` (`src_dims`, class values with 255 = ignore) into `dst` (`dst_dims`, each axis
/// a divisor of the source's) with the SSCNet rule.
pub fn downsample(
    src: &[u8],
    src_dims: [usize; 3],
    dst: &mut [u8],
    dst_dims: [usize; 3],
) -> Result<(), GridMapError> {
    let f = checked_factors(src, src_dims, dst, dst_dims, Direction::Down)?;
    let block = f[0] * f[1] * f[2];
    let [_, sy, sz] = src_dims;
    let [_, dy, dz] = dst_dims;
    let mut counts = [0u32; 256];
    for (index, out) in dst.iter_mut().enumerate() {
        let (i, j, k) = (index / (dy * dz), (index / dz) % dy, index % dz);
        counts.fill(0);
        for a in 0..f[0] {
            for b in 0..f[1] {
                let row = ((i * f[0] + a) * sy + j * f[1] + b) * sz + k * f[2];
                for &v in &src[row..row + f[2]] {
                    counts[usize::from(v)] += 1;
                }
            }
        }
        let (empty, ignore) = (counts[0] as usize, counts[255] as usize);
        *out = if 20 * (empty + ignore) > 19 * block {
            if empty > ignore { 0 } else { 255 }
        } else {
            let mut best = 1usize;
            for label in 2..255 {
                if counts[label] > counts[best] {
                    best = label;
                }
            }
            best as u8
        };
    }
    Ok(())
}

/// Expands `src` (`src_dims`) into `dst` (`dst_dims`, each axis a multiple) by nearest
/// neighbour.
pub fn upsample_nearest(
    src: &[u8],
    src_dims: [usize; 3],
    dst: &mut [u8],
    dst_dims: [usize; 3],
) -> Result<(), GridMapError> {
    let f = checked_factors(src, src_dims, dst, dst_dims, Direction::Up)?;
    let [_, sy, sz] = src_dims;
    let [_, dy, dz] = dst_dims;
    if dst.is_empty() {
        return Ok(());
    }
    // One destination z-row at a time: its source row, each label repeated f[2] times.
    for (row_index, row) in dst.chunks_exact_mut(dz).enumerate() {
        let (i, j) = (row_index / dy, row_index % dy);
        let src_row = &src[((i / f[0]) * sy + j / f[1]) * sz..][..sz];
        for (run, &label) in row.chunks_exact_mut(f[2]).zip(src_row) {
            run.fill(label);
        }
    }
    Ok(())
}

/// The dataset grid every file format uses (SemanticKITTI: 256 x 256 x 32).
pub const DATASET_GRID: [usize; 3] = [crate::grid::NX, crate::grid::NY, crate::grid::NZ];

/// Maps a dataset-grid prediction onto the model grid `grid` (a copy when they are equal, the
/// SSCNet rule when the model is coarser) into `out` (`grid`'s voxels).
pub fn to_model_grid(
    labels: &crate::LabelGrid,
    grid: [usize; 3],
    out: &mut [u8],
) -> Result<(), GridMapError> {
    let d = labels.dims();
    let dims = [d.nx, d.ny, d.nz];
    if dims == grid && out.len() == labels.as_slice().len() {
        out.copy_from_slice(labels.as_slice());
        return Ok(());
    }
    downsample(labels.as_slice(), dims, out, grid)
}

/// Maps model-grid labels (`grid`) into the dataset-grid `out` (a copy when the grids agree,
/// nearest upsampling when the model is coarser); no allocation.
pub fn to_dataset_grid_into(
    labels: &[u8],
    grid: [usize; 3],
    out: &mut crate::LabelGrid,
) -> Result<(), GridMapError> {
    let d = out.dims();
    let out_dims = [d.nx, d.ny, d.nz];
    if grid == out_dims {
        if labels.len() != out.as_slice().len() {
            return Err(GridMapError {
                from: grid,
                to: out_dims,
            });
        }
        out.as_mut_slice().copy_from_slice(labels);
        return Ok(());
    }
    upsample_nearest(labels, grid, out.as_mut_slice(), out_dims)
}

/// Model-grid labels at the dataset grid (allocating; see [`to_dataset_grid_into`]).
pub fn to_dataset_grid(labels: &[u8], grid: [usize; 3]) -> Result<crate::LabelGrid, GridMapError> {
    let mut out = crate::LabelGrid::empty_full();
    to_dataset_grid_into(labels, grid, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_follows_the_sscnet_rule() {
        // 2x2x1 blocks of a 4x2x1 grid -> 2x1x1.
        // Block 0: one car among three empty -> 75% empty, not > 95% -> car.
        // Block 1: all ignore except one empty -> 100% empty+ignore, ignore wins -> 255.
        let src = [1, 0, 0, 0, 255, 255, 0, 255];
        let mut dst = [9u8; 2];
        downsample(&src, [4, 2, 1], &mut dst, [2, 1, 1]).unwrap();
        assert_eq!(dst, [1, 255]);
        // Ties between classes go to the lowest id.
        let src = [5, 3, 5, 3];
        let mut dst = [0u8; 1];
        downsample(&src, [2, 2, 1], &mut dst, [1, 1, 1]).unwrap();
        assert_eq!(dst, [3]);
    }

    #[test]
    fn upsample_then_downsample_is_identity_and_bad_dims_are_errors() {
        let src: Vec<u8> = (0..2 * 3 * 2).map(|v| (v % 19 + 1) as u8).collect();
        let mut big = vec![0u8; 8 * 6 * 8];
        upsample_nearest(&src, [2, 3, 2], &mut big, [8, 6, 8]).unwrap();
        let mut back = vec![0u8; src.len()];
        downsample(&big, [8, 6, 8], &mut back, [2, 3, 2]).unwrap();
        assert_eq!(back, src);
        assert!(downsample(&big, [8, 6, 8], &mut back, [3, 3, 2]).is_err());
    }

    #[test]
    fn label_grids_map_both_ways_and_wrong_lengths_are_errors() {
        let grid = [32, 32, 8];
        let small: Vec<u8> = (0..32 * 32 * 8).map(|v| (v % 19 + 1) as u8).collect();
        let full = to_dataset_grid(&small, grid).unwrap();
        let mut back = vec![0u8; small.len()];
        to_model_grid(&full, grid, &mut back).unwrap();
        assert_eq!(back, small);
        let same = to_dataset_grid(full.as_slice(), DATASET_GRID).unwrap();
        assert_eq!(same, full);
        assert!(to_dataset_grid(&small[1..], grid).is_err());
        assert!(to_dataset_grid(&small, DATASET_GRID).is_err());
        assert!(to_model_grid(&full, [32, 32, 7], &mut back).is_err());
    }
}
