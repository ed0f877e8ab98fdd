"""`python -m flowssc_ref.train STAGE --config CONFIG --data ROOT --out RUN_DIR [options]`.

STAGE: coarse, vae, latents, dit, all (the four in order), export, evidence, card, plot, bench. Options come from, in
increasing priority: the built-in defaults, the `[common]` and `[STAGE]` tables of `--recipe`
(a TOML file, e.g. reference/recipes/edge-cpu.toml), and the command line (`--set key=value`
or the named flags). The resolved settings of each stage go to RUN_DIR/STAGE/settings.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import torch

from ..config import REPO, Config
from ..model import FlowSSC
from . import loop, stages
from .dataset import check_frame, split
from .kitti import DataError

TRAINED = ("coarse", "vae", "dit")

DEFAULTS = {
    "common": {
        "seed": 0, "threads": 0, "workers": 1, "device": "cpu", "autocast": "off", "batch": 1, "accum": 1,
        "log_every": 10, "checkpoint_every": 50, "val_every": 0, "val_frames": 4, "grad_clip": 1.0,
        "lr_floor": 0.01, "train_seqs": None, "val_seqs": None, "init": None,
    },
    "coarse": {"steps": 200, "lr": 3e-4, "warmup": 20, "weight_decay": 0.01, "augment": 2, "crop": 1.0,
               "lambda_ce": 1.0, "lambda_sem": 1.0, "lambda_geo": 1.0},
    "vae": {"steps": 200, "lr": 1e-3, "warmup": 20, "weight_decay": 0.0, "augment": 8, "crop": 0.5,
            "lambda_ce": 1.0, "lambda_sem": 1.0, "lambda_geo": 1.0, "kl": 0.0, "freeze_encoder": False},
    "latents": {"augment": 8, "coarse_from": None, "universal": False},
    "dit": {"steps": 200, "lr": 1e-4, "warmup": 20, "weight_decay": 0.0, "batch": 4, "bootstrap": 0.25, "ema": 0.999,
            "decoded": 0.0, "decoded_share": 0.25, "decoded_class_weights": True, "warm_start": None, "crop": 0.5, "lambda_ce": 1.0, "lambda_sem": 1.0, "lambda_geo": 1.0},
}


def parse_value(text: str):
    """`--set` values: TOML scalars/arrays (numbers, true/false, "strings", [..]) or bare strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def resolve(stage: str, args: argparse.Namespace) -> dict:
    """Defaults < recipe [common] < recipe [stage] < command line."""
    opts = dict(DEFAULTS["common"])
    opts.update(DEFAULTS.get(stage, {}))
    if args.recipe:
        with open(args.recipe, "rb") as f:
            recipe = tomllib.load(f)
        for table in ("common", stage):
            for k, v in recipe.get(table, {}).items():
                k = k.replace("-", "_")
                if k not in opts:
                    raise SystemExit(f"error: {args.recipe}: [{table}] key {k!r} is not an option of stage {stage} (known: {sorted(opts)})")
                opts[k] = v
    for item in args.set or []:
        k, sep, v = item.partition("=")
        k = k.replace("-", "_")
        if not sep:
            raise SystemExit(f"error: --set {item!r}: expected key=value")
        if "." in k:
            only, k = k.split(".", 1)
            if only not in DEFAULTS:
                raise SystemExit(f"error: --set {item!r}: unknown stage {only!r}")
            if only != stage:
                continue
        if k not in opts:
            if stage_applies_elsewhere(k, stage):
                continue
            raise SystemExit(f"error: --set {k}: not an option of stage {stage} (known: {sorted(opts)})")
        opts[k] = parse_value(v)
    for k in ("seed", "threads", "workers", "device", "autocast", "batch", "accum", "steps"):
        v = getattr(args, k, None)
        if v is not None and k in opts:
            opts[k] = v
    if args.device:
        opts["device"] = args.device
    if opts["autocast"] == "auto":
        opts["autocast"] = "bf16" if opts["device"].startswith("cuda") else "off"
    return opts


def stage_applies_elsewhere(key: str, stage: str) -> bool:
    """True when `key` belongs to another stage (so `all --set dit.steps=...`-style mixes are fine)."""
    return any(key in DEFAULTS[s] for s in DEFAULTS if s != stage)


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def trained_keys_changed(old: dict, new: dict) -> list[str]:
    """Top-level config sections that differ, ignoring `runtime` (the Rust runtime's dtype
    choice, which training never reads)."""
    keys = (set(old) | set(new)) - {"runtime"}
    return sorted(k for k in keys if old.get(k) != new.get(k))


