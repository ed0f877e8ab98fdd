"""The whole FlowSSC model, the Shortcut sampler, and safetensors I/O."""

from __future__ import annotations

import math

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from .coarse import CoarsePredictor
from .common import compose_canvas, decompose_canvas, zero_corner
from .config import Config
from .dit import TriplaneDiT
from .noise import canvas_noise
from .vae import VecSetVAE


class FlowSSC(nn.Module):
    """coarse + vae + dit; state-dict keys are the weight names of the Rust runtime."""

    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        self.vae = VecSetVAE(cfg)
        self.coarse = CoarsePredictor(cfg)
        self.dit = TriplaneDiT(cfg)

    def load_weights(self, path: str) -> None:
        """Loads a safetensors file (f32/bf16/f16, widened to f32); every key must match."""
        tensors = {k: v.float() for k, v in load_file(path).items()}
        missing, unexpected = self.load_state_dict(tensors, strict=False)
        if missing or unexpected:
            raise ValueError(f"{path}: missing {missing}, unexpected {unexpected}")

    def save_weights(self, path: str, dtype: torch.dtype = torch.float32) -> None:
        """Writes every tensor of the state dict to a safetensors file."""
        sd = {k: v.detach().to(dtype).contiguous() for k, v in self.state_dict().items()}
        save_file(sd, path, metadata={"format": "flowssc", "config": self.cfg.name})

    def sample(self, cond: torch.Tensor, steps: int, noise: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        """Shortcut sampler over canvases: x += d * dit(x, cond, i/N, log2 N), N = steps."""
        if steps < 1 or steps & (steps - 1) or steps > 2 ** self.cfg.sampler["max-log2-steps"]:
            raise ValueError(f"steps must be a power of two <= 2^max-log2-steps, got {steps}")
        size = self.cfg.triplane_size
        d = torch.tensor(1.0 / steps, dtype=torch.float32)
        dt_base = torch.tensor([float(int(math.log2(steps)))])
        x = zero_corner(noise, size)
        for i in range(steps):
            t = torch.tensor([i / steps], dtype=torch.float32)
            v = self.dit(x, cond, t, dt_base, acts if i == 0 else None)
            if acts is not None and i == 0:
                acts["dit_velocity0"] = v
            x = zero_corner(x + d * v, size)
        return x

    @torch.no_grad()
    def run(self, img: torch.Tensor, p: np.ndarray, tr: np.ndarray, steps: int, seed: int, frame_id: int, acts: dict | None = None) -> dict:
        """The full pipeline; returns every stage's output."""
        coarse = self.coarse.predict(img, p, tr, acts)
        z_coarse = self.vae.encode(coarse, acts)
        cond = compose_canvas(z_coarse, self.cfg.triplane_size)
        noise = torch.from_numpy(canvas_noise(self.cfg, seed, frame_id))
        x = self.sample(cond, steps, noise, acts)
        labels = self.vae.decode(decompose_canvas(x, self.cfg.triplane_size), acts)
        return {"coarse_labels": coarse, "coarse_latent": z_coarse, "coarse_canvas": cond, "noise": noise, "refined_canvas": x, "labels": labels}
