"""Tests of the trainer (`flowssc_ref.train`) on the tiny config and the bundled demo frames.

Run by `bash reference/test.sh` (part of the README's test command).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from flowssc_ref import Config, FlowSSC  # noqa: E402
from flowssc_ref.coarse import preprocess, project  # noqa: E402
from flowssc_ref.train import cli, nets  # noqa: E402
from flowssc_ref.train.dataset import CoarseFrames, find_frames, flip_image_calib, transform_grid  # noqa: E402
from flowssc_ref.train.kitti import LEARNING_MAP_INV, DataError, downsample, read_calib, read_image, read_labels, read_target, upsample_nearest  # noqa: E402
from flowssc_ref.train.losses import ssc_loss  # noqa: E402
from flowssc_ref.train.metrics import SscMetric  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "data" / "demo"
PY = sys.executable
ONE_SEQ = ["--set", 'train_seqs=["08"]', "--set", 'val_seqs=["08"]']


def randomise(module: torch.nn.Module, seed: int = 0, std: float = 0.2) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * std)


def scene_labels(cfg: Config, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lab = torch.randint(0, 20, tuple(cfg.grid), generator=g, dtype=torch.uint8)
    lab[torch.rand(tuple(cfg.grid), generator=g) < 0.6] = 0
    lab[torch.rand(tuple(cfg.grid), generator=g) < 0.1] = 255
    return lab


def cut_down_edge() -> Config:
    """The edge config's encoder and decoder on a 64 x 64 x 8 grid (small enough for the dense mask)."""
    cfg = Config.load("edge")
    cfg.raw["grid"]["size"] = [64, 64, 8]
    cfg.raw["triplane"]["size"] = [16, 16, 2]
    cfg.raw["vae"]["decoder"]["sample-size"] = [16, 16, 2]
    return cfg


# ---- training forms equal the reference modules ------------------------------------------------


@pytest.mark.parametrize("name,radius", [("tiny", 0), ("tiny", 1), ("edge-cut", 0), ("edge-cut", 1)])
def test_local_encoder_gather_equals_dense_mask(name, radius):
    cfg = Config.load("tiny") if name == "tiny" else cut_down_edge()
    cfg.raw["vae"]["encoder"]["attention"] = "local"
    cfg.raw["vae"]["encoder"]["local-radius"] = radius
    enc = FlowSSC(cfg).vae.encoder
    randomise(enc)
    lab = scene_labels(cfg)
    with torch.no_grad():
        dense = enc(lab)
        gather = nets.encode_mean(enc, lab)
    assert dense.shape == gather.shape
    assert (dense - gather).abs().max() < 2e-5 * max(1.0, float(dense.abs().max()))


def test_global_encoder_sdpa_equals_reference_and_empty_scene():
    cfg = Config.load("tiny")
    enc = FlowSSC(cfg).vae.encoder
    randomise(enc)
    for lab in (scene_labels(cfg), torch.zeros(tuple(cfg.grid), dtype=torch.uint8)):
        with torch.no_grad():
            assert (enc(lab) - nets.encode_mean(enc, lab)).abs().max() < 2e-5


def test_gather_encoder_gradients_equal_dense():
    cfg = Config.load("tiny")
    cfg.raw["vae"]["encoder"]["attention"] = "local"
    cfg.raw["vae"]["encoder"]["local-radius"] = 1
    enc = FlowSSC(cfg).vae.encoder
    randomise(enc)
    lab = scene_labels(cfg, 3)
    grads = []
    for fn in (enc, lambda x: nets.encode_mean(enc, x)):
        enc.zero_grad()
        (fn(lab) ** 2).sum().backward()
        grads.append(torch.cat([p.grad.reshape(-1) for p in enc.parameters() if p.grad is not None]))
    assert (grads[0] - grads[1]).abs().max() < 1e-4 * float(grads[0].abs().max())


