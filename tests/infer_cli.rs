//! `flowssc infer` end to end on the bundled demo frames with the tiny model: every frame is
//! written as a valid SemanticKITTI `.label`, results do not depend on the thread count, and the
//! universal mode (`--coarse-from`) refines another method's predictions.

mod cli_support;

use std::path::{Path, PathBuf};

use cli_support::{ROOT, flowssc_command, predictions, scratch, tiny_weights};

fn infer(weights: &Path, out: &Path, extra: &[&str]) {
    let output = flowssc_command()
        .args([
            "infer",
            "--model",
            "tiny",
            "--data",
            "data/demo",
            "--seed",
            "5",
            "--weights",
        ])
        .arg(weights)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "infer failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Original SemanticKITTI ids a prediction may hold (learning_map_inv).
const ORIGINAL_IDS: [u16; 20] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

#[test]
fn infer_writes_every_frame_and_is_thread_count_independent() {
    let dir = scratch("ic", "infer");
    let w = tiny_weights(&dir, 3);
    let (one, two) = (dir.join("one"), dir.join("two"));
    infer(&w, &one, &["--threads", "1", "--write-coarse"]);
    infer(&w, &two, &["--threads", "2"]);
    let a = predictions(&one);
    assert_eq!(
        a.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        ["000000.label", "000001.label", "000002.label"]
    );
    for (name, bytes) in &a {
        assert_eq!(bytes.len(), 256 * 256 * 32 * 2, "{name}: size");
        for pair in bytes.chunks_exact(2) {
            let id = u16::from_le_bytes([pair[0], pair[1]]);
            assert!(
                ORIGINAL_IDS.contains(&id),
                "{name}: id {id} is not an original SemanticKITTI id"
            );
        }
    }
    assert_eq!(
        a,
        predictions(&two),
        "1 and 2 threads must give the same bits"
    );

    // Universal mode: refine the coarse labels written above as if another method produced them;
    // the built-in coarse path and the external path then see the same coarse grid.
    let coarse_root = dir.join("coarse");
    std::fs::create_dir_all(coarse_root.join("sequences/08")).unwrap();
    std::fs::rename(
        one.join("sequences/08/coarse"),
        coarse_root.join("sequences/08/predictions"),
    )
    .unwrap();
    let external = dir.join("external");
    infer(
        &w,
        &external,
        &["--coarse-from", coarse_root.to_str().unwrap()],
    );
    assert_eq!(predictions(&external), a);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn infer_rejects_a_missing_coarse_prediction_naming_the_file() {
    let dir = scratch("ic", "infer-missing");
    let w = tiny_weights(&dir, 3);
    let empty = dir.join("empty");
    std::fs::create_dir_all(empty.join("sequences/08/predictions")).unwrap();
    let output = flowssc_command()
        .args([
            "infer",
            "--model",
            "tiny",
            "--data",
            "data/demo",
            "--weights",
        ])
        .arg(&w)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--coarse-from")
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("000000.label"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The `.npy` label grid (class indices, `[256][256][32]`) of `path`.
fn npy_labels(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let header = flowssc_scene::npy::parse_header(&bytes, path).unwrap();
    assert_eq!(header.shape, [256, 256, 32], "{}", path.display());
    bytes[header.data_offset..].to_vec()
}

#[test]
fn infer_writes_logits_whose_argmax_is_the_prediction() {
    let dir = scratch("ic", "logits");
    let w = tiny_weights(&dir, 3);
    let (with, without) = (dir.join("with"), dir.join("without"));
    let frame = ["--max-frames", "1", "--npy"];
    infer(&w, &with, &[&frame[..], &["--logits"]].concat());
    infer(&w, &without, &frame);
    let path = with.join("sequences/08/logits/000000.npy");
    let bytes = std::fs::read(&path).unwrap();
    let header = flowssc_scene::npy::parse_header(&bytes, &path).unwrap();
    // The tiny model's grid is 32 x 32 x 8, 20 classes; float32.
    assert_eq!(header.shape, [32, 32, 8, 20]);
    assert_eq!(header.dtype, flowssc_scene::npy::NpyDtype::F32);
    let logits: Vec<f32> = bytes[header.data_offset..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(logits.len(), 32 * 32 * 8 * 20);
    assert!(logits.iter().all(|v| v.is_finite()));
    // Each dataset voxel's label is the argmax (first maximum) of its model voxel's logits
    // (nearest upsampling by 8 x 8 x 4).
    let labels = npy_labels(&with.join("sequences/08/predictions/000000.npy"));
    for (voxel, &label) in labels.iter().enumerate() {
        let (x, y, z) = (voxel / (256 * 32), voxel / 32 % 256, voxel % 32);
        let model = ((x / 8) * 32 + y / 8) * 8 + z / 4;
        let row = &logits[model * 20..][..20];
        let best = (0..20).fold(0, |b, k| if row[k] > row[b] { k } else { b });
        assert_eq!(usize::from(label), best, "voxel {voxel}: {row:?}");
    }
    // Without --logits the decoder's fused last layer gives (nearly) the same labels.
    let plain = npy_labels(&without.join("sequences/08/predictions/000000.npy"));
    let agree = plain.iter().zip(&labels).filter(|(a, b)| a == b).count();
    assert!(
        agree as f64 >= 0.999 * labels.len() as f64,
        "{agree} of {} labels agree",
        labels.len()
    );
    assert!(!without.join("sequences/08/logits").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `data/demo` copied to `dir/data` (images, calib, voxels), so a test can spoil one file.
fn demo_copy(dir: &Path) -> PathBuf {
    let src = Path::new(ROOT).join("data/demo/sequences/08");
    let dst = dir.join("data/sequences/08");
    for sub in ["image_2", "voxels"] {
        std::fs::create_dir_all(dst.join(sub)).unwrap();
        for entry in std::fs::read_dir(src.join(sub)).unwrap() {
            let path = entry.unwrap().path();
            std::fs::copy(&path, dst.join(sub).join(path.file_name().unwrap())).unwrap();
        }
    }
    std::fs::copy(src.join("calib.txt"), dst.join("calib.txt")).unwrap();
    dir.join("data")
}

fn infer_exit(weights: &Path, data: &Path, out: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let output = flowssc_command()
        .args(["infer", "--model", "tiny", "--seed", "5", "--weights"])
        .arg(weights)
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    (output.status.code(), text)
}

#[test]
fn a_bad_frame_is_dropped_recorded_and_the_good_ones_still_written() {
    let dir = scratch("ic", "infer-bad-frame");
    let w = tiny_weights(&dir, 3);
    let all = dir.join("all");
    infer(&w, &all, &[]);
    let data = demo_copy(&dir);
    let png = data.join("sequences/08/image_2/000001.png");
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&png, &bytes[..bytes.len() / 2]).unwrap();

    let out = dir.join("out");
    let (code, text) = infer_exit(&w, &data, &out, &[]);
    assert_eq!(code, Some(3), "{text}");
    let mut expected = predictions(&all);
    expected.remove(1);
    assert_eq!(predictions(&out), expected, "{text}");
    assert!(
        text.contains("frame 08/000001 dropped (source-read)") && text.contains("000001.png"),
        "{text}"
    );
    assert!(
        text.contains("3 frames in, 2 written, 1 dropped (source-read 1)"),
        "{text}"
    );
    let manifest = std::fs::read_to_string(out.join("sequences/08/frames.csv")).unwrap();
    assert_eq!(
        manifest,
        "frame,status,reason\n000000,ok,\n000001,dropped,source-read\n000002,ok,\n"
    );

    // --fail-fast stops at it: frame 0 only, exit 1.
    let fast = dir.join("fast");
    let (code, text) = infer_exit(&w, &data, &fast, &["--fail-fast"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("--fail-fast"), "{text}");
    assert_eq!(predictions(&fast), expected[..1], "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_steps_and_threads_are_refused_before_anything_runs() {
    let dir = scratch("ic", "infer-args");
    let w = tiny_weights(&dir, 3);
    let data = Path::new("data/demo");
    for steps in ["0", "3", "1000"] {
        let (code, text) = infer_exit(&w, data, &dir.join("o"), &["--steps", steps]);
        assert_eq!(code, Some(2), "--steps {steps}: {text}");
        assert!(text.contains("power of two"), "{text}");
    }
    let (code, text) = infer_exit(&w, data, &dir.join("o"), &["--threads", "0"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("--threads"), "{text}");
    let (code, text) = infer_exit(&w, data, &dir.join("o"), &["--max-frames", "0"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("--max-frames: expected at least 1"), "{text}");
    assert!(!dir.join("o/sequences/08/predictions").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn init_weights_is_byte_identical_for_a_seed_and_the_model_id_follows_the_tensors() {
    let dir = scratch("ic", "init-weights");
    let (a, b) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
    for path in [&a, &b] {
        let status = flowssc_command()
            .args(["init-weights", "--config", "tiny", "--seed", "4", "--out"])
            .arg(path)
            .status()
            .unwrap();
        assert!(status.success());
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let id = |path: &Path| {
        let out = flowssc_command()
            .args(["model-info", "--config", "tiny", "--json", "--weights"])
            .arg(path)
            .output()
            .unwrap();
        assert!(out.status.success());
        let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        info["model_id"].as_str().unwrap().to_owned()
    };
    assert_eq!(id(&a), id(&b));
    assert_ne!(
        id(&a),
        id(&tiny_weights(&dir, 3)),
        "another seed, another id"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
