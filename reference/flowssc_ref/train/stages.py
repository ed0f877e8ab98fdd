"""The three trained stages (coarse, vae, dit) and the latent cache between them."""

from __future__ import annotations

import contextlib
import copy
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ..common import compose_canvas, decompose_canvas
from ..config import Config
from ..model import FlowSSC
from ..noise import canvas_noise
from . import nets
from .dataset import CoarseFrames, Frame, GridFrames, LatentPairs, allowed_codes, degrade, model_target, transform_grid
from .kitti import DATASET_GRID, read_labels, upsample_nearest
from .losses import class_weights, ssc_loss
from .metrics import SscMetric

TRAINED_STAGES = ("coarse", "vae", "dit")


def dataset_grid_target(frame: Frame) -> np.ndarray:
    """Ground truth at the dataset grid (what `flowssc eval` scores against)."""
    from .kitti import read_target

    return read_target(frame.seq_dir / "voxels", frame.frame)


def score(cfg: Config, preds: list[np.ndarray], frames: list[Frame]) -> dict:
    """Official SSC metric of model-grid predictions, upsampled to the dataset grid like `flowssc`."""
    m = SscMetric()
    for pred, fr in zip(preds, frames):
        m.add(upsample_nearest(pred, DATASET_GRID), dataset_grid_target(fr))
    return m.result()


def class_counts(cfg: Config, frames: list[Frame], cache: Path) -> np.ndarray:
    """Voxel count per class over the training frames at the model grid (cached in `cache`)."""
    key = {"config": cfg.name, "grid": cfg.grid, "frames": [f"{f.root}:{f.key}" for f in frames]}
    if cache.exists():
        saved = json.loads(cache.read_text())
        if saved["key"] == key:
            return np.array(saved["counts"], np.float64)
    counts = np.zeros(20, np.int64)
    for fr in frames:
        t = model_target(cfg, fr)
        counts += np.bincount(t[t != 255].reshape(-1), minlength=20)[:20]
    cache.write_text(json.dumps({"key": key, "counts": counts.tolist()}))
    return counts.astype(np.float64)


def _lambdas(opts: dict) -> dict:
    return {"ce": float(opts["lambda_ce"]), "sem": float(opts["lambda_sem"]), "geo": float(opts["lambda_geo"])}


def _crop(gen: torch.Generator, size: int, frac: float) -> tuple[int, int]:
    n = max(1, int(round(size * frac)))
    o = int(torch.randint(0, size - n + 1, (1,), generator=gen)) if n < size else 0
    return o, o + n


class PlainStage:
    """The loop's optional hooks, for stages that keep no state besides the model and optimiser."""

    def after_step(self, step: int) -> None:
        pass

    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, s: dict) -> None:
        pass


class CoarseStage(PlainStage):
    """Image -> labels: class-weighted CE + scal_sem + scal_geo, horizontal flips."""

    name = "coarse"

    def __init__(self, cfg: Config, train: list[Frame], val: list[Frame], opts: dict, out: Path):
        torch.manual_seed(int(opts["seed"]))
        self.cfg, self.opts, self.val = cfg, opts, val[: int(opts["val_frames"])]
        self.model = FlowSSC(cfg).coarse
        init_from(self.model, opts.get("init"), "coarse")
        self.dataset = CoarseFrames(cfg, train)
        self.codes = [0, 1] if opts["augment"] > 1 else [0]
        self.weights = class_weights(class_counts(cfg, train, out.parent / "class_counts.json"))
        self.lam = _lambdas(opts)

    def sample_loss(self, item: dict, gen: torch.Generator, step: int):
        crop = None
        target = item["target"]
        if float(self.opts["crop"]) < 1.0:
            lx, ly, _ = self.cfg.coarse["lift-grid"]
            x0, x1 = _crop(gen, lx, float(self.opts["crop"]))
            y0, y1 = _crop(gen, ly, float(self.opts["crop"]))
            crop, s = (x0, x1, y0, y1), self.cfg.grid[0] // lx
            target = target[x0 * s : x1 * s, y0 * s : y1 * s]
        logits = nets.coarse_logits(self.model, item["img"][None], [item["p"]], [item["tr"]], crop)
        return ssc_loss(logits, target[None], self.weights, self.lam)

    @torch.no_grad()
    def predict(self, frames: list[Frame]) -> list[np.ndarray]:
        ds = CoarseFrames(self.cfg, frames)
        was = self.model.training
        self.model.eval()
        out = []
        for i in range(len(frames)):
            it = ds[(i, 0, 0)]
            out.append(nets.coarse_logits(self.model, it["img"][None], [it["p"]], [it["tr"]]).argmax(-1)[0].to(torch.uint8).numpy())
        self.model.train(was)
        return out

    def validate(self, step: int) -> dict:
        return flat_scores(score(self.cfg, self.predict(self.val), self.val))


