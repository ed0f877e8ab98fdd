"""Times every stage side by side in one run: PyTorch CPU eager, ONNX Runtime CPU and flowssc.

    cd reference && ../.venv/bin/python -m flowssc_ref.bench_peers --config edge \
        --threads 1,2 --runs 5 --json /tmp/peers.json

Same weights file, same inputs, for each thread count T: PyTorch eager (`torch.set_num_threads(T)`,
`inference_mode`, f32, and bf16 autocast), ONNX Runtime (CPU provider, T intra-op threads, f32
graphs from the exporter's graph classes) and `flowssc infer --threads T --dtype f32|bf16
--timings-json` (release build). Each value is the median of `--runs` rounds after `--warmup`
calls; within a round the peers run one after another per stage in a rotating order, and the
flowssc processes of the round run right after, so a load change hits every peer alike. flowssc's
value per round is the mean of its warm frames (frames 2-3 of data/demo; frame 1 sizes the
scratch buffers). Wall and on-CPU (all threads of the process) milliseconds are both recorded.

Rows (what each compares; see reference/README.md):
- coarse: data/demo's first frame (its image and calib) to labels; the peers get the
  preprocessed image (preprocessing is numpy, untimed), flowssc's time includes it.
- vae_encoder global / local: the same label grid for all: flowssc's coarse prediction of that
  frame thinned to every k-th non-empty voxel (`--tokens`, default 8192), since the reference's
  attention (and the exported graph) materialises [heads, Nq, Nt] logits and, for the local
  window, the dense [Nq, Nt] mask (~28 GB at the ~343k tokens of the full prediction).
- vae_encoder local, full prediction: flowssc only (the frame's full coarse prediction).
- dit_step: one DiT evaluation (t = 0, d = 1); flowssc's one-step sampler (with its noise).
- vae_decoder: normalised latent to labels (argmax in every graph, so the work is equal).
- torch f32 sdpa (encoder rows only): the reference's encoder with its attention through
  `F.scaled_dot_product_attention` (what a tuned PyTorch port would use), same outputs.
Outputs are checked on the same run: label agreement with the PyTorch f32 result, and max abs
error of the latents and the DiT velocity (ONNX Runtime, bf16 autocast).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from . import bench_inputs as bi
from .config import REPO, Config
from .peer_graphs import TorchStages, export_graphs, ort_sessions

STAGES = ["coarse", "vae_encoder_global", "vae_encoder_local", "vae_encoder_local_full", "dit_step", "vae_decoder"]
PEERS = ["flowssc f32", "flowssc bf16", "torch f32", "torch bf16", "onnxruntime f32", "torch f32 sdpa"]
# flowssc run kind -> (its stage key in the timings JSON -> our row).
FLOWSSC_ROWS = {
    "image": {"coarse": "coarse", "vae_encoder": "vae_encoder_local_full", "dit_step": "dit_step", "vae_decoder": "vae_decoder"},
    "thin-global": {"vae_encoder": "vae_encoder_global"},
    "thin-local": {"vae_encoder": "vae_encoder_local"},
}


def timed(fn) -> tuple[float, float]:
    """(wall ms, on-CPU ms of the whole process) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return (time.perf_counter() - w0) * 1e3, (time.process_time() - c0) * 1e3


class FlowsscRuns:
    """The flowssc processes of the benchmark: image input (local encoder, the config's own
    kind), and the thinned grid through `--coarse-from` with a global and a local encoder."""

    def __init__(self, binary: Path, cfgs: dict[str, Path], weights: Path, data: Path, thin_dir: Path, work: Path, seed: int):
        self.binary, self.cfgs, self.weights, self.data, self.thin_dir, self.work, self.seed = binary, cfgs, weights, data, thin_dir, work, seed
        self.commands: list[str] = []

    def args(self, kind: str, dtype: str, threads: int, out: Path) -> list[str]:
        cfg = self.cfgs["local" if kind != "thin-global" else "global"]
        args = ["--model", str(cfg), "--weights", str(self.weights), "--data", str(self.data), "--out", str(out), "--threads", str(threads), "--dtype", dtype, "--steps", "1", "--seed", str(self.seed)]
        return args + (["--write-coarse"] if kind == "image" else ["--coarse-from", str(self.thin_dir), "--npy"])

    def run(self, kind: str, dtype: str, threads: int, out: Path | None = None) -> dict:
        out = out or self.work / "out-timed"
        args = self.args(kind, dtype, threads, out)
        line = " ".join(["flowssc", "infer", *args, "--timings-json", "FILE"])
        if line not in self.commands:
            self.commands.append(line)
        return bi.run_flowssc(self.binary, args, self.work / "timings.json")


