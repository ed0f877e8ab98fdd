//! `flowssc run` with the real models (tiny config, deterministic random weights) across real
//! processes: every `.label` it writes for the bundled demo frames is byte-identical to the
//! single-process `flowssc infer`, with the built-in coarse predictor and with external coarse
//! predictions (`--coarse-from`), and a finished run leaves no shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A fresh scratch folder of this test process.
fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-pm-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `flowssc ARGS` to completion; panics with its output unless it exits 0.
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
        "flowssc {args:?} failed: {}\n{text}",
        out.status
    );
    text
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

/// The demo's prediction files under `out`, sorted, with their bytes.
fn predictions(out: &Path) -> Vec<(String, Vec<u8>)> {
    let dir = out.join("sequences/08/predictions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "label"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    files.sort();
    files
}

/// `flowssc run` with `extra` flags must write the same bytes as `flowssc infer` with them.
fn run_matches_infer(tag: &str, extra: &[&str]) {
    let dir = scratch(tag);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let prefix = format!("fpm{}{tag}_", std::process::id());
    let data = format!("{ROOT}/data/demo");
    let config = format!("{ROOT}/config/pipeline.toml");
    let mut infer = vec![
        "infer", "--data", &data, "--model", "tiny", "--seed", "3", "--steps", "2",
    ];
    infer.extend_from_slice(&["--out", infer_out.to_str().unwrap()]);
    infer.extend_from_slice(extra);
    flowssc(&infer);
    let mut run = vec![
        "run", "--config", &config, "--data", &data, "--model", "tiny",
    ];
    run.extend_from_slice(&["--seed", "3", "--steps", "2", "--prefix", &prefix]);
    run.extend_from_slice(&["--out", run_out.to_str().unwrap()]);
    run.extend_from_slice(extra);
    let log = flowssc(&run);

    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 3, "the demo has 3 frames");
    let got = predictions(&run_out);
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&expected), "{log}");
    for ((name, a), (_, b)) in got.iter().zip(&expected) {
        assert!(
            a == b,
            "{name}: flowssc run differs from flowssc infer\n{log}"
        );
    }
    assert!(
        log.contains("3 frames in, 3 out (0 degraded), 0 dropped (none)"),
        "no run report:\n{log}"
    );
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_with_the_coarse_predictor_equals_infer() {
    run_matches_infer("img", &[]);
}

#[test]
fn run_with_external_coarse_predictions_equals_infer() {
    // External predictions: the coarse labels infer writes, laid out as another method's output.
    let dir = scratch("src");
    let data = format!("{ROOT}/data/demo");
    flowssc(&[
        "infer",
        "--data",
        &data,
        "--model",
        "tiny",
        "--write-coarse",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let from = dir.join("external");
    let preds = from.join("sequences/08/predictions");
    std::fs::create_dir_all(&preds).unwrap();
    for entry in std::fs::read_dir(dir.join("sequences/08/coarse")).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, preds.join(p.file_name().unwrap())).unwrap();
    }
    run_matches_infer("ext", &["--coarse-from", from.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(&dir);
}

mod pipeline_support;

/// Every output header of `flowssc run` carries the model identity `flowssc model-info
/// --weights` computes for the same config and weights, and `--png` writes one picture per
/// frame beside the `.label` files.
#[test]
fn run_headers_carry_the_model_identity_and_png_renders_are_written() {
    let dir = scratch("id");
    let weights = dir.join("w.safetensors");
    let w = weights.to_str().unwrap();
    flowssc(&[
        "init-weights",
        "--config",
        "tiny",
        "--seed",
        "5",
        "--out",
        w,
    ]);
    let info = flowssc(&["model-info", "--config", "tiny", "--json", "--weights", w]);
    let json_start = info.find('{').expect("a JSON object");
    let report: serde_json::Value = serde_json::Deserializer::from_str(&info[json_start..])
        .into_iter()
        .next()
        .expect("a JSON object")
        .unwrap();
    let expected = report["model_id"].as_str().expect("model_id").to_owned();
    assert_eq!(expected.len(), 64);

    let prefix = format!("fpm{}id_", std::process::id());
    let config_path = format!("{ROOT}/config/pipeline.toml");
    let mut config = flowssc_stage::PipelineConfig::from_file(Path::new(&config_path)).unwrap();
    config.transport.prefix = prefix.clone();
    let mut consumer = pipeline_support::Consumer::new(&config);
    let out = dir.join("out");
    let data = format!("{ROOT}/data/demo");
    let mut run = Command::new(BIN)
        .args([
            "run",
            "--config",
            &config_path,
            "--data",
            &data,
            "--model",
            "tiny",
        ])
        .args([
            "--steps",
            "2",
            "--weights",
            w,
            "--prefix",
            &prefix,
            "--png",
            "--out",
        ])
        .arg(&out)
        .current_dir(ROOT)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let all = consumer.wait_until(|got| got.len() >= 3);
    let status = run.wait().unwrap();
    assert!(
        all && status.success(),
        "frames {:?}, {status}",
        consumer.sequences()
    );
    for f in &consumer.frames {
        let hex: String = f
            .header
            .model_id
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(hex, expected, "frame {}", f.header.frame_id);
        assert!(!f.header.is_dropped());
    }
    for frame in ["000000", "000001", "000002"] {
        let png = out.join(format!("sequences/08/render/{frame}.png"));
        let picture = flowssc_scene::image_io::read_png(&png)
            .unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        assert!(picture.width > 0 && picture.height > 0);
    }
    drop(consumer);
    let _ = flowssc_wire::release_namespace(&config.transport);
    assert!(
        shm_files(&prefix).is_empty(),
        "left: {:?}",
        shm_files(&prefix)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
