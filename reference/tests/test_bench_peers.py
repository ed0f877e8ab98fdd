"""Tests of the side-by-side benchmark (not part of CI): `cd reference && ../.venv/bin/python -m
unittest tests/test_bench_peers.py` (or pytest). The end-to-end case runs `bench_peers` on the
tiny config with one round; it needs torch, onnxruntime, onnxscript and cargo (or FLOWSSC_BIN,
a built `flowssc` binary) and is skipped without the Python packages."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import struct
import sys
import tempfile
import unittest
import zlib
from pathlib import Path

import numpy as np

if importlib.util.find_spec("torch") is None:  # the flowssc_ref package imports torch
    raise unittest.SkipTest("needs torch")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from flowssc_ref import bench_inputs as bi  # noqa: E402

HAVE_PEERS = all(importlib.util.find_spec(m) for m in ("onnxruntime", "onnxscript"))


def paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def encode_png(rgb: np.ndarray, filters: list[int], alpha: bool) -> bytes:
    """A PNG whose row y uses filter filters[y % len(filters)] (a test encoder, scalar)."""
    h, w, _ = rgb.shape
    px = np.concatenate([rgb, np.full((h, w, 1), 200, np.uint8)], axis=2) if alpha else rgb
    bpp = px.shape[2]
    rows, prev = [], [0] * (w * bpp)
    for y in range(h):
        cur = [int(v) for v in px[y].reshape(-1)]
        kind = filters[y % len(filters)]
        out = []
        for i, x in enumerate(cur):
            a = cur[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            pred = [0, a, b, (a + b) >> 1, paeth(a, b, c)][kind]
            out.append((x - pred) & 0xFF)
        rows.append(bytes([kind] + out))
        prev = cur

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6 if alpha else 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b"")


class InputsTest(unittest.TestCase):
    def test_png_every_filter_rgb_and_rgba(self):
        rng = np.random.default_rng(1)
        for alpha in (False, True):
            for w in (1, 2, 7):
                rgb = rng.integers(0, 256, (11, w, 3), dtype=np.uint8)
                with tempfile.TemporaryDirectory() as d:
                    path = Path(d) / "x.png"
                    path.write_bytes(encode_png(rgb, [0, 1, 2, 3, 4, 4, 3, 1], alpha))
                    np.testing.assert_array_equal(bi.read_png(path), rgb)

    def test_png_rejects_other_formats(self):
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "x.png"
            path.write_bytes(b"GIF89a")
            with self.assertRaisesRegex(ValueError, "not a PNG"):
                bi.read_png(path)

    def test_label_classes_round_trip_and_bad_id(self):
        classes = np.arange(math.prod(bi.DATASET_GRID), dtype=np.int64) % 20
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "x.label"
            np.asarray(bi.ORIGINAL_IDS, "<u2")[classes].tofile(path)
            np.testing.assert_array_equal(bi.read_label_classes(path).reshape(-1), classes)
            ids = np.asarray(bi.ORIGINAL_IDS, "<u2")[classes]
            ids[5] = 12
            ids.tofile(path)
            with self.assertRaisesRegex(ValueError, "id 12"):
                bi.read_label_classes(path)

    def test_thin_keeps_every_kth_token(self):
        labels = np.zeros((4, 4, 4), np.uint8)
        labels.reshape(-1)[[1, 5, 6, 9, 20, 33, 40]] = [3, 4, 5, 6, 7, 8, 9]
        labels.reshape(-1)[2] = 255  # ignored voxels are not tokens
        thinned, k = bi.thin(labels, 3)
        self.assertEqual(k, 3)
        kept = np.flatnonzero(thinned)
        np.testing.assert_array_equal(kept, [1, 9, 40])
        np.testing.assert_array_equal(thinned.reshape(-1)[kept], [3, 6, 9])
        self.assertEqual(bi.token_count(thinned), 3)
        same, k = bi.thin(labels, 100)
        self.assertEqual(k, 1)
        self.assertEqual(bi.token_count(same), 7)

    def test_grid_maps_are_inverse(self):
        from flowssc_ref.config import Config

        cfg = Config.load("tiny")
        model = np.random.default_rng(2).integers(0, 20, cfg.grid, dtype=np.uint8)
        full = bi.to_dataset_grid(model, cfg)
        self.assertEqual(full.shape, bi.DATASET_GRID)
        np.testing.assert_array_equal(bi.to_model_grid(full, cfg), model)

    def test_config_variant_switches_attention(self):
        import tomllib

        with tempfile.TemporaryDirectory() as d:
            for mode in ("global", "local"):
                path = bi.config_variant("edge", mode, Path(d))
                raw = tomllib.loads(path.read_text())
                self.assertEqual(raw["vae"]["encoder"]["attention"], mode)


@unittest.skipUnless(HAVE_PEERS, "needs onnxruntime and onnxscript")
class TinyEndToEndTest(unittest.TestCase):
    def test_tiny_one_round(self):
        from flowssc_ref import bench_peers

        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "peers.json"
            args = ["--config", "tiny", "--runs", "1", "--warmup", "0", "--threads", "1", "--work", str(Path(d) / "work"), "--json", str(out)]
            if os.environ.get("FLOWSSC_BIN"):
                args += ["--flowssc", os.environ["FLOWSSC_BIN"]]
            bench_peers.main(args)
            res = json.loads(out.read_text())
        self.assertEqual(res["errors"], {"1": {}})
        rows = res["threads"]["1"]
        for stage in bench_peers.STAGES:
            peers = [p for p in bench_peers.PEERS if p != "torch f32 sdpa" or stage in ("vae_encoder_global", "vae_encoder_local")]
            if stage == "vae_encoder_local_full":
                peers = ["flowssc f32", "flowssc bf16"]
            self.assertEqual(sorted(rows[stage]), sorted(peers), stage)
            for peer in peers:
                for key in ("wall_ms_median", "cpu_ms_median"):
                    v = rows[stage][peer][key]
                    self.assertTrue(math.isfinite(v) and v >= 0, f"{stage} {peer} {key} = {v}")
                self.assertEqual(len(rows[stage][peer]["wall_ms"]), 1)
        checks = res["checks"]
        coarse = checks["coarse labels"]
        self.assertGreater(coarse["torch f32 tokens"], 0)
        self.assertGreaterEqual(coarse["flowssc f32 vs torch f32"], 0.999)
        self.assertGreaterEqual(coarse["flowssc bf16 vs torch f32"], 0.99)
        self.assertGreaterEqual(coarse["onnxruntime vs torch f32"], 0.999)
        for mode in ("global", "local"):
            c = checks[f"thin grid, {mode} encoder -> 1 step -> labels"]
            self.assertGreaterEqual(c["flowssc f32 labels vs torch f32"], 0.999, c)
            self.assertGreaterEqual(c["flowssc bf16 labels vs torch f32"], 0.99, c)
            self.assertGreaterEqual(c["onnxruntime labels vs torch f32"], 0.999, c)
            self.assertLessEqual(c["onnxruntime latent max abs error"], 1e-4 * max(c["latent max abs (scale)"], 1.0), c)
            self.assertLessEqual(c["torch sdpa latent max abs error"], 1e-4 * max(c["latent max abs (scale)"], 1.0), c)
            self.assertLessEqual(c["onnxruntime velocity max abs error"], 1e-4 * max(c["velocity max abs (scale)"], 1.0), c)
        self.assertEqual(res["inputs"]["thin_every_kth"], 1, "tiny has fewer voxels than --tokens")
        self.assertEqual(res["inputs"]["thin_tokens"], res["inputs"]["coarse_tokens_full"][0])


if __name__ == "__main__":
    unittest.main()
