//! Bad input mid-stream (issue 6): an image smaller than `transport.image.max-len` but of
//! another size than its sequence's frames, with the real `flowssc run` processes and the tiny
//! model. It is dropped with reason `image-shape` and a log line naming the file, the size found
//! and the size expected; the frames around it are written byte-identical to `flowssc infer`.

use std::path::{Path, PathBuf};
use std::process::Command;

use flowssc_scene::image_io::{RgbImage, write_png};

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const DEMO: &str = "data/demo/sequences/08";
const MODEL: [&str; 6] = ["--model", "tiny", "--seed", "3", "--steps", "2"];

/// Runs `flowssc ARGS` in the repository root; panics with its output unless it exits 0.
fn flowssc(args: &[&str]) -> String {
    let out = Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "info")
        .output()
        .expect("spawning flowssc");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "flowssc {args:?}: {}\n{text}",
        out.status
    );
    text
}

/// `ROOT/sequences/08` with the demo calibration and demo frames `(from, to)`.
fn sequence(root: &Path, frames: &[(&str, &str)]) -> PathBuf {
    let dir = root.join("sequences/08");
    std::fs::create_dir_all(dir.join("image_2")).unwrap();
    let demo = Path::new(ROOT).join(DEMO);
    std::fs::copy(demo.join("calib.txt"), dir.join("calib.txt")).unwrap();
    for (from, to) in frames {
        let src = demo.join(format!("image_2/{from}.png"));
        std::fs::copy(src, dir.join(format!("image_2/{to}.png"))).unwrap();
    }
    dir.join("image_2")
}

/// `(NNNNNN.label, bytes)` of `out/sequences/08/predictions`, sorted.
fn predictions(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(out.join("sequences/08/predictions"))
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    (name, std::fs::read(e.path()).unwrap())
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn a_small_image_of_another_size_mid_sequence_is_dropped_naming_its_sizes() {
    let dir = std::env::temp_dir().join(format!("flowssc-fis-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // 000000 and 000002 are the demo's 1226x370 frames; 000001 is 640x200 (fits max-len).
    let bad = dir.join("bad");
    let images = sequence(&bad, &[("000000", "000000"), ("000002", "000002")]);
    write_png(&images.join("000001.png"), &RgbImage::new(640, 200)).unwrap();
    let good = dir.join("good");
    sequence(&good, &[("000000", "000000"), ("000002", "000002")]);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let mut args = vec!["infer", "--data", good.to_str().unwrap()];
    args.extend_from_slice(&MODEL);
    args.extend_from_slice(&["--out", infer_out.to_str().unwrap()]);
    flowssc(&args);

    let prefix = format!("fis{}_", std::process::id());
    let config = format!("{ROOT}/config/pipeline.toml");
    let mut args = vec!["run", "--config", &config, "--data", bad.to_str().unwrap()];
    args.extend_from_slice(&MODEL);
    args.extend_from_slice(&["--prefix", &prefix, "--out", run_out.to_str().unwrap()]);
    let log = flowssc(&args);

    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 2);
    assert!(
        predictions(&run_out) == expected,
        "run differs from infer\n{log}"
    );
    assert!(
        log.contains("3 frames in, 2 out (0 degraded), 1 dropped (image-shape 1)"),
        "run report:\n{log}"
    );
    let line = log
        .lines()
        .find(|l| l.contains("000001.png"))
        .unwrap_or_else(|| panic!("no log line names 000001.png:\n{log}"));
    for part in [
        "640x200",
        "expected 1226x370",
        "first readable frame 000000",
    ] {
        assert!(line.contains(part), "{part:?} missing from: {line}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
