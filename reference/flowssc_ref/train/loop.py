"""The training loop shared by every stage: data order, optimiser, schedule, DDP, checkpoints, logs.

Determinism: global sample n of a run is frame `perm_e[n mod F]` of epoch e = n div F, with the
permutation and the augmentation drawn from (seed, epoch); every per-sample random choice (noise,
crop, t, d) comes from a generator seeded by (seed, n). So a resumed run, or the same global
batch split over several processes, sees exactly the same samples and the same randomness.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

CHECKPOINT = "checkpoint.pt"


@dataclass
class Dist:
    """This process's place in a torchrun job (world 1 without torchrun)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Joins the torchrun process group (gloo on CPU, NCCL on CUDA) when WORLD_SIZE > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(dist.get_rank(), dist.get_world_size())


def sample_generator(seed: int, n: int) -> torch.Generator:
    """The generator of global sample n (independent of process layout and resume point)."""
    g = torch.Generator()
    g.manual_seed((seed * 1_000_003 + n * 7919 + 12345) % (2**63))
    return g


class KeyOrder(torch.utils.data.Sampler):
    """Dataset keys (frame index, augmentation code, global sample n) for one rank, from a step on."""

    def __init__(self, frames: int, codes: list[int], seed: int, start: int, steps: int, batch: int, accum: int, d: Dist):
        self.frames, self.codes, self.seed = frames, codes, seed
        self.start, self.steps, self.batch, self.accum, self.d = start, steps, batch, accum, d
        self._epoch = (-1, None, None)

    def key(self, n: int) -> tuple[int, int, int]:
        e, i = divmod(n, self.frames)
        if self._epoch[0] != e:
            rng = np.random.default_rng([self.seed, e])
            self._epoch = (e, rng.permutation(self.frames), rng.integers(0, len(self.codes), self.frames))
        _, perm, aug = self._epoch
        return int(perm[i]), int(self.codes[aug[i]]), n

    def __iter__(self):
        gb = self.batch * self.accum * self.d.world
        for step in range(self.start, self.steps):
            for micro in range(self.accum):
                base = step * gb + micro * self.batch * self.d.world + self.d.rank * self.batch
                for j in range(self.batch):
                    yield self.key(base + j)

    def __len__(self) -> int:
        return (self.steps - self.start) * self.accum * self.batch


def lr_at(step: int, base: float, warmup: int, total: int, floor: float) -> float:
    """Linear warm-up to `base`, then cosine decay to `floor * base` at `total`."""
    if step < warmup:
        return base * (step + 1) / warmup
    prog = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * prog)))


class Progress:
    """One status line: step, loss, lr, samples/s, ETA (redrawn on a terminal, printed every N steps otherwise)."""

    def __init__(self, name: str, total: int, start: int, every: int):
        self.name, self.total, self.start, self.every = name, total, start, every
        self.t0 = time.time()
        self.tty = sys.stderr.isatty()

    def update(self, step: int, loss: float, lr: float, samples: int) -> None:
        done = step + 1 - self.start
        dt = time.time() - self.t0
        rate = samples / dt if dt > 0 else 0.0
        eta = dt / done * (self.total - step - 1) if done else 0.0
        line = f"{self.name} {step + 1}/{self.total} [{100 * (step + 1) / self.total:3.0f}%] loss {loss:.4f} lr {lr:.2e} {rate:.2f} samples/s ETA {int(eta // 60)}m{int(eta % 60):02d}s"
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif (step + 1) % self.every == 0 or step + 1 == self.total:
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