def write_settings(out: Path, stage: str, cfg: Config, args, opts: dict, train, val) -> None:
    """RUN_DIR/STAGE/settings.json; a resumed stage must have been trained with the same config."""
    path = out / "settings.json"
    settings = {"stage": stage, "config": cfg.raw, "config_source": args.config, "data": str(args.data), "options": opts,
                "train_frames": [f.key for f in train], "val_frames": [f.key for f in val], "commit": git_commit(),
                "torch": torch.__version__, "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if path.exists():
        old = json.loads(path.read_text())
        changed = trained_keys_changed(old["config"], cfg.raw)
        if changed:
            raise SystemExit(f"error: {path}: this run was trained with another config {old['config'].get('name')!r} ({old['config_source']}) than {args.config!r}: {', '.join(changed)} differ; resume it with that config or use another --out")
        if old["options"].get("seed") != opts.get("seed"):
            raise SystemExit(f"error: {path}: this run was trained with seed {old['options'].get('seed')}, not {opts.get('seed')}")
        settings["started"] = old["started"]
        settings["resumed"] = old.get("resumed", []) + [time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())]
    path.write_text(json.dumps(settings, indent=1))


def setup(stage: str, args) -> tuple[Config, dict, list, list, Path, loop.Dist]:
    cfg = Config.load(args.config)
    opts = resolve(stage, args)
    if opts["threads"]:
        torch.set_num_threads(int(opts["threads"]))
    d = loop.init_distributed(opts["device"])
    train, val = split(Path(args.data), opts["train_seqs"], opts["val_seqs"], need_images=stage in ("coarse", "latents") and not opts.get("coarse_from"))
    for fr in (train[:1] + val[:1]):
        check_frame(cfg, fr) if stage in ("coarse", "latents") else stages.model_target(cfg, fr)
    out = Path(args.out) / stage
    out.mkdir(parents=True, exist_ok=True)
    if d.main:
        write_settings(out, stage, cfg, args, opts, train, val)
    return cfg, opts, train, val, out, d


def done_marker(out: Path) -> Path:
    return out / "done.json"


def run_stage(stage: str, args) -> dict:
    """Trains (or caches) one stage; a finished stage is left as it is (its done.json)."""
    cfg, opts, train, val, out, d = setup(stage, args)
    if done_marker(out).exists() and not args.force:
        print(f"{stage}: already finished ({done_marker(out)}); --force to train it again", file=sys.stderr)
        return json.loads(done_marker(out).read_text())
    t0 = time.time()
    if stage == "coarse":
        result = loop.train(stages.CoarseStage(cfg, train, val, opts, out), opts, out, d)
    elif stage == "vae":
        result = loop.train(stages.VaeStage(cfg, train, val, opts, out), opts, out, d)
    elif stage == "latents":
        model = FlowSSC(cfg)
        stages.load_stage_weights(model, Path(args.out), "vae", opts.get("init"))
        if not opts["coarse_from"]:
            stages.load_stage_weights(model, Path(args.out), "coarse", opts.get("init"))
        result = stages.build_latents(cfg, model, train, val, opts, out) if d.main else {}
    elif stage == "dit":
        torch.manual_seed(int(opts["seed"]) + 2)
        model = FlowSSC(cfg)
        stages.load_stage_weights(model, Path(args.out), "vae", opts.get("init"))
        stats = Path(args.out) / "latents" / "stats.safetensors"
        if not stats.exists():
            raise SystemExit(f"error: {stats}: missing; run the latents stage first")
        from safetensors.torch import load_file

        for k, v in load_file(str(stats)).items():
            getattr(model.vae, k.split(".")[-1]).copy_(v)
        st = stages.DitStage(cfg, model, train, val, Path(args.out) / "latents", opts)
        result = loop.train(st, opts, out, d)
    else:
        raise ValueError(stage)
    result = {**result, "wall_s_this_run": time.time() - t0, "train_s_all_runs": train_seconds(out), "peak_rss_mib": peak_rss_mib()}
    if d.main:
        done_marker(out).write_text(json.dumps(result, indent=1))
    return result


def train_seconds(out: Path) -> float:
    """Seconds spent in optimiser steps over every run of this stage (resumes included), from its log."""
    log = out / "log.jsonl"
    if not log.exists():
        return 0.0
    rows = (json.loads(line) for line in log.read_text().splitlines() if line.strip())
    return sum(r.get("seconds", 0.0) for r in rows if r.get("kind") == "train")


