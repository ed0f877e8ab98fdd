//! The KITTI odometry / SemanticKITTI directory layout:
//!
//! ```text
//! ROOT/sequences/SS/image_2/NNNNNN.png   camera frames (left colour camera)
//! ROOT/sequences/SS/calib.txt            P2, Tr
//! ROOT/sequences/SS/voxels/NNNNNN.{bin,label,invalid,occluded}
//! ROOT/sequences/SS/predictions/NNNNNN.label
//! ```
//!
//! Sequence names are two digits (`00`..`21`), frame names six (`000000`); voxel files exist for
//! every 5th frame only. Splits: train 00-07, 09, 10; val 08; test 11-21.

use std::path::{Path, PathBuf};

use crate::error::{Result, SceneError};

/// Width of the crop MonoScene / VoxFormer take from every image (`img[:370, :1220]`).
pub const CROP_WIDTH: u32 = 1220;
/// Height of the crop MonoScene / VoxFormer take from every image.
pub const CROP_HEIGHT: u32 = 370;

/// Training sequences.
pub const TRAIN_SEQUENCES: [u32; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10];
/// Validation sequence.
pub const VAL_SEQUENCES: [u32; 1] = [8];
/// Test sequences (no public ground truth).
pub const TEST_SEQUENCES: [u32; 11] = [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21];

/// Image size (width, height) of `image_2` in a KITTI odometry sequence: 1241x376 for 00-02 and
/// 13-21, 1242x375 for 03, 1226x370 for 04-12; `None` for other numbers.
pub fn image_size(sequence: u32) -> Option<(u32, u32)> {
    match sequence {
        0..=2 | 13..=21 => Some((1241, 376)),
        3 => Some((1242, 375)),
        4..=12 => Some((1226, 370)),
        _ => None,
    }
}

/// Two-digit sequence name (`8` -> `"08"`).
pub fn sequence_name(sequence: u32) -> String {
    format!("{sequence:02}")
}

/// Six-digit frame name (`5` -> `"000005"`).
pub fn frame_name(frame: u32) -> String {
    format!("{frame:06}")
}

/// A KITTI-layout root directory (the one that holds `sequences/`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KittiRoot {
    root: PathBuf,
}

impl KittiRoot {
    /// Wraps a root directory (nothing is checked until files are read).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        KittiRoot { root: root.into() }
    }

    /// The root directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `ROOT/sequences`.
    pub fn sequences_dir(&self) -> PathBuf {
        self.root.join("sequences")
    }

    /// `ROOT/sequences/SS`.
    pub fn sequence_dir(&self, seq: &str) -> PathBuf {
        self.sequences_dir().join(seq)
    }

    /// `ROOT/sequences/SS/image_2/NNNNNN.png`.
    pub fn image_path(&self, seq: &str, frame: &str) -> PathBuf {
        self.sequence_dir(seq)
            .join("image_2")
            .join(format!("{frame}.png"))
    }

    /// `ROOT/sequences/SS/calib.txt`.
    pub fn calib_path(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join("calib.txt")
    }

    /// `ROOT/sequences/SS/voxels`.
    pub fn voxels_dir(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join("voxels")
    }

    /// `ROOT/sequences/SS/voxels/NNNNNN.EXT` (`ext` without the dot: `bin`, `label`, `invalid`,
    /// `occluded`).
    pub fn voxel_path(&self, seq: &str, frame: &str, ext: &str) -> PathBuf {
        self.voxels_dir(seq).join(format!("{frame}.{ext}"))
    }

    /// `ROOT/sequences/SS/predictions`.
    pub fn predictions_dir(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join("predictions")
    }

    /// `ROOT/sequences/SS/predictions/NNNNNN.label`.
    pub fn prediction_path(&self, seq: &str, frame: &str) -> PathBuf {
        self.predictions_dir(seq).join(format!("{frame}.label"))
    }

    /// Names of the sub-directories of `ROOT/sequences`, sorted.
    pub fn list_sequences(&self) -> Result<Vec<String>> {
        let dir = self.sequences_dir();
        let mut names = Vec::new();
        for entry in read_dir(&dir)? {
            if entry.path().is_dir()
                && let Some(name) = entry.file_name().to_str()
            {
                names.push(name.to_string());
            }
        }
        names.sort();
        Ok(names)
    }
}

/// Frame ids (file stems) of the files `DIR/*.EXT`, sorted; a missing directory is an error.
pub fn list_frames(dir: &Path, ext: &str) -> Result<Vec<String>> {
    let mut frames = Vec::new();
    for entry in read_dir(dir)? {
        let path = entry.path();
        if path.is_file()
            && path.extension().and_then(|e| e.to_str()) == Some(ext)
            && let Some(stem) = path.file_stem().and_then(|s| s.to_str())
        {
            frames.push(stem.to_string());
        }
    }
    frames.sort();
    Ok(frames)
}

fn read_dir(dir: &Path) -> Result<Vec<std::fs::DirEntry>> {
    let iter = std::fs::read_dir(dir).map_err(|e| SceneError::io(dir, "list", e))?;
    iter.map(|entry| entry.map_err(|e| SceneError::io(dir, "list", e)))
        .collect()
}
