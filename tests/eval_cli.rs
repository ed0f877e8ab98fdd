//! `flowssc eval` end to end on a temporary KITTI tree, against hand-computed scores.

use std::path::{Path, PathBuf};
use std::process::Command;

const VOXELS: usize = 2_097_152;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-evalcli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write_u16(path: &Path, values: &[u16]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn write_bits(path: &Path, bits: &[bool]) {
    let bytes: Vec<u8> = bits
        .chunks(8)
        .map(|c| {
            c.iter()
                .enumerate()
                .fold(0u8, |b, (n, &v)| b | (u8::from(v) << (7 - n)))
        })
        .collect();
    std::fs::write(path, bytes).unwrap();
}

/// Ground truth: voxels 0..100 car (10), 100..200 road (40), 200..210 other-structure (52,
/// ignored), the rest empty; `.invalid` on 150..200.
fn write_gt(root: &Path, frame: &str) {
    let mut gt = vec![0u16; VOXELS];
    gt[..100].fill(10);
    gt[100..200].fill(40);
    gt[200..210].fill(52);
    let dir = root.join("sequences/08/voxels");
    write_u16(&dir.join(format!("{frame}.label")), &gt);
    let mut invalid = vec![false; VOXELS];
    invalid[150..200].fill(true);
    write_bits(&dir.join(format!("{frame}.invalid")), &invalid);
}

/// Frame A: car on 0..50, road on 100..200, car on the ignored 200..210, building (50) on
/// 210..230 where the ground truth is empty. Frame B: all empty. `scale` maps the ids (for
/// class-index files).
fn write_preds(root: &Path, class_indices: bool) {
    let (car, road, building) = if class_indices {
        (1, 9, 13)
    } else {
        (10, 40, 50)
    };
    let mut a = vec![0u16; VOXELS];
    a[..50].fill(car);
    a[100..200].fill(road);
    a[200..210].fill(car);
    a[210..230].fill(building);
    let dir = root.join("sequences/08/predictions");
    write_u16(&dir.join("000000.label"), &a);
    write_u16(&dir.join("000005.label"), &vec![0u16; VOXELS]);
}

fn eval(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .arg("eval")
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn close(v: &serde_json::Value, want: f64) -> bool {
    (v.as_f64().unwrap() - want).abs() < 1e-6
}

#[test]
fn scores_match_hand_computation() {
    let dir = temp_dir("scores");
    let (gt, pred) = (dir.join("gt"), dir.join("pred"));
    write_gt(&gt, "000000");
    write_gt(&gt, "000005");
    write_preds(&pred, false);
    let (gt_s, pred_s) = (gt.to_str().unwrap(), pred.to_str().unwrap());

    let (ok, stdout, stderr) = eval(&["--pred", pred_s, "--gt", gt_s, "--json"]);
    assert!(ok, "{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    // Summed over both frames: car tp 50, fn 150 -> 0.25; road tp 50, fn 50 -> 0.5; building
    // fp 20 -> 0. Completion: TP 100, predicted occupied 120, gt occupied 300.
    assert_eq!(json["frames"], 2);
    assert!(close(&json["class_iou"]["car"], 0.25));
    assert!(close(&json["class_iou"]["road"], 0.5));
    assert!(close(&json["class_iou"]["building"], 0.0));
    assert!(close(&json["class_iou"]["traffic-sign"], 0.0));
    assert_eq!(json["class_iou"].as_object().unwrap().len(), 19);
    assert!(json["class_iou"].get("empty").is_none());
    assert!(close(&json["miou"], 0.75 / 19.0));
    assert!(close(&json["precision"], 100.0 / 120.0));
    assert!(close(&json["recall"], 100.0 / 300.0));
    assert!(close(&json["iou"], 100.0 / 320.0));

    let (ok, table, stderr) = eval(&["--pred", pred_s, "--gt", gt_s]);
    assert!(ok, "{stderr}");
    assert!(
        table.contains("car") && table.contains("25.00") && table.contains("31.25"),
        "{table}"
    );

    // The same predictions as class indices, read with --pred-class-indices.
    let pred_idx = dir.join("pred-idx");
    write_preds(&pred_idx, true);
    let (ok, stdout, stderr) = eval(&[
        "--pred",
        pred_idx.to_str().unwrap(),
        "--gt",
        gt_s,
        "--json",
        "--pred-class-indices",
    ]);
    assert!(ok, "{stderr}");
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&stdout).unwrap(),
        json
    );
    // ... and without the flag they are refused (class index 9 is no original id).
    let (ok, _, stderr) = eval(&["--pred", pred_idx.to_str().unwrap(), "--gt", gt_s]);
    assert!(!ok && stderr.contains("000000.label"), "{stderr}");

    // Range 12.8 m: these voxels sit at y = -25.5 m, outside |y| < 12.8, so nothing is scored.
    let (ok, stdout, stderr) = eval(&["--pred", pred_s, "--gt", gt_s, "--json", "--range", "12.8"]);
    assert!(ok, "{stderr}");
    let near: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(close(&near["iou"], 0.0) && close(&near["class_iou"]["car"], 0.0));
    assert!(close(&near["range_m"], 12.8));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_and_extra_frames() {
    let dir = temp_dir("missing");
    let (gt, pred) = (dir.join("gt"), dir.join("pred"));
    write_gt(&gt, "000000");
    write_gt(&gt, "000010");
    write_preds(&pred, false); // 000000 and 000005
    let (gt_s, pred_s) = (gt.to_str().unwrap(), pred.to_str().unwrap());
    let (ok, _, stderr) = eval(&["--pred", pred_s, "--gt", gt_s]);
    assert!(!ok);
    assert!(
        stderr.contains("08/000010") && stderr.contains("08/000005"),
        "{stderr}"
    );
    assert!(stderr.contains("--allow-missing"), "{stderr}");
    let (ok, stdout, stderr) = eval(&["--pred", pred_s, "--gt", gt_s, "--json", "--allow-missing"]);
    assert!(ok, "{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(json["frames"], 1);
    // Frame A alone: car tp 50 fn 50 -> 0.5.
    assert!(close(&json["class_iou"]["car"], 0.5));

    // A truncated .invalid is reported with its path.
    std::fs::write(gt.join("sequences/08/voxels/000000.invalid"), [0u8; 10]).unwrap();
    let (ok, _, stderr) = eval(&["--pred", pred_s, "--gt", gt_s, "--allow-missing"]);
    assert!(
        !ok && stderr.contains("000000.invalid") && stderr.contains("262144"),
        "{stderr}"
    );
    let (ok, _, stderr) = eval(&[
        "--pred",
        pred_s,
        "--gt",
        dir.join("nowhere").to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains("nowhere"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_prediction_holding_an_ignored_original_id_is_named_by_that_id() {
    let dir = temp_dir("ignored-id");
    let (gt, pred) = (dir.join("gt"), dir.join("pred"));
    write_gt(&gt, "000000");
    let mut values = vec![0u16; VOXELS];
    values[..100].fill(10);
    values[7] = 52; // other-structure: learning_map 0, the SSC rule ignore
    let file = pred.join("sequences/08/predictions/000000.label");
    write_u16(&file, &values);
    let (ok, _, stderr) = eval(&[
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
    ]);
    assert!(!ok, "an ignored id was scored");
    for want in [
        "000000.label",
        "voxel 7",
        "original id 52",
        "learning_map_inv",
    ] {
        assert!(stderr.contains(want), "`{want}` missing from: {stderr}");
    }
    assert!(!stderr.contains("found 255"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