@pytest.mark.parametrize("name", ["tiny", "edge-cut"])
def test_decoder_crop_equals_full_decode(name):
    cfg = Config.load("tiny") if name == "tiny" else cut_down_edge()
    dec = FlowSSC(cfg).vae.decoder
    randomise(dec, std=0.1)
    h, w, d = cfg.triplane_size
    z = torch.randn(h * w + h * d + w * d, cfg.channels)
    with torch.no_grad():
        full = dec(z).permute(0, 2, 3, 4, 1)
        ours = nets.decode_logits_crop(dec, z)
        s = nets.decoder_scale(dec)
        crop = nets.decode_logits_crop(dec, z, (1, 4, 2, 7))
    assert (full - ours).abs().max() < 1e-5
    assert torch.equal(crop, ours[:, 1 * s : 4 * s, 2 * s : 7 * s])


def demo_items(cfg: Config) -> list[dict]:
    ds = CoarseFrames(cfg, find_frames(DEMO))
    return [ds[(0, 0, 0)], ds[(1, 1, 1)]]


def test_coarse_batch_equals_single_frames():
    cfg = Config.load("tiny")
    coarse = FlowSSC(cfg).coarse
    randomise(coarse, std=0.1)
    items = demo_items(cfg)
    with torch.no_grad():
        batch = nets.coarse_logits(coarse, torch.stack([it["img"] for it in items]), [it["p"] for it in items], [it["tr"] for it in items])
        for b, it in enumerate(items):
            single = coarse(it["img"], it["p"], it["tr"]).permute(0, 2, 3, 4, 1)[0]
            assert (batch[b] - single).abs().max() < 1e-4 * max(1.0, float(single.abs().max()))
        crop = nets.coarse_logits(coarse, items[0]["img"][None], [items[0]["p"]], [items[0]["tr"]], (2, 10, 4, 12))
    s = cfg.grid[0] // cfg.coarse["lift-grid"][0]
    assert (crop[0] - batch[0, 2 * s : 10 * s, 4 * s : 12 * s]).abs().max() < 1e-5


def test_dit_batch_equals_single_canvases():
    cfg = Config.load("tiny")
    dit = FlowSSC(cfg).dit
    randomise(dit, std=0.05)
    sh, sw = cfg.canvas()
    x, c = torch.randn(3, sh, sw, cfg.channels), torch.randn(3, sh, sw, cfg.channels)
    t, d = torch.tensor([0.0, 0.5, 0.75]), torch.tensor([7.0, 0.0, 2.0])
    with torch.no_grad():
        batch = nets.dit_velocity(dit, x, c, t, d)
        for b in range(3):
            assert (batch[b] - dit(x[b], c[b], t[b : b + 1], d[b : b + 1])).abs().max() < 1e-4


# ---- data ----------------------------------------------------------------------------------------


def test_flipped_calibration_sees_the_mirrored_scene():
    cfg = Config.load("edge")
    p2, tr = read_calib(DEMO / "sequences" / "08" / "calib.txt")
    rgb = read_image(DEMO / "sequences" / "08" / "image_2" / "000000.png")
    frgb, fp2, ftr = flip_image_calib(rgb, p2, tr)
    assert np.array_equal(frgb[:, 0], rgb[:, -1])
    pts = np.array([[10.0, 3.0, 0.5], [30.0, -7.5, 1.0], [5.0, 0.0, -1.0]])

    def uv(p, t, xyz):
        cam = xyz @ t[:, :3].T + t[:, 3]
        q = np.c_[cam, np.ones(len(cam))] @ p.T
        return q[:, :2] / q[:, 2:]

    mirrored = pts * [1.0, -1.0, 1.0]
    a, b = uv(p2, tr, pts), uv(fp2, ftr, mirrored)
    assert np.allclose(b[:, 0], rgb.shape[1] - 1 - a[:, 0]) and np.allclose(b[:, 1], a[:, 1])
    # The lifted FOV of the flipped frame is the mirror of the original's.
    _, p = preprocess(rgb, p2, cfg)
    _, fp = preprocess(frgb, fp2, cfg)
    fov = project(cfg, p, tr)[2].reshape(cfg.coarse["lift-grid"])
    ffov = project(cfg, fp, ftr)[2].reshape(cfg.coarse["lift-grid"])
    assert (fov == ffov[:, ::-1]).mean() > 0.995


def test_dihedral_transforms_are_a_group_of_eight():
    g = np.arange(4 * 4 * 2).reshape(4, 4, 2)
    outs = {transform_grid(g, c).tobytes() for c in range(8)}
    assert len(outs) == 8
    assert np.array_equal(transform_grid(g, 1), g[:, ::-1])


