//! Writing synthetic frames in the KITTI odometry / SemanticKITTI layout ([`KittiRoot`]):
//! `sequences/SS/calib.txt`, `sequences/SS/image_2/NNNNNN.png` and
//! `sequences/SS/voxels/NNNNNN.{label,invalid,bin}` (`.label` holds ORIGINAL ids).

use std::path::Path;

use crate::error::Result;
use crate::kitti::{KittiRoot, frame_name, sequence_name};
use crate::{image_io, voxel_io};

use super::SynthFrame;

/// Writes one frame's image and voxel files under `root/sequences/SS/`.
pub fn write_frame(root: &Path, sequence: u32, frame: u32, data: &SynthFrame) -> Result<()> {
    let root = KittiRoot::new(root);
    let (seq, name) = (sequence_name(sequence), frame_name(frame));
    image_io::write_png(&root.image_path(&seq, &name), &data.image)?;
    voxel_io::write_label(&root.voxel_path(&seq, &name, "label"), &data.labels)?;
    voxel_io::write_mask(&root.voxel_path(&seq, &name, "invalid"), &data.invalid)?;
    voxel_io::write_mask(&root.voxel_path(&seq, &name, "bin"), &data.occupancy)?;
    Ok(())
}

/// Writes `root/sequences/SS/calib.txt` with the synthetic camera's calibration.
pub fn write_calib(root: &Path, sequence: u32) -> Result<()> {
    super::kitti_calib().write(&KittiRoot::new(root).calib_path(&sequence_name(sequence)))
}
