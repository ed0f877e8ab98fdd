//! `flowssc bench pipeline --frames 6 --json` on the tiny model: the JSON has the documented
//! structure, every layout accounts for every requested frame (delivered or dropped with a
//! reason), the three layouts deliver the same labels for the same frames, and nothing is left
//! in /dev/shm. No timing is asserted.

use std::collections::BTreeMap;
use std::process::Command;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const FRAMES: u64 = 6;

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

fn percentiles(v: &Value, what: &str) {
    for key in ["p50", "p90", "p99", "max"] {
        let x = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}.{key} missing: {v}"));
        assert!(x.is_finite() && x >= 0.0, "{what}.{key} = {x}");
    }
    assert!(
        v["p50"].as_f64() <= v["p99"].as_f64(),
        "{what}: p50 > p99: {v}"
    );
    assert!(
        v["p99"].as_f64() <= v["max"].as_f64(),
        "{what}: p99 > max: {v}"
    );
}

/// Output checksums by sequence number.
fn checksums(layout: &Value) -> BTreeMap<u64, String> {
    layout["checksums"]
        .as_array()
        .expect("checksums")
        .iter()
        .map(|c| {
            (
                c["sequence"].as_u64().expect("sequence"),
                c["fnv1a64"].as_str().expect("fnv1a64").to_owned(),
            )
        })
        .collect()
}

#[test]
fn bench_pipeline_json_is_complete_and_consistent() {
    let prefix = format!("fbp{}_", std::process::id());
    let frames = FRAMES.to_string();
    let out = Command::new(BIN)
        .args(["bench", "pipeline", "--model", "tiny", "--json"])
        .args(["--frames", &frames, "--prefix", &prefix])
        .args(["--data", &format!("{ROOT}/data/demo")])
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "warn")
        .output()
        .expect("spawning flowssc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "bench failed: {}\n{stderr}",
        out.status
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON document: {e}\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    });

    assert_eq!(report["frames_requested"].as_u64(), Some(FRAMES));
    let layouts = report["layouts"].as_array().expect("layouts");
    let names: Vec<&str> = layouts
        .iter()
        .map(|l| l["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["pipelined", "copying", "sequential"]);
    let mut outputs = Vec::new();
    for l in layouts {
        let name = l["name"].as_str().unwrap();
        let frames = l["frames"].as_u64().expect("frames");
        let dropped = l["dropped"]["total"].as_u64().expect("dropped.total");
        let by_reason: u64 = l["dropped"]["reasons"]
            .as_object()
            .expect("dropped.reasons")
            .values()
            .map(|v| v.as_u64().unwrap())
            .sum();
        assert_eq!(frames + dropped, FRAMES, "{name}: frames + drops");
        assert_eq!(by_reason, dropped, "{name}: reasons sum to the total");
        assert!(l["throughput_fps"].as_f64().unwrap() >= 0.0, "{name}");
        percentiles(&l["e2e_ms"], &format!("{name}.e2e_ms"));
        for stage in ["ingest", "coarse", "refine", "decode"] {
            percentiles(&l["stages"][stage], &format!("{name}.stages.{stage}"));
        }
        let hops = l["hops"].as_array().expect("hops");
        assert_eq!(
            hops.len(),
            if name == "sequential" { 0 } else { 4 },
            "{name}"
        );
        for h in hops {
            assert!(h["payload_bytes"].as_u64().unwrap() > 0, "{name}: {h}");
            percentiles(&h["overhead_ms"], &format!("{name}.hops"));
        }
        let roles: Vec<&str> = l["processes"]
            .as_array()
            .expect("processes")
            .iter()
            .map(|p| p["role"].as_str().unwrap())
            .collect();
        if name != "sequential" {
            for stage in ["ingest", "coarse", "refine", "decode"] {
                assert!(
                    roles.contains(&stage),
                    "{name}: no {stage} process in {roles:?}"
                );
            }
        }
        assert!(roles.contains(&"bench"), "{name}: {roles:?}");
        let sums = checksums(l);
        assert_eq!(sums.len() as u64, frames, "{name}: one checksum per frame");
        outputs.push((name, sums));
    }
    let shm = &layouts[0]["shared_memory"];
    assert!(shm["footprint_bytes"].as_u64().unwrap() > 0, "{shm}");
    assert_eq!(shm["files_left"].as_u64(), Some(0), "{shm}");
    // Same frames and weights: the same labels, frame by frame, whatever the layout.
    let (first, reference) = &outputs[0];
    for (name, sums) in &outputs[1..] {
        for (seq, sum) in sums {
            if let Some(want) = reference.get(seq) {
                assert_eq!(sum, want, "frame {seq}: {name} differs from {first}");
            }
        }
    }
    for key in [
        "transport_overhead_over_frame_time",
        "pipelined_over_ideal",
        "e2e_p99_over_p50",
    ] {
        assert!(report["targets"][key].as_f64().is_some(), "targets.{key}");
    }
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
}
