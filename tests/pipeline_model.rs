//! `flowssc run` with the real models (tiny config, deterministic random weights) across real
//! processes: every `.label` it writes for the bundled demo frames is byte-identical to the
//! single-process `flowssc infer`, with the built-in coarse predictor and with external coarse
//! predictions (`--coarse-from`), and a finished run leaves no shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod cli_support;
mod pipeline_support;

use std::path::Path;

use cli_support::{
    ROOT, assert_same_files, flowssc, flowssc_command, infer_args, predictions, run_args, scratch,
    shm_files, tiny_weights,
};

/// `flowssc run` with `extra` flags must write the same bytes as `flowssc infer` with them.
fn run_matches_infer(tag: &str, extra: &[&str]) {
    let dir = scratch("pm", tag);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let prefix = format!("fpm{}{tag}_", std::process::id());
    let data = format!("{ROOT}/data/demo");
    let config = format!("{ROOT}/config/pipeline.toml");
    flowssc(&infer_args(&data, infer_out.to_str().unwrap(), extra));
    let run_out_arg = run_out.to_str().unwrap();
    let log = flowssc(&run_args(&config, &data, &prefix, run_out_arg, extra));

    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 3, "the demo has 3 frames");
    assert_same_files(&predictions(&run_out), &expected, &log);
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
    let dir = scratch("pm", "src");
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

/// Every output header of `flowssc run` carries the model identity `flowssc model-info
/// --weights` computes for the same config and weights, and `--png` writes one picture per
/// frame beside the `.label` files.
#[test]
fn run_headers_carry_the_model_identity_and_png_renders_are_written() {
    let dir = scratch("pm", "id");
    let weights = tiny_weights(&dir, 5);
    let w = weights.to_str().unwrap();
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
    let mut run = flowssc_command()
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
