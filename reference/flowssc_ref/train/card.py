"""`card RUN_DIR --weights W --evidence E.json --out MODEL_CARD.md`: the model card of exported weights.

Everything on it is read from the run (settings, logs, done markers), the weights file's
metadata and the evidence table; the free text (data generation, limits) is passed in with
`--notes FILE` (Markdown appended under "Data and limits").
"""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path

from safetensors import safe_open

from .evidence import table


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_flags() -> str:
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")).split()
    except (OSError, StopIteration):
        return ""
    keep = [f for f in ("avx2", "fma", "avx512f", "avx512_bf16") if f in flags]
    return ", ".join(keep)


def stage_rows(run: Path) -> list[str]:
    rows = ["| stage | steps | batch | samples seen | optimiser-step time | samples/s | peak RSS | final validation |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for stage in ("coarse", "vae", "latents", "dit"):
        s = run / stage / "settings.json"
        if not s.exists():
            continue
        settings = json.loads(s.read_text())
        opts = settings["options"]
        done = json.loads((run / stage / "done.json").read_text()) if (run / stage / "done.json").exists() else {}
        log = run / stage / "log.jsonl"
        recs = [json.loads(r) for r in log.read_text().splitlines()] if log.exists() else []
        # A run resumed from an older checkpoint (a crash between two) logs some steps twice:
        # count each step once, as its last run did it.
        train = list({r["step"]: r for r in recs if r["kind"] == "train"}.values())
        val = [r for r in recs if r["kind"] == "val"]
        secs = sum(r["seconds"] for r in train)
        gb = int(opts.get("batch", 1)) * int(opts.get("accum", 1))
        v = val[-1] if val else None
        vtxt = f"IoU {v['iou']:.1f}, mIoU {v['miou']:.1f} ({int(v['frames'])} val frames)" if v else ""
        if stage == "dit" and v:
            vtxt += f"; condition decoded: IoU {v['cond_decoded_iou']:.1f}, mIoU {v['cond_decoded_miou']:.1f}"
        if stage == "latents":
            rows.append(f"| latents | | | {done.get('train_rows', '')} train rows | {done.get('wall_s_this_run', 0) / 60:.1f} min (wall) | | {done.get('peak_rss_mib', 0):.0f} MiB | |")
            continue
        rows.append(f"| {stage} | {len(train)} | {gb} | {len(train) * gb} | {secs / 60:.1f} min | {len(train) * gb / max(secs, 1e-9):.2f} | {done.get('peak_rss_mib', 0):.0f} MiB | {vtxt} |")
    return rows


def write_card(run: Path, weights: Path, evidence_json: Path, out: Path, notes: Path | None, command: str) -> str:
    with safe_open(str(weights), "pt") as f:
        meta = f.metadata()
    ev = json.loads(evidence_json.read_text())
    sha = hashlib.sha256(weights.read_bytes()).hexdigest()
    first = json.loads((run / "coarse" / "settings.json").read_text()) if (run / "coarse" / "settings.json").exists() else {}
    lines = [
        f"# flowssc `{meta.get('config')}` weights",
        "",
        f"- File: `{weights.name}` ({weights.stat().st_size / 1e6:.1f} MB, {meta.get('dtype')}, SHA-256 `{sha}`)",
        f"- Config: `config/models/{meta.get('config')}.toml` (the exact TOML is in the file's metadata, key `config_toml`)",
        f"- Trained from commit `{first.get('commit', 'unknown')}` with torch {first.get('torch', '?')} on {cpu_name()} ({cpu_flags()}), {first.get('options', {}).get('threads') or 'all'} thread(s) per stage",
        f"- Training data: `{first.get('data', '?')}`, {len(first.get('train_frames', []))} training frames, {len(first.get('val_frames', []))} validation frames",
        "",
        "## Recipe",
        "",
        "```sh",
        command.strip(),
        "```",
        "",
        *stage_rows(run),
        "",
        f"## Evidence (held-out root `{ev['data']}`, {ev['frames']} frames, scored by `flowssc eval`)",
        "",
        table(ev),
    ]
    if notes and notes.exists():
        lines += ["## Data and limits", "", notes.read_text().strip(), ""]
    text = "\n".join(lines)
    out.write_text(text)
    return text
