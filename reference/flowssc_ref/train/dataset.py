"""Frames of a KITTI-layout root, the split by sequence, augmentation, and the per-stage datasets."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..coarse import preprocess
from ..config import Config
from .kitti import DataError, downsample, read_calib, read_image, read_target

VALIDATION_SEQUENCES = ("08",)


@dataclass(frozen=True)
class Frame:
    """One labelled frame: sequence, frame number (6 digits) and the root it lives in."""

    root: Path
    sequence: str
    frame: str

    @property
    def seq_dir(self) -> Path:
        return self.root / "sequences" / self.sequence

    @property
    def key(self) -> str:
        return f"{self.sequence}/{self.frame}"


def find_frames(root: Path, sequences: list[str] | None = None, need_images: bool = True) -> list[Frame]:
    """Every frame with a `voxels/NNNNNN.label` (and, when asked, its image and calib), sorted."""
    seq_root = root / "sequences"
    if not seq_root.is_dir():
        raise DataError(f"{root}: no sequences/ folder (expected a SemanticKITTI-layout root: sequences/SS/{{image_2,voxels,calib.txt}})")
    frames = []
    for seq in sorted(p.name for p in seq_root.iterdir() if p.is_dir()):
        if sequences is not None and seq not in sequences:
            continue
        vox = seq_root / seq / "voxels"
        labels = sorted(vox.glob("*.label")) if vox.is_dir() else []
        if need_images and labels and not (seq_root / seq / "calib.txt").is_file():
            raise DataError(f"{seq_root / seq / 'calib.txt'}: calibration file missing (sequence {seq} has voxel labels)")
        for lab in labels:
            if need_images and not (seq_root / seq / "image_2" / f"{lab.stem}.png").is_file():
                raise DataError(f"{seq_root / seq / 'image_2' / (lab.stem + '.png')}: camera image missing for voxel labels {lab}")
            frames.append(Frame(root, seq, lab.stem))
    if sequences is not None:
        missing = sorted(set(sequences) - {f.sequence for f in frames})
        if missing:
            raise DataError(f"{root}: sequences {missing} have no voxels/*.label files")
    if not frames:
        raise DataError(f"{root}: no voxels/*.label files under sequences/*/voxels (a root without voxel labels cannot be trained on)")
    return frames


def split(root: Path, train: list[str] | None, val: list[str] | None, need_images: bool = True) -> tuple[list[Frame], list[Frame]]:
    """(train, val) frames; default: validation = sequence 08, training = every other sequence."""
    every = find_frames(root, None, need_images)
    seqs = sorted({f.sequence for f in every})
    val = list(val) if val is not None else [s for s in VALIDATION_SEQUENCES if s in seqs]
    train = list(train) if train is not None else [s for s in seqs if s not in val]
    if not train:
        raise DataError(f"{root}: no training sequences left (found {seqs}, validation {val}); pass --train-seqs")
    pick = lambda names: [f for f in every if f.sequence in names]  # noqa: E731
    for name in train + val:
        if name not in seqs:
            raise DataError(f"{root}: sequence {name} has no voxels/*.label files (found {seqs})")
    return pick(train), pick(val)


# ---- augmentation ------------------------------------------------------------------------------

# The eight symmetries of the square XY plane: (flip x, flip y, swap x/y). Code 0 is the identity,
# code 1 the left-right mirror (y -> -y) that a horizontally flipped camera image shows.
DIHEDRAL = [(fx, fy, sw) for sw in (False, True) for fx in (False, True) for fy in (False, True)]
MIRROR_Y = 1


def transform_grid(grid: np.ndarray, code: int) -> np.ndarray:
    """Applies symmetry `code` (index into DIHEDRAL) to a grid [X, Y, Z, ...]."""
    fx, fy, sw = DIHEDRAL[code]
    if sw:
        grid = grid.swapaxes(0, 1)
    if fx:
        grid = grid[::-1]
    if fy:
        grid = grid[:, ::-1]
    return np.ascontiguousarray(grid)


def allowed_codes(cfg: Config, count: int) -> list[int]:
    """The first `count` symmetries usable for this config (swaps need square XY grids/triplanes)."""
    square = cfg.grid[0] == cfg.grid[1] and cfg.triplane_size[0] == cfg.triplane_size[1]
    codes = [0, MIRROR_Y, 2, 3] + ([4, 5, 6, 7] if square else [])
    if count < 1 or count > len(codes):
        raise ValueError(f"--augment must be 1..{len(codes)} for config {cfg.name}, got {count}")
    return codes[:count]


def flip_image_calib(rgb: np.ndarray, p2: np.ndarray, tr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal image flip with the matching calibration for a grid mirrored in y.

    A point (x, y, z) of the mirrored scene is the point (x, -y, z) of the original, seen at
    column W - 1 - u: so Tr' = Tr diag(1, -1, 1) (rotation part) and P2' = F P2 with F mapping
    u -> W - 1 - u in homogeneous pixels. Exact for any calibration, centred or not.
    """
    w = rgb.shape[1]
    flip_u = np.array([[-1.0, 0.0, w - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    tr2 = tr.copy()
    tr2[:, 1] = -tr2[:, 1]
    return np.ascontiguousarray(rgb[:, ::-1]), flip_u @ p2, tr2


# ---- datasets ----------------------------------------------------------------------------------


def model_target(cfg: Config, frame: Frame) -> np.ndarray:
    """Ground truth at the model grid (SSCNet downsampling when the grid is coarser)."""
    return downsample(read_target(frame.seq_dir / "voxels", frame.frame), cfg.grid)


class CoarseFrames(torch.utils.data.Dataset):
    """Item (index, flip, n) -> network image, adapted P, Tr, target at the model grid."""

    def __init__(self, cfg: Config, frames: list[Frame]):
        self.cfg, self.frames = cfg, frames
        self._calib: dict[Path, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def calib(self, fr: Frame) -> tuple[np.ndarray, np.ndarray]:
        if fr.seq_dir not in self._calib:
            self._calib[fr.seq_dir] = read_calib(fr.seq_dir / "calib.txt")
        return self._calib[fr.seq_dir]

    def __getitem__(self, key: tuple[int, int, int]) -> dict:
        index, flip, n = key
        fr = self.frames[index]
        p2, tr = self.calib(fr)
        rgb = read_image(fr.seq_dir / "image_2" / f"{fr.frame}.png")
        target = model_target(self.cfg, fr)
        if flip:
            rgb, p2, tr = flip_image_calib(rgb, p2, tr)
            target = transform_grid(target, MIRROR_Y)
        img, p = preprocess(rgb, p2, self.cfg)
        return {"img": img, "p": p, "tr": tr, "target": torch.from_numpy(target), "key": fr.key, "flip": flip, "n": n}


class GridFrames(torch.utils.data.Dataset):
    """Item (index, symmetry code, n) -> ground-truth grid at the model grid, transformed."""

    def __init__(self, cfg: Config, frames: list[Frame]):
        self.cfg, self.frames = cfg, frames

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, key: tuple[int, int, int]) -> dict:
        index, code, n = key
        target = transform_grid(model_target(self.cfg, self.frames[index]), code)
        return {"target": torch.from_numpy(target), "key": self.frames[index].key, "code": code, "n": n}


class LatentPairs(torch.utils.data.Dataset):
    """Item (row, 0, n) of the latent cache -> (target canvas, condition canvas); given the frames
    the cache was made from, also the row's ground-truth labels at the model grid (`labels`,
    under the row's symmetry), for the DiT's decoded loss."""

    def __init__(self, cache_dir: Path, part: str, cfg: Config | None = None, frames: list[Frame] | None = None):
        self.target = np.load(cache_dir / f"{part}_target.npy", mmap_mode="r")
        self.cond = np.load(cache_dir / f"{part}_cond.npy", mmap_mode="r")
        self.cfg, self.truth = cfg, None
        if frames is not None:
            index = json.loads((cache_dir / "index.json").read_text())[part]
            by_key = {f.key: f for f in frames}
            missing = sorted({r["key"] for r in index if r["key"] not in by_key})
            if missing:
                raise DataError(f"{cache_dir / 'index.json'}: {part} rows of frames {missing[:3]} are not in --data (the latents were cached from another root)")
            self.truth = [(by_key[r["key"]], int(r["code"])) for r in index]

    def __len__(self) -> int:
        return self.target.shape[0]

    def __getitem__(self, key: tuple[int, int, int]) -> dict:
        row, _, n = key
        item = {"x1": torch.from_numpy(np.array(self.target[row])), "cond": torch.from_numpy(np.array(self.cond[row])), "row": row, "n": n}
        if self.truth is not None:
            frame, code = self.truth[row]
            item["labels"] = torch.from_numpy(np.ascontiguousarray(transform_grid(model_target(self.cfg, frame), code)))
        return item


def degrade(labels: np.ndarray, factor: int = 4) -> np.ndarray:
    """A stand-in for another SSC method's prediction: the ground truth (255 -> empty) at 1/factor
    resolution by the SSCNet rule, brought back by nearest neighbour (blocky shapes, thin and
    small things lost). Deterministic; used for the universal-refiner rows of training and evaluation."""
    g = np.where(labels == 255, 0, labels).astype(np.uint8)
    small = tuple(max(1, n // factor) for n in g.shape)
    coarse = downsample(g, small)
    coarse[coarse == 255] = 0
    f = [n // s for n, s in zip(g.shape, small)]
    return np.repeat(np.repeat(np.repeat(coarse, f[0], 0), f[1], 1), f[2], 2)


def check_frame(cfg: Config, fr: Frame) -> None:
    """Reads one frame fully (labels, invalid, calib, image) so a bad file fails before training."""
    read_calib(fr.seq_dir / "calib.txt")
    model_target(cfg, fr)
    read_image(fr.seq_dir / "image_2" / f"{fr.frame}.png")
