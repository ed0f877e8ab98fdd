"""Self-checks of the reference (needs torch; not part of CI): `cd reference && ../.venv/bin/python -m pytest tests`
or `../.venv/bin/python tests/test_reference.py`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from flowssc_ref import Config, FlowSSC, NoiseStream  # noqa: E402
from flowssc_ref.common import bilerp, compose_canvas, decompose_canvas, norm_to_pixel  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "model" / "tests" / "data"


def test_bilerp_is_grid_sample_border_half_pixel():
    torch.manual_seed(0)
    p = torch.randn(7, 5, 3)
    g = torch.rand(300, 2) * 2.6 - 1.3
    ref = F.grid_sample(p.permute(2, 0, 1)[None], g[None, None], mode="bilinear", padding_mode="border", align_corners=False)
    ours = bilerp(p, norm_to_pixel(g[:, 1], 7), norm_to_pixel(g[:, 0], 5))
    assert (ref[0, :, 0].T - ours).abs().max() < 1e-5


def test_canvas_round_trip():
    cfg = Config.load("tiny")
    z = torch.randn(cfg.triplane_size[0] * cfg.triplane_size[1] + 2 * cfg.triplane_size[0] * cfg.triplane_size[2], cfg.channels)
    c = compose_canvas(z, cfg.triplane_size)
    assert c.shape == (10, 10, 8) and (c[8:, 8:] == 0).all()
    assert torch.equal(decompose_canvas(c, cfg.triplane_size), z)


def test_noise_matches_committed_values():
    fx = json.loads((DATA / "noise_values.json").read_text())
    for case in fx["cases"]:
        got = NoiseStream(int(case["seed"]), int(case["frame"])).normal(len(case["normal_bits"]))
        assert [int(v) for v in got.view(np.uint32)] == case["normal_bits"]


def test_state_dict_matches_committed_names():
    names = (DATA / "tiny_names.txt").read_text().splitlines()
    sd = FlowSSC(Config.load("tiny")).state_dict()
    assert [f"{k} {list(v.shape)}" for k, v in sd.items()] == names


if __name__ == "__main__":
    for name, fn in list(globals().items()):
        if name.startswith("test_"):
            fn()
            print(f"{name}: ok")
