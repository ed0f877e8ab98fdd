"""Training forms of the reference networks: same parameters, same numbers, cheaper shapes.

- `coarse_logits`: a batch of frames through the coarse predictor (backbone, laterals, U-Net and
  head batched; FLoSP lifting per frame since each frame has its own calibration).
- `encode_mean`: the VAE encoder with the local window as a gather over (query, token) pairs
  (no dense [Nq, Nt] mask), and the global attention through fused SDPA.
- `decode_logits_crop`: the VAE decoder on an XY sub-volume (the transposed convs have kernel =
  stride, so the crop of the upsampled output equals the upsampled crop exactly).
- `dit_velocity`: the triplane DiT on a batch of canvases.
Each is tested against the reference module's own forward (`reference/tests/test_train.py`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..coarse import CoarsePredictor, project
from ..common import from_ncdhw, gelu, to_ncdhw
from ..dit import TriplaneDiT
from ..vae import Decoder, Encoder


def patch_upsample(conv: torch.nn.ConvTranspose3d, x: torch.Tensor) -> torch.Tensor:
    """A transposed conv whose kernel equals its stride, channels last: [B, X, Y, Z, Ci] -> [B, fX, fY, fZ, Co].

    With kernel = stride no two input voxels touch the same output voxel, so the layer is one
    GEMM [voxels, Ci] x [Ci, f^3 Co] and a reshuffle (PyTorch's CPU ConvTranspose3d is ~20x slower).
    """
    f = conv.stride
    if tuple(conv.kernel_size) != tuple(f) or any(conv.padding) or conv.groups != 1:
        raise ValueError("patch_upsample needs kernel = stride, no padding, one group")
    ci, co = conv.in_channels, conv.out_channels
    b, nx, ny, nz, _ = x.shape
    w = conv.weight.permute(0, 2, 3, 4, 1).reshape(ci, f[0] * f[1] * f[2] * co)  # [Ci, (a, b, c, Co)]
    y = (x.reshape(-1, ci) @ w).reshape(b, nx, ny, nz, f[0], f[1], f[2], co)
    y = y.permute(0, 1, 4, 2, 5, 3, 6, 7).reshape(b, nx * f[0], ny * f[1], nz * f[2], co)
    return y + conv.bias if conv.bias is not None else y


def unet_forward(unet, x: torch.Tensor) -> torch.Tensor:
    """`UNet3d.forward` with its up-conv as `patch_upsample` (x, result: [B, C, X, Y, Z])."""
    e0 = F.relu(unet.enc0(x))
    e1 = F.relu(unet.enc1(F.relu(unet.down(e0))))
    up = patch_upsample(unet.up, e1.permute(0, 2, 3, 4, 1)).permute(0, 4, 1, 2, 3)
    return F.relu(unet.dec0(F.relu(up) + e0))


def lift(coarse: CoarsePredictor, feats: list[torch.Tensor], p, tr) -> torch.Tensor:
    """`CoarsePredictor.lift` through F.grid_sample (same bilinear border-clamped half-pixel
    samples, a much faster backward than indexing): feats [1, F, h, w] per level -> [1, F, Lx, Ly, Lz]."""
    u, v, fov = project(coarse.cfg, p, tr)
    lx, ly, lz = coarse.cfg.coarse["lift-grid"]
    out = None
    for level, fm in enumerate(feats):
        s = 2.0 ** (level + 1)
        h, w = fm.shape[-2:]
        cols = ((u + 0.5) / s - 0.5 + 0.5) * 2.0 / w - 1.0
        rows = ((v + 0.5) / s - 0.5 + 0.5) * 2.0 / h - 1.0
        grid = torch.from_numpy(np.stack([cols, rows], -1).astype(np.float32))[None, None]
        sampled = F.grid_sample(fm, grid, mode="bilinear", padding_mode="border", align_corners=False)[:, :, 0]
        out = sampled if out is None else out + sampled
    out = out * torch.from_numpy(fov.astype(np.float32))
    return out.reshape(1, -1, lx, ly, lz)


def coarse_logits(coarse: CoarsePredictor, imgs: torch.Tensor, ps: list, trs: list, crop: tuple[int, int, int, int] | None = None) -> torch.Tensor:
    """imgs [B, Hi, Wi, 3], per-frame P and Tr -> logits channels last [B, Gx, Gy, Gz, K].

    `crop` (x0, x1, y0, y1) in lift-grid cells runs the head on that XY sub-volume only (the
    head's kernel equals its stride: the crop of the output equals the output of the crop).
    """
    feats = coarse.backbone(imgs.permute(0, 3, 1, 2))
    lat = [lateral(fm) for lateral, fm in zip(coarse.lateral, feats)]
    vols = [lift(coarse, [fm[b : b + 1] for fm in lat], ps[b], trs[b]) for b in range(imgs.shape[0])]
    x = unet_forward(coarse.unet, torch.cat(vols)).permute(0, 2, 3, 4, 1)
    if crop is not None:
        x0, x1, y0, y1 = crop
        x = x[:, x0:x1, y0:y1]
    return patch_upsample(coarse.head, x)


# ---- VAE encoder -------------------------------------------------------------------------------


def local_pairs(enc: Encoder, ijk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(query index, token index) of every pair the local window allows, per plane in query order.

    A query of plane (a, b) sees a token whose cell differs by at most `local-radius` on both of
    the plane's axes (the definition of `Encoder.local_mask`).
    """
    cfg = enc.cfg
    g, t = cfg.grid, cfg.triplane_size
    rad = int(cfg.enc["local-radius"])
    cell = torch.stack([ijk[:, a] // (g[a] // t[a]) for a in range(3)], dim=1)
    tok = torch.arange(ijk.shape[0])
    qs, ts = [], []
    base = 0
    for ax, bx in ((0, 1), (0, 2), (1, 2)):
        na, nb = t[ax], t[bx]
        for da in range(-rad, rad + 1):
            for db in range(-rad, rad + 1):
                a, b = cell[:, ax] + da, cell[:, bx] + db
                ok = (a >= 0) & (a < na) & (b >= 0) & (b < nb)
                qs.append(base + a[ok] * nb + b[ok])
                ts.append(tok[ok])
        base += na * nb
    return torch.cat(qs), torch.cat(ts)


def gather_attention(attn, xq: torch.Tensor, ctx: torch.Tensor, qi: torch.Tensor, ti: torch.Tensor) -> torch.Tensor:
    """Cross-attention restricted to the pairs (qi, ti): a softmax per query over its own tokens.

    Equal to the dense masked form: the per-query maximum is only a shift (taken without
    gradient, softmax does not depend on it), queries without a token give 0 before `to_out`.
    """
    nq, dim = xq.shape
    h = attn.heads
    dh = dim // h
    q = attn.to_q(xq).reshape(nq, h, dh)
    k = attn.to_k(ctx).reshape(-1, h, dh)
    v = attn.to_v(ctx).reshape(-1, h, dh)
    s = (q[qi] * k[ti]).sum(-1) * (dh**-0.5)  # [P, h]
    with torch.no_grad():
        m = torch.full((nq, h), float("-inf"), dtype=s.dtype).scatter_reduce(0, qi[:, None].expand(-1, h), s, "amax")
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    e = torch.exp(s - m[qi])
    den = torch.zeros(nq, h, dtype=s.dtype).index_add(0, qi, e)
    num = torch.zeros(nq, h, dh, dtype=s.dtype).index_add(0, qi, e[..., None] * v[ti])
    out = torch.where(den[..., None] > 0, num / den.clamp_min(torch.finfo(s.dtype).tiny)[..., None], torch.zeros_like(num))
    return attn.to_out(out.reshape(nq, dim))


def sdpa_attention(attn, xq: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
    """Global cross-attention through F.scaled_dot_product_attention (no logits kept)."""
    nq, dim = xq.shape
    h = attn.heads
    dh = dim // h
    if ctx.shape[0] == 0:
        return attn.to_out(torch.zeros_like(xq))
    q = attn.to_q(xq).reshape(nq, h, dh).transpose(0, 1)
    k = attn.to_k(ctx).reshape(-1, h, dh).transpose(0, 1)
    v = attn.to_v(ctx).reshape(-1, h, dh).transpose(0, 1)
    out = F.scaled_dot_product_attention(q[None], k[None], v[None])[0]
    return attn.to_out(out.transpose(0, 1).reshape(nq, dim))


def encode_mean(enc: Encoder, labels: torch.Tensor) -> torch.Tensor:
    """Labels [Gx, Gy, Gz] -> un-normalised latent [Nq, C], equal to `Encoder.forward`."""
    q0 = enc.initial_queries()
    tok, ijk = enc.tokens(labels)
    xq, ctx = enc.norm_q(q0), enc.norm_kv(tok)
    if enc.cfg.enc["attention"] == "local":
        qi, ti = local_pairs(enc, ijk)
        h1 = q0 + gather_attention(enc.attn, xq, ctx, qi, ti)
    else:
        h1 = q0 + sdpa_attention(enc.attn, xq, ctx)
    h2 = h1 + enc.ff(enc.norm_ff(h1))
    return enc.mean(h2)


# ---- VAE decoder -------------------------------------------------------------------------------


def decoder_scale(dec: Decoder) -> int:
    """Output voxels per sample cell along each axis (2 ^ number of upsamplers)."""
    return 2 ** len(dec.ups)


def decode_logits_crop(dec: Decoder, m: torch.Tensor, crop: tuple[int, int, int, int] | None = None) -> torch.Tensor:
    """Un-normalised latent [Nq, C] -> logits channels last [1, x, y, Gz, K] of sample cells [x0:x1, y0:y1].

    The point MLP and the 3x3x3 convs run on the whole sample grid (their receptive field
    crosses the crop's border); only the upsamplers and the head run on the crop.
    """
    f = dec.sample(m)
    for lin in dec.mlp:
        f = gelu(lin(f))
    x = to_ncdhw(f)
    for conv in dec.convs:
        x = gelu(conv(x))
    x = x.permute(0, 2, 3, 4, 1)
    if crop is not None:
        x0, x1, y0, y1 = crop
        x = x[:, x0:x1, y0:y1]
    for up in dec.ups:
        x = gelu(patch_upsample(up, x))
    return F.linear(x, dec.head.weight.flatten(1), dec.head.bias)


# ---- DiT ---------------------------------------------------------------------------------------


def _block(blk, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    sh1, sc1, g1, sh2, sc2, g2 = blk.adaLN_modulation(c)[:, None].chunk(6, dim=-1)
    y = blk.norm1(x) * (1 + sc1) + sh1
    b, n, dim = y.shape
    heads = blk.attn.heads
    q, k, v = blk.attn.qkv(y).reshape(b, n, 3, heads, dim // heads).permute(2, 0, 3, 1, 4)
    a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, dim)
    x = x + g1 * blk.attn.proj(a)
    return x + g2 * blk.mlp(blk.norm2(x) * (1 + sc2) + sh2)


def dit_velocity(dit: TriplaneDiT, x: torch.Tensor, cond: torch.Tensor, t: torch.Tensor, dt_base: torch.Tensor) -> torch.Tensor:
    """Canvases x, cond [B, Sh, Sw, C], t [B] in [0, 1], dt_base [B] -> velocity [B, Sh, Sw, C].

    Equal to `TriplaneDiT.forward` per sample (corner zeroed), attention through fused SDPA.
    """
    cfg = dit.cfg
    h, w, _ = cfg.triplane_size
    p, c = cfg.dit["patch"], cfg.channels
    sh, sw = cfg.canvas()
    th, tw = sh // p, sw // p
    b = x.shape[0]
    inp = torch.cat([x, cond], dim=-1).permute(0, 3, 1, 2)
    tok = dit.x_embed(inp).flatten(2).transpose(1, 2) + dit.pos_embed
    cvec = dit.t_embedder(t * 1000.0) + dit.d_embedder(dt_base)
    for blk in dit.blocks:
        tok = _block(blk, tok, cvec)
    shift, scale = dit.final_layer.adaLN_modulation(cvec)[:, None].chunk(2, dim=-1)
    y = dit.final_layer.linear(dit.final_layer.norm_final(tok) * (1 + scale) + shift)
    y = y.reshape(b, th, tw, p, p, c).permute(0, 1, 3, 2, 4, 5).reshape(b, sh, sw, c)
    return y * canvas_mask(cfg, y.dtype)


def canvas_mask(cfg, dtype=torch.float32) -> torch.Tensor:
    """[Sh, Sw, 1]: 1 on the three planes, 0 on the empty corner."""
    h, w, _ = cfg.triplane_size
    sh, sw = cfg.canvas()
    m = torch.ones(sh, sw, 1, dtype=dtype)
    m[h:, w:] = 0
    return m


__all__ = ["coarse_logits", "encode_mean", "decode_logits_crop", "dit_velocity", "canvas_mask", "from_ncdhw"]
