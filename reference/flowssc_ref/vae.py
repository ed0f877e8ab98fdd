"""VecSet VAE: cross-attention encoder to a triplane, triplane decoder (spec sections 2-3)."""

from __future__ import annotations

import torch
from torch import nn

from .common import bilerp, centres, from_ncdhw, gelu, norm_to_pixel, plane_fourier, point_fourier, split_queries, to_ncdhw
from .config import Config

EPS = 1e-6


class CrossAttention(nn.Module):
    """Multi-head attention of queries over context tokens; q/k/v without bias."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(dim, dim, bias=False)
        self.to_v = nn.Linear(dim, dim, bias=False)
        self.to_out = nn.Linear(dim, dim)

    def forward(self, xq: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        nq, dim = xq.shape
        dh = dim // self.heads
        q = self.to_q(xq).reshape(nq, self.heads, dh).transpose(0, 1)
        # No Python branch on the token count (an empty scene has Nt = 0): the softmax over an
        # empty key axis is empty and `probs @ v` is then exactly 0, and data-dependent control
        # flow would keep torch.export (the ONNX exporter) from tracing the graph.
        k = self.to_k(ctx).reshape(-1, self.heads, dh).transpose(0, 1)
        v = self.to_v(ctx).reshape(-1, self.heads, dh).transpose(0, 1)
        logits = q @ k.transpose(1, 2) * (dh**-0.5)
        if mask is not None:
            logits = logits.masked_fill(~mask[None], float("-inf"))
        probs = torch.softmax(logits, dim=-1)
        probs = torch.nan_to_num(probs, nan=0.0)  # rows without any key -> 0
        attn = (probs @ v).transpose(0, 1).reshape(nq, dim)
        return self.to_out(attn)


class FeedForward(nn.Module):
    """GEGLU feed-forward: proj_out(a * gelu(g)), [a, g] = proj_in(x)."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.proj_in = nn.Linear(dim, 2 * hidden)
        self.proj_out = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, g = self.proj_in(x).chunk(2, dim=-1)
        return self.proj_out(a * gelu(g))


