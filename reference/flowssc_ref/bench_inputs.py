"""Inputs of the side-by-side benchmark (`bench_peers`): a KITTI frame, label files, the thinned
encoder grid, config variants, and the `flowssc` binary with its `--timings-json` runs.

Only the standard library and numpy: PNG decoding is written here (8-bit RGB/RGBA,
non-interlaced, as KITTI's `image_2` frames are) so that the reference needs no image library.
"""

from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np

from .config import REPO, Config

# Original SemanticKITTI ids by class index (learning_map_inv), as `flowssc infer` writes them.
ORIGINAL_IDS = (0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81)
DATASET_GRID = (256, 256, 32)


def read_png(path: Path) -> np.ndarray:
    """An 8-bit RGB or RGBA non-interlaced PNG as u8 [H, W, 3]."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    if header is None:
        raise ValueError(f"{path}: no IHDR chunk")
    width, height, depth, colour, _, _, interlace = header
    if depth != 8 or colour not in (2, 6) or interlace != 0:
        raise ValueError(f"{path}: expected 8-bit RGB/RGBA non-interlaced, found depth {depth}, colour type {colour}, interlace {interlace}")
    bpp = 3 if colour == 2 else 4
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(height, width * bpp + 1)
    out = np.zeros((height, width * bpp), np.uint8)
    prev = np.zeros(width * bpp, np.uint8)
    for y in range(height):
        kind, row = raw[y, 0], raw[y, 1:]
        if kind == 0:
            cur = row.copy()
        elif kind == 1:  # Sub: a running sum per channel, mod 256
            cur = np.cumsum(row.reshape(width, bpp), axis=0, dtype=np.uint8).reshape(-1)
        elif kind == 2:  # Up
            cur = row + prev
        elif kind in (3, 4):
            cur = _unfilter_sequential(kind, row, prev, bpp)
        else:
            raise ValueError(f"{path}: row {y} has unknown filter type {kind}")
        out[y], prev = cur, cur
    return out.reshape(height, width, bpp)[:, :, :3].copy()


def _unfilter_sequential(kind: int, row: np.ndarray, prev: np.ndarray, bpp: int) -> np.ndarray:
    """Average (3) and Paeth (4) filters, which depend on the reconstructed left neighbour."""
    cur, up = bytearray(row.tobytes()), prev.tobytes()
    for i in range(len(cur)):
        left = cur[i - bpp] if i >= bpp else 0
        if kind == 3:
            cur[i] = (cur[i] + ((left + up[i]) >> 1)) & 0xFF
        else:
            ul = up[i - bpp] if i >= bpp else 0
            p = left + up[i] - ul
            pa, pb, pc = abs(p - left), abs(p - up[i]), abs(p - ul)
            pred = left if pa <= pb and pa <= pc else (up[i] if pb <= pc else ul)
            cur[i] = (cur[i] + pred) & 0xFF
    return np.frombuffer(bytes(cur), np.uint8)


def read_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(P2, Tr) as f64 [3, 4] from a KITTI odometry `calib.txt`."""
    rows = {}
    for line in Path(path).read_text().splitlines():
        key, _, rest = line.partition(":")
        if rest.strip():
            rows[key.strip()] = np.array([float(v) for v in rest.split()], np.float64)
    for key in ("P2", "Tr"):
        if key not in rows or rows[key].size != 12:
            raise ValueError(f"{path}: expected a `{key}:` row of 12 numbers")
    return rows["P2"].reshape(3, 4), rows["Tr"].reshape(3, 4)


def read_label_classes(path: Path) -> np.ndarray:
    """A `.label` of original ids (u16, dataset grid) as class indices u8 [256, 256, 32]."""
    ids = np.fromfile(path, "<u2")
    if ids.size != math.prod(DATASET_GRID):
        raise ValueError(f"{path}: expected {math.prod(DATASET_GRID)} labels, found {ids.size}")
    lut = np.full(1 << 16, 255, np.uint8)
    lut[list(ORIGINAL_IDS)] = np.arange(len(ORIGINAL_IDS), dtype=np.uint8)
    classes = lut[ids]
    if (classes == 255).any():
        raise ValueError(f"{path}: id {int(ids[classes == 255][0])} is not an original SemanticKITTI id")
    return classes.reshape(DATASET_GRID)


def write_npy_u8(path: Path, grid: np.ndarray) -> None:
    """A C-order u8 grid as `.npy` (what `--coarse-from` reads as class indices)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, np.ascontiguousarray(grid, np.uint8))


def factors(cfg: Config) -> tuple[int, int, int]:
    """Dataset-grid voxels per model-grid voxel along each axis."""
    return tuple(d // g for d, g in zip(DATASET_GRID, cfg.grid))


def to_model_grid(dataset: np.ndarray, cfg: Config) -> np.ndarray:
    """Nearest-upsampled dataset-grid labels back to the model grid (one voxel per block)."""
    fx, fy, fz = factors(cfg)
    return np.ascontiguousarray(dataset[::fx, ::fy, ::fz])


def to_dataset_grid(model: np.ndarray, cfg: Config) -> np.ndarray:
    """Model-grid labels nearest-upsampled to the dataset grid (as `flowssc infer` writes them)."""
    out = model
    for axis, f in enumerate(factors(cfg)):
        out = np.repeat(out, f, axis=axis)
    return np.ascontiguousarray(out)


def thin(labels: np.ndarray, tokens: int) -> tuple[np.ndarray, int]:
    """Keeps every k-th non-empty voxel (C order; k = ceil(found / tokens)), empties the rest.
    Returns the thinned grid and k: the encoder's cost grows with the token count."""
    flat = labels.reshape(-1)
    occupied = np.flatnonzero((flat != 0) & (flat != 255))
    k = max(1, math.ceil(occupied.size / max(tokens, 1)))
    out = np.zeros_like(flat)
    keep = occupied[::k]
    out[keep] = flat[keep]
    return out.reshape(labels.shape), k


def token_count(labels: np.ndarray) -> int:
    """Non-empty voxels (the encoder's tokens)."""
    return int(((labels != 0) & (labels != 255)).sum())


def config_variant(cfg_name: str, attention: str, out_dir: Path) -> Path:
    """A copy of the model config TOML with `vae.encoder.attention` set to `attention`."""
    src = REPO / "config" / "models" / f"{cfg_name}.toml" if "/" not in cfg_name and not cfg_name.endswith(".toml") else Path(cfg_name)
    text, n = re.subn(r'(?m)^attention\s*=\s*"(local|global)"', f'attention = "{attention}"', src.read_text())
    if n != 1:
        raise ValueError(f"{src}: expected one `attention = ...` line, found {n}")
    path = out_dir / f"{src.stem}-{attention}.toml"
    path.write_text(text)
    return path


def find_flowssc() -> Path:
    """Builds `flowssc` in release (`cargo build`, honours CARGO_TARGET_DIR) and returns its path."""
    proc = subprocess.run(
        ["cargo", "build", "--release", "-p", "flowssc", "--bin", "flowssc", "--message-format=json"],
        cwd=REPO, check=True, stdout=subprocess.PIPE, text=True,
    )
    for line in proc.stdout.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and msg.get("executable") and msg["target"]["name"] == "flowssc":
            return Path(msg["executable"])
    raise RuntimeError("cargo build did not report the flowssc executable")


def run_flowssc(binary: Path, args: list[str], json_path: Path) -> dict:
    """Runs `flowssc infer ARGS --timings-json FILE` and returns the parsed report."""
    cmd = [str(binary), "infer", *args, "--timings-json", str(json_path)]
    proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")
    return json.loads(json_path.read_text())
