"""Triplane DiT with adaLN-Zero conditioned on t and d (spec section 5)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .common import gelu
from .config import Config

EPS = 1e-6


def timestep_embedding(s: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """[cos, sin] frequency embedding of the scalar(s) s -> [N, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
    args = s.reshape(-1, 1).float() * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def sincos_1d(dim: int, pos: torch.Tensor) -> torch.Tensor:
    """[sin, cos] of pos * w_i, w_i = 10000^(-i / (dim/2)) -> [N, dim] (f64 then f32)."""
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2.0))
    out = pos.double()[:, None] * omega[None]
    return torch.cat([torch.sin(out), torch.cos(out)], dim=1)


def pos_embed_2d(dim: int, th: int, tw: int) -> torch.Tensor:
    """Fixed 2D sin-cos embedding [th*tw, dim]: first half from the column, second from the row."""
    r = torch.arange(th).repeat_interleave(tw)
    s = torch.arange(tw).repeat(th)
    return torch.cat([sincos_1d(dim // 2, s), sincos_1d(dim // 2, r)], dim=1).float()


class Embedder(nn.Module):
    """Frequency embedding -> Linear -> SiLU -> Linear (keys mlp.0, mlp.2)."""

    def __init__(self, freq_dim: int, dim: int):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_embedding(s, self.freq_dim))


class Attention(nn.Module):
    """Self-attention with a fused qkv projection ([q | k | v] output channels)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, dim = x.shape
        dh = dim // self.heads
        q, k, v = self.qkv(x).reshape(n, 3, self.heads, dh).permute(1, 2, 0, 3)
        probs = torch.softmax(q @ k.transpose(1, 2) * (dh**-0.5), dim=-1)
        return self.proj((probs @ v).transpose(0, 1).reshape(n, dim))


class Mlp(nn.Module):
    """fc2(gelu(fc1(x)))."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(gelu(self.fc1(x)))


class Block(nn.Module):
    """adaLN-Zero DiT block."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=EPS)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=EPS)
        self.mlp = Mlp(dim, mlp_ratio * dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        sh1, sc1, g1, sh2, sc2, g2 = self.adaLN_modulation(c).chunk(6, dim=-1)
        x = x + g1 * self.attn(self.norm1(x) * (1 + sc1) + sh1)
        return x + g2 * self.mlp(self.norm2(x) * (1 + sc2) + sh2)


class FinalLayer(nn.Module):
    """Modulated LayerNorm and a Linear to p*p*C."""

    def __init__(self, dim: int, out: int):
        super().__init__()
        self.norm_final = nn.LayerNorm(dim, elementwise_affine=False, eps=EPS)
        self.linear = nn.Linear(dim, out)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return self.linear(self.norm_final(x) * (1 + scale) + shift)


class TriplaneDiT(nn.Module):
    """(x canvas, coarse canvas, t, dt_base) -> velocity canvas [Sh, Sw, C]."""

    def __init__(self, cfg: Config):
        super().__init__()
        m = cfg.dit
        self.cfg = cfg
        dim, p, c = m["dim"], m["patch"], cfg.channels
        self.x_embed = nn.Conv2d(2 * c, dim, p, stride=p)
        self.t_embedder = Embedder(m["freq-dim"], dim)
        self.d_embedder = Embedder(m["freq-dim"], dim)
        self.blocks = nn.ModuleList(Block(dim, m["heads"], m["mlp-ratio"]) for _ in range(m["depth"]))
        self.final_layer = FinalLayer(dim, p * p * c)
        sh, sw = cfg.canvas()
        self.register_buffer("pos_embed", pos_embed_2d(dim, sh // p, sw // p), persistent=False)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, t: torch.Tensor, dt_base: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        h, w, _ = self.cfg.triplane_size
        p, c = self.cfg.dit["patch"], self.cfg.channels
        sh, sw = self.cfg.canvas()
        th, tw = sh // p, sw // p
        inp = torch.cat([x, cond], dim=-1).permute(2, 0, 1).unsqueeze(0)
        tok = self.x_embed(inp)[0].flatten(1).transpose(0, 1) + self.pos_embed
        cvec = self.t_embedder(t * 1000.0) + self.d_embedder(dt_base)
        if acts is not None:
            acts["dit_tokens"] = tok
            acts["dit_cond"] = cvec[0]
        for blk in self.blocks:
            tok = blk(tok, cvec)
        if acts is not None:
            acts["dit_blocks_out"] = tok
        y = self.final_layer(tok, cvec)
        y = y.reshape(th, tw, p, p, c).permute(0, 2, 1, 3, 4).reshape(sh, sw, c)
        y = y.clone()
        y[h:, w:] = 0.0
        return y
