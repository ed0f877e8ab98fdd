"""Coarse predictor: 2D CNN, FLoSP lifting, 3D encoder-decoder, label head (spec section 4)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .common import bilerp, from_ncdhw, to_ncdhw
from .config import Config

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def preprocess(rgb: np.ndarray, p2: np.ndarray, cfg: Config) -> tuple[torch.Tensor, np.ndarray]:
    """u8 RGB [H0, W0, 3] + P2 (3x4) -> network image [Hi, Wi, 3] f32 and the adapted P (f64).

    u8 / 255 -> ImageNet normalisation -> top-left crop / zero pad to [Hi f, Wi f] -> f x f box
    average (sum in row-major order of the block, divided by f*f).
    """
    hi, wi = cfg.coarse["image"]
    f = cfg.coarse["downsample"]
    x = rgb.astype(np.float32) / np.float32(255.0)
    x = (x - np.array(IMAGENET_MEAN, np.float32)) / np.array(IMAGENET_STD, np.float32)
    full = np.zeros((hi * f, wi * f, 3), np.float32)
    h0, w0 = min(x.shape[0], hi * f), min(x.shape[1], wi * f)
    full[:h0, :w0] = x[:h0, :w0]
    acc = np.zeros((hi, wi, 3), np.float32)
    for dy in range(f):
        for dx in range(f):
            acc += full[dy::f, dx::f]
    img = acc / np.float32(f * f)
    p = np.asarray(p2, np.float64).reshape(3, 4).copy()
    c = 0.5 / f - 0.5
    p[0] = p[0] / f + c * p[2]
    p[1] = p[1] / f + c * p[2]
    return torch.from_numpy(img), p


class ResBlock(nn.Module):
    """x = relu(x + conv2(relu(conv1(x))))."""

    def __init__(self, ch: int):
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.conv2(F.relu(self.conv1(x))))


class Level(nn.Module):
    """Backbone level: optional stride-2 down conv, then residual blocks."""

    def __init__(self, cin: int, ch: int, blocks: int, down: bool):
        super().__init__()
        if down:
            self.down = nn.Conv2d(cin, ch, 3, stride=2, padding=1)
        self.has_down = down
        self.blocks = nn.ModuleList(ResBlock(ch) for _ in range(blocks))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.has_down:
            x = F.relu(self.down(x))
        for blk in self.blocks:
            x = blk(x)
        return x


class Backbone(nn.Module):
    """Stem (stride 2) and levels at strides 2, 4, 8, ..."""

    def __init__(self, ch: list[int], blocks: int):
        super().__init__()
        self.stem = nn.Conv2d(3, ch[0], 3, stride=2, padding=1)
        self.levels = nn.ModuleList(
            Level(ch[max(l - 1, 0)], c, blocks, down=l > 0) for l, c in enumerate(ch)
        )

    def forward(self, img: torch.Tensor) -> list[torch.Tensor]:
        x = F.relu(self.stem(img))
        feats = []
        for level in self.levels:
            x = level(x)
            feats.append(x)
        return feats


class UNet3d(nn.Module):
    """Two-level 3D encoder-decoder with one skip."""

    def __init__(self, cin: int, u0: int, u1: int):
        super().__init__()
        self.enc0 = nn.Conv3d(cin, u0, 3, padding=1)
        self.down = nn.Conv3d(u0, u1, 3, stride=2, padding=1)
        self.enc1 = nn.Conv3d(u1, u1, 3, padding=1)
        self.up = nn.ConvTranspose3d(u1, u0, 2, stride=2)
        self.dec0 = nn.Conv3d(u0, u0, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e0 = F.relu(self.enc0(x))
        e1 = F.relu(self.enc1(F.relu(self.down(e0))))
        return F.relu(self.dec0(F.relu(self.up(e1)) + e0))


def lift_centres(cfg: Config) -> np.ndarray:
    """Lift-grid voxel centres [Lx*Ly*Lz, 3] (f64, LiDAR frame, Z fastest)."""
    lo, hi = np.array(cfg.extent_min), np.array(cfg.extent_max)
    axes = [lo[a] + (np.arange(n) + 0.5) * (hi[a] - lo[a]) / n for a, n in enumerate(cfg.coarse["lift-grid"])]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    return np.stack([gx, gy, gz], axis=-1).reshape(-1, 3)


def project(cfg: Config, p: np.ndarray, tr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) [V] and the FOV mask of the lift-grid centres (f64)."""
    hi, wi = cfg.coarse["image"]
    c = lift_centres(cfg)
    tr = np.asarray(tr, np.float64).reshape(3, 4)
    cam = c @ tr[:, :3].T + tr[:, 3]
    if cfg.coarse["projection"] == "exact":
        abw = cam @ p[:, :3].T + p[:, 3]
        w = abw[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = abw[:, 0] / w, abw[:, 1] / w
    else:
        w = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = p[0, 0] * cam[:, 0] / w + p[0, 2]
            v = p[1, 1] * cam[:, 1] / w + p[1, 2]
    fov = (w > 0) & (u + 0.5 >= 0) & (u + 0.5 < wi) & (v + 0.5 >= 0) & (v + 0.5 < hi)
    u = np.where(fov, u, 0.0)
    v = np.where(fov, v, 0.0)
    return u, v, fov


class CoarsePredictor(nn.Module):
    """Image + calibration -> logits [1, K, Gx, Gy, Gz]."""

    def __init__(self, cfg: Config):
        super().__init__()
        c = cfg.coarse
        self.cfg = cfg
        self.backbone = Backbone(c["backbone"], c["blocks"])
        self.lateral = nn.ModuleList(nn.Conv2d(ch, c["lift-dim"], 1) for ch in c["backbone"])
        self.unet = UNet3d(c["lift-dim"], *c["unet"])
        f = cfg.grid[0] // c["lift-grid"][0]
        self.head = nn.ConvTranspose3d(c["unet"][0], cfg.classes, f, stride=f)

    def lift(self, feats: list[torch.Tensor], p: np.ndarray, tr: np.ndarray) -> torch.Tensor:
        """FLoSP: summed bilinear samples of every level -> [Lx, Ly, Lz, F]."""
        u, v, fov = project(self.cfg, p, tr)
        out = None
        for l, fm in enumerate(feats):
            s = 2.0 ** (l + 1)
            cols = torch.from_numpy(((u + 0.5) / s - 0.5).astype(np.float32))
            rows = torch.from_numpy(((v + 0.5) / s - 0.5).astype(np.float32))
            sampled = bilerp(fm, rows, cols)
            out = sampled if out is None else out + sampled
        out = out * torch.from_numpy(fov.astype(np.float32))[:, None]
        lx, ly, lz = self.cfg.coarse["lift-grid"]
        return out.reshape(lx, ly, lz, -1)

    def forward(self, img: torch.Tensor, p: np.ndarray, tr: np.ndarray, acts: dict | None = None) -> torch.Tensor:
        feats = self.backbone(img.permute(2, 0, 1).unsqueeze(0))
        lat = [lat(fm)[0].permute(1, 2, 0) for lat, fm in zip(self.lateral, feats)]
        vol = self.lift(lat, p, tr)
        x = self.unet(to_ncdhw(vol))
        if acts is not None:
            acts["coarse_lateral0"] = lat[0]
            acts["coarse_lifted"] = vol
            acts["coarse_unet"] = from_ncdhw(x)
        return self.head(x)

    def predict(self, img, p, tr, acts=None) -> torch.Tensor:
        """Labels [Gx, Gy, Gz] u8."""
        return self.forward(img, p, tr, acts).argmax(dim=1)[0].to(torch.uint8)