def test_downsample_is_the_sscnet_rule():
    rng = np.random.default_rng(0)
    lab = rng.choice([0, 0, 0, 255, 3, 9, 13], size=(16, 16, 8)).astype(np.uint8)
    lab[:8, :8, :4] = 0
    lab[8:, 8:, 4:] = 255
    got = downsample(lab, (4, 4, 2))
    for i, j, k in np.ndindex(4, 4, 2):
        blk = lab[4 * i : 4 * i + 4, 4 * j : 4 * j + 4, 4 * k : 4 * k + 4].reshape(-1)
        e, ig = (blk == 0).sum(), (blk == 255).sum()
        if 20 * (e + ig) > 19 * blk.size:
            want = 0 if e > ig else 255
        else:
            counts = np.bincount(blk[(blk != 0) & (blk != 255)], minlength=256)
            want = int(np.argmax(counts))
        assert got[i, j, k] == want, (i, j, k)
    assert np.array_equal(upsample_nearest(got, (16, 16, 8))[::4, ::4, ::4], got)


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(DataError, match="no sequences/ folder"):
        find_frames(tmp_path)
    (tmp_path / "sequences" / "00" / "voxels").mkdir(parents=True)
    with pytest.raises(DataError, match="no voxels/\\*.label"):
        find_frames(tmp_path)
    bad = tmp_path / "sequences" / "00" / "voxels" / "000000.label"
    bad.write_bytes(b"\0" * 100)
    with pytest.raises(DataError, match=r"000000\.label: 100 bytes, expected 2,097,152"):
        read_labels(bad)
    raw = np.zeros(256 * 256 * 32, "<u2")
    raw[77] = 9999
    raw.tofile(bad)
    with pytest.raises(DataError, match="voxel 77 holds original label id 9999"):
        read_labels(bad)
    calib = tmp_path / "calib.txt"
    calib.write_text("P2: 0 0 0 0 0 0 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="calib.txt: field P2: focal lengths"):
        read_calib(calib)
    calib.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="field Tr missing"):
        read_calib(calib)


# ---- losses and metric ---------------------------------------------------------------------------


def test_ssc_loss_ignores_255_and_prefers_the_truth():
    torch.manual_seed(0)
    target = torch.randint(0, 20, (2, 6, 6, 4))
    target[0, 0] = 255
    w = torch.ones(20)
    lam = {"ce": 1.0, "sem": 1.0, "geo": 1.0}
    good = torch.nn.functional.one_hot(target.clamp(max=19), 20).float() * 8.0
    bad = torch.randn(2, 6, 6, 4, 20)
    assert ssc_loss(good, target, w, lam)[0] < ssc_loss(bad, target, w, lam)[0]
    changed = good.clone()
    changed[0, 0] = torch.randn(6, 4, 20)  # only voxels whose target is 255
    assert torch.allclose(ssc_loss(good, target, w, lam)[0], ssc_loss(changed, target, w, lam)[0])