def record(rows: dict, stage: str, peer: str, wall: float, cpu: float) -> None:
    cell = rows.setdefault(stage, {}).setdefault(peer, {"wall_ms": [], "cpu_ms": []})
    cell["wall_ms"].append(wall)
    cell["cpu_ms"].append(cpu)


def measure(threads: int, a, torch_stages: TorchStages, graphs: dict, flowssc: FlowsscRuns) -> tuple[dict, dict]:
    """One thread count: every stage of every peer, `a.runs` rounds. Returns (rows, errors)."""
    torch.set_num_threads(threads)
    calls = {stage: {} for stage in STAGES}
    for peer, fns in (("torch f32", torch_stages.calls(False)), ("torch bf16", torch_stages.calls(True)), ("onnxruntime f32", ort_sessions(graphs, threads)), ("torch f32 sdpa", torch_stages.sdpa_calls())):
        for stage, fn in fns.items():
            calls[stage][peer] = fn
    errors = {}
    for stage in STAGES:
        for peer, fn in list(calls[stage].items()):
            try:
                for _ in range(max(a.warmup, 1)):
                    fn()
            except Exception as exc:  # a peer that cannot run a stage is reported, not fatal
                errors[f"{stage} / {peer}"] = f"{type(exc).__name__}: {exc}"[:300]
                del calls[stage][peer]
    rows: dict = {}
    for r in range(a.runs):
        for stage in STAGES:
            peers = list(calls[stage])
            for peer in peers[r % max(len(peers), 1) :] + peers[: r % max(len(peers), 1)]:
                record(rows, stage, peer, *timed(calls[stage][peer]))
        for dtype in a.dtypes:
            for kind, keys in FLOWSSC_ROWS.items():
                rep = flowssc.run(kind, dtype, threads)
                mean = rep["warm_mean"] or rep["mean"]
                for key, stage in keys.items():
                    record(rows, stage, f"flowssc {dtype}", mean["wall_ms"][key], mean["cpu_ms"][key])
    for cells in rows.values():
        for cell in cells.values():
            cell["wall_ms_median"] = float(np.median(cell["wall_ms"]))
            cell["cpu_ms_median"] = float(np.median(cell["cpu_ms"]))
    return rows, errors


