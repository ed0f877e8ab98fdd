"""`plot RUN_DIR`: training loss (per stage, smoothed) and validation IoU / mIoU as one PNG."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def read_log(path: Path) -> tuple[list[dict], list[dict]]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
    return [r for r in rows if r.get("kind") == "train"], [r for r in rows if r.get("kind") == "val"]


def plot(run: Path, out: Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in ("coarse", "vae", "dit") if (run / s / "log.jsonl").exists()]
    if not names:
        raise FileNotFoundError(f"{run}: no stage log.jsonl found (not a training run directory)")
    fig, axes = plt.subplots(2, len(names), figsize=(5 * len(names), 7), squeeze=False)
    for col, name in enumerate(names):
        train, val = read_log(run / name / "log.jsonl")
        ax = axes[0][col]
        if train:
            step = np.array([r["step"] for r in train])
            loss = np.array([r["loss"] for r in train])
            k = max(1, len(loss) // 50)
            smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
            ax.plot(step, loss, alpha=0.3, label="loss")
            ax.plot(step[k - 1 :], smooth, label=f"mean of {k}")
        ax.set_title(f"{name}: training loss")
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.legend()
        ax = axes[1][col]
        if val:
            vs = [r["step"] for r in val]
            ax.plot(vs, [r["iou"] for r in val], "o-", label="IoU")
            ax.plot(vs, [r["miou"] for r in val], "o-", label="mIoU")
            if "cond_decoded_iou" in val[0]:
                ax.plot(vs, [r["cond_decoded_iou"] for r in val], "x--", label="coarse IoU")
                ax.plot(vs, [r["cond_decoded_miou"] for r in val], "x--", label="coarse mIoU")
        ax.set_title(f"{name}: validation (%)")
        ax.set_xlabel("step")
        ax.legend()
    fig.tight_layout()
    out = out or run / "curves.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
