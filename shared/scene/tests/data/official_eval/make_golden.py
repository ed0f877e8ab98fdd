#!/usr/bin/env python3
"""Golden numbers for tests/official_golden.rs, from the OFFICIAL semantic-kitti-api script.

Writes a 3-frame KITTI tree (sequence 08) whose voxels come from splitmix64 hashes (the Rust test
regenerates the same grids), runs `evaluate_completion.py` of a semantic-kitti-api checkout on
it, and prints the scores.

    python3 make_golden.py /path/to/semantic-kitti-api /tmp/golden-tree

Needs numpy, pyyaml, scipy. On numpy >= 1.24 the script's `np.bool` must read `bool`.
"""
import os
import subprocess
import sys

import numpy as np

KEYS = [0, 1, 10, 11, 13, 15, 16, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 52, 60, 70, 71,
        72, 80, 81, 99, 252, 253, 254, 255, 256, 257, 258, 259]
INV = [0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81]
N = 256 * 256 * 32
M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def splitmix64(x):
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def draw(frame, k):
    n = np.arange(N, dtype=np.uint64)
    return splitmix64(np.uint64(frame) * np.uint64(1 << 40) + n * np.uint64(8) + np.uint64(k))


def frame_data(frame):
    keys = np.array(KEYS, dtype=np.uint16)
    inv = np.array(INV, dtype=np.uint16)
    gt = np.where(draw(frame, 0) % np.uint64(100) < np.uint64(70), np.uint16(0),
                  keys[(draw(frame, 1) % np.uint64(34)).astype(np.int64)])
    # A prediction copies the ground truth's class (as its learning_map_inv id) half the time.
    lm = {0: 0, 1: 0, 10: 1, 11: 2, 13: 5, 15: 3, 16: 5, 18: 4, 20: 5, 30: 6, 31: 7, 32: 8,
          40: 9, 44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 52: 0, 60: 9, 70: 15, 71: 16, 72: 17,
          80: 18, 81: 19, 99: 0, 252: 1, 253: 7, 254: 6, 255: 8, 256: 5, 257: 5, 258: 4, 259: 5}
    to_inv = np.zeros(260, dtype=np.uint16)
    for k, v in lm.items():
        to_inv[k] = INV[v]
    other = np.where(draw(frame, 3) % np.uint64(10) < np.uint64(6), np.uint16(0),
                     inv[((draw(frame, 3) >> np.uint64(8)) % np.uint64(20)).astype(np.int64)])
    pred = np.where(draw(frame, 2) % np.uint64(2) == np.uint64(0), to_inv[gt], other)
    invalid = (draw(frame, 4) % np.uint64(5) == np.uint64(0)).astype(np.uint8)
    return gt.astype(np.uint16), pred.astype(np.uint16), invalid


def main():
    api, tree = sys.argv[1], sys.argv[2]
    for frame in range(3):
        gt, pred, invalid = frame_data(frame)
        name = f"{5 * frame:06d}"
        d = os.path.join(tree, "gt/sequences/08/voxels")
        os.makedirs(d, exist_ok=True)
        gt.tofile(os.path.join(d, name + ".label"))
        np.packbits(invalid).tofile(os.path.join(d, name + ".invalid"))
        d = os.path.join(tree, "pred/sequences/08/predictions")
        os.makedirs(d, exist_ok=True)
        pred.tofile(os.path.join(d, name + ".label"))
    subprocess.run([sys.executable, "evaluate_completion.py", "-d", os.path.join(tree, "gt"),
                    "-p", os.path.join(tree, "pred"), "-s", "valid", "--output", tree],
                   cwd=api, check=True)
    print(open(os.path.join(tree, "scores.txt")).read())


if __name__ == "__main__":
    main()
