//! `flowssc infer --timings-json FILE` writes valid JSON with every frame and every stage
//! (the numbers `reference/flowssc_ref/bench_peers.py` reads), in both coarse modes.

mod cli_support;

use std::path::Path;
use std::process::Command;

use cli_support::{flowssc_command, scratch, tiny_weights};
use serde_json::Value;

const STAGES: [&str; 6] = [
    "coarse",
    "vae_encoder",
    "dit_step",
    "dit_sample",
    "vae_decoder",
    "total",
];

fn run_ok(cmd: &mut Command) {
    let output = cmd.output().unwrap();
    assert!(
        output.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

fn infer_json(weights: &Path, out: &Path, json: &Path, extra: &[&str]) -> Value {
    run_ok(
        flowssc_command()
            .args(["infer", "--model", "tiny", "--data", "data/demo"])
            .args(["--steps", "2", "--threads", "2", "--weights"])
            .arg(weights)
            .arg("--out")
            .arg(out)
            .arg("--timings-json")
            .arg(json)
            .args(extra),
    );
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).expect("valid JSON")
}

/// Every stage present, a finite non-negative number, `total` their sum.
fn check_stages(value: &Value, what: &str) {
    let number = |name: &str| {
        value[name]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}: `{name}` missing or not a number in {value}"))
    };
    for name in STAGES {
        let ms = number(name);
        assert!(ms.is_finite() && ms >= 0.0, "{what}: {name} = {ms}");
    }
    let sum =
        number("coarse") + number("vae_encoder") + number("dit_sample") + number("vae_decoder");
    assert!(
        (sum - number("total")).abs() <= 1e-9 * sum.max(1.0),
        "{what}: stages sum to {sum}, total {}",
        number("total")
    );
    assert!(
        (number("dit_step") * 2.0 - number("dit_sample")).abs() <= 1e-9 * sum.max(1.0),
        "{what}: dit_step is not dit_sample / steps"
    );
}

fn check_report(report: &Value, coarse_source: &str) -> Vec<String> {
    assert_eq!(report["model"], "tiny");
    assert_eq!(report["dtype"], "f32");
    assert_eq!(report["threads"], 2);
    assert_eq!(report["steps"], 2);
    assert_eq!(report["seed"], 0);
    assert_eq!(report["coarse_source"], coarse_source);
    assert!(report["isa"].as_str().is_some_and(|s| !s.is_empty()));
    let frames = report["frames"].as_array().expect("frames array");
    assert_eq!(frames.len(), 3, "data/demo has 3 frames");
    let mut names = Vec::new();
    for (n, frame) in frames.iter().enumerate() {
        assert_eq!(frame["sequence"], "08");
        assert!(frame["tokens"].as_u64().is_some_and(|t| t > 0), "{frame}");
        check_stages(&frame["wall_ms"], &format!("frame {n} wall"));
        check_stages(&frame["cpu_ms"], &format!("frame {n} cpu"));
        names.push(frame["frame"].as_str().unwrap().to_owned());
    }
    assert_eq!(report["mean"]["frames"], 3);
    assert_eq!(report["warm_mean"]["frames"], 2);
    for key in ["mean", "warm_mean"] {
        check_stages(&report[key]["wall_ms"], key);
        check_stages(&report[key]["cpu_ms"], key);
    }
    let mean = report["mean"]["wall_ms"]["coarse"].as_f64().unwrap();
    let by_hand = frames
        .iter()
        .map(|f| f["wall_ms"]["coarse"].as_f64().unwrap())
        .sum::<f64>()
        / 3.0;
    assert!((mean - by_hand).abs() <= 1e-9 * by_hand.max(1.0));
    names
}

#[test]
fn timings_json_has_every_frame_and_stage() {
    let dir = scratch("itj", "timings-json");
    let weights = tiny_weights(&dir, 1);
    let out = dir.join("out");
    let report = infer_json(
        &weights,
        &out,
        &dir.join("nested/image.json"),
        &["--dtype", "f32", "--npy"],
    );
    let names = check_report(&report, "image");
    assert_eq!(names, ["000000", "000001", "000002"]);

    // Universal mode: the refined predictions fed back as another method's coarse input.
    let report = infer_json(
        &weights,
        &dir.join("out2"),
        &dir.join("external.json"),
        &["--dtype", "f32", "--coarse-from", out.to_str().unwrap()],
    );
    check_report(&report, "external");
    std::fs::remove_dir_all(&dir).unwrap();
}