def table(rows: dict, key: str) -> str:
    """One line per stage: each peer's median and its ratio to flowssc of the same dtype."""
    head = f"{'stage':24}" + "".join(f"{p:>24}" for p in PEERS)
    lines = [head]
    for stage in STAGES:
        cells = rows.get(stage, {})
        line = f"{stage:24}"
        for peer in PEERS:
            if peer not in cells:
                line += f"{'-':>24}"
                continue
            ms = cells[peer][f"{key}_median"]
            ours = cells.get("flowssc bf16" if "bf16" in peer else "flowssc f32")
            ratio = f" ({ms / ours[f'{key}_median']:.2f}x)" if ours and not peer.startswith("flowssc") and ours[f"{key}_median"] > 0 else ""
            line += f"{f'{ms:.1f}{ratio}':>24}"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="edge", help="model config preset or TOML file")
    ap.add_argument("--weights", help="safetensors weights (default: flowssc init-weights --seed 0, f32)")
    ap.add_argument("--flowssc", help="flowssc binary (default: cargo build --release)")
    ap.add_argument("--data", default=str(REPO / "data" / "demo"), help="KITTI-layout root; its first frame is the input")
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    ap.add_argument("--dtypes", default="f32,bf16", help="flowssc runtime dtypes")
    ap.add_argument("--runs", type=int, default=5, help="timed rounds (median)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed calls per peer and stage first")
    ap.add_argument("--tokens", type=int, default=8192, help="encoder rows: thin the coarse grid to about this many tokens")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", help="work folder (default: a temporary one)")
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    a.dtypes = a.dtypes.split(",")
    threads = [int(t) for t in a.threads.split(",")]
    # Paths resolved here: the flowssc processes run from the repository root, not this cwd.
    work = Path(a.work).resolve() if a.work else Path(tempfile.mkdtemp(prefix="flowssc-peers-"))
    work.mkdir(parents=True, exist_ok=True)
    binary = Path(a.flowssc).resolve() if a.flowssc else bi.find_flowssc()
    cfg_name = a.config
    cfg_paths = {mode: bi.config_variant(cfg_name, mode, work) for mode in ("global", "local")}
    cfgs = {mode: Config.load(str(p)) for mode, p in cfg_paths.items()}
    weights = Path(a.weights).resolve() if a.weights else work / "weights.safetensors"
    if not a.weights:
        import subprocess

        subprocess.run([str(binary), "init-weights", "--config", str(cfg_paths["local"]), "--seed", "0", "--out", str(weights)], check=True)
    data = Path(a.data).resolve()
    seq = sorted(p.name for p in (data / "sequences").iterdir() if (p / "image_2").is_dir())[0]
    frames = sorted(p.stem for p in (data / "sequences" / seq / "image_2").glob("*.png"))
    image = bi.read_png(data / "sequences" / seq / "image_2" / f"{frames[0]}.png")
    p2, tr = bi.read_calib(data / "sequences" / seq / "calib.txt")

    # The encoder input: flowssc's own coarse prediction of the first frame, thinned.
    thin_dir = work / "thin"
    flowssc = FlowsscRuns(binary, cfg_paths, weights, data, thin_dir, work, a.seed)
    ours = {}
    for dtype in a.dtypes:
        rep = flowssc.run("image", dtype, threads[-1], work / f"out-image-{dtype}")
        coarse = bi.to_model_grid(bi.read_label_classes(work / f"out-image-{dtype}" / "sequences" / seq / "coarse" / f"{frames[0]}.label"), cfgs["local"])
        ours[dtype] = {"coarse": coarse, "tokens_full": [f["tokens"] for f in rep["frames"]]}
    base = ours.get("f32", next(iter(ours.values())))["coarse"]
    thin_model, k = bi.thin(base, a.tokens)
    for frame in frames:
        bi.write_npy_u8(thin_dir / "sequences" / seq / "predictions" / f"{frame}.npy", bi.to_dataset_grid(thin_model, cfgs["local"]))
    for dtype in a.dtypes:
        for kind in ("thin-global", "thin-local"):
            out = work / f"out-{kind}-{dtype}"
            rep = flowssc.run(kind, dtype, threads[-1], out)
            if rep["frames"][0]["tokens"] != bi.token_count(thin_model):
                raise RuntimeError(f"flowssc {kind} saw {rep['frames'][0]['tokens']} tokens, the thinned grid has {bi.token_count(thin_model)}")
            ours[dtype][kind] = bi.to_model_grid(np.load(out / "sequences" / seq / "predictions" / f"{frames[0]}.npy"), cfgs["local"])

    torch_stages = TorchStages(cfgs, str(weights), image, p2, tr, thin_model, a.seed)
    graphs = export_graphs(torch_stages, work / "onnx")
    checks = torch_stages.checks(graphs, ours, threads[-1])
    voxels = int(np.prod(cfgs["local"].grid))
    inputs = {
        "frame": f"{data}/sequences/{seq}/image_2/{frames[0]}.png",
        "coarse_tokens_full": ours[a.dtypes[0]]["tokens_full"],
        "coarse_fill_full": bi.token_count(base) / voxels,
        "thin_every_kth": k,
        "thin_tokens": bi.token_count(thin_model),
        "thin_fill": bi.token_count(thin_model) / voxels,
    }
    print(json.dumps({"inputs": inputs, "checks": checks}, indent=1))
    result = {"config": cfg_name, "weights": str(weights), "runs": a.runs, "warmup": a.warmup, "seed": a.seed, "inputs": inputs, "checks": checks, "stages": STAGES, "peers": PEERS, "threads": {}, "errors": {}}
    result["loadavg_1min"] = {}
    for t in threads:
        before = os.getloadavg()[0]
        rows, errors = measure(t, a, torch_stages, graphs, flowssc)
        load = result["loadavg_1min"][str(t)] = [before, os.getloadavg()[0]]
        result["threads"][str(t)], result["errors"][str(t)] = rows, errors
        print(f"\n{cfg_name}, {t} thread(s), median of {a.runs}, load average {load[0]:.1f} -> {load[1]:.1f}: wall ms (ratio to flowssc of the same dtype)\n{table(rows, 'wall_ms')}")
        print(f"on-CPU ms, all threads (ratio)\n{table(rows, 'cpu_ms')}")
        for what, err in errors.items():
            print(f"  not run: {what}: {err}")
    result["flowssc_commands"] = flowssc.commands
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
