//! The confusion matrix accumulated over frames.

use crate::grid::{GridDims, LabelGrid, VoxelMask};
use crate::labels::{IGNORE, NUM_CLASSES};
use crate::metrics::Scores;

/// Why a frame cannot be scored.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetricsError {
    /// Prediction, ground truth, `.invalid` or range mask have different shapes.
    #[error("{what} has shape {found}, expected {expected} (the ground truth's)")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The ground truth's dims.
        expected: GridDims,
        /// The input's dims.
        found: GridDims,
    },
    /// A scored voxel of the prediction is not a class 0..=19 (the official script would crash
    /// or mis-score; 255 typically means an ignore id was written as a prediction).
    #[error("prediction voxel {voxel}: expected a class index 0..=19, found {found}")]
    Prediction {
        /// Linear voxel index.
        voxel: usize,
        /// The value.
        found: u8,
    },
    /// A ground-truth voxel is neither a class nor 255.
    #[error("ground-truth voxel {voxel}: expected a class index 0..=19 or 255, found {found}")]
    GroundTruth {
        /// Linear voxel index.
        voxel: usize,
        /// The value.
        found: u8,
    },
}

/// A 20x20 confusion matrix: `counts[pred][gt]` voxels.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Confusion {
    counts: [[u64; NUM_CLASSES]; NUM_CLASSES],
    frames: usize,
}

impl Default for Confusion {
    fn default() -> Self {
        Self::new()
    }
}

impl Confusion {
    /// An empty matrix.
    pub fn new() -> Self {
        Confusion {
            counts: [[0; NUM_CLASSES]; NUM_CLASSES],
            frames: 0,
        }
    }

    /// The counts, `[pred][gt]`.
    pub fn counts(&self) -> &[[u64; NUM_CLASSES]; NUM_CLASSES] {
        &self.counts
    }

    /// Builds a matrix from counts (`[pred][gt]`) and a frame count.
    pub fn from_counts(counts: [[u64; NUM_CLASSES]; NUM_CLASSES], frames: usize) -> Self {
        Confusion { counts, frames }
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Adds one frame. Voxels are scored where `gt != 255`, `invalid` (if given) is false and
    /// `region` (if given, e.g. a [`crate::metrics::range_mask`]) is true. Nothing is added when
    /// an error is returned.
    pub fn add_frame(
        &mut self,
        pred: &LabelGrid,
        gt: &LabelGrid,
        invalid: Option<&VoxelMask>,
        region: Option<&VoxelMask>,
    ) -> Result<(), MetricsError> {
        let dims = gt.dims();
        let check = |what, found: GridDims| {
            if found == dims {
                Ok(())
            } else {
                Err(MetricsError::Shape {
                    what,
                    expected: dims,
                    found,
                })
            }
        };
        check("prediction", pred.dims())?;
        if let Some(m) = invalid {
            check(".invalid", m.dims())?;
        }
        if let Some(m) = region {
            check("range mask", m.dims())?;
        }
        let mut frame = [[0u64; NUM_CLASSES]; NUM_CLASSES];
        let (p, g) = (pred.as_slice(), gt.as_slice());
        for voxel in 0..g.len() {
            let t = g[voxel];
            if t == IGNORE
                || invalid.is_some_and(|m| m.as_slice()[voxel])
                || region.is_some_and(|m| !m.as_slice()[voxel])
            {
                continue;
            }
            if t as usize >= NUM_CLASSES {
                return Err(MetricsError::GroundTruth { voxel, found: t });
            }
            let y = p[voxel];
            if y as usize >= NUM_CLASSES {
                return Err(MetricsError::Prediction { voxel, found: y });
            }
            frame[y as usize][t as usize] += 1;
        }
        self.merge(&Confusion::from_counts(frame, 1));
        Ok(())
    }

    /// Adds another matrix (e.g. one accumulated by another thread); integer sums, so the
    /// result does not depend on the order.
    pub fn merge(&mut self, other: &Confusion) {
        for (row, other_row) in self.counts.iter_mut().zip(&other.counts) {
            for (c, o) in row.iter_mut().zip(other_row) {
                *c += o;
            }
        }
        self.frames += other.frames;
    }

    /// The official scores of the accumulated matrix.
    pub fn scores(&self) -> Scores {
        Scores::from_confusion(self)
    }
}
