"""`bench --config C --data ROOT --threads 1,2`: training speed and peak memory per stage.

A benchmark, not a test: for each thread count it trains every stage for a few steps on a small
copy (symbolic links) of ROOT, each stage in its own process so that its peak resident memory is
its own, with the data loaded in that process (`workers = 0`, so nothing hides in a worker). The
recipe (`--recipe`) gives the stage options (batch, crop, augmentation) that a real run uses.

Per stage: samples/s is the median over the optimiser steps after the first (the latents stage:
cached rows per second over the whole stage, model loading included), peak RSS from
`getrusage`. Writes a Markdown table to stdout and, with `--json`, every number to a file.
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from .card import cpu_flags, cpu_name
from .dataset import VALIDATION_SEQUENCES, find_frames

STAGES = ("coarse", "vae", "latents", "dit")


def machine() -> str:
    """The CPU model and its vector extensions (the model card's wording)."""
    flags = cpu_flags()
    return f"{cpu_name()} ({flags or 'no AVX2'})"


def link_frame(frame, dst_seq: Path) -> None:
    """Links one frame's image, voxel files and the sequence calib into dst_seq."""
    src = frame.root / "sequences" / frame.sequence
    for sub in ("image_2", "voxels"):
        (dst_seq / sub).mkdir(parents=True, exist_ok=True)
    calib = src / "calib.txt"
    if calib.exists() and not (dst_seq / "calib.txt").exists():
        (dst_seq / "calib.txt").symlink_to(calib.resolve())
    image = src / "image_2" / f"{frame.frame}.png"
    if image.exists():
        (dst_seq / "image_2" / image.name).symlink_to(image.resolve())
    for f in (src / "voxels").glob(f"{frame.frame}.*"):
        (dst_seq / "voxels" / f.name).symlink_to(f.resolve())


def mini_root(data: Path, frames: int, dst: Path) -> Path:
    """`frames` training frames as sequence 00 and one validation frame as sequence 08 (taken from
    the root's validation sequences when it has others, else from its first frames)."""
    every = find_frames(data)
    train = [f for f in every if f.sequence not in VALIDATION_SEQUENCES] or every
    val = [f for f in every if f.sequence in VALIDATION_SEQUENCES] or every
    for fr in train[:frames]:
        link_frame(fr, dst / "sequences" / "00")
    link_frame(val[-1], dst / "sequences" / "08")
    return dst


def step_rates(log: Path) -> list[float]:
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    return [r["samples_per_s"] for r in rows if r.get("kind") == "train"]


def run_one(stage: str, args, root: Path, run: Path, threads: int) -> dict:
    cmd = [sys.executable, "-m", "flowssc_ref.train", stage, "--config", args.config, "--data", str(root), "--out", str(run),
           "--threads", str(threads), "--workers", "0", "--set", f"steps={args.steps}", "--set", "val_every=0",
           "--set", f"checkpoint_every={args.steps}", "--set", "log_every=1000000"]
    if args.recipe:
        cmd += ["--recipe", str(Path(args.recipe).resolve())]
    t0 = time.time()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
    wall = time.time() - t0
    if res.returncode != 0:
        raise RuntimeError(f"bench: stage {stage} ({threads} threads) failed:\n{res.stderr.strip()[-2000:]}")
    done = json.loads((run / stage / "done.json").read_text())
    row = {"config": args.config, "threads": threads, "stage": stage, "peak_rss_mib": round(done["peak_rss_mib"], 1), "process_wall_s": round(wall, 2)}
    if stage == "latents":
        rows = done["train_rows"] + done["val_rows"]
        row.update(unit="rows", samples_per_s=rows / done["wall_s_this_run"], count=rows)
    else:
        rates = step_rates(run / stage / "log.jsonl")
        timed = rates[1:] or rates
        settings = json.loads((run / stage / "settings.json").read_text())["options"]
        row.update(unit="samples", samples_per_s=statistics.median(timed), count=len(timed), batch=settings["batch"])
    row["s_per_sample"] = 1.0 / row["samples_per_s"]
    return row


def bench(args) -> list[dict]:
    threads = [int(t) for t in str(args.threads).split(",") if t.strip()]
    work = Path(tempfile.mkdtemp(prefix="flowssc-train-bench-"))
    rows = []
    try:
        root = mini_root(Path(args.data), args.frames, work / "data")
        for t in threads:
            run = work / f"run-{t}"
            for stage in STAGES:
                row = run_one(stage, args, root, run, t)
                rows.append(row)
                print(f"bench {args.config} {t} thread(s) {stage}: {row['samples_per_s']:.3f} {row['unit']}/s, peak RSS {row['peak_rss_mib']:.0f} MiB", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return rows


def table(rows: list[dict], where: str) -> str:
    lines = [f"Training speed, `{rows[0]['config']}` config, on {where}, torch {torch.__version__}:", "",
             "| stage | threads | samples/s | s per sample | peak RSS (MiB) |", "| --- | ---: | ---: | ---: | ---: |"]
    for r in rows:
        what = r["stage"] + (" (rows)" if r["unit"] == "rows" else f" (batch {r['batch']})")
        lines.append(f"| {what} | {r['threads']} | {r['samples_per_s']:.2f} | {r['s_per_sample']:.2f} | {r['peak_rss_mib']:.0f} |")
    return "\n".join(lines)


def main(args) -> int:
    rows = bench(args)
    where = machine()
    print(table(rows, where))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": where, "torch": torch.__version__, "steps": args.steps, "frames": args.frames,
                                               "recipe": args.recipe, "rows": rows}, indent=1))
    return 0
