"""Shared pieces: activations, Fourier features, bilinear sampling, canvas (de)composition."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def gelu(x: torch.Tensor) -> torch.Tensor:
    """tanh-approximated GELU (the only GELU in the spec)."""
    return F.gelu(x, approximate="tanh")


def fourier_freqs(n: int) -> torch.Tensor:
    """w_k = f32(2^k * pi), k = 0..n-1."""
    return torch.tensor([float(2**k) * math.pi for k in range(n)], dtype=torch.float32)


def point_fourier(p: torch.Tensor, n: int) -> torch.Tensor:
    """PointEmbed features [N, 6n + 3]: sin (axis-major), cos (axis-major), xyz."""
    w = fourier_freqs(n)
    proj = (p[:, :, None] * w[None, None, :]).reshape(p.shape[0], 3 * n)
    return torch.cat([torch.sin(proj), torch.cos(proj), p], dim=1)


def plane_fourier(u: torch.Tensor, v: torch.Tensor, n: int) -> torch.Tensor:
    """2D query features [N, 4n + 2]: sin u, sin v, cos u, cos v, u, v."""
    w = fourier_freqs(n)
    pu, pv = u[:, None] * w, v[:, None] * w
    return torch.cat([torch.sin(pu), torch.sin(pv), torch.cos(pu), torch.cos(pv), u[:, None], v[:, None]], dim=1)


def centres(n: int) -> torch.Tensor:
    """Normalised half-pixel centres 2 (i + 0.5) / n - 1 (f32)."""
    return (2.0 * (torch.arange(n, dtype=torch.float64) + 0.5) / n - 1.0).to(torch.float32)


def norm_to_pixel(g: torch.Tensor, n: int) -> torch.Tensor:
    """align_corners=False: x = ((g + 1) n - 1) / 2."""
    return ((g + 1.0) * n - 1.0) / 2.0


def bilerp(plane: torch.Tensor, r: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Bilinear sample of plane [A, B, C] at pixel coordinates (r, c) [N], border clamp.

    Equals grid_sample(mode="bilinear", padding_mode="border", align_corners=False).
    """
    a, b, _ = plane.shape
    r = r.clamp(0.0, a - 1.0)
    c = c.clamp(0.0, b - 1.0)
    r0 = torch.floor(r)
    c0 = torch.floor(c)
    wr1, wc1 = (r - r0)[:, None], (c - c0)[:, None]
    wr0, wc0 = 1.0 - wr1, 1.0 - wc1
    r0i, c0i = r0.long(), c0.long()
    r1i, c1i = (r0i + 1).clamp(max=a - 1), (c0i + 1).clamp(max=b - 1)
    f00, f01 = plane[r0i, c0i], plane[r0i, c1i]
    f10, f11 = plane[r1i, c0i], plane[r1i, c1i]
    return (wr0 * wc0 * f00 + wr0 * wc1 * f01) + (wr1 * wc0 * f10 + wr1 * wc1 * f11)


def split_queries(z: torch.Tensor, size: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[Nq, C] in query order -> (XY [H,W,C], XZ [H,D,C], YZ [W,D,C])."""
    h, w, d = size
    c = z.shape[1]
    xy = z[: h * w].reshape(h, w, c)
    xz = z[h * w : h * w + h * d].reshape(h, d, c)
    yz = z[h * w + h * d :].reshape(w, d, c)
    return xy, xz, yz


def compose_canvas(z: torch.Tensor, size: list[int]) -> torch.Tensor:
    """[Nq, C] -> roll-out canvas [H + D, W + D, C], corner 0."""
    h, w, d = size
    xy, xz, yz = split_queries(z, size)
    top = torch.cat([xy, xz], dim=1)
    bottom = torch.cat([yz.transpose(0, 1), torch.zeros(d, d, z.shape[1], dtype=z.dtype)], dim=1)
    return torch.cat([top, bottom], dim=0)


def decompose_canvas(x: torch.Tensor, size: list[int]) -> torch.Tensor:
    """Canvas [H + D, W + D, C] -> [Nq, C] in query order (corner dropped)."""
    h, w, d = size
    c = x.shape[2]
    xy = x[:h, :w].reshape(h * w, c)
    xz = x[:h, w:].reshape(h * d, c)
    yz = x[h:, :w].transpose(0, 1).reshape(w * d, c)
    return torch.cat([xy, xz, yz], dim=0)


def zero_corner(x: torch.Tensor, size: list[int]) -> torch.Tensor:
    """Copy of canvas x with the corner [H:, W:] set to 0."""
    h, w, _ = size
    x = x.clone()
    x[h:, w:] = 0.0
    return x


def to_ncdhw(x: torch.Tensor) -> torch.Tensor:
    """[X, Y, Z, C] -> [1, C, X, Y, Z]."""
    return x.permute(3, 0, 1, 2).unsqueeze(0)


def from_ncdhw(x: torch.Tensor) -> torch.Tensor:
    """[1, C, X, Y, Z] -> [X, Y, Z, C]."""
    return x[0].permute(1, 2, 3, 0)
