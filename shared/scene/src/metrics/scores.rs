//! Scores from a confusion matrix, exactly as `evaluate_completion.py` computes them.

use crate::labels::NUM_CLASSES;
use crate::metrics::Confusion;

/// `np.finfo(np.float32).eps`, the script's epsilon for precision and recall.
const COMPLETION_EPS: f64 = f32::EPSILON as f64;
/// `np_ioueval`'s epsilon in the class IoU denominator.
const IOU_EPS: f64 = 1e-15;

/// The official SSC scores, fractions in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    /// Frames scored.
    pub frames: usize,
    /// Completion IoU (occupied vs empty).
    pub iou: f64,
    /// Completion precision.
    pub precision: f64,
    /// Completion recall.
    pub recall: f64,
    /// Per-class IoU for classes 0..20 (index 0 is `empty`, not part of the mIoU).
    pub class_iou: [f64; NUM_CLASSES],
    /// Mean IoU over classes 1..=19.
    pub miou: f64,
}

impl Scores {
    /// Computes the scores of a confusion matrix (see [`crate::metrics`]).
    pub fn from_confusion(confusion: &Confusion) -> Scores {
        let c = confusion.counts();
        let mut class_iou = [0.0; NUM_CLASSES];
        for (k, iou) in class_iou.iter_mut().enumerate() {
            let tp = c[k][k];
            let pred_k: u64 = c[k].iter().sum();
            let gt_k: u64 = c.iter().map(|row| row[k]).sum();
            let union = (pred_k - tp) + (gt_k - tp) + tp;
            *iou = tp as f64 / (union as f64 + IOU_EPS);
        }
        let miou = class_iou[1..].iter().sum::<f64>() / (NUM_CLASSES - 1) as f64;

        let occupied_both: u64 = c[1..].iter().map(|row| row[1..].iter().sum::<u64>()).sum();
        let pred_occupied: u64 = c[1..].iter().map(|row| row.iter().sum::<u64>()).sum();
        let gt_occupied: u64 = c.iter().map(|row| row[1..].iter().sum::<u64>()).sum();
        let total: u64 = c.iter().map(|row| row.iter().sum::<u64>()).sum();
        let not_both_empty = total - c[0][0];
        let precision = occupied_both as f64 / (pred_occupied as f64 + COMPLETION_EPS);
        let recall = occupied_both as f64 / (gt_occupied as f64 + COMPLETION_EPS);
        let iou = if not_both_empty == 0 {
            0.0
        } else {
            occupied_both as f64 / not_both_empty as f64
        };
        Scores {
            frames: confusion.frames(),
            iou,
            precision,
            recall,
            class_iou,
            miou,
        }
    }
}