class Encoder(nn.Module):
    """Label grid -> KL mean [Nq, C] (un-normalised)."""

    def __init__(self, cfg: Config):
        super().__init__()
        e = cfg.enc
        dim, c = e["dim"], cfg.channels
        self.cfg = cfg
        self.class_embed = nn.Embedding(cfg.classes, dim)
        self.point_embed = nn.Linear(6 * e["point-freqs"] + 3, dim)
        self.query_embed = nn.Linear(4 * e["plane-freqs"] + 2, dim)
        self.plane_embed = nn.Embedding(3, dim)
        self.norm_q = nn.LayerNorm(dim, eps=EPS)
        self.norm_kv = nn.LayerNorm(dim, eps=EPS)
        self.attn = CrossAttention(dim, e["heads"])
        self.norm_ff = nn.LayerNorm(dim, eps=EPS)
        self.ff = FeedForward(dim, e["ff-mult"] * dim)
        self.mean = nn.Linear(dim, c)
        self.logvar = nn.Linear(dim, c)

    def query_cells(self) -> list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Per plane: (plane id, integer coords a, b, normalised u, v) in query order."""
        h, w, d = self.cfg.triplane_size
        out = []
        for pid, (na, nb) in enumerate([(h, w), (h, d), (w, d)]):
            a = torch.arange(na).repeat_interleave(nb)
            b = torch.arange(nb).repeat(na)
            out.append((pid, a, b, centres(na)[a], centres(nb)[b]))
        return out

    def initial_queries(self) -> torch.Tensor:
        """q0 [Nq, E] (weights only)."""
        parts = []
        for pid, _, _, u, v in self.query_cells():
            feat = plane_fourier(u, v, self.cfg.enc["plane-freqs"])
            parts.append(self.query_embed(feat) + self.plane_embed.weight[pid])
        return torch.cat(parts, dim=0)

    def tokens(self, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(token embeddings [Nt, E], voxel indices [Nt, 3]) of the non-empty voxels."""
        occupied = (labels != 0) & (labels != 255)
        idx = occupied.reshape(-1).nonzero()[:, 0]
        gy, gz = self.cfg.grid[1], self.cfg.grid[2]
        ijk = torch.stack([idx // (gy * gz), (idx // gz) % gy, idx % gz], dim=1)
        p = torch.stack([centres(n)[ijk[:, a]] for a, n in enumerate(self.cfg.grid)], dim=1)
        cls = labels.reshape(-1)[idx].long()
        tok = self.point_embed(point_fourier(p, self.cfg.enc["point-freqs"])) + self.class_embed(cls)
        return tok, ijk

    def local_mask(self, ijk: torch.Tensor) -> torch.Tensor:
        """[Nq, Nt] boolean: which tokens each query sees in local mode."""
        g, t = self.cfg.grid, self.cfg.triplane_size
        rad = self.cfg.enc["local-radius"]
        cell = torch.stack([ijk[:, a] // (g[a] // t[a]) for a in range(3)], dim=1)
        axes = [(0, 1), (0, 2), (1, 2)]
        rows = []
        for (pid, a, b, _, _), (ax, bx) in zip(self.query_cells(), axes):
            near_a = (cell[None, :, ax] - a[:, None]).abs() <= rad
            near_b = (cell[None, :, bx] - b[:, None]).abs() <= rad
            rows.append(near_a & near_b)
        return torch.cat(rows, dim=0)

    def forward(self, labels: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        q0 = self.initial_queries()
        tok, ijk = self.tokens(labels)
        mask = self.local_mask(ijk) if self.cfg.enc["attention"] == "local" else None
        h1 = q0 + self.attn(self.norm_q(q0), self.norm_kv(tok), mask)
        h2 = h1 + self.ff(self.norm_ff(h1))
        mean = self.mean(h2)
        if acts is not None:
            acts.update({"enc_q0": q0, "enc_tokens": tok, "enc_h1": h1, "enc_h2": h2, "enc_mean": mean})
        return mean


class Decoder(nn.Module):
    """Un-normalised triplane [Nq, C] -> logits [1, K, Gx, Gy, Gz]."""

    def __init__(self, cfg: Config):
        super().__init__()
        d = cfg.dec
        self.cfg = cfg
        widths = [cfg.channels] + d["mlp"]
        self.mlp = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths, widths[1:]))
        widths = [widths[-1]] + d["convs"]
        self.convs = nn.ModuleList(nn.Conv3d(a, b, 3, padding=1) for a, b in zip(widths, widths[1:]))
        widths = [widths[-1]] + d["ups"]
        self.ups = nn.ModuleList(nn.ConvTranspose3d(a, b, 2, stride=2) for a, b in zip(widths, widths[1:]))
        self.head = nn.Conv3d(widths[-1], cfg.classes, 1)

    def sample(self, m: torch.Tensor) -> torch.Tensor:
        """Summed bilinear triplane features [Sx, Sy, Sz, C]."""
        h, w, d = self.cfg.triplane_size
        sx, sy, sz = self.cfg.dec["sample-size"]
        xy, xz, yz = split_queries(m, self.cfg.triplane_size)
        px, py, pz = (norm_to_pixel(centres(s), n) for s, n in [(sx, h), (sy, w), (sz, d)])

        def plane(p, ra, cb):
            rr, cc = ra.repeat_interleave(cb.numel()), cb.repeat(ra.numel())
            return bilerp(p, rr, cc).reshape(ra.numel(), cb.numel(), -1)

        fxy, fxz, fyz = plane(xy, px, py), plane(xz, px, pz), plane(yz, py, pz)
        return (fxy[:, :, None] + fxz[:, None, :]) + fyz[None]

    def forward(self, m: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        f = self.sample(m)
        if acts is not None:
            acts["dec_sampled"] = f
        for lin in self.mlp:
            f = gelu(lin(f))
        if acts is not None:
            acts["dec_mlp"] = f
        x = to_ncdhw(f)
        for conv in self.convs:
            x = gelu(conv(x))
        for up in self.ups:
            x = gelu(up(x))
        if acts is not None:
            acts["dec_features"] = from_ncdhw(x)
        return self.head(x)


class VecSetVAE(nn.Module):
    """Encoder, decoder and the latent normalisation statistics."""

    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("latent_mean", torch.zeros(cfg.channels))
        self.register_buffer("latent_std", torch.ones(cfg.channels))
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)

    def encode(self, labels: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        """Labels [Gx, Gy, Gz] -> normalised latent z [Nq, C]."""
        return (self.encoder(labels, acts) - self.latent_mean) / self.latent_std

    def decode_logits(self, z: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        """Normalised z [Nq, C] -> logits [1, K, Gx, Gy, Gz]."""
        return self.decoder(z * self.latent_std + self.latent_mean, acts)

    def decode(self, z: torch.Tensor, acts: dict | None = None) -> torch.Tensor:
        """Normalised z -> labels [Gx, Gy, Gz] u8 (argmax, ties to the lowest class)."""
        return self.decode_logits(z, acts).argmax(dim=1)[0].to(torch.uint8)
