"""`evidence --weights W --data ROOT --out DIR`: the ablation table of the shipped model, scored
by `flowssc eval` (the official metric) on a held-out root.

Rows: the VAE's reconstruction of the ground truth (reference, f32), the coarse predictor alone
and the whole model at each sampler step count (`flowssc infer`, the runtime's own numerics),
and the universal refiner on another input: the ground truth degraded to 1/4 resolution
(`dataset.degrade`), scored itself and after `flowssc infer --coarse-from`. Writes every
prediction root, `evidence.json` (all numbers, per-class IoU) and `evidence.md` (the table).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from ..config import REPO, Config
from ..model import FlowSSC
from . import nets
from .dataset import degrade, find_frames, model_target
from .kitti import CLASS_NAMES, upsample_nearest, write_labels


def flowssc_binary(given: str | None) -> Path:
    """--flowssc, else $FLOWSSC_BIN, else the release build (built now if missing)."""
    if given or os.environ.get("FLOWSSC_BIN"):
        return Path(given or os.environ["FLOWSSC_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    subprocess.run(["cargo", "build", "--release", "-q", "--bin", "flowssc"], cwd=REPO, check=True)
    return target / "release" / "flowssc"


def eval_root(bin_: Path, pred: Path, gt: Path) -> dict:
    res = subprocess.run([str(bin_), "eval", "--pred", str(pred), "--gt", str(gt), "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"flowssc eval --pred {pred} failed: {res.stderr.strip()}")
    r = json.loads(res.stdout)
    return {"iou": 100 * r["iou"], "miou": 100 * r["miou"], "precision": 100 * r["precision"], "recall": 100 * r["recall"],
            "class_iou": {k: 100 * v for k, v in r["class_iou"].items()}, "frames": r.get("frames")}


def link_as_predictions(src_root: Path, sub: str, dst_root: Path) -> Path:
    """dst/sequences/SS/predictions -> src/sequences/SS/<sub> for every sequence."""
    for seq in sorted((src_root / "sequences").iterdir()):
        link = dst_root / "sequences" / seq.name / "predictions"
        link.parent.mkdir(parents=True, exist_ok=True)
        if not link.exists():
            link.symlink_to((seq / sub).resolve())
    return dst_root


def evidence(weights: Path, config: str, data: Path, out: Path, steps: list[int], threads: int, flowssc: str | None) -> dict:
    cfg = Config.load(config)
    bin_ = flowssc_binary(flowssc)
    frames = find_frames(data)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    common = ["--model", config, "--weights", str(weights), "--data", str(data), "--threads", str(threads)]

    def infer(dst: Path, *extra: str) -> None:
        if not (dst / "done").exists():
            subprocess.run([str(bin_), "infer", *common, "--out", str(dst), *extra], check=True, capture_output=True, text=True)
            (dst / "done").write_text("")

    # The whole model (and the coarse predictor, written by the first run).
    for n in steps:
        dst = out / f"refined-{n}"
        infer(dst, "--steps", str(n), *(["--write-coarse"] if n == steps[0] else []))
        if n == steps[0]:
            rows["coarse"] = eval_root(bin_, link_as_predictions(dst, "coarse", out / "coarse"), data)
        rows[f"refined, {n} step{'s' if n > 1 else ''}"] = eval_root(bin_, dst, data)
    # VAE reconstruction and the degraded input, in Python.
    model = FlowSSC(cfg).eval()
    model.load_weights(str(weights))
    with torch.no_grad():
        for fr in frames:
            gt = model_target(cfg, fr)
            rec_path = out / "vae" / "sequences" / fr.sequence / "predictions" / f"{fr.frame}.label"
            if not rec_path.exists():
                z = nets.encode_mean(model.vae.encoder, torch.from_numpy(gt))
                rec = nets.decode_logits_crop(model.vae.decoder, z).argmax(-1)[0].to(torch.uint8).numpy()
                write_labels(rec_path, upsample_nearest(rec))
            write_labels(out / "degraded" / "sequences" / fr.sequence / "predictions" / f"{fr.frame}.label", upsample_nearest(degrade(gt)))
    rows["VAE reconstruction"] = eval_root(bin_, out / "vae", data)
    rows["degraded ground truth (input)"] = eval_root(bin_, out / "degraded", data)
    infer(out / "universal", "--coarse-from", str(out / "degraded"), "--steps", str(steps[0]))
    rows[f"universal: refined degraded input, {steps[0]} step{'s' if steps[0] > 1 else ''}"] = eval_root(bin_, out / "universal", data)
    order = ["VAE reconstruction", "coarse"] + [k for k in rows if k.startswith("refined")] + [k for k in rows if k.startswith(("degraded", "universal"))]
    result = {"weights": str(weights), "config": config, "data": str(data), "frames": len(frames), "rows": {k: rows[k] for k in order}}
    (out / "evidence.json").write_text(json.dumps(result, indent=1))
    (out / "evidence.md").write_text(table(result))
    return result


def table(result: dict) -> str:
    """Markdown: IoU, mIoU, precision, recall per row, then per-class IoU per row."""
    rows = result["rows"]
    lines = ["| row | IoU | mIoU | precision | recall |", "| --- | ---: | ---: | ---: | ---: |"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['iou']:.2f} | {r['miou']:.2f} | {r['precision']:.2f} | {r['recall']:.2f} |")
    lines += ["", "| class | " + " | ".join(rows) + " |", "| --- |" + " ---: |" * len(rows)]
    for c in CLASS_NAMES[1:]:
        lines.append(f"| {c} | " + " | ".join(f"{r['class_iou'][c]:.2f}" for r in rows.values()) + " |")
    return "\n".join(lines) + "\n"


def main(args) -> int:
    steps = [int(s) for s in args.steps.split(",")]
    res = evidence(Path(args.weights), args.config, Path(args.data), Path(args.out), steps, args.threads, args.flowssc)
    sys.stdout.write(table(res))
    return 0
