"""The peers of `bench_peers`: PyTorch eager stage calls, their ONNX graphs and ONNX Runtime
sessions, and the output checks that prove every peer did the same work as flowssc."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .coarse import preprocess
from .common import compose_canvas, decompose_canvas, zero_corner
from .config import Config
from .export_onnx import CoarseGraph, DecoderGraph, DitGraph, EncoderGraph
from .model import FlowSSC
from .noise import canvas_noise
from .vae import CrossAttention


def _sdpa_attention(self: CrossAttention, xq: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """CrossAttention.forward through `F.scaled_dot_product_attention` (PyTorch's fused CPU
    kernel, no [heads, Nq, Nt] logits in memory); rows without any key give 0 as in the reference."""
    nq, dim = xq.shape
    dh = dim // self.heads
    q = self.to_q(xq).reshape(nq, self.heads, dh).transpose(0, 1)
    k = self.to_k(ctx).reshape(-1, self.heads, dh).transpose(0, 1)
    v = self.to_v(ctx).reshape(-1, self.heads, dh).transpose(0, 1)
    attn = F.scaled_dot_product_attention(q[None], k[None], v[None], attn_mask=None if mask is None else mask[None, None])
    attn = torch.nan_to_num(attn[0], nan=0.0)
    if mask is not None:
        attn = attn * mask.any(dim=1)[None, :, None]
    return self.to_out(attn.transpose(0, 1).reshape(nq, dim))


@contextmanager
def sdpa_attention():
    """The VAE encoder's attention through SDPA while inside (the DiT has its own class)."""
    original = CrossAttention.forward
    CrossAttention.forward = _sdpa_attention
    try:
        yield
    finally:
        CrossAttention.forward = original


class Labels(nn.Module):
    """A logits graph [1, K, X, Y, Z] followed by the argmax to u8 labels (what flowssc emits)."""

    def __init__(self, graph: nn.Module):
        super().__init__()
        self.graph = graph

    def forward(self, *args):
        return self.graph(*args).argmax(dim=1)[0].to(torch.uint8)


class TorchStages:
    """The reference models (one per encoder attention mode, same weights) and the benchmark's
    inputs: the frame (preprocessed), the thinned label grid, a latent, noise and conditioning."""

    def __init__(self, cfgs: dict[str, Config], weights: str, image: np.ndarray, p2: np.ndarray, tr: np.ndarray, thin_labels: np.ndarray, seed: int):
        self.models = {}
        for mode, cfg in cfgs.items():
            model = FlowSSC(cfg).eval()
            model.load_weights(weights)
            self.models[mode] = model
        self.cfg = cfgs["local"]
        self.img, self.p = preprocess(image, p2, self.cfg)
        self.tr = np.asarray(tr, np.float64)
        self.labels = torch.from_numpy(np.ascontiguousarray(thin_labels))
        with torch.no_grad():
            self.z = self.models["local"].vae.encode(self.labels)
            self.cond = compose_canvas(self.z, self.cfg.triplane_size)
        self.noise = torch.from_numpy(canvas_noise(self.cfg, seed, 0))
        self.t0 = torch.tensor([0.0])
        self.dt0 = torch.tensor([0.0])  # log2 of 1 step

    def calls(self, bf16: bool) -> dict:
        """Stage -> a no-argument call (inference mode; bf16 autocast when asked)."""
        m, g = self.models["local"], self.models["global"]

        def wrap(fn):
            def run():
                with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    return fn()

            return run

        return {
            "coarse": wrap(lambda: m.coarse.predict(self.img, self.p, self.tr)),
            "vae_encoder_global": wrap(lambda: g.vae.encode(self.labels)),
            "vae_encoder_local": wrap(lambda: m.vae.encode(self.labels)),
            "dit_step": wrap(lambda: m.dit(self.noise, self.cond, self.t0, self.dt0)),
            "vae_decoder": wrap(lambda: m.vae.decode(self.z)),
        }

    def sdpa_calls(self) -> dict:
        """The two encoder rows with the attention through SDPA (f32, inference mode)."""

        def run(model):
            with torch.inference_mode(), sdpa_attention():
                return model.vae.encode(self.labels)

        return {"vae_encoder_global": lambda: run(self.models["global"]), "vae_encoder_local": lambda: run(self.models["local"])}

    def chain(self, mode: str, bf16: bool) -> dict:
        """Thinned grid -> latent -> one sampler step -> labels, in PyTorch."""
        m = self.models["local"]
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            z = self.models[mode].vae.encode(self.labels).float()
            cond = compose_canvas(z, self.cfg.triplane_size)
            v = m.dit(self.noise, cond, self.t0, self.dt0).float()
            x1 = zero_corner(self.noise + v, self.cfg.triplane_size)
            labels = m.vae.decode(decompose_canvas(x1, self.cfg.triplane_size))
        return {"z": z.numpy(), "v": v.numpy(), "labels": labels.numpy()}

    def checks(self, graphs: dict, ours: dict, threads: int) -> dict:
        """Label agreement with PyTorch f32 of every peer, and max abs errors of the latent and
        the velocity, on the benchmark's own inputs."""
        torch.set_num_threads(threads)
        sessions = ort_sessions(graphs, threads)
        runs = {stage: fn for stage, fn in sessions.items()}
        out = {}
        with torch.inference_mode():
            want = self.models["local"].coarse.predict(self.img, self.p, self.tr).numpy()
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            bf = self.models["local"].coarse.predict(self.img, self.p, self.tr).numpy()
        c = {"torch f32 tokens": int(((want != 0) & (want != 255)).sum()), "torch bf16 vs torch f32": agree(bf, want)}
        for dtype, got in ours.items():
            c[f"flowssc {dtype} vs torch f32"] = agree(got["coarse"], want)
        c["onnxruntime vs torch f32"] = _try(lambda: agree(runs["coarse"]()[0], want))
        out["coarse labels"] = c
        for mode in ("global", "local"):
            ref, bf = self.chain(mode, False), self.chain(mode, True)
            scale = float(np.abs(ref["z"]).max())
            c = {"latent max abs (scale)": scale, "velocity max abs (scale)": float(np.abs(ref["v"]).max()), "torch bf16 labels vs torch f32": agree(bf["labels"], ref["labels"])}
            c["torch bf16 latent max abs error"] = float(np.abs(bf["z"] - ref["z"]).max())
            c["torch sdpa latent max abs error"] = _try(lambda: float(np.abs(self.sdpa_calls()[f"vae_encoder_{mode}"]().numpy() - ref["z"]).max()))
            for dtype, got in ours.items():
                c[f"flowssc {dtype} labels vs torch f32"] = agree(got[f"thin-{mode}"], ref["labels"])
            c.update(_try(lambda: self.ort_chain(runs, mode, ref), key="onnxruntime"))
            out[f"thin grid, {mode} encoder -> 1 step -> labels"] = c
        return out

    def ort_chain(self, runs: dict, mode: str, ref: dict) -> dict:
        """The same chain in ONNX Runtime, compared with PyTorch f32."""
        z = runs[f"vae_encoder_{mode}"]()[0]
        cond = compose_canvas(torch.from_numpy(z), self.cfg.triplane_size)
        v = runs["dit_step"](x=self.noise.numpy(), cond=cond.numpy())[0]
        x1 = zero_corner(self.noise + torch.from_numpy(v), self.cfg.triplane_size)
        labels = runs["vae_decoder"](z=decompose_canvas(x1, self.cfg.triplane_size).numpy())[0]
        return {
            "onnxruntime latent max abs error": float(np.abs(z - ref["z"]).max()),
            "onnxruntime velocity max abs error": float(np.abs(v - ref["v"]).max()),
            "onnxruntime labels vs torch f32": agree(labels, ref["labels"]),
        }