class StopRequested(Exception):
    """SIGINT or SIGTERM arrived; the checkpoint of the last finished step has been written."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by signal {signum}")
        self.signum = signum


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(s: dict) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic write (temporary file + rename), so a kill never leaves half a checkpoint."""
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def ignore_stop_signals(_worker_id: int) -> None:
    """Data workers leave SIGINT / SIGTERM to the main process: a Ctrl-C or a `kill` of the whole
    process group then still ends in a checkpoint instead of a dead worker and a lost step."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def train(stage, opts: dict, out: Path, d: Dist) -> dict:
    """Runs `stage` for opts['steps'] optimiser steps, resuming from out/checkpoint.pt if present.

    The stage provides: `model` (the trained nn.Module), `dataset`, `codes` (augmentation codes),
    `sample_loss(item, gen, step)` -> (loss tensor, parts), `validate(step)` -> dict,
    optionally `after_step(step)`, `extra_state()` / `load_extra_state(s)`.
    """
    steps, batch, accum = int(opts["steps"]), int(opts["batch"]), int(opts["accum"])
    seed = int(opts["seed"])
    model = stage.model
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.ndim > 1]
    no_decay = [p for p in params if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": float(opts["weight_decay"])}, {"params": no_decay, "weight_decay": 0.0}],
        lr=float(opts["lr"]), betas=(0.9, 0.999),
    )
    start = 0
    ckpt = out / CHECKPOINT
    if ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        stage.load_extra_state(state.get("extra", {}))
        _set_rng_state(state["rng"])
        start = int(state["step"])
        if d.main:
            print(f"{stage.name}: resuming {ckpt} at step {start}", file=sys.stderr)
    global_batch = batch * accum * d.world
    order = KeyOrder(len(stage.dataset), stage.codes, seed, start, steps, batch, accum, d)
    workers = int(opts["workers"])
    loader = torch.utils.data.DataLoader(
        stage.dataset, sampler=order, batch_size=batch, collate_fn=list, num_workers=workers,
        persistent_workers=workers > 0, prefetch_factor=2 if workers > 0 else None, worker_init_fn=ignore_stop_signals if workers > 0 else None,
    )
    stop = {"sig": 0}
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        stop["sig"] = signum

    for s in previous:
        signal.signal(s, on_signal)
    log = open(out / "log.jsonl", "a") if d.main else None
    progress = Progress(stage.name, steps, start, int(opts["log_every"]))
    device = opts["device"]
    autocast = opts["autocast"] == "bf16"

    def checkpoint(step: int) -> None:
        if d.main:
            save_checkpoint(ckpt, {"model": model.state_dict(), "optimizer": opt.state_dict(), "extra": stage.extra_state(), "rng": _rng_state(), "step": step, "stage": stage.name})

    try:
        it = iter(loader)
        last = {}
        for step in range(start, steps):
            t0 = time.time()
            lr = lr_at(step, float(opts["lr"]), int(opts["warmup"]), steps, float(opts["lr_floor"]))
            for group in opt.param_groups:
                group["lr"] = lr
            total, parts_sum = 0.0, {}
            for _ in range(accum):
                items = next(it)
                loss = 0.0
                for item in items:
                    gen = sample_generator(seed, item["n"])
                    with torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=autocast):
                        l, parts = stage.sample_loss(item, gen, step)
                    loss = loss + l
                    for k, v in parts.items():
                        parts_sum[k] = parts_sum.get(k, 0.0) + v
                (loss / global_batch).backward()
                total += float(loss.detach())
            if d.world > 1:
                for p in params:
                    if p.grad is None:
                        p.grad = torch.zeros_like(p)
                    dist.all_reduce(p.grad)
                sums = torch.tensor([total] + [parts_sum[k] for k in sorted(parts_sum)], dtype=torch.float64)
                dist.all_reduce(sums)
                total = float(sums[0])
                parts_sum = {k: float(v) for k, v in zip(sorted(parts_sum), sums[1:])}
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, float(opts["grad_clip"]))) if float(opts["grad_clip"]) > 0 else 0.0
            opt.step()
            opt.zero_grad(set_to_none=True)
            stage.after_step(step)
            mean = total / global_batch
            last = {"kind": "train", "step": step + 1, "loss": mean, "lr": lr, "grad_norm": grad_norm, "seconds": time.time() - t0,
                    "samples_per_s": global_batch / max(time.time() - t0, 1e-9), **{k: v / global_batch for k, v in parts_sum.items()}}
            if log:
                log.write(json.dumps(last) + "\n")
                log.flush()
            if d.main:
                progress.update(step, mean, lr, (step + 1 - start) * global_batch)
            done = step + 1
            if stop["sig"]:
                checkpoint(done)
                raise StopRequested(stop["sig"])
            if done % int(opts["checkpoint_every"]) == 0 or done == steps:
                checkpoint(done)
            if int(opts["val_every"]) and (done % int(opts["val_every"]) == 0 or done == steps):
                if d.main:
                    val = {"kind": "val", "step": done, **stage.validate(done)}
                    log.write(json.dumps(val) + "\n")
                    log.flush()
                    print(f"\n{stage.name} validation at step {done}: " + ", ".join(f"{k} {v:.2f}" for k, v in val.items() if isinstance(v, float) and not k.startswith("iou_")), file=sys.stderr)
                if d.world > 1:
                    dist.barrier()
        progress.close()
        return last
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if log:
            log.close()
