"""Exports each stage to ONNX and checks it against PyTorch with ONNX Runtime.

    python -m flowssc_ref.export_onnx --config tiny --weights W.safetensors --out DIR

Stages: `coarse` (image, P, Tr -> logits), `vae_encoder` (labels u8 [Gx, Gy, Gz] -> normalised
latent [Nq, C]), `dit_step` (x canvas, coarse canvas, t, dt_base -> velocity), `vae_decoder`
(latent -> logits). Every graph is checked on the export inputs AND on a second, different input
set (so a graph that came out constant fails).

The encoder's token count depends on the labels (`nonzero`), which the legacy TorchScript
exporter cannot express: it traced a constant graph without the `labels` input. The encoder is
therefore exported with the torch.export-based exporter (`dynamo=True`, needs `onnxscript`,
pinned in requirements.txt), which keeps the data-dependent token axis; the other stages use the
legacy exporter (same graphs, faster export). Local-window attention is exported as the dense
[Nq, Nt] mask of the reference: exact, but only practical at tiny sizes.

`--time-runs N` also times each stage with ONNX Runtime (median of N runs after one warm-up,
`--threads` intra-op threads) for comparison with `flowssc infer`.
"""

from __future__ import annotations

import argparse
import time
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


def export(
    graph: nn.Module,
    inputs: list[tuple],
    names: list[str],
    path: Path,
    dynamo: bool,
    threads: int,
    time_runs: int,
) -> tuple[float, float | None]:
    """Exports with the first input set, runs every input set with ONNX Runtime; returns the
    max abs difference to PyTorch over all sets and the median ORT time in ms (or None)."""
    import onnxruntime as ort

    if dynamo:
        program = torch.onnx.export(graph, inputs[0], input_names=names, output_names=["out"], dynamo=True)
        program.save(str(path))
    else:
        torch.onnx.export(graph, inputs[0], str(path), input_names=names, output_names=["out"], dynamo=False, opset_version=17, do_constant_folding=False)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    present = {i.name for i in sess.get_inputs()}
    if present != set(names):
        raise RuntimeError(f"{path}: graph inputs {sorted(present)} != {names}")
    err = 0.0
    for args in inputs:
        with torch.no_grad():
            want = graph(*args).numpy()
        feeds = {n: a.numpy() for n, a in zip(names, args)}
        got = sess.run(None, feeds)[0]
        if got.shape != want.shape:
            raise RuntimeError(f"{path}: output shape {got.shape} != {want.shape}")
        err = max(err, float(np.abs(got - want).max()))
    if time_runs <= 0:
        return err, None
    feeds = {n: a.numpy() for n, a in zip(names, inputs[0])}
    sess.run(None, feeds)
    times = []
    for _ in range(time_runs):
        start = time.perf_counter()
        sess.run(None, feeds)
        times.append((time.perf_counter() - start) * 1e3)
    return err, float(np.median(times))


STAGES = ["coarse", "vae_encoder", "dit_step", "vae_decoder"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--stages", default=",".join(STAGES), help="comma-separated subset of " + ",".join(STAGES))
    ap.add_argument("--threads", type=int, default=0, help="ONNX Runtime intra-op threads (0 = its default)")
    ap.add_argument("--time-runs", type=int, default=0, help="also time each stage: median of N runs")
    a = ap.parse_args()
    stages = a.stages.split(",")
    unknown = sorted(set(stages) - set(STAGES))
    if unknown:
        raise SystemExit(f"--stages: unknown {unknown}, expected a subset of {STAGES}")
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    cfg = Config.load(a.config)
    model = FlowSSC(cfg).eval()
    model.load_weights(a.weights)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from .calib import P2, TR
    from .coarse import preprocess
    from .common import compose_canvas

    hi, wi = cfg.coarse["image"]
    f = cfg.coarse["downsample"]
    rng = np.random.default_rng(0)
    frames = [(rng.random((hi * f, wi * f, 3)) * 255).astype(np.uint8) for _ in range(2)]
    pre = [preprocess(frame, P2, cfg) for frame in frames]
    trt = torch.from_numpy(TR.copy())
    with torch.no_grad():
        labels = model.coarse.predict(pre[0][0], pre[0][1], TR)
        if "vae_encoder" in stages:
            z = model.vae.encode(labels)
        else:
            # The reference encoder's dense local-window mask needs ~20 GB at edge sizes: without
            # the encoder stage, the DiT and decoder get a seeded random latent instead.
            gen = torch.Generator().manual_seed(0)
            h, w, d = cfg.triplane_size
            z = torch.randn(h * w + h * d + w * d, cfg.channels, generator=gen)
    # A second label grid: every 7th voxel of a shifted copy relabelled (other tokens, other count).
    labels2 = labels.roll(shifts=1, dims=0).clone()
    flat = labels2.reshape(-1)
    flat[::7] = torch.from_numpy((np.arange(flat[::7].numel()) % cfg.classes).astype(np.uint8))
    cond = compose_canvas(z, cfg.triplane_size)
    noise = [torch.from_numpy(canvas_noise(cfg, 0, frame)) for frame in range(2)]
    jobs = {
        "coarse": (CoarseGraph(model), [(img, torch.from_numpy(p), trt) for img, p in pre], ["image", "P", "Tr"], False),
        "vae_encoder": (EncoderGraph(model), [(labels,), (labels2,)], ["labels"], True),
        "dit_step": (
            DitGraph(model),
            [(noise[0], cond, torch.tensor([0.25]), torch.tensor([2.0])), (noise[1], cond * 0.5, torch.tensor([0.0]), torch.tensor([0.0]))],
            ["x", "cond", "t", "dt_base"],
            False,
        ),
        "vae_decoder": (DecoderGraph(model), [(z,), (z * 0.5 + 0.1,)], ["z"], False),
    }
    failed = []
    for name in stages:
        graph, inputs, names, dynamo = jobs[name]
        try:
            err, ms = export(graph.eval(), inputs, names, out / f"{name}.onnx", dynamo, a.threads, a.time_runs)
            timing = "" if ms is None else f", onnxruntime {ms:.1f} ms (median of {a.time_runs})"
            print(f"{name}.onnx: max |onnxruntime - torch| = {err:.3g} over {len(inputs)} input sets{timing}")
        except Exception as exc:  # report every stage, fail at the end
            failed.append(name)
            print(f"{name}.onnx: FAILED: {exc}")
    if failed:
        raise SystemExit(f"export failed for {failed}")


if __name__ == "__main__":
    main()
