//! `.label` output with reused buffers: the model-grid labels are mapped into one dataset-grid
//! buffer and encoded into one byte buffer, both kept across frames (no per-frame allocation).

use std::path::Path;

use flowssc_scene::grid_map;
use flowssc_scene::voxel_io::encode_label_into;
use flowssc_scene::{LabelGrid, write_atomic};

/// The dataset grid every file format uses (SemanticKITTI 256 x 256 x 32).
pub const DATASET_GRID: [usize; 3] = [256, 256, 32];

/// Model-grid labels into the dataset-grid `out` (a copy when the grids agree, nearest
/// upsampling when the model is coarser).
pub fn to_dataset_grid_into(
    labels: &[u8],
    grid: [usize; 3],
    out: &mut LabelGrid,
) -> Result<(), String> {
    if grid == DATASET_GRID {
        if labels.len() != out.as_slice().len() {
            return Err(format!(
                "labels for grid {grid:?}: expected {} values, found {}",
                out.as_slice().len(),
                labels.len()
            ));
        }
        out.as_mut_slice().copy_from_slice(labels);
        return Ok(());
    }
    grid_map::upsample_nearest(labels, grid, out.as_mut_slice(), DATASET_GRID)
        .map_err(|e| e.to_string())
}

/// Model-grid labels at the dataset grid (allocating; see [`to_dataset_grid_into`]).
pub fn to_dataset_grid(labels: &[u8], grid: [usize; 3]) -> Result<LabelGrid, String> {
    let mut out = LabelGrid::empty_full();
    to_dataset_grid_into(labels, grid, &mut out)?;
    Ok(out)
}

/// Why an output was not written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteError {
    /// What went wrong, naming the file.
    pub message: String,
    /// The file system refuses writes (full, read-only): every later frame would fail too.
    pub refuses_writes: bool,
}

impl From<String> for WriteError {
    fn from(message: String) -> Self {
        Self {
            message,
            refuses_writes: false,
        }
    }
}

impl std::fmt::Display for WriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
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
        encode_label_into(&self.dataset, path, &mut self.encoded).map_err(|e| e.to_string())?;
        write_atomic(path, &self.encoded, self.durable).map_err(|e| WriteError {
            refuses_writes: e.refuses_writes(),
            message: e.to_string(),
        })
    }

    /// The dataset-grid labels of the last [`LabelWriter::write`].
    pub fn dataset_grid(&self) -> &LabelGrid {
        &self.dataset
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
        assert!(!err.message.is_empty() && !err.refuses_writes, "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
