"""The trained weights shipped in weights/edge/: what the main command shows is what the model card says.

- `flowssc infer` (the main job's defaults: edge, shipped weights) on the bundled demo frames
  scores at least the IoU / mIoU recorded in `weights/edge/demo-metrics.json` (minus 0.5 points)
  under `flowssc eval`;
- `flowssc run` writes the same bytes;
- the file's model id (`flowssc model-info`) and metadata are the recorded ones.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from safetensors import safe_open

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_train import flowssc_bin  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "weights" / "edge" / "flowssc-edge.safetensors"
RECORD = json.loads((REPO / "weights" / "edge" / "demo-metrics.json").read_text())


def flowssc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(flowssc_bin()), *args], cwd=REPO, capture_output=True, text=True, check=True)


def test_main_job_defaults_use_the_shipped_weights_and_score_as_recorded(tmp_path):
    out = tmp_path / "infer"
    res = flowssc("infer", "--out", str(out), "--threads", "2")
    assert "weights/edge/flowssc-edge.safetensors" in res.stdout + res.stderr
    ev = json.loads(flowssc("eval", "--pred", str(out), "--gt", "data/demo", "--json").stdout)
    assert 100 * ev["iou"] >= RECORD["iou"] - 0.5, (ev["iou"], RECORD)
    assert 100 * ev["miou"] >= RECORD["miou"] - 0.5, (ev["miou"], RECORD)
    # The multi-process pipeline writes the same bytes.
    run_out = tmp_path / "run"
    flowssc("run", "--out", str(run_out), "--prefix", f"shipped{os.getpid()}_")
    frames = sorted((out / "sequences" / "08" / "predictions").glob("*.label"))
    assert len(frames) == 3
    for f in frames:
        assert (run_out / "sequences" / "08" / "predictions" / f.name).read_bytes() == f.read_bytes(), f.name


def test_model_id_and_metadata_are_stable():
    info = json.loads(flowssc("model-info", "--config", "edge", "--weights", str(WEIGHTS), "--json").stdout)
    assert info["model_id"] == RECORD["model_id"]
    with safe_open(str(WEIGHTS), "pt") as f:
        meta = f.metadata()
    assert meta["format"] == "flowssc" and meta["config"] == "edge" and meta["untrained"] == ""
    for stage in ("coarse", "vae", "dit"):
        assert json.loads(meta[f"train.{stage}"])["steps"] == RECORD["steps"][stage]
