//! `flowssc soak`: a short seeded soak of the live test pipeline injects faults, verifies every
//! output, and prints one JSON object with the invariant report's keys; it exits 0 because no
//! output was corrupted and no shared memory was left behind.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");

fn shm_files(prefix: &str) -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .count()
        })
        .unwrap_or(0)
}

#[test]
fn a_short_soak_reports_its_invariants_as_one_json_object() {
    let prefix = format!("ffsoak{}_", std::process::id());
    let out = Command::new(BIN)
        .args([
            "soak",
            "--duration",
            "4s",
            "--kill-every",
            "500ms",
            "--seed",
            "7",
        ])
        .args(["--json", "--prefix", &prefix])
        .env("FLOWSSC_LOG", "warn")
        .output()
        .expect("spawning flowssc soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}\n{stdout}\n{stderr}", out.status);
    let report: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    for key in [
        "frames_in",
        "frames_out",
        "degraded",
        "dropped",
        "corrupted",
        "restarts",
        "shm_files_before",
        "shm_files_after",
    ] {
        assert!(report[key].is_u64(), "{key} missing: {report}");
    }
    assert!(report["recovery_ms"]["p50"].is_f64(), "{report}");
    assert!(report["recovery_ms"]["p99"].is_f64(), "{report}");
    assert_eq!(report["corrupted"], 0, "{report}");
    assert_eq!(report["shm_files_after"], 0, "{report}");
    assert!(report["frames_out"].as_u64().unwrap() > 0, "{report}");
    let faults = report["kills"].as_u64().unwrap() + report["stalls"].as_u64().unwrap();
    assert!(faults > 0, "no fault injected: {report}");
    assert_eq!(shm_files(&prefix), 0);
}
