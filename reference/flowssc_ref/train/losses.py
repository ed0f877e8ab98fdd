"""SSC losses: class-weighted cross-entropy and the scene-class affinity terms (MonoScene's form).

All three ignore voxels whose target is 255 (unknown or `.invalid`). Logits are channels last
[..., K] (the layout the training forms in nets.py produce), targets [...] (long or u8).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .kitti import IGNORE

EPS = 1e-7


def class_weights(counts: np.ndarray) -> torch.Tensor:
    """MonoScene's CE weights 1 / ln(count + 0.001) from per-class voxel counts of the training set.

    A class with fewer than 2 voxels (absent from the training set) gets the weight of the rarest
    present class, so the formula never divides by ln(1) = 0 or goes negative.
    """
    counts = np.asarray(counts, np.float64)
    present = counts >= 2
    w = np.zeros_like(counts)
    w[present] = 1.0 / np.log(counts[present] + 0.001)
    w[~present] = w[present].max() if present.any() else 1.0
    return torch.tensor(w, dtype=torch.float32)


def _bce_to_one(x: torch.Tensor) -> torch.Tensor:
    """BCE(x, 1) = -ln x, clamped like F.binary_cross_entropy (log >= -100)."""
    return -torch.clamp(torch.log(x.clamp(min=0.0)), min=-100.0)


def ssc_loss(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, lam: dict) -> tuple[torch.Tensor, dict]:
    """lambda_ce CE + lambda_sem scal_sem + lambda_geo scal_geo over the voxels whose target is not 255.

    logits: channels last [..., K]; target: [...] (same leading shape). Returns (loss, parts).
    CE is weighted and averaged by the weights of the counted voxels (PyTorch's 'mean'); the
    affinity terms follow MonoScene's `sem_scal_loss` / `geo_scal_loss`.
    """
    k = logits.shape[-1]
    t = target.reshape(-1)
    keep = (t != IGNORE).nonzero()[:, 0]
    logp = torch.log_softmax(logits.reshape(-1, k).index_select(0, keep).float(), dim=-1)
    t = t.index_select(0, keep).long()
    w = weights.to(logp.dtype)[t]
    ce = -(w * logp.gather(1, t[:, None])[:, 0]).sum() / w.sum().clamp_min(EPS)
    p = logp.exp()
    sem = sem_scal(p, t) if lam["sem"] else ce.new_zeros(())
    geo = geo_scal(p, t) if lam["geo"] else ce.new_zeros(())
    total = lam["ce"] * ce + lam["sem"] * sem + lam["geo"] * geo
    return total, {"ce": float(ce.detach()), "sem": float(sem.detach()), "geo": float(geo.detach())}


def sem_scal(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Per-class precision, recall and specificity of the soft prediction p [V, K], each pushed to 1,
    averaged over the classes present in t [V]; all classes at once from per-class sums."""
    k = p.shape[1]
    onehot = F.one_hot(t, k).to(p.dtype)
    v = float(p.shape[0])
    n_k = onehot.sum(0)
    p_k = p.sum(0)
    hit = (p * onehot).sum(0)
    present = n_k > 0
    precision = _bce_to_one(hit / p_k.clamp_min(EPS)) * (p_k > 0)
    recall = _bce_to_one(hit / n_k.clamp_min(EPS))
    neg = v - n_k
    specificity = _bce_to_one((neg - p_k + hit) / neg.clamp_min(EPS)) * (neg > 0)
    per_class = (precision + recall + specificity) * present
    return per_class.sum() / present.sum().clamp_min(1)


def geo_scal(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Occupancy precision, recall and specificity of the soft prediction p [V, K] against t [V]."""
    empty = p[:, 0]
    occ_p = 1.0 - empty
    occ_t = (t != 0).to(p.dtype)
    hit = (occ_p * occ_t).sum()
    precision = hit / occ_p.sum().clamp_min(EPS)
    recall = hit / occ_t.sum().clamp_min(EPS)
    spec = ((1.0 - occ_t) * empty).sum() / (1.0 - occ_t).sum().clamp_min(EPS)
    return _bce_to_one(precision) + _bce_to_one(recall) + _bce_to_one(spec)