def agree(a, b) -> float:
    """Fraction of voxels with the same label."""
    return float((np.asarray(a) == np.asarray(b)).mean())


def _try(fn, key: str | None = None):
    try:
        return fn()
    except Exception as exc:  # a failed peer is reported in the checks, not fatal
        msg = f"failed: {type(exc).__name__}: {exc}"[:300]
        return {key: msg} if key else msg


def export_graphs(ts: TorchStages, out: Path) -> dict:
    """Exports every stage's f32 graph; stage -> {"path", "inputs": {name: array}} or {"error"}."""
    out.mkdir(parents=True, exist_ok=True)
    m, g = ts.models["local"], ts.models["global"]
    jobs = {
        "coarse": (Labels(CoarseGraph(m)), (ts.img, torch.from_numpy(ts.p), torch.from_numpy(ts.tr)), ["image", "P", "Tr"], False),
        "vae_encoder_global": (EncoderGraph(g), (ts.labels,), ["labels"], True),
        "vae_encoder_local": (EncoderGraph(m), (ts.labels,), ["labels"], True),
        "dit_step": (DitGraph(m), (ts.noise, ts.cond, ts.t0, ts.dt0), ["x", "cond", "t", "dt_base"], False),
        "vae_decoder": (Labels(DecoderGraph(m)), (ts.z,), ["z"], False),
    }
    graphs = {}
    for stage, (graph, args, names, dynamo) in jobs.items():
        path = out / f"{stage}.onnx"
        try:
            with torch.no_grad():
                if dynamo:
                    torch.onnx.export(graph.eval(), args, input_names=names, output_names=["out"], dynamo=True).save(str(path))
                else:
                    torch.onnx.export(graph.eval(), args, str(path), input_names=names, output_names=["out"], dynamo=False, opset_version=17, do_constant_folding=False)
            graphs[stage] = {"path": path, "inputs": {n: a.numpy() for n, a in zip(names, args)}}
        except Exception as exc:
            graphs[stage] = {"error": f"export failed: {type(exc).__name__}: {exc}"[:300]}
    return graphs


def ort_sessions(graphs: dict, threads: int) -> dict:
    """Stage -> call(**override_inputs) on an ONNX Runtime CPU session with `threads` intra-op
    threads (a call raises for a stage whose export failed)."""
    import onnxruntime as ort

    calls = {}
    for stage, g in graphs.items():
        if "error" in g:

            def failed(msg=g["error"], **_):
                raise RuntimeError(msg)

            calls[stage] = failed
            continue
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(g["path"]), opts, providers=["CPUExecutionProvider"])
        present = {i.name for i in sess.get_inputs()}
        if present != set(g["inputs"]):
            raise RuntimeError(f"{g['path']}: graph inputs {sorted(present)} != {sorted(g['inputs'])}")

        def call(sess=sess, feeds=g["inputs"], **override):
            return sess.run(None, {**feeds, **override})

        calls[stage] = call
    return calls
