# Build a KITTI-layout root from frames bundled in two public repositories (bare git dirs).
# usage: python prepare.py MONOSCENE_GIT MMDET3D_GIT OUT
import io, pickle, subprocess, sys
from pathlib import Path
import numpy as np
from PIL import Image

mono, mmdet, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
def show(git, rev_path):
    return subprocess.run(["git", "--git-dir", git, "show", rev_path], check=True, capture_output=True).stdout
def row(a):
    return " ".join("%.12e" % v for v in np.asarray(a, dtype=np.float64)[:3].reshape(-1))
def put(seq, frame, png_bytes, p2, tr):
    d = out / "sequences" / seq
    (d / "image_2").mkdir(parents=True, exist_ok=True)
    Image.open(io.BytesIO(png_bytes)).convert("RGB").save(d / "image_2" / f"{frame}.png")
    (d / "calib.txt").write_text(f"P2: {row(p2)}\nTr: {row(tr)}\n")
def velo_to_rect(info):  # Tr of calib.txt = R0_rect * Tr_velo_to_cam (4x4 each)
    return np.array(info["images"]["R0_rect"], np.float64) @ np.array(info["lidar_points"]["Tr_velo_to_cam"], np.float64)

# 1. odometry-size frame (1226x370 = sequences 04-12), MonoScene PR #52; calibration of 04-12
P2_0412 = [[707.0912, 0, 601.8873, 46.88783], [0, 707.0912, 183.1104, 0.1178601], [0, 0, 1, 0.006203223]]
TR_0412 = [[-1.857739385241e-03, -9.999659513510e-01, -8.039975204516e-03, -4.784029760483e-03],
           [-6.481465826011e-03, 8.051860151134e-03, -9.999466081774e-01, -7.337429464231e-02],
           [9.999773098287e-01, -1.805528627661e-03, -6.496203536139e-03, -3.339968064433e-01]]
put("08", "000295", show(mono, "1eafc63:jupyter_notebooks/input_images/000295.jpg"), P2_0412, TR_0412)

# 2. KITTI object training frame 000008 (mmdetection3d demo): P2 from 000008.txt, Tr from 000008.pkl
p2 = np.array(show(mmdet, "fe25f7a:demo/data/kitti/000008.txt").split(), np.float64).reshape(4, 4)
info = pickle.loads(show(mmdet, "fe25f7a:demo/data/kitti/000008.pkl"))["data_list"][0]
put("obj000008", "000008", show(mmdet, "fe25f7a:demo/data/kitti/000008.png"), p2, velo_to_rect(info))

# 3. KITTI object training frame 000000 (mmdetection3d test data, a 256-colour PNG)
info = pickle.loads(show(mmdet, "fe25f7a:tests/data/kitti/kitti_infos_train.pkl"))["data_list"][0]
put("obj000000", "000000", show(mmdet, "fe25f7a:tests/data/kitti/training/image_2/000000.png"),
    info["images"]["CAM2"]["cam2img"], velo_to_rect(info))
