//! The camera's field of view over a voxel grid, as the crate's camera module defines it
//! (voxel centre projected with `P2 * Tr`, in front of the camera and inside the image).

use crate::calib::Calib;
use crate::camera::{Camera, Projection, project_voxels};
use crate::grid::{GridDims, VoxelMask};

/// Mask of the voxels of `dims` whose centres fall inside a `width` x `height` image.
pub fn fov_mask(calib: &Calib, dims: GridDims, width: u32, height: u32) -> VoxelMask {
    let camera = Camera::from_calib(calib, width, height, Projection::Exact);
    project_voxels(&camera, dims).fov
}