def flowssc_bin() -> Path:
    """The flowssc binary: $FLOWSSC_BIN, else target/debug (built by `cargo test`), else built now."""
    if os.environ.get("FLOWSSC_BIN"):
        return Path(os.environ["FLOWSSC_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    for profile in ("debug", "release"):
        if (target / profile / "flowssc").exists():
            return target / profile / "flowssc"
    subprocess.run(["cargo", "build", "-q", "--bin", "flowssc"], cwd=REPO, check=True)
    return target / "debug" / "flowssc"


def test_metric_equals_flowssc_eval(tmp_path):
    vox = DEMO / "sequences" / "08" / "voxels"
    m = SscMetric()
    rng = np.random.default_rng(1)
    for frame in ("000000", "000001"):
        truth = read_labels(vox / f"{frame}.label")
        pred = truth.copy()
        pred[pred == 255] = 0
        flip = rng.random(pred.shape) < 0.2
        pred[flip] = rng.integers(0, 20, flip.sum())
        out = tmp_path / "sequences" / "08" / "predictions" / f"{frame}.label"
        out.parent.mkdir(parents=True, exist_ok=True)
        LEARNING_MAP_INV[pred.reshape(-1)].astype("<u2").tofile(out)
        m.add(pred, read_target(vox, frame))
    # eval scores the frames that have predictions; give it a gt root holding just those two.
    gt = tmp_path / "gt" / "sequences" / "08"
    gt.mkdir(parents=True)
    (gt / "voxels").mkdir()
    for frame in ("000000", "000001"):
        for ext in (".label", ".invalid"):
            shutil.copy(vox / f"{frame}{ext}", gt / "voxels" / f"{frame}{ext}")
    res = subprocess.run([str(flowssc_bin()), "eval", "--pred", str(tmp_path), "--gt", str(tmp_path / "gt"), "--json"], capture_output=True, text=True, check=True)
    got = json.loads(res.stdout)
    ours = m.result()
    assert abs(100 * got["iou"] - ours["iou"]) < 1e-9
    assert abs(100 * got["miou"] - ours["miou"]) < 1e-9
    for name, v in ours["class_iou"].items():
        assert abs(100 * got["class_iou"][name] - v) < 1e-9, name


# ---- the command line: training, resume, DDP, export ---------------------------------------------


def train_cmd(stage: str, out: Path, *extra: str) -> list[str]:
    return [PY, "-m", "flowssc_ref.train", stage, "--config", "tiny", "--data", str(DEMO), "--out", str(out), "--workers", "0", "--threads", "1", *ONE_SEQ, *extra]


def run_cli(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=REPO / "reference", capture_output=True, text=True, **kw)


def losses_of(stage_dir: Path) -> list[float]:
    return [r["loss"] for r in map(json.loads, (stage_dir / "log.jsonl").read_text().splitlines()) if r["kind"] == "train"]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """Every stage of the tiny config for a few dozen steps on the demo frames."""
    out = tmp_path_factory.mktemp("run")
    res = run_cli(train_cmd("all", out, "--steps", "40", "--set", "dit.batch=4", "--set", "lr=3e-3", "--set", "dit.lr=1e-3", "--set", "warmup=5", "--set", "val_every=40", "--set", "val_frames=1", "--set", "augment=2"))
    assert res.returncode == 0, res.stderr[-3000:]
    return out


@pytest.mark.parametrize("stage", ["coarse", "vae", "dit"])
def test_each_stage_loss_falls(trained_run, stage):
    loss = losses_of(trained_run / stage)
    assert len(loss) == 40
    assert np.mean(loss[-8:]) < 0.8 * np.mean(loss[:8]), loss


def test_run_writes_settings_latents_and_plot(trained_run):
    for stage in ("coarse", "vae", "latents", "dit"):
        s = json.loads((trained_run / stage / "settings.json").read_text())
        assert s["config"]["name"] == "tiny" and s["stage"] == stage
    assert (trained_run / "latents" / "train_target.npy").exists()
    val = [json.loads(r) for r in (trained_run / "dit" / "log.jsonl").read_text().splitlines() if '"val"' in r]
    assert val and 0.0 <= val[-1]["iou"] <= 100.0
    res = run_cli([PY, "-m", "flowssc_ref.train", "plot", str(trained_run)])
    assert res.returncode == 0, res.stderr
    assert (trained_run / "curves.png").stat().st_size > 10_000


def wait_for(cond, what: str, timeout: float = 300.0) -> None:
    import time

    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


@pytest.mark.parametrize("stage,group", [("coarse", False), ("dit", False), ("coarse", True)])
def test_sigterm_then_resume_gives_the_same_losses(tmp_path, stage, group):
    """group: the signal goes to the whole process group (as `kill -- -PID`, a service manager
    or Ctrl-C do), data workers included; the main process must still write its checkpoint."""
    import signal

    extra = ["--batch", "2"] if stage == "dit" else []
    extra += ["--workers", "1"] if group else []
    steps = ["--steps", "30", "--set", "checkpoint_every=1000"]
    straight, resumed = tmp_path / "a", tmp_path / "b"
    for out in (straight, resumed):
        if stage == "dit":  # the DiT needs a VAE and a latent cache first
            for pre in ("vae", "coarse", "latents"):
                assert run_cli(train_cmd(pre, out, "--steps", "2")).returncode == 0
    assert run_cli(train_cmd(stage, straight, *steps, *extra)).returncode == 0
    proc = subprocess.Popen(train_cmd(stage, resumed, *steps, *extra), cwd=REPO / "reference", stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=group)
    log = resumed / stage / "log.jsonl"
    wait_for(lambda: log.exists() and len(log.read_text().splitlines()) >= 3 or proc.poll() is not None, "three logged steps")
    if group:
        os.killpg(proc.pid, signal.SIGTERM)
    else:
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "checkpoint written" in err
    stopped_at = len(losses_of(resumed / stage))
    assert 3 <= stopped_at < 30
    assert run_cli(train_cmd(stage, resumed, *steps, *extra)).returncode == 0
    assert losses_of(resumed / stage) == losses_of(straight / stage)


def test_resume_with_another_config_is_refused(tmp_path):
    assert run_cli(train_cmd("coarse", tmp_path, "--steps", "1")).returncode == 0
    res = run_cli([PY, "-m", "flowssc_ref.train", "coarse", "--config", "edge", "--data", str(DEMO), "--out", str(tmp_path), *ONE_SEQ, "--steps", "1"])
    assert res.returncode != 0
    assert "settings.json: this run was trained with another config 'tiny'" in res.stderr
    assert "differ" in res.stderr


def test_a_resume_ignores_the_runtime_dtype_but_not_the_networks():
    from flowssc_ref.train.cli import trained_keys_changed

    old = {"name": "edge", "runtime": {"dtype": "bf16"}, "dit": {"depth": 4}, "vae": {"x": 1}}
    assert trained_keys_changed(old, {**old, "runtime": {"dtype": "auto"}}) == []
    assert trained_keys_changed(old, {**old, "dit": {"depth": 6}, "vae": {"x": 2}}) == ["dit", "vae"]


def test_root_without_voxels_is_a_clear_error(tmp_path):
    (tmp_path / "sequences" / "08" / "image_2").mkdir(parents=True)
    res = run_cli([PY, "-m", "flowssc_ref.train", "coarse", "--config", "tiny", "--data", str(tmp_path), "--out", str(tmp_path / "run")])
    assert res.returncode == 2
    assert f"{tmp_path}: no voxels/*.label files" in res.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_matches_one_process(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    assert run_cli(train_cmd("coarse", one, "--steps", "3", "--batch", "2")).returncode == 0
    torchrun = Path(PY).parent / "torchrun"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [str(torchrun), "--nproc-per-node", "2", "--master-addr", "127.0.0.1", "--master-port", str(free_port()), "-m", "flowssc_ref.train", *train_cmd("coarse", two, "--steps", "3", "--batch", "1")[3:]]
    res = run_cli(cmd, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    a = torch.load(one / "coarse" / "checkpoint.pt", weights_only=False)
    b = torch.load(two / "coarse" / "checkpoint.pt", weights_only=False)
    for k in a["model"]:
        assert torch.allclose(a["model"][k], b["model"][k], atol=1e-6, rtol=1e-4), k
    assert np.allclose(losses_of(one / "coarse"), losses_of(two / "coarse"), rtol=1e-5)


def test_export_runs_in_rust_and_agrees_with_the_reference(trained_run, tmp_path):
    w = tmp_path / "w.safetensors"
    res = run_cli([PY, "-m", "flowssc_ref.train", "export", str(trained_run), "--out", str(w), "--dtype", "f32"])
    assert res.returncode == 0, res.stderr
    out = tmp_path / "out"
    subprocess.run([str(flowssc_bin()), "infer", "--model", "tiny", "--weights", str(w), "--data", str(DEMO), "--max-frames", "1", "--out", str(out), "--threads", "1"], check=True, capture_output=True)
    rust = np.fromfile(out / "sequences" / "08" / "predictions" / "000000.label", "<u2")
    cfg = Config.load("tiny")
    model = FlowSSC(cfg).eval()
    model.load_weights(str(w))
    p2, tr = read_calib(DEMO / "sequences" / "08" / "calib.txt")
    img, p = preprocess(read_image(DEMO / "sequences" / "08" / "image_2" / "000000.png"), p2, cfg)
    labels = model.run(img, p, tr, steps=1, seed=0, frame_id=0)["labels"].numpy()
    ref = LEARNING_MAP_INV[upsample_nearest(labels).reshape(-1)]
    assert (rust == ref).mean() > 0.999
    # Metadata: what the weights are and how they were made.
    from safetensors import safe_open

    with safe_open(str(w), "pt") as f:
        meta = f.metadata()
    assert meta["config"] == "tiny" and meta["untrained"] == ""
    assert json.loads(meta["train.dit"])["steps"] == 40


def test_cli_rejects_unknown_recipe_keys(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text("[coarse]\nstepz = 3\n")
    res = run_cli(train_cmd("coarse", tmp_path / "run", "--recipe", str(recipe)))
    assert res.returncode != 0 and "key 'stepz' is not an option of stage coarse" in res.stderr


def test_resolve_priorities(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text("[common]\nseed = 5\n[dit]\nsteps = 9\nbatch = 3\n")
    args = cli.build_parser().parse_args(["dit", "--config", "tiny", "--data", "x", "--out", "y", "--recipe", str(recipe), "--batch", "7", "--set", "coarse.steps=1"])
    opts = cli.resolve("dit", args)
    assert (opts["seed"], opts["steps"], opts["batch"]) == (5, 9, 7)


def test_evidence_table_scores_every_row_with_flowssc_eval(trained_run, tmp_path):
    w = tmp_path / "w.safetensors"
    assert run_cli([PY, "-m", "flowssc_ref.train", "export", str(trained_run), "--out", str(w), "--dtype", "f32"]).returncode == 0
    out = tmp_path / "evidence"
    res = run_cli([PY, "-m", "flowssc_ref.train", "evidence", "--weights", str(w), "--config", "tiny", "--data", str(DEMO), "--out", str(out), "--steps", "1,2", "--threads", "1", "--flowssc", str(flowssc_bin())], timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    ev = json.loads((out / "evidence.json").read_text())
    assert list(ev["rows"]) == ["VAE reconstruction", "coarse", "refined, 1 step", "refined, 2 steps", "degraded ground truth (input)", "universal: refined degraded input, 1 step"]
    for name, r in ev["rows"].items():
        assert 0.0 <= r["iou"] <= 100.0 and 0.0 <= r["miou"] <= 100.0, name
        assert len(r["class_iou"]) == 19
    # The degraded input is scored as written: compare with the metric of the same labels here.
    m = SscMetric()
    for fr in find_frames(DEMO):
        pred = read_labels(out / "degraded" / "sequences" / fr.sequence / "predictions" / f"{fr.frame}.label")
        m.add(pred, read_target(fr.seq_dir / "voxels", fr.frame))
    assert abs(m.result()["miou"] - ev["rows"]["degraded ground truth (input)"]["miou"]) < 1e-9
    assert "| VAE reconstruction |" in (out / "evidence.md").read_text()
    card = tmp_path / "MODEL_CARD.md"
    res = run_cli([PY, "-m", "flowssc_ref.train", "card", str(trained_run), "--weights", str(w), "--evidence", str(out / "evidence.json"), "--out", str(card), "--command", "python -m flowssc_ref.train all ..."])
    assert res.returncode == 0, res.stderr
    text = card.read_text()
    assert "# flowssc `tiny` weights" in text and "| coarse | 40 |" in text and "| VAE reconstruction |" in text


def test_init_starts_from_exported_weights(trained_run, tmp_path):
    w = tmp_path / "w.safetensors"
    assert run_cli([PY, "-m", "flowssc_ref.train", "export", str(trained_run), "--out", str(w), "--dtype", "f32"]).returncode == 0
    out = tmp_path / "again"
    assert run_cli(train_cmd("coarse", out, "--steps", "1", "--set", f"init={json.dumps(str(w))}", "--set", "lr=1e-12", "--set", "warmup=1")).returncode == 0
    a = torch.load(out / "coarse" / "checkpoint.pt", weights_only=False)["model"]
    from safetensors.torch import load_file

    b = load_file(str(w))
    for k, v in a.items():
        assert torch.allclose(v, b[f"coarse.{k}"], atol=1e-6), k


def test_dit_continues_from_exported_weights_in_a_new_run(trained_run, tmp_path):
    """latents + dit in a run that trained neither coarse nor VAE: both come from `init`, and the
    export carries them (and their training record) over unchanged."""
    w = tmp_path / "w.safetensors"
    assert run_cli([PY, "-m", "flowssc_ref.train", "export", str(trained_run), "--out", str(w), "--dtype", "f32"]).returncode == 0
    out = tmp_path / "more-dit"
    init = ["--set", f"init={json.dumps(str(w))}"]
    res = run_cli(train_cmd("latents", out, *init, "--set", "augment=1"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert "coarse: not trained in" in res.stderr and "vae: not trained in" in res.stderr
    res = run_cli(train_cmd("dit", out, *init, "--steps", "2", "--batch", "2", "--set", "val_every=0", "--set", "val_frames=1"))
    assert res.returncode == 0, res.stderr[-3000:]
    w2 = tmp_path / "w2.safetensors"
    res = run_cli([PY, "-m", "flowssc_ref.train", "export", str(out), "--out", str(w2), "--dtype", "f32"])
    assert res.returncode == 0, res.stderr[-3000:]
    from safetensors import safe_open
    from safetensors.torch import load_file

    a, b = load_file(str(w)), load_file(str(w2))
    for k in a:
        if k.startswith(("coarse.", "vae.")) and not k.startswith("vae.latent_"):
            assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("dit.")), "the DiT did not train"
    with safe_open(str(w), framework="pt") as f0, safe_open(str(w2), framework="pt") as f1:
        m0, m1 = f0.metadata(), f1.metadata()
    assert json.loads(m1["train.coarse"])["steps"] == json.loads(m0["train.coarse"])["steps"]
    assert json.loads(m1["train.vae"])["from_init"] == str(w)
    dit0, dit1 = json.loads(m0["train.dit"]), json.loads(m1["train.dit"])
    assert (dit1["steps_this_run"], dit1["steps"]) == (2, dit0["steps"] + 2)


def test_vae_decoder_continues_alone_and_keeps_the_latent_space(trained_run, tmp_path):
    """vae with freeze_encoder from exported weights, then export without latents or dit: only
    vae.decoder changes; the encoder, the latent statistics, coarse and the DiT (trained on that
    latent space) are the init file's. With the encoder free, export refuses the stale DiT."""
    w = tmp_path / "w.safetensors"
    assert run_cli([PY, "-m", "flowssc_ref.train", "export", str(trained_run), "--out", str(w), "--dtype", "f32"]).returncode == 0
    init = ["--set", f"init={json.dumps(str(w))}", "--steps", "2", "--set", "val_every=0", "--set", "val_frames=1"]
    out = tmp_path / "more-vae"
    res = run_cli(train_cmd("vae", out, *init, "--set", "freeze_encoder=true"))
    assert res.returncode == 0, res.stderr[-3000:]
    w2 = tmp_path / "w2.safetensors"
    res = run_cli([PY, "-m", "flowssc_ref.train", "export", str(out), "--out", str(w2), "--dtype", "f32"])
    assert res.returncode == 0, res.stderr[-3000:]
    from safetensors import safe_open
    from safetensors.torch import load_file

    a, b = load_file(str(w)), load_file(str(w2))
    assert a.keys() == b.keys()
    for k in a:
        if not k.startswith("vae.decoder."):
            assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("vae.decoder.")), "the decoder did not train"
    with safe_open(str(w), framework="pt") as f0, safe_open(str(w2), framework="pt") as f1:
        m0, m1 = f0.metadata(), f1.metadata()
    vae0, vae1 = json.loads(m0["train.vae"]), json.loads(m1["train.vae"])
    assert (vae1["steps_this_run"], vae1["steps"]) == (2, vae0["steps"] + 2)
    assert vae1["options"]["freeze_encoder"] is True
    assert json.loads(m1["train.dit"])["from_init"] == str(w)

    free = tmp_path / "free-vae"
    assert run_cli(train_cmd("vae", free, *init)).returncode == 0
    res = run_cli([PY, "-m", "flowssc_ref.train", "export", str(free), "--out", str(tmp_path / "w3.safetensors")])
    assert res.returncode != 0 and "freeze_encoder=true" in res.stderr, res.stderr[-3000:]
    assert not (tmp_path / "w3.safetensors").exists()


def test_bench_reports_every_stage_at_each_thread_count(tmp_path):
    out = tmp_path / "bench.json"
    res = run_cli([PY, "-m", "flowssc_ref.train", "bench", "--config", "tiny", "--data", str(DEMO), "--threads", "1", "--steps", "2", "--frames", "1", "--json", str(out)], timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    assert [(r["stage"], r["threads"]) for r in rows] == [("coarse", 1), ("vae", 1), ("latents", 1), ("dit", 1)]
    for r in rows:
        assert r["samples_per_s"] > 0 and r["peak_rss_mib"] > 100, r
    assert rows[2]["count"] == 9  # one training frame in the default 8 symmetries + one validation frame
    for stage in ("coarse", "vae", "latents", "dit"):
        assert f"| {stage} (" in res.stdout


def test_dit_decoded_loss_trains_the_dit_through_the_frozen_decoder(trained_run):
    from safetensors.torch import load_file

    from flowssc_ref.train import stages
    from flowssc_ref.train.dataset import model_target, split

    cfg = Config.load("tiny")
    model = FlowSSC(cfg)
    stages.load_stage_weights(model, trained_run, "vae")
    for k, v in load_file(str(trained_run / "latents" / "stats.safetensors")).items():
        getattr(model.vae, k.split(".")[-1]).copy_(v)
    args = cli.build_parser().parse_args(["dit", "--config", "tiny", "--data", str(DEMO), "--out", str(trained_run), *ONE_SEQ, "--set", "decoded=1"])
    opts = cli.resolve("dit", args)
    train, val = split(DEMO, ["08"], ["08"], need_images=False)
    st = stages.DitStage(cfg, model, train, val, trained_run / "latents", opts)
    takes = [n for n in range(100) if st.takes_decoded_loss(n)]
    assert len(takes) == 25 and not any(st.is_bootstrap(n) for n in takes)
    index = json.loads((trained_run / "latents" / "index.json").read_text())["train"]
    item = st.dataset[(1, 0, takes[0])]
    frame = next(f for f in train if f.key == index[1]["key"])
    assert np.array_equal(item["labels"].numpy(), transform_grid(model_target(cfg, frame), index[1]["code"]))
    loss, parts = st.sample_loss(item, torch.Generator().manual_seed(0), 0)
    assert parts["n_decoded"] == 1.0 and np.isfinite(parts["decoded"]) and parts["decoded"] > 0
    loss.backward()
    assert all(p.grad is None for p in model.vae.parameters())
    assert sum(float(p.grad.abs().sum()) for p in model.dit.parameters() if p.grad is not None) > 0
    _, plain = st.sample_loss(st.dataset[(1, 0, 0)], torch.Generator().manual_seed(0), 0)
    assert "decoded" not in plain


def test_warm_start_takes_the_blocks_of_another_configs_dit_and_keeps_its_patch_layers(tmp_path):
    """`--set warm_start=W` on the edge-t128 candidate: the edge DiT's blocks and embedders
    (same width and depth) are copied, the latent-shaped patch embedding and output layer kept."""
    from safetensors.torch import save_file

    from flowssc_ref.dit import TriplaneDiT
    from flowssc_ref.train.stages import warm_start

    edge = TriplaneDiT(Config.load("edge"))
    randomise(edge, seed=1)
    w = tmp_path / "edge-dit.safetensors"
    save_file({f"dit.{k}": v.contiguous() for k, v in edge.state_dict().items()}, str(w))
    t128 = TriplaneDiT(Config.load(str(REPO / "config" / "models" / "candidates" / "edge-t128.toml")))
    before = {k: v.clone() for k, v in t128.state_dict().items()}
    kept = warm_start(t128, str(w), "dit")
    after, source = t128.state_dict(), edge.state_dict()
    assert kept and all(k.startswith(("x_embed.", "final_layer.linear.")) for k in kept), kept
    for k, v in after.items():
        want = before[k] if k in kept else source[k]
        assert torch.equal(v, want), k
    assert any(k.startswith("blocks.") for k in after if k not in kept)
    with pytest.raises(ValueError, match="no vae tensor fits"):
        warm_start(t128, str(w), "vae")
