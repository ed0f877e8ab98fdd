"""Flow-matching loss of three DiT starts on a run's cached validation latents (the model card's
session-18 warm-start figures): the candidate's own DiT, the candidate with the shipped edge
blocks (`warm_start`), and fresh patch layers with the shipped blocks; the same noise and t for
each. usage (from reference/): ../.venv/bin/python tools/compare_dit_starts.py RUN/latents"""
import sys
from pathlib import Path
import numpy as np, torch
REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "reference"))
from flowssc_ref import Config
from flowssc_ref.dit import TriplaneDiT
from flowssc_ref.train import nets
from flowssc_ref.train.dataset import LatentPairs
from flowssc_ref.train.stages import init_from, warm_start

torch.set_num_threads(1)
cfg = Config.load(str(REPO / "config/models/candidates/edge-t128.toml"))
cand = str(REPO / "reference/candidates/edge-t128/flowssc-edge-t128.safetensors")
shipped = str(REPO / "weights/edge/flowssc-edge.safetensors")
pairs = LatentPairs(Path(sys.argv[1]), "val")
mask = nets.canvas_mask(cfg)
m = int(cfg.sampler["max-log2-steps"])

def starts():
    a = TriplaneDiT(cfg); init_from(a, cand, "dit"); yield "candidate", a
    b = TriplaneDiT(cfg); init_from(b, cand, "dit"); warm_start(b, shipped, "dit"); yield "candidate patch layers + shipped blocks", b
    torch.manual_seed(2); c = TriplaneDiT(cfg); warm_start(c, shipped, "dit"); yield "fresh patch layers + shipped blocks", c

for name, dit in starts():
    dit.eval(); g = torch.Generator().manual_seed(0); errs = []; one = []
    with torch.no_grad():
        for row in range(min(len(pairs), 16)):
            x1 = torch.from_numpy(np.array(pairs.target[row]))[None]; cond = torch.from_numpy(np.array(pairs.cond[row]))[None]
            for t in (0.0, 0.25, 0.5, 0.75):
                x0 = torch.randn(x1.shape, generator=g) * mask
                xt = (1 - (1 - 1e-5) * t) * x0 + t * x1
                v = nets.dit_velocity(dit, xt, cond, torch.tensor([t]), torch.tensor([float(m)]))
                errs.append(float(((v - (x1 - (1 - 1e-5) * x0)) ** 2 * mask).sum() / (mask.sum() * x1.shape[-1])))
            x0 = torch.randn(x1.shape, generator=g) * mask
            v = nets.dit_velocity(dit, x0, cond, torch.tensor([0.0]), torch.tensor([0.0]))
            one.append(float(((x0 + v - x1) ** 2 * mask).sum() / (mask.sum() * x1.shape[-1])))
    print(f"{name}: flow mse {np.mean(errs):.4f}  one-step x1 mse {np.mean(one):.4f}", flush=True)
