//! `flowssc top` against a running pipeline: it attaches by prefix without restarting
//! anything, reports every stage (pid, state, rate, frame time, age, drops, CPU, RSS) and the
//! shared memory, sees a restart the supervisor made, even when it attaches after it, and
//! refuses a prefix with no pipeline with a clear error.
// TEST ONLY stand-ins (the test transform): the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::process::{Command, Output};
use std::time::Instant;

use flowssc_stage::{Mode, PipelineConfig};
use pipeline_support::*;
use serde_json::Value;

/// Runs `flowssc top --json` on `config`'s prefix for `count` refreshes.
fn top(config: &PipelineConfig, count: u32) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .args(["top", "--json", "--interval", "300ms", "--window", "5s"])
        .args(["--prefix", &config.transport.prefix])
        .args(["--count", &count.to_string()])
        .output()
        .unwrap()
}

/// The JSON snapshots `top` printed (panics, with its stderr, unless it succeeded).
fn snapshots(out: &Output) -> Vec<Value> {
    assert!(
        out.status.success(),
        "top: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone())
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The row of `stage` in a snapshot.
fn row<'a>(snapshot: &'a Value, stage: &str) -> &'a Value {
    snapshot["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["stage"] == stage)
        .unwrap_or_else(|| panic!("no {stage} row in {snapshot}"))
}

#[test]
fn top_reports_every_stage_of_a_running_pipeline_and_sees_its_restarts() {
    let mut config = test_config("top", 0);
    config.mode = Mode::Live;
    config.source.rate_hz = 40.0;
    let mut consumer = Consumer::new(&config);
    let pipeline = Pipeline::start(&config);
    assert!(
        consumer.wait_until(|got| got.len() >= 10),
        "{}",
        pipeline.log()
    );
    let stages = ["ingest", "coarse", "refine", "decode"];
    let pids: Vec<i32> = stages
        .iter()
        .map(|s| pipeline.stage_pid(s).expect("a live stage"))
        .collect();

    let snaps = snapshots(&top(&config, 3));
    assert_eq!(snaps.len(), 3);
    let (first, last) = (&snaps[0], &snaps[2]);
    assert_eq!(last["prefix"], config.transport.prefix.as_str());
    assert_eq!(last["supervisor_pid"], pipeline.child.id());
    assert!(last["supervisor_rss_mib"].as_f64().unwrap() > 0.0, "{last}");
    assert!(last["nodes_alive"].as_u64().unwrap() >= 5, "{last}");
    assert!(last["shm"]["bytes"].as_u64().unwrap() > 0, "{last}");
    assert!(last["heartbeats"].as_u64().unwrap() > 0, "{last}");
    for (stage, pid) in stages.iter().zip(&pids) {
        let r = row(last, stage);
        assert_eq!(r["pid"], *pid, "{r}");
        assert_eq!(
            (&r["alive"], &r["state"]),
            (&Value::Bool(true), &"ready".into()),
            "{r}"
        );
        assert_eq!(r["restarts"], 0, "{r}");
        assert!(r["rate_hz"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["frame_ms"]["n"].as_u64().unwrap() > 0, "{r}");
        assert!(r["age_ms"]["n"].as_u64().unwrap() > 0, "{r}");
        assert!(r["peak_rss_mib"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["rss_mib"].as_f64().unwrap() > 0.0, "{r}");
        assert!(
            r["frames_out"].as_u64() > row(first, stage)["frames_out"].as_u64(),
            "{stage}: no progress between two refreshes: {first} {last}"
        );
    }
    // Each frame's age at decode includes its time in decode, and both come from the same
    // heartbeats, so the median age is at least the median frame time.
    let decode = row(last, "decode");
    let (age, own) = (&decode["age_ms"], &decode["frame_ms"]);
    assert_eq!(age["n"], own["n"], "{decode}");
    assert!(age["p50"].as_f64() >= own["p50"].as_f64(), "{decode}");

    // The monitor restarted nothing.
    for (stage, pid) in stages.iter().zip(&pids) {
        assert_eq!(pipeline.stage_pid(stage), Some(*pid), "{stage}");
    }

    // A restart made before a monitor attaches is still reported (the supervisor's count).
    send_signal(pids[1], libc::SIGKILL);
    let give_up = Instant::now() + PATIENCE;
    let restarted = loop {
        let snap = snapshots(&top(&config, 1)).remove(0);
        let coarse = row(&snap, "coarse").clone();
        if coarse["pid"] != pids[1] && coarse["alive"] == true && coarse["restarts"] == 1 {
            break Some(coarse);
        }
        if Instant::now() > give_up {
            break None;
        }
    };
    let coarse = restarted.unwrap_or_else(|| panic!("no restart seen\n{}", pipeline.log()));
    assert_eq!(coarse["state"], "ready", "{coarse}");
    drop(pipeline);
    assert_clean(&config, consumer);
}

#[test]
fn top_without_a_pipeline_fails_naming_the_prefix() {
    let config = test_config("topnone", 0);
    let out = top(&config, 1);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no running pipeline") && err.contains(&config.transport.prefix),
        "{err}"
    );
    assert!(out.stdout.is_empty());
    assert!(
        shm_files(&config.transport.prefix).is_empty(),
        "top left files"
    );
}