class VaeStage(PlainStage):
    """Ground-truth grid -> latent -> grid: the same three SSC terms, decoder on XY sub-volumes."""

    name = "vae"

    def __init__(self, cfg: Config, train: list[Frame], val: list[Frame], opts: dict, out: Path):
        torch.manual_seed(int(opts["seed"]) + 1)
        self.cfg, self.opts, self.val = cfg, opts, val[: int(opts["val_frames"])]
        self.model = FlowSSC(cfg).vae
        init_from(self.model, opts.get("init"), "vae")
        self.model.latent_mean.requires_grad_(False)
        self.model.latent_std.requires_grad_(False)
        self.dataset = GridFrames(cfg, train)
        self.codes = allowed_codes(cfg, int(opts["augment"]))
        self.weights = class_weights(class_counts(cfg, train, out.parent / "class_counts.json"))
        self.lam = _lambdas(opts)
        self.kl = float(opts.get("kl", 0.0))
        # Decoder only: the encoder (so the latent space, its statistics and a DiT trained on
        # it) stays exactly as `init` had it.
        self.freeze_encoder = bool(opts.get("freeze_encoder", False))
        if self.freeze_encoder:
            self.model.encoder.requires_grad_(False)

    def sample_loss(self, item: dict, gen: torch.Generator, step: int):
        target = item["target"]
        with torch.no_grad() if self.freeze_encoder else contextlib.nullcontext():
            z = nets.encode_mean(self.model.encoder, target)
        sx, sy, _ = self.cfg.dec["sample-size"]
        frac = float(self.opts["crop"])
        x0, x1 = _crop(gen, sx, frac)
        y0, y1 = _crop(gen, sy, frac)
        s = nets.decoder_scale(self.model.decoder)
        logits = nets.decode_logits_crop(self.model.decoder, z, (x0, x1, y0, y1))
        loss, parts = ssc_loss(logits, target[x0 * s : x1 * s, y0 * s : y1 * s][None], self.weights, self.lam)
        if self.kl:
            reg = 0.5 * (z**2).mean()
            loss = loss + self.kl * reg
            parts["latent_l2"] = float(reg.detach())
        return loss, parts

    @torch.no_grad()
    def reconstruct(self, frames: list[Frame]) -> list[np.ndarray]:
        out = []
        for fr in frames:
            t = torch.from_numpy(model_target(self.cfg, fr))
            z = nets.encode_mean(self.model.encoder, t)
            out.append(nets.decode_logits_crop(self.model.decoder, z).argmax(-1)[0].to(torch.uint8).numpy())
        return out

    def validate(self, step: int) -> dict:
        return flat_scores(score(self.cfg, self.reconstruct(self.val), self.val))


def flat_scores(r: dict) -> dict:
    """Metric dict with the per-class IoUs under `iou_<class>` keys (for the JSONL log)."""
    out = {k: float(v) for k, v in r.items() if k != "class_iou"}
    out.update({f"iou_{k}": float(v) for k, v in r["class_iou"].items()})
    return out


# ---- latents -------------------------------------------------------------------------------------


def canvas_of(cfg: Config, z: torch.Tensor) -> np.ndarray:
    return compose_canvas(z, cfg.triplane_size).numpy().astype(np.float32)


def read_external(cfg: Config, root: Path, fr: Frame) -> np.ndarray:
    """Another method's prediction `ROOT/sequences/SS/predictions/NNNNNN.label` (original ids) at the model grid."""
    from .kitti import downsample

    path = root / "sequences" / fr.sequence / "predictions" / f"{fr.frame}.label"
    lab = read_labels(path)
    lab[lab == 255] = 0
    return downsample(lab, cfg.grid)


