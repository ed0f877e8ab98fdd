"""SemanticKITTI-layout files: labels, invalid masks, calibration, images (../shared/notes/semantickitti.md).

Every reader checks sizes and values and raises `DataError` naming the file, the field and what
was expected, so a broken root fails with a message a user can act on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATASET_GRID = (256, 256, 32)
VOXELS = 256 * 256 * 32
IGNORE = 255

# learning_map of semantic-kitti.yaml (original id -> class), SSC rule applied afterwards.
LEARNING_MAP = {
    0: 0, 1: 0, 10: 1, 11: 2, 13: 5, 15: 3, 16: 5, 18: 4, 20: 5, 30: 6, 31: 7, 32: 8, 40: 9,
    44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 52: 0, 60: 9, 70: 15, 71: 16, 72: 17, 80: 18, 81: 19,
    99: 0, 252: 1, 253: 7, 254: 6, 255: 8, 256: 5, 257: 5, 258: 4, 259: 5,
}
LEARNING_MAP_INV = np.array([0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81], np.uint16)
CLASS_NAMES = [
    "empty", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
    "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building", "fence",
    "vegetation", "trunk", "terrain", "pole", "traffic-sign",
]


class DataError(ValueError):
    """A data file that is missing, of the wrong size, or holds a value out of its definition."""


def _ssc_lut() -> np.ndarray:
    """Original id -> class index, 255 for ignored ids (SSC rule), 254 for ids the yaml lacks."""
    lut = np.full(65536, 254, np.uint8)
    for raw, cls in LEARNING_MAP.items():
        lut[raw] = cls if (cls != 0 or raw == 0) else IGNORE
    return lut


SSC_LUT = _ssc_lut()


def read_labels(path: Path) -> np.ndarray:
    """`.label` (2,097,152 little-endian uint16 original ids) -> class indices [256, 256, 32] u8, 255 ignored."""
    raw = _read_exact(path, 2 * VOXELS, "2,097,152 uint16 voxel labels (4,194,304 bytes)")
    ids = np.frombuffer(raw, "<u2")
    cls = SSC_LUT[ids]
    bad = np.flatnonzero(cls == 254)
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{path}: voxel {i} holds original label id {int(ids[i])}, which semantic-kitti.yaml's learning_map does not define ({bad.size} such voxels)")
    return cls.reshape(DATASET_GRID)


def read_bits(path: Path) -> np.ndarray:
    """Bit-packed voxel mask (`.invalid`, `.bin`; MSB first) -> bool [256, 256, 32]."""
    raw = _read_exact(path, VOXELS // 8, "262,144 bytes of bit-packed voxels")
    return np.unpackbits(np.frombuffer(raw, np.uint8)).astype(bool).reshape(DATASET_GRID)


def write_labels(path: Path, classes: np.ndarray) -> None:
    """Class indices [256, 256, 32] (0-19) -> `.label` of original ids, as `flowssc` writes."""
    if classes.shape != DATASET_GRID or classes.max(initial=0) > 19:
        raise DataError(f"{path}: prediction must be class indices 0-19 of shape {DATASET_GRID}, got {classes.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    LEARNING_MAP_INV[classes.reshape(-1)].astype("<u2").tofile(path)


def read_target(voxels: Path, frame: str) -> np.ndarray:
    """Ground truth of one frame: classes with `.invalid` voxels (when the file exists) set to 255."""
    labels = read_labels(voxels / f"{frame}.label").copy()
    inv = voxels / f"{frame}.invalid"
    if inv.exists():
        labels[read_bits(inv)] = IGNORE
    return labels


def read_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """`calib.txt` -> (P2 [3, 4], Tr [3, 4]) f64, checked finite with positive focal lengths."""
    if not path.is_file():
        raise DataError(f"{path}: calibration file missing (expected KITTI calib.txt with P2 and Tr)")
    rows = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        key, _, vals = line.partition(":")
        try:
            rows[key.strip()] = np.array([float(v) for v in vals.split()], np.float64)
        except ValueError as e:
            raise DataError(f"{path}:{n}: field {key.strip()}: {e}") from None
    out = []
    for key in ("P2", "Tr"):
        if key not in rows:
            raise DataError(f"{path}: field {key} missing (expected 12 numbers)")
        if rows[key].size != 12 or not np.isfinite(rows[key]).all():
            raise DataError(f"{path}: field {key}: expected 12 finite numbers, got {rows[key].size} values {rows[key].tolist()}")
        out.append(rows[key].reshape(3, 4))
    p2 = out[0]
    if not (p2[0, 0] > 0 and p2[1, 1] > 0):
        raise DataError(f"{path}: field P2: focal lengths fx = {p2[0, 0]}, fy = {p2[1, 1]}, expected > 0")
    return p2, out[1]


def read_image(path: Path) -> np.ndarray:
    """PNG -> u8 RGB [H, W, 3]."""
    from PIL import Image

    if not path.is_file():
        raise DataError(f"{path}: camera image missing")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), np.uint8).copy()
    except OSError as e:
        raise DataError(f"{path}: not a readable image: {e}") from None


def _read_exact(path: Path, size: int, what: str) -> bytes:
    if not path.is_file():
        raise DataError(f"{path}: file missing (expected {what})")
    raw = path.read_bytes()
    if len(raw) != size:
        raise DataError(f"{path}: {len(raw):,} bytes, expected {what}")
    return raw


def downsample(labels: np.ndarray, dims: tuple[int, int, int] | list[int]) -> np.ndarray:
    """SSCNet block rule to a coarser grid (same as `flowssc_model::grid_map::downsample`)."""
    dims = tuple(dims)
    if tuple(labels.shape) == dims:
        return labels
    f = [s // d for s, d in zip(labels.shape, dims)]
    if any(s != d * k for s, d, k in zip(labels.shape, dims, f)):
        raise DataError(f"grid {labels.shape} cannot be downsampled to {dims}")
    blocks = labels.reshape(dims[0], f[0], dims[1], f[1], dims[2], f[2]).transpose(0, 2, 4, 1, 3, 5).reshape(*dims, -1)
    block = blocks.shape[-1]
    counts = np.stack([(blocks == c).sum(-1) for c in range(20)] + [(blocks == IGNORE).sum(-1)], axis=-1)
    empty, ignore = counts[..., 0], counts[..., 20]
    best = 1 + np.argmax(counts[..., 1:20], axis=-1)  # first maximum: ties to the lowest class
    mostly_free = 20 * (empty + ignore) > 19 * block
    out = np.where(mostly_free, np.where(empty > ignore, 0, IGNORE), best)
    return out.astype(np.uint8)


def upsample_nearest(labels: np.ndarray, dims=DATASET_GRID) -> np.ndarray:
    """Nearest-neighbour upsampling of a model-grid prediction to the dataset grid (as `flowssc` writes)."""
    f = [d // s for s, d in zip(labels.shape, dims)]
    return np.repeat(np.repeat(np.repeat(labels, f[0], 0), f[1], 1), f[2], 2)
