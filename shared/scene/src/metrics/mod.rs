//! The official SemanticKITTI SSC metrics (`evaluate_completion.py` with `np_ioueval.iouEval`).
//!
//! - A 20x20 confusion matrix (rows = prediction, columns = ground truth) is summed over ALL
//!   frames; scores are computed once from the sum (never averaged per frame).
//! - A voxel counts only where the ground truth is not [`crate::labels::IGNORE`] and its
//!   `.invalid` bit is not set (and, with a range limit, inside the range's sub-volume).
//! - Class IoU = `tp / (tp + fp + fn + 1e-15)`; a class absent from both prediction and ground
//!   truth scores 0. mIoU is the mean over classes 1..=19 (empty excluded), absent classes
//!   included as 0.
//! - Completion (occupied vs empty): precision = `TP / (pred occupied + eps)`, recall = `TP /
//!   (gt occupied + eps)` with `eps` = float32 epsilon as in the script, IoU = `TP / (TP + FP +
//!   FN)`; where the script would divide 0 by 0 (no occupied voxel anywhere) we report 0.

mod confusion;
mod range;
mod scores;

pub use confusion::{Confusion, MetricsError};
pub use range::{RangeLimit, range_mask};
pub use scores::Scores;
