"""The official SSC metric (semantic-kitti-api `evaluate_completion.py`), as `flowssc eval` computes it.

One 20 x 20 confusion matrix summed over all frames, voxels with target 255 left out (the caller
has already set `.invalid` voxels to 255); class IoU tp / (tp + fp + fn + 1e-15); mIoU over
classes 1..19; completion IoU = both occupied / not both empty, precision and recall with f32 epsilon.
"""

from __future__ import annotations

import numpy as np

from .kitti import CLASS_NAMES, IGNORE

CLASSES = 20


class SscMetric:
    """Accumulates frames; `result()` gives the official numbers (percent)."""

    def __init__(self) -> None:
        self.conf = np.zeros((CLASSES, CLASSES), np.int64)
        self.frames = 0

    def add(self, pred: np.ndarray, target: np.ndarray) -> None:
        """pred: class indices 0-19, target: 0-19 or 255, same shape."""
        if pred.shape != target.shape:
            raise ValueError(f"prediction {pred.shape} and target {target.shape} differ in shape")
        mask = target != IGNORE
        t = target[mask].astype(np.int64)
        p = pred[mask].astype(np.int64)
        if p.size and p.max() >= CLASSES:
            raise ValueError(f"prediction holds class {int(p.max())}, expected 0..19")
        self.conf += np.bincount(t * CLASSES + p, minlength=CLASSES * CLASSES).reshape(CLASSES, CLASSES)
        self.frames += 1

    def result(self) -> dict:
        c = self.conf.astype(np.float64)
        tp = np.diag(c)
        fp = c.sum(0) - tp
        fn = c.sum(1) - tp
        iou = tp / (tp + fp + fn + 1e-15)
        occ_tp = c[1:, 1:].sum()
        pred_occ = c[:, 1:].sum()
        gt_occ = c[1:, :].sum()
        not_both_empty = c.sum() - c[0, 0]
        eps = float(np.finfo(np.float32).eps)
        return {
            "frames": self.frames,
            "iou": 100.0 * occ_tp / not_both_empty if not_both_empty else 0.0,
            "precision": 100.0 * occ_tp / (pred_occ + eps),
            "recall": 100.0 * occ_tp / (gt_occ + eps),
            "miou": 100.0 * float(iou[1:].mean()),
            "class_iou": {CLASS_NAMES[k]: 100.0 * float(iou[k]) for k in range(1, CLASSES)},
        }
