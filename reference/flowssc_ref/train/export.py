"""`export RUN_DIR --out W.safetensors`: the weights file `flowssc infer --weights` and `flowssc run` load.

coarse.* from the coarse stage, vae.* from the VAE stage with the latent statistics of the
latents stage, dit.* from the DiT stage's EMA. The metadata records the config (name and TOML
text), the data, the steps and final metrics of each stage, and the source commit.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ..config import Config
from ..model import FlowSSC
from . import stages

DTYPES = {"f32": torch.float32, "bf16": torch.bfloat16}


def run_config(run: Path) -> Config:
    """The config a run was trained with (from any stage's settings.json)."""
    for stage in ("coarse", "vae", "latents", "dit"):
        s = run / stage / "settings.json"
        if s.exists():
            return Config(json.loads(s.read_text())["config"])
    raise FileNotFoundError(f"{run}: no stage settings.json found (not a training run directory)")


def run_init(run: Path) -> str | None:
    """The exported weights file a run continued from (the `init` option of any of its stages),
    or None."""
    for stage in ("latents", "dit", "vae", "coarse"):
        s = run / stage / "settings.json"
        if s.exists():
            init = json.loads(s.read_text())["options"].get("init")
            if init:
                return init
    return None


def check_latent_space_kept(run: Path, init: str) -> None:
    """A run without a latents stage keeps the init file's DiT and latent statistics: only
    valid while the encoder that defines the latent space is the init file's too."""
    settings = run / "vae" / "settings.json"
    if (run / "vae" / "checkpoint.pt").exists() and settings.exists():
        if not json.loads(settings.read_text())["options"].get("freeze_encoder"):
            raise SystemExit(
                f"error: {run}: the VAE was trained with its encoder free, so the latents of {init} no longer match; "
                "run the latents and dit stages, or train the VAE with --set freeze_encoder=true"
            )


def safe_open_metadata(path: str) -> dict:
    """The string metadata of a safetensors file."""
    from safetensors import safe_open

    with safe_open(path, framework="pt") as f:
        return dict(f.metadata() or {})


def export(run: Path, out: Path, dtype: str = "bf16", allow_untrained: bool = False) -> dict:
    cfg = run_config(run)
    torch.manual_seed(0)
    model = FlowSSC(cfg)
    meta = {"format": "flowssc", "config": cfg.name, "config_toml": json.dumps(cfg.raw), "dtype": dtype}
    untrained = []
    init = run_init(run)
    for stage in stages.TRAINED_STAGES:
        ckpt = run / stage / "checkpoint.pt"
        if not ckpt.exists() and init:
            # Continued from exported weights: this stage is the init file's, with its record.
            stages.load_stage_weights(model, run, stage, init)
            earlier = safe_open_metadata(init).get(f"train.{stage}")
            info = json.loads(earlier) if earlier else {}
            meta[f"train.{stage}"] = json.dumps({**info, "from_init": str(init)})
            continue
        if not ckpt.exists():
            if not allow_untrained:
                raise FileNotFoundError(f"{ckpt}: stage {stage} was not trained (pass --allow-untrained to export the reference's initialisation for it)")
            untrained.append(stage)
            continue
        stages.load_stage_weights(model, run, stage)
        info = {"steps": int(torch.load(ckpt, map_location="cpu", weights_only=False)["step"])}
        settings = run / stage / "settings.json"
        if settings.exists():
            s = json.loads(settings.read_text())
            info.update({"data": s["data"], "train_frames": len(s["train_frames"]), "options": s["options"], "commit": s["commit"]})
            started = s["options"].get("init")
            earlier = safe_open_metadata(started).get(f"train.{stage}") if started else None
            if earlier:
                # Continued from exported weights: `steps` counts the earlier training too.
                before = int(json.loads(earlier)["steps"])
                info.update({"steps_this_run": info["steps"], "steps": before + info["steps"], "init": started, "init_record": json.loads(earlier)})
        done = run / stage / "done.json"
        if done.exists():
            info["result"] = json.loads(done.read_text())
        meta[f"train.{stage}"] = json.dumps(info)
    stats = run / "latents" / "stats.safetensors"
    if stats.exists():
        for k, v in load_file(str(stats)).items():
            getattr(model.vae, k.split(".")[-1]).copy_(v)
    elif init:
        # No latents stage: the latent space is the init file's, and so are its statistics.
        check_latent_space_kept(run, init)
        init_sd = load_file(str(init))
        for k in ("latent_mean", "latent_std"):
            getattr(model.vae, k).copy_(init_sd[f"vae.{k}"])
    elif not allow_untrained:
        raise FileNotFoundError(f"{stats}: the latents stage has not run (the latent normalisation is missing)")
    else:
        untrained.append("latents")
    meta["untrained"] = ",".join(untrained)
    sd = {k: v.detach().to(DTYPES[dtype]).contiguous() for k, v in model.state_dict().items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(sd, str(out), metadata=meta)
    return meta
