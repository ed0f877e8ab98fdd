//! Short-range evaluation (VoxFormer's 12.8 m / 25.6 m / 51.2 m columns).
//!
//! A range limit `r` keeps the sub-volume in front of the car whose voxel centres satisfy
//! `x < r` and `|y| < r` (all heights): for the full grid, `i < r / 0.2` and
//! `128 - r / 0.2 <= j < 128 + r / 0.2`. 51.2 m keeps the whole grid; 25.6 m the nearer half
//! (128 x 256 x 32); 12.8 m the 64 x 128 x 32 block straight ahead.

use crate::grid::{GridDims, VoxelMask};

/// The range limits VoxFormer reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeLimit {
    /// 12.8 m.
    Near,
    /// 25.6 m.
    Mid,
    /// 51.2 m (the whole grid).
    Full,
}

impl RangeLimit {
    /// The limit in metres.
    pub fn metres(self) -> f64 {
        match self {
            RangeLimit::Near => 12.8,
            RangeLimit::Mid => 25.6,
            RangeLimit::Full => 51.2,
        }
    }
}

/// Voxels of `dims` whose centre satisfies `x < metres` and `|y| < metres`.
pub fn range_mask(dims: GridDims, metres: f64) -> VoxelMask {
    let mut mask = VoxelMask::filled(dims, false);
    let flags = mask.as_mut_slice();
    for i in 0..dims.nx {
        for j in 0..dims.ny {
            let c = dims.voxel_centre(i, j, 0);
            if c[0] < metres && c[1].abs() < metres {
                let start = dims.index(i, j, 0);
                flags[start..start + dims.nz].fill(true);
            }
        }
    }
    mask
}
