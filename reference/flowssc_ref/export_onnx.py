"""Exports each stage to ONNX and checks it against PyTorch with ONNX Runtime.

    python -m flowssc_ref.export_onnx --config tiny --weights W.safetensors --out DIR

Stages: `coarse` (image, P, Tr -> logits), `vae_encoder` (labels -> normalised latent),
`dit_step` (x canvas, coarse canvas, t, dt_base -> velocity), `vae_decoder` (latent -> logits).
Known gap: the legacy (TorchScript) exporter drops the encoder's `labels` input (the traced graph
comes out constant), so `vae_encoder` fails the check; the torch.export-based exporter needs
`onnxscript`, not in the pinned set yet.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .coarse import lift_centres
from .config import Config
from .model import FlowSSC
from .noise import canvas_noise


class CoarseGraph(nn.Module):
    """Coarse predictor with the projection written in torch (f64) so it is part of the graph."""

    def __init__(self, model: FlowSSC):
        super().__init__()
        self.m = model.coarse
        self.register_buffer("centres", torch.from_numpy(lift_centres(model.cfg)))

    def forward(self, img: torch.Tensor, p: torch.Tensor, tr: torch.Tensor) -> torch.Tensor:
        cfg = self.m.cfg
        hi, wi = cfg.coarse["image"]
        cam = self.centres @ tr[:, :3].T + tr[:, 3]
        if cfg.coarse["projection"] == "exact":
            abw = cam @ p[:, :3].T + p[:, 3]
            w, u, v = abw[:, 2], abw[:, 0] / abw[:, 2], abw[:, 1] / abw[:, 2]
        else:
            w = cam[:, 2]
            u = p[0, 0] * cam[:, 0] / w + p[0, 2]
            v = p[1, 1] * cam[:, 1] / w + p[1, 2]
        fov = (w > 0) & (u + 0.5 >= 0) & (u + 0.5 < wi) & (v + 0.5 >= 0) & (v + 0.5 < hi)
        u = torch.where(fov, u, torch.zeros_like(u))
        v = torch.where(fov, v, torch.zeros_like(v))
        feats = self.m.backbone(img.permute(2, 0, 1).unsqueeze(0))
        lat = [l(fm)[0].permute(1, 2, 0) for l, fm in zip(self.m.lateral, feats)]
        from .common import bilerp, to_ncdhw

        out = None
        for lvl, fm in enumerate(lat):
            s = 2.0 ** (lvl + 1)
            sampled = bilerp(fm, ((v + 0.5) / s - 0.5).float(), ((u + 0.5) / s - 0.5).float())
            out = sampled if out is None else out + sampled
        out = out * fov.float()[:, None]
        vol = out.reshape(*cfg.coarse["lift-grid"], -1)
        return self.m.head(self.m.unet(to_ncdhw(vol)))


class EncoderGraph(nn.Module):
    def __init__(self, model: FlowSSC):
        super().__init__()
        self.vae = model.vae

    def forward(self, labels: torch.Tensor) -> torch.Tensor:
        return self.vae.encode(labels)


class DecoderGraph(nn.Module):
    def __init__(self, model: FlowSSC):
        super().__init__()
        self.vae = model.vae

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.vae.decode_logits(z)


class DitGraph(nn.Module):
    def __init__(self, model: FlowSSC):
        super().__init__()
        self.dit = model.dit

    def forward(self, x, cond, t, dt_base):
        return self.dit(x, cond, t, dt_base)


def export(graph: nn.Module, args: tuple, names: list[str], path: Path) -> float:
    """Exports, runs with ONNX Runtime, returns the max abs difference to PyTorch."""
    import onnxruntime as ort

    with torch.no_grad():
        want = graph(*args).numpy()
    torch.onnx.export(graph, args, str(path), input_names=names, output_names=["out"], dynamo=False, opset_version=17, do_constant_folding=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    present = {i.name for i in sess.get_inputs()}
    if present != set(names):
        raise RuntimeError(f"{path}: graph inputs {sorted(present)} != {names}")
    feeds = {n: a.numpy() for n, a in zip(names, args)}
    got = sess.run(None, feeds)[0]
    return float(np.abs(got - want).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg = Config.load(a.config)
    model = FlowSSC(cfg).eval()
    model.load_weights(a.weights)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from .calib import P2, TR
    from .coarse import preprocess

    hi, wi = cfg.coarse["image"]
    f = cfg.coarse["downsample"]
    frame = (np.random.default_rng(0).random((hi * f, wi * f, 3)) * 255).astype(np.uint8)
    img, p = preprocess(frame, P2, cfg)
    pt, trt = torch.from_numpy(p), torch.from_numpy(TR.copy())
    with torch.no_grad():
        labels = model.coarse.predict(img, p, TR)
        z = model.vae.encode(labels)
    from .common import compose_canvas

    cond = compose_canvas(z, cfg.triplane_size)
    x = torch.from_numpy(canvas_noise(cfg, 0, 0))
    t, d = torch.tensor([0.25]), torch.tensor([2.0])
    jobs = [
        ("coarse", CoarseGraph(model), (img, pt, trt), ["image", "P", "Tr"]),
        ("vae_encoder", EncoderGraph(model), (labels.long(),), ["labels"]),
        ("dit_step", DitGraph(model), (x, cond, t, d), ["x", "cond", "t", "dt_base"]),
        ("vae_decoder", DecoderGraph(model), (z,), ["z"]),
    ]
    failed = []
    for name, graph, args, names in jobs:
        try:
            err = export(graph.eval(), args, names, out / f"{name}.onnx")
            print(f"{name}.onnx: max |onnxruntime - torch| = {err:.3g}")
        except Exception as exc:  # report every stage, fail at the end
            failed.append(name)
            print(f"{name}.onnx: FAILED: {exc}")
    if failed:
        raise SystemExit(f"export failed for {failed}")


if __name__ == "__main__":
    main()
