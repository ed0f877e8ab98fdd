//! Writing synthetic frames in the KITTI odometry / SemanticKITTI layout:
//! `sequences/SS/calib.txt`, `sequences/SS/image_2/NNNNNN.png` and
//! `sequences/SS/voxels/NNNNNN.{label,invalid,bin}` (`.label` holds ORIGINAL ids).

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::voxel_io;

use super::SynthFrame;

/// `root/sequences/SS`.
pub fn sequence_dir(root: &Path, sequence: u32) -> PathBuf {
    root.join("sequences").join(format!("{sequence:02}"))
}

/// Writes one frame's image and voxel files under `root/sequences/SS/`.
pub fn write_frame(root: &Path, sequence: u32, frame: u64, data: &SynthFrame) -> Result<()> {
    let dir = sequence_dir(root, sequence);
    let name = format!("{frame:06}");
    data.image
        .write_png(&dir.join("image_2").join(format!("{name}.png")))?;
    let voxels = dir.join("voxels");
    voxel_io::write_label(&voxels.join(format!("{name}.label")), &data.labels)?;
    voxel_io::write_mask(&voxels.join(format!("{name}.invalid")), &data.invalid)?;
    voxel_io::write_mask(&voxels.join(format!("{name}.bin")), &data.occupancy)?;
    Ok(())
}

/// Writes `root/sequences/SS/calib.txt` with the synthetic camera's calibration.
pub fn write_calib(root: &Path, sequence: u32) -> Result<()> {
    super::kitti_calib().write(&sequence_dir(root, sequence).join("calib.txt"))
}