def peak_rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m flowssc_ref.train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="stage", required=True)
    for name in ("coarse", "vae", "latents", "dit", "all"):
        p = sub.add_parser(name, help=f"train {name}" if name in TRAINED else ("the whole recipe in order" if name == "all" else "cache the latents"))
        p.add_argument("--config", required=True, help="tiny, edge, paper, or a model TOML file")
        p.add_argument("--data", required=True, help="SemanticKITTI-layout root (sequences/SS/{image_2,voxels,calib.txt})")
        p.add_argument("--out", required=True, help="run directory (checkpoints, logs); an existing one is resumed")
        p.add_argument("--recipe", help="TOML with [common] and per-stage tables of options")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one option (repeatable)")
        p.add_argument("--steps", type=int)
        p.add_argument("--batch", type=int)
        p.add_argument("--accum", type=int)
        p.add_argument("--seed", type=int)
        p.add_argument("--threads", type=int)
        p.add_argument("--workers", type=int)
        p.add_argument("--device", help="cpu (default) or cuda[:N]")
        p.add_argument("--autocast", choices=["off", "bf16", "auto"])
        p.add_argument("--force", action="store_true", help="train a finished stage again")
        p.add_argument("--resume", action="store_true", help="(the default) continue the run in --out")
    p = sub.add_parser("export", help="write the flowssc weights file of a run")
    p.add_argument("run", help="run directory")
    p.add_argument("--out", required=True, help="output .safetensors")
    p.add_argument("--dtype", choices=["f32", "bf16"], default="bf16")
    p.add_argument("--allow-untrained", action="store_true", help="fill stages that were not trained with the reference's initialisation")
    p = sub.add_parser("evidence", help="the ablation table (VAE, coarse, refined, universal) by flowssc eval on a held-out root")
    p.add_argument("--weights", required=True, help="exported weights (safetensors)")
    p.add_argument("--config", default="edge", help="model config of the weights")
    p.add_argument("--data", required=True, help="held-out SemanticKITTI-layout root")
    p.add_argument("--out", required=True, help="folder for the prediction roots and evidence.{json,md}")
    p.add_argument("--steps", default="1,2,4", help="sampler step counts to score (first one also for the universal row)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--flowssc", help="flowssc binary (default: $FLOWSSC_BIN or the release build)")
    p = sub.add_parser("card", help="write the model card of exported weights")
    p.add_argument("run", help="run directory")
    p.add_argument("--weights", required=True)
    p.add_argument("--evidence", required=True, help="evidence.json of `evidence`")
    p.add_argument("--out", required=True, help="MODEL_CARD.md")
    p.add_argument("--notes", help="Markdown file appended as 'Data and limits'")
    p.add_argument("--command", default="", help="the commands that made the weights (shown under Recipe)")
    p = sub.add_parser("bench", help="training speed (samples/s) and peak memory per stage at given thread counts")
    p.add_argument("--config", required=True, help="tiny, edge, paper, or a model TOML file")
    p.add_argument("--data", required=True, help="SemanticKITTI-layout root to take the frames from")
    p.add_argument("--recipe", help="TOML whose stage options (batch, crop, augment) the timed steps use")
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--steps", type=int, default=6, help="optimiser steps per stage (the first is not timed)")
    p.add_argument("--frames", type=int, default=2, help="training frames (the latents stage caches these)")
    p.add_argument("--json", help="also write every number to this file")
    p = sub.add_parser("plot", help="loss and validation curves as PNG")
    p.add_argument("run", help="run directory")
    p.add_argument("--out", help="PNG path (default RUN/curves.png)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.stage == "export":
            from .export import export

            export(Path(args.run), Path(args.out), args.dtype, args.allow_untrained)
            return 0
        if args.stage == "evidence":
            from .evidence import main as evidence_main

            return evidence_main(args)
        if args.stage == "card":
            from .card import write_card

            write_card(Path(args.run), Path(args.weights), Path(args.evidence), Path(args.out), Path(args.notes) if args.notes else None, args.command)
            return 0
        if args.stage == "bench":
            from .bench import main as bench_main

            return bench_main(args)
        if args.stage == "plot":
            from .plot import plot

            print(plot(Path(args.run), Path(args.out) if args.out else None))
            return 0
        todo = ("coarse", "vae", "latents", "dit") if args.stage == "all" else (args.stage,)
        for stage in todo:
            result = run_stage(stage, args)
            print(json.dumps({"stage": stage, **{k: v for k, v in result.items() if not isinstance(v, (list, dict))}}))
        return 0
    except loop.StopRequested as e:
        print(f"\n{e}: checkpoint written; run the same command again to resume", file=sys.stderr)
        return 128 + e.signum
    except (DataError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


if __name__ == "__main__":
    sys.exit(main())