@torch.no_grad()
def build_latents(cfg: Config, model: FlowSSC, train: list[Frame], val: list[Frame], opts: dict, out: Path) -> dict:
    """Encodes every frame's ground truth (target) and coarse prediction (condition) under each
    augmentation (with `universal`, also a degraded ground truth as a second condition), sets vae.latent_mean / latent_std from the training targets, and writes the
    normalised canvases as {train,val}_{target,cond}.npy [N, Sh, Sw, C] plus index.json."""
    codes = allowed_codes(cfg, int(opts["augment"]))
    coarse_from = opts.get("coarse_from")
    universal = bool(opts.get("universal", False))
    model.eval()
    raw: dict[str, list] = {}
    index: dict[str, list] = {}
    cds = CoarseFrames(cfg, train + val)
    t0 = __import__("time").time()
    for part, frames, part_codes in (("train", train, codes), ("val", val, [0])):
        tg, cd, idx = [], [], []
        for i, fr in enumerate(frames):
            gt = model_target(cfg, fr)
            if coarse_from:
                pred = read_external(cfg, Path(coarse_from), fr)
            else:
                it = cds[((train + val).index(fr), 0, 0)]
                pred = nets.coarse_logits(model.coarse, it["img"][None], [it["p"]], [it["tr"]]).argmax(-1)[0].to(torch.uint8).numpy()
            for code in part_codes:
                target = nets.encode_mean(model.vae.encoder, torch.from_numpy(transform_grid(gt, code)))
                tg.append(target)
                cd.append(nets.encode_mean(model.vae.encoder, torch.from_numpy(transform_grid(pred, code))))
                idx.append({"key": fr.key, "code": code, "cond": "coarse-from" if coarse_from else "coarse"})
            if universal and part == "train":
                # One more condition per frame: a degraded ground truth (another method's stand-in).
                tg.append(tg[-len(part_codes)])
                cd.append(nets.encode_mean(model.vae.encoder, torch.from_numpy(degrade(gt))))
                idx.append({"key": fr.key, "code": 0, "cond": "degraded"})
            if (i + 1) % 10 == 0 or i + 1 == len(frames):
                print(f"latents {part}: {i + 1}/{len(frames)} frames, {__import__('time').time() - t0:.0f} s", file=sys.stderr, flush=True)
        raw[part] = [tg, cd]
        index[part] = idx
    allz = torch.cat(raw["train"][0], 0)
    mean, std = allz.mean(0), allz.std(0).clamp_min(1e-6)
    model.vae.latent_mean.copy_(mean)
    model.vae.latent_std.copy_(std)
    for part, (tg, cd) in raw.items():
        for name, zs in (("target", tg), ("cond", cd)):
            arr = np.lib.format.open_memmap(out / f"{part}_{name}.npy", mode="w+", dtype=np.float32, shape=(len(zs), *cfg.canvas(), cfg.channels))
            for r, z in enumerate(zs):
                arr[r] = canvas_of(cfg, (z - mean) / std)
            arr.flush()
            del arr
    (out / "index.json").write_text(json.dumps(index))
    from safetensors.torch import save_file

    save_file({"vae.latent_mean": mean.contiguous(), "vae.latent_std": std.contiguous()}, str(out / "stats.safetensors"))
    return {"train_rows": len(index["train"]), "val_rows": len(index["val"]), "codes": codes, "coarse_from": coarse_from or "", "universal": universal}


# ---- DiT -----------------------------------------------------------------------------------------


