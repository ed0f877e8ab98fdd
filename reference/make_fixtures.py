"""Writes the tiny-config parity fixtures under shared/model/tests/data/.

One command from the repository root (needs the reference installed, see reference/README.md,
and the Rust CLI for the weights):

    .venv/bin/python reference/make_fixtures.py

Steps: (1) the Rust init (`cargo run -p flowssc-model --example init_weights`, the same code as
`flowssc init-weights --config tiny --seed 0`) writes tiny_seed0.safetensors (Rust
init, so both sides load the same file); (2) the PyTorch reference runs the whole pipeline on a
synthetic frame and stores inputs, every stage's output and intermediate activations in
tiny_fixtures.safetensors; (3) noise_values.json holds noise-generator values for the Rust
bit-exactness test; tiny_names.txt the reference's state-dict keys and shapes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import save_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flowssc_ref import Config, FlowSSC, NoiseStream  # noqa: E402
from flowssc_ref.coarse import preprocess  # noqa: E402
from flowssc_ref.calib import P2, TR  # noqa: E402
from flowssc_ref.noise import mix64  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "shared" / "model" / "tests" / "data"

def synthetic_frame(h: int = 376, w: int = 1241) -> np.ndarray:
    """A smooth deterministic RGB frame (sky, road, stripes) as u8 [h, w, 3]."""
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    r = 128 + 100 * np.sin(xx / 37.0) * np.cos(yy / 23.0)
    g = np.where(yy > h * 0.45, 90 + 0.2 * yy, 180 - 0.3 * yy)
    b = 128 + 90 * np.cos((xx + 2 * yy) / 51.0)
    return np.clip(np.stack([r, g, b], axis=-1), 0, 255).astype(np.uint8)


def weights_path() -> Path:
    path = OUT / "tiny_seed0.safetensors"
    cmd = ["cargo", "run", "-q", "-p", "flowssc-model", "--example", "init_weights", "--", "tiny", "0", str(path)]
    subprocess.run(cmd, cwd=REPO, check=True)
    return path


def noise_values() -> dict:
    cases = []
    for seed, frame in [(0, 0), (0, 1), (1, 0), (42, 4000), (2**64 - 1, 2**63 + 5)]:
        s = NoiseStream(seed, frame)
        u64s = [str(s.next_u64()) for _ in range(4)]
        s = NoiseStream(seed, frame)
        normals = s.normal(17)
        cases.append({"seed": str(seed), "frame": str(frame), "u64": u64s, "normal_bits": [int(v) for v in normals.view(np.uint32)]})
    return {"mix64": {str(z): str(mix64(z)) for z in [0, 1, 0x9E3779B97F4A7C15, 2**64 - 1]}, "cases": cases}


def main() -> None:
    torch.manual_seed(0)
    OUT.mkdir(parents=True, exist_ok=True)
    cfg = Config.load("tiny")
    model = FlowSSC(cfg).eval()
    wpath = weights_path()
    model.load_weights(str(wpath))
    (OUT / "tiny_names.txt").write_text("".join(f"{k} {list(v.shape)}\n" for k, v in model.state_dict().items()))
    (OUT / "noise_values.json").write_text(json.dumps(noise_values(), indent=1) + "\n")

    frame = synthetic_frame()
    img, p = preprocess(frame, P2, cfg)
    small = frame[:60, :200]
    small_img, small_p = preprocess(small, P2, cfg)
    arrays: dict[str, np.ndarray] = {
        "input.image": img.numpy(),
        "input.P": p.astype(np.float64),
        "input.Tr": TR.astype(np.float64),
        "input.P2": P2.astype(np.float64),
        "preprocess.raw_small": small,
        "preprocess.image_small": small_img.numpy(),
        "preprocess.P_small": small_p,
    }
    seed, frame_id = 0, 0
    for steps in (1, 4):
        acts: dict = {}
        out = model.run(img, p, TR, steps=steps, seed=seed, frame_id=frame_id, acts=acts)
        tag = f"steps{steps}"
        arrays[f"{tag}.refined_canvas"] = out["refined_canvas"].numpy()
        arrays[f"{tag}.labels"] = out["labels"].numpy()
        arrays[f"{tag}.dit_velocity0"] = acts["dit_velocity0"].numpy()
        if steps == 1:
            for k in ("coarse_labels", "coarse_latent", "coarse_canvas", "noise"):
                arrays[f"out.{k}"] = out[k].numpy()
            for k, v in acts.items():
                if k != "dit_velocity0":
                    arrays[f"act.{k}"] = v.detach().numpy()
    # Local-window encoder on the same coarse labels.
    local = Config.load("tiny")
    local.raw["vae"]["encoder"]["attention"] = "local"
    lmodel = FlowSSC(local).eval()
    lmodel.load_weights(str(wpath))
    with torch.no_grad():
        arrays["local.coarse_latent"] = lmodel.vae.encode(torch.from_numpy(arrays["out.coarse_labels"])).numpy()
    # Decoder run directly on the coarse latent (no DiT), for a decoder-only parity test.
    with torch.no_grad():
        z = torch.from_numpy(arrays["out.coarse_latent"])
        arrays["decoder.coarse_logits"] = model.vae.decode_logits(z)[0].permute(1, 2, 3, 0).numpy()
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    meta = {"config": "tiny", "weights": wpath.name, "seed": str(seed), "frame_id": str(frame_id), "torch": torch.__version__}
    save_file(arrays, str(OUT / "tiny_fixtures.safetensors"), metadata=meta)
    total = sum(f.stat().st_size for f in OUT.iterdir())
    print(f"wrote {len(arrays)} arrays, {total / 1e6:.2f} MB in {OUT}")


if __name__ == "__main__":
    main()
