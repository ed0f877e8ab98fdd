"""Deterministic Gaussian noise keyed by (seed, frame id), bit-exact with the Rust
`flowssc_model::noise` (spec: docs/model-spec.md, section 6).

Only + - * / and sqrt on IEEE doubles are used (no libm transcendental), so the bits cannot
depend on the platform's math library.
"""

from __future__ import annotations

import math

import numpy as np

MASK = (1 << 64) - 1
GAMMA = 0x9E3779B97F4A7C15
LN2 = 0.6931471805599453
SQRT_HALF = 0.7071067811865476
FRAC_PI_2 = 1.5707963267948966

# c_k = c_(k-1) / k in f64, k = 0..25 (the same recurrence as in Rust).
_TAYLOR = [1.0]
for _k in range(1, 26):
    _TAYLOR.append(_TAYLOR[-1] / float(_k))


def mix64(z: int) -> int:
    """The SplitMix64 output mix."""
    z &= MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def ln_det(u: float) -> float:
    """Natural log of u in (0, 1) with basic arithmetic only."""
    m, e = math.frexp(u)
    if m < SQRT_HALF:
        m *= 2.0
        e -= 1
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = 1.0 / 23.0
    for n in range(21, 0, -2):
        p = p * s2 + 1.0 / float(n)
    return float(e) * LN2 + 2.0 * s * p


def cos_sin_turn(u: float) -> tuple[float, float]:
    """(cos, sin) of 2 pi u for u in [0, 1)."""
    x = 4.0 * u
    q = math.floor(x)
    a = (x - q) * FRAC_PI_2
    a2 = a * a
    t = _TAYLOR
    ps = t[25]
    pc = t[24]
    for n in range(11, -1, -1):
        sign = 1.0 if n % 2 == 0 else -1.0
        ps = ps * a2 + sign * t[2 * n + 1]
        pc = pc * a2 + sign * t[2 * n]
    s, c = a * ps, pc
    if q == 0:
        return c, s
    if q == 1:
        return -s, c
    if q == 2:
        return -c, -s
    return s, -c


class NoiseStream:
    """Standard normal float32 values for (seed, frame_id)."""

    def __init__(self, seed: int, frame_id: int):
        self.state = mix64(mix64(seed + GAMMA) ^ ((frame_id + GAMMA) & MASK))
        self.spare: float | None = None

    def next_u64(self) -> int:
        self.state = (self.state + GAMMA) & MASK
        return mix64(self.state)

    def uniform(self) -> float:
        return ((self.next_u64() >> 11) + 0.5) * (1.0 / 9007199254740992.0)

    def next_normal_f64(self) -> float:
        """Next value before rounding to f32."""
        if self.spare is not None:
            z1, self.spare = self.spare, None
            return z1
        u1 = self.uniform()
        u2 = self.uniform()
        r = math.sqrt(-2.0 * ln_det(u1))
        c, s = cos_sin_turn(u2)
        self.spare = r * s
        return r * c

    def normal(self, n: int) -> np.ndarray:
        """n consecutive values as float32 (round to nearest even)."""
        out = np.empty(n, dtype=np.float64)
        for i in range(n):
            out[i] = self.next_normal_f64()
        return out.astype(np.float32)


def canvas_noise(cfg, seed: int, frame_id: int) -> np.ndarray:
    """Initial sampler noise [Sh, Sw, C] with the corner zeroed."""
    h, w, d = cfg.triplane_size
    c = cfg.channels
    x = NoiseStream(seed, frame_id).normal((h + d) * (w + d) * c).reshape(h + d, w + d, c)
    x[h:, w:, :] = 0.0
    return x