class DitStage:
    """Shortcut flow matching on the cached latents, conditioned on the coarse latent.

    With `decoded` > 0, a share `decoded_share` of the samples also gets the decoded loss: the
    one-step sample x0 + v(x0, t = 0, d = 1) decoded by the frozen VAE decoder (on a `crop`
    sub-volume) and scored against the ground truth with the SSC loss of the other stages
    (`decoded_class_weights = false`: its cross-entropy unweighted, so that where the one-step
    sample is unsure the decoder is not pushed towards occupied voxels).
    """

    name = "dit"

    def __init__(self, cfg: Config, model: FlowSSC, train: list[Frame], val: list[Frame], cache: Path, opts: dict):
        torch.manual_seed(int(opts["seed"]) + 2)
        self.cfg, self.opts, self.full = cfg, opts, model
        self.model = model.dit
        init_from(self.model, opts.get("init"), "dit")
        warm_start(self.model, opts.get("warm_start"), "dit")
        self.ema = copy.deepcopy(self.model).requires_grad_(False)
        self.decoded = float(opts.get("decoded", 0.0))
        self.decoded_share = float(opts.get("decoded_share", 0.25))
        if self.decoded:
            model.vae.requires_grad_(False)
            weighted = bool(opts.get("decoded_class_weights", True))
            counts = class_counts(cfg, train, cache.parent / "class_counts.json")
            self.weights = class_weights(counts) if weighted else torch.ones(len(counts))
            self.lam = _lambdas(opts)
        self.dataset = LatentPairs(cache, "train", cfg, train) if self.decoded else LatentPairs(cache, "train")
        self.val_pairs = LatentPairs(cache, "val")
        self.val = val[: int(opts["val_frames"])]
        self.codes = [0]
        self.mask = nets.canvas_mask(cfg)
        self.m_log2 = int(cfg.sampler["max-log2-steps"])
        self.boot = float(opts["bootstrap"])

    def is_bootstrap(self, n: int) -> bool:
        """Exactly a share `bootstrap` of every run of consecutive samples (DDP- and resume-invariant)."""
        return int((n + 1) * self.boot) > int(n * self.boot)

    def sample_loss(self, item: dict, gen: torch.Generator, step: int):
        x1, cond = item["x1"][None], item["cond"][None]
        x0 = torch.randn(x1.shape, generator=gen) * self.mask
        m = self.m_log2
        if self.is_bootstrap(item["n"]):
            k = int(torch.randint(0, m, (1,), generator=gen))  # dt_base 0..M-1: d = 2^-k
            t = float(torch.randint(0, 2**k, (1,), generator=gen)) / 2**k
            d = 2.0**-k
            xt = (1 - (1 - 1e-5) * t) * x0 + t * x1
            with torch.no_grad():
                half = torch.tensor([k + 1.0])
                v1 = nets.dit_velocity(self.ema, xt, cond, torch.tensor([t]), half).clamp(-4, 4)
                x2 = (xt + 0.5 * d * v1).clamp(-4, 4)
                v2 = nets.dit_velocity(self.ema, x2, cond, torch.tensor([t + 0.5 * d]), half).clamp(-4, 4)
                target = ((v1 + v2) / 2).clamp(-4, 4)
            kind = "boot"
        else:
            k = m
            t = float(torch.randint(0, 2**m, (1,), generator=gen)) / 2**m
            xt = (1 - (1 - 1e-5) * t) * x0 + t * x1
            target = x1 - (1 - 1e-5) * x0
            kind = "flow"
        v = nets.dit_velocity(self.model, xt, cond, torch.tensor([t]), torch.tensor([float(k)]))
        err = ((v - target) ** 2 * self.mask).sum() / (self.mask.sum() * x1.shape[-1])
        parts = {f"mse_{kind}": float(err.detach()), f"n_{kind}": 1.0}
        if self.decoded and self.takes_decoded_loss(item["n"]):
            dec, dec_parts = self.decoded_loss(x0, cond, item["labels"], gen)
            err = err + self.decoded * dec
            parts.update({"decoded": float(dec.detach()), "n_decoded": 1.0, **{f"decoded_{k}": v for k, v in dec_parts.items()}})
        return err, parts

    def takes_decoded_loss(self, n: int) -> bool:
        """A share `decoded_share` of every run of samples, offset from the bootstrap ones."""
        s = self.decoded_share
        return int((n + 3) * s) > int((n + 2) * s)

    def decoded_loss(self, x0: torch.Tensor, cond: torch.Tensor, labels: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, dict]:
        """SSC loss of the decoded one-step sample (gradients through the frozen decoder)."""
        v = nets.dit_velocity(self.model, x0, cond, torch.tensor([0.0]), torch.tensor([0.0]))
        vae = self.full.vae
        z = decompose_canvas((x0 + v)[0], self.cfg.triplane_size) * vae.latent_std + vae.latent_mean
        sx, sy, _ = self.cfg.dec["sample-size"]
        frac = float(self.opts.get("crop", 0.5))
        ax, bx = _crop(gen, sx, frac)
        ay, by = _crop(gen, sy, frac)
        s = nets.decoder_scale(vae.decoder)
        logits = nets.decode_logits_crop(vae.decoder, z, (ax, bx, ay, by))
        return ssc_loss(logits, labels[ax * s : bx * s, ay * s : by * s][None], self.weights, self.lam)

    def after_step(self, step: int) -> None:
        decay = min(float(self.opts["ema"]), (1.0 + step) / (10.0 + step))
        with torch.no_grad():
            for pe, p in zip(self.ema.parameters(), self.model.parameters()):
                pe.lerp_(p, 1.0 - decay)

    def extra_state(self) -> dict:
        return {"ema": self.ema.state_dict()}

    def load_extra_state(self, s: dict) -> None:
        if "ema" in s:
            self.ema.load_state_dict(s["ema"])

    @torch.no_grad()
    def refine(self, steps: int, rows: list[int], frame_ids: list[int], seed: int = 0) -> list[np.ndarray]:
        """EMA sampler from the cached condition latents -> model-grid labels (Rust-identical noise)."""
        dit_saved = self.full.dit
        self.full.dit = self.ema
        out = []
        try:
            for row, fid in zip(rows, frame_ids):
                cond = torch.from_numpy(np.array(self.val_pairs.cond[row]))
                noise = torch.from_numpy(canvas_noise(self.cfg, seed, fid))
                x = self.full.sample(cond, steps, noise)
                out.append(self.full.vae.decode(decompose_canvas(x, self.cfg.triplane_size)).numpy())
        finally:
            self.full.dit = dit_saved
        return out

    @torch.no_grad()
    def coarse_baseline(self, rows: list[int]) -> list[np.ndarray]:
        """The condition latent decoded directly (what the refiner starts from, through the VAE)."""
        out = []
        for row in rows:
            cond = torch.from_numpy(np.array(self.val_pairs.cond[row]))
            out.append(self.full.vae.decode(decompose_canvas(cond, self.cfg.triplane_size)).numpy())
        return out

    def validate(self, step: int) -> dict:
        rows = list(range(len(self.val)))
        ids = [int(f.frame) for f in self.val]
        res = flat_scores(score(self.cfg, self.refine(1, rows, ids), self.val))
        base = score(self.cfg, self.coarse_baseline(rows), self.val)
        res["cond_decoded_iou"], res["cond_decoded_miou"] = float(base["iou"]), float(base["miou"])
        return res


