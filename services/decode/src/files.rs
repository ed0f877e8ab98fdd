//! `.label` output with reused buffers: the model-grid labels are mapped (`grid_map`) into one
//! dataset-grid buffer and encoded into one byte buffer, both kept across frames (no per-frame allocation).

use std::path::Path;

use flowssc_scene::grid_map::{GridMapError, to_dataset_grid_into};
use flowssc_scene::voxel_io::encode_label_into;
use flowssc_scene::{LabelGrid, SceneError, write_atomic};

/// Why an output was not written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The labels do not fill the model grid.
    #[error("labels: {0}")]
    Grid(#[from] GridMapError),
    /// Encoding or writing a `.label` or manifest failed (names the file).
    #[error(transparent)]
    File(#[from] SceneError),
    /// The frame id has no KITTI file name (more than `u32`).
    #[error("scene {scene} frame {frame_id}: frame id exceeds u32, no KITTI file name")]
    FrameId {
        /// The frame's scene.
        scene: u32,
        /// Its id.
        frame_id: u64,
    },
    /// A DEGRADED grid does not have the model grid's shape.
    #[error(
        "scene {scene} frame {frame_id}: DEGRADED grid of shape {found:?}, expected {expected:?}: no .label written"
    )]
    DegradedShape {
        /// The frame's scene.
        scene: u32,
        /// Its id.
        frame_id: u64,
        /// The header's shape.
        found: Vec<usize>,
        /// The model grid.
        expected: [usize; 3],
    },
}

impl WriteError {
    /// The file system refuses writes (full, read-only): every later frame would fail too.
    pub fn refuses_writes(&self) -> bool {
        matches!(self, WriteError::File(e) if e.refuses_writes())
    }

    /// [`WriteError::FrameId`] of `header`.
    pub fn frame_id(header: &flowssc_wire::FrameHeader) -> Self {
        WriteError::FrameId {
            scene: header.scene,
            frame_id: header.frame_id,
        }
    }

    /// Checks that a DEGRADED frame's `header` has the model grid's shape `expected`.
    pub fn check_degraded(
        header: &flowssc_wire::FrameHeader,
        expected: [usize; 3],
    ) -> Result<(), WriteError> {
        let found: Vec<usize> = header.dims().iter().map(|&d| d as usize).collect();
        if found != expected {
            return Err(WriteError::DegradedShape {
                scene: header.scene,
                frame_id: header.frame_id,
                found,
                expected,
            });
        }
        Ok(())
    }
}

/// Writes `.label` files from model-grid labels through reused buffers, atomically
/// ([`flowssc_scene::write_atomic`]: a failed write leaves no partial file).
pub struct LabelWriter {
    grid: [usize; 3],
    dataset: LabelGrid,
    encoded: Vec<u8>,
    durable: bool,
}

impl LabelWriter {
    /// A writer for labels of the model grid `grid`.
    pub fn new(grid: [usize; 3]) -> Self {
        Self {
            grid,
            dataset: LabelGrid::empty_full(),
            encoded: Vec::new(),
            durable: false,
        }
    }

    /// With `durable`, every file is `fsync`ed (and its directory) before the write returns.
    pub fn durable(mut self, durable: bool) -> Self {
        self.durable = durable;
        self
    }

    /// Maps `labels` to the dataset grid and writes them to `path` (parent folders created).
    pub fn write(&mut self, path: &Path, labels: &[u8]) -> Result<(), WriteError> {
        to_dataset_grid_into(labels, self.grid, &mut self.dataset)?;
        encode_label_into(&self.dataset, path, &mut self.encoded)?;
        Ok(write_atomic(path, &self.encoded, self.durable)?)
    }

    /// The dataset-grid labels of the last [`LabelWriter::write`].
    pub fn dataset_grid(&self) -> &LabelGrid {
        &self.dataset
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowssc_scene::grid_map::to_dataset_grid;
    use flowssc_scene::voxel_io::{encode_label, read_label};

    #[test]
    fn the_reused_writer_equals_the_one_shot_encoding_frame_after_frame() {
        let dir = std::env::temp_dir().join(format!("flowssc-lw-{}", std::process::id()));
        let grid = [64, 64, 8];
        let n: usize = grid.iter().product();
        let mut writer = LabelWriter::new(grid);
        for frame in 0..3u8 {
            let labels: Vec<u8> = (0..n)
                .map(|i| ((i * 7 + frame as usize) % 20) as u8)
                .collect();
            let path = dir.join(format!("sequences/08/predictions/00000{frame}.label"));
            writer.write(&path, &labels).unwrap();
            let expected = to_dataset_grid(&labels, grid).unwrap();
            assert_eq!(
                std::fs::read(&path).unwrap(),
                encode_label(&expected, &path).unwrap()
            );
            assert_eq!(read_label(&path).unwrap(), expected);
            assert_eq!(writer.dataset_grid(), &expected);
        }
        let err = writer.write(&dir.join("x.label"), &[0; 5]).unwrap_err();
        assert!(
            matches!(err, WriteError::Grid(_)) && !err.refuses_writes(),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
