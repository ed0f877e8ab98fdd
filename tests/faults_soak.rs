//! `flowssc soak`: a short seeded soak of the live test pipeline injects faults, verifies every
//! output, and prints one JSON object with the invariant report's keys; it exits 0 because no
//! output was corrupted, every frame was accounted for exactly and no shared memory was left
//! behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod cli_support;

use cli_support::{flowssc_command, shm_files};

#[test]
fn a_short_soak_reports_its_invariants_as_one_json_object() {
    let prefix = format!("ffsoak{}_", std::process::id());
    let out = flowssc_command()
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
    // Every frame is accounted for, exactly: published, dropped with a counted reason (and
    // then a tombstone on the output), or still in flight when the pipeline stopped.
    let n = |key: &str| {
        report[key]
            .as_u64()
            .unwrap_or_else(|| panic!("{key}: {report}"))
    };
    assert_eq!(report["unaccounted"], 0, "{report}");
    assert_eq!(
        n("frames_in"),
        n("published") + n("dropped") + n("in_flight_at_stop"),
        "{report}"
    );
    assert_eq!(report["duplicates"], 0, "{report}");
    // ... and the consumer's view agrees: what it missed of what decode put out is exactly
    // the grids and tombstones it did not receive.
    assert!(n("frames_out") <= n("published"), "{report}");
    assert!(n("tombstones") <= n("dropped"), "{report}");
    assert_eq!(
        n("lost_at_consumer"),
        (n("published") - n("frames_out")) + (n("dropped") - n("tombstones")),
        "{report}"
    );
    assert_eq!(
        n("missing_at_consumer"),
        n("lost_at_consumer") + n("in_flight_at_stop"),
        "{report}"
    );
    let by_reason = |key: &str, reason: &str| report[key][reason].as_u64().unwrap_or(0);
    assert!(
        by_reason("tombstones_by_reason", "restart") <= by_reason("dropped_by_reason", "restart"),
        "{report}"
    );
    assert_eq!(report["shm_files_after"], 0, "{report}");
    assert!(report["frames_out"].as_u64().unwrap() > 0, "{report}");
    let faults = report["kills"].as_u64().unwrap() + report["stalls"].as_u64().unwrap();
    assert!(faults > 0, "no fault injected: {report}");
    assert_eq!(shm_files(&prefix).len(), 0);
}
