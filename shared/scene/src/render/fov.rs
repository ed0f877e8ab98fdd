//! The camera's field of view over a voxel grid: voxels whose centre projects inside the image,
//! in front of the camera, with the full projection `P2 * Tr` (see `synth::camera`).

use crate::calib::Calib;
use crate::grid::{GridDims, VoxelMask};
use crate::synth::camera::project;

/// Mask of the voxels of `dims` (covering the SemanticKITTI extent) whose centres project to a
/// pixel `(round(u), round(v))` inside a `width` x `height` image with positive depth.
pub fn fov_mask(calib: &Calib, dims: GridDims, width: usize, height: usize) -> VoxelMask {
    let mut mask = VoxelMask::filled(dims, false);
    let out = mask.as_mut_slice();
    for i in 0..dims.nx {
        for j in 0..dims.ny {
            for k in 0..dims.nz {
                let inside = match project(calib, dims.voxel_centre(i, j, k)) {
                    Some((u, v, _)) => {
                        let (c, r) = (u.round(), v.round());
                        c >= 0.0 && r >= 0.0 && c < width as f64 && r < height as f64
                    }
                    None => false,
                };
                out[dims.index(i, j, k)] = inside;
            }
        }
    }
    mask
}