def prefixed_tensors(path: str, prefix: str) -> dict[str, torch.Tensor]:
    """The `prefix.*` tensors of an exported weights file, in f32, named without the prefix."""
    from safetensors.torch import load_file

    return {k[len(prefix) + 1 :]: v.float() for k, v in load_file(path).items() if k.startswith(prefix + ".")}


def init_from(module: torch.nn.Module, path: str | None, prefix: str) -> None:
    """Starts `module` from the `prefix.*` tensors of an exported weights file (the `init`
    option: continue training from shipped weights in a new run)."""
    if not path:
        return
    sd = {k: v for k, v in prefixed_tensors(path, prefix).items() if not k.startswith("latent_")}
    missing, unexpected = module.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not k.startswith("latent_")]
    if missing or unexpected:
        raise ValueError(f"{path}: does not fit {prefix}: missing {missing[:5]}, unexpected {unexpected[:5]}")


def warm_start(module: torch.nn.Module, path: str | None, prefix: str) -> list[str]:
    """Overwrites every tensor of `module` whose name and shape match a `prefix.*` tensor of the
    weights file `path`, which may be of another config (the `warm_start` option: a DiT of the
    same width and depth on a new latent space takes the shipped DiT's blocks and embedders; its
    patch embedding and output layer, shaped by the latent, stay as they were). Returns the
    names left as they were; refuses a file that matches nothing."""
    if not path:
        return []
    theirs = prefixed_tensors(path, prefix)
    ours = module.state_dict()
    taken = {k: theirs[k] for k, v in ours.items() if k in theirs and theirs[k].shape == v.shape}
    if not taken:
        raise ValueError(f"{path}: no {prefix} tensor fits this config (names and shapes differ everywhere)")
    module.load_state_dict(taken, strict=False)
    kept = sorted(k for k in ours if k not in taken)
    print(f"{prefix}: warm start from {path}: {len(taken)} of {len(ours)} tensors taken; kept: {kept}", file=sys.stderr)
    return kept


def load_stage_weights(model: FlowSSC, run: Path, stage: str, init: str | None = None) -> None:
    """Loads a finished stage's trained weights (the checkpoint's model; the DiT's EMA) into `model`.

    A stage this run has not trained is taken from the exported weights file `init` when one is
    given (continue only the DiT from shipped weights: the latents and dit stages then use the
    shipped coarse predictor and VAE)."""
    ckpt = run / stage / "checkpoint.pt"
    if not ckpt.exists() and init:
        print(f"{stage}: not trained in {run}; taken from {init}", file=sys.stderr)
        init_from(getattr(model, stage), init, stage)
        return
    if not ckpt.exists():
        raise FileNotFoundError(f"{ckpt}: stage {stage} has not been trained in {run} (run `python -m flowssc_ref.train {stage} ... --out {run}` first, or give `--set init=WEIGHTS`)")
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    if stage == "dit":
        model.dit.load_state_dict(state["extra"]["ema"])
    elif stage == "vae":
        sd = {k: v for k, v in state["model"].items() if not k.startswith("latent_")}
        model.vae.load_state_dict(sd, strict=False)
    else:
        getattr(model, stage).load_state_dict(state["model"])
