//! `flowssc bench pipeline --frames 6 --json` on the tiny model: the JSON has the documented
//! structure, every layout accounts for every requested frame (delivered or dropped with a
//! reason), the three layouts deliver the same labels for the same frames, and nothing is left
//! in /dev/shm. No timing is asserted.

mod cli_support;

use std::collections::BTreeMap;

use cli_support::{DEMO, ROOT, demo_sequence, flowssc_command, scratch, shm_files};
use flowssc_scene::image_io::{RgbImage, write_png};
use serde_json::Value;

const FRAMES: u64 = 6;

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

/// Runs `flowssc bench pipeline --json` on `data` with its own prefix and `warmup` warm-up
/// frames; returns the report.
fn bench(data: &str, tag: &str, warmup: u64) -> Value {
    bench_with(data, tag, warmup, &[])
}

/// [`bench`] with extra arguments (`--config FILE`).
fn bench_with(data: &str, tag: &str, warmup: u64, extra: &[&str]) -> Value {
    let prefix = format!("fbp{}{tag}_", std::process::id());
    let frames = FRAMES.to_string();
    let out = flowssc_command()
        .args(["bench", "pipeline", "--model", "tiny", "--json"])
        .args(["--frames", &frames, "--prefix", &prefix, "--data", data])
        .args(["--warmup", &warmup.to_string()])
        .args(extra)
        .env("FLOWSSC_LOG", "warn")
        .output()
        .expect("spawning flowssc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        matches!(out.status.code(), Some(0 | 3)),
        "bench failed: {}\n{stderr}",
        out.status
    );
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON document: {e}\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    });
    // Exit 3 exactly when some layout dropped frames (the report is printed either way).
    let dropped: u64 = report["layouts"]
        .as_array()
        .expect("layouts")
        .iter()
        .map(|l| l["dropped"]["total"].as_u64().expect("dropped.total"))
        .sum();
    assert_eq!(
        out.status.code(),
        Some(if dropped > 0 { 3 } else { 0 }),
        "{dropped} frames dropped\n{stderr}"
    );
    report
}

/// Checks the structure and the counts of every layout; returns each layout's checksums.
fn check(report: &Value) -> Vec<(String, BTreeMap<u64, String>)> {
    assert_eq!(report["frames_requested"].as_u64(), Some(FRAMES));
    // Every report says which machine and kernel path its figures came from.
    assert!(
        !report["cpu"].as_str().unwrap_or_default().is_empty(),
        "cpu"
    );
    assert!(
        ["scalar", "avx2", "avx512", "avx512bf16"].contains(&report["isa"].as_str().unwrap_or("?")),
        "isa {}",
        report["isa"]
    );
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
            for p in l["processes"].as_array().unwrap() {
                let (cpu, rss) = (p["cpu_s"].as_f64(), p["peak_rss_mib"].as_f64());
                assert!(
                    cpu.is_some_and(|c| c > 0.0) && rss.is_some_and(|r| r > 0.0),
                    "{name}: {p}"
                );
            }
        }
        assert!(roles.contains(&"bench"), "{name}: {roles:?}");
        let sums = checksums(l);
        assert_eq!(sums.len() as u64, frames, "{name}: one checksum per frame");
        outputs.push((name.to_owned(), sums));
    }
    let shm = &layouts[0]["shared_memory"];
    assert!(shm["footprint_bytes"].as_u64().unwrap() > 0, "{shm}");
    assert_eq!(shm["files_left"].as_u64(), Some(0), "{shm}");
    // Same frames and weights: the same labels, frame by frame, whatever the layout.
    let (first, reference) = &outputs[0];
    for (name, sums) in &outputs[1..] {
        assert_eq!(sums, reference, "{name} differs from {first}");
    }
    for key in [
        "transport_overhead_over_frame_time",
        "pipelined_over_ideal",
        "pipelined_throughput_over_ideal",
        "e2e_p99_over_p50",
    ] {
        assert!(report["targets"][key].as_f64().is_some(), "targets.{key}");
    }
    outputs
}

#[test]
fn bench_pipeline_json_is_complete_and_consistent() {
    let report = bench(&format!("{ROOT}/data/demo"), "ok", 2);
    assert_eq!(report["warmup"].as_u64(), Some(2));
    assert_eq!(report["frames_requested"].as_u64(), Some(FRAMES));
    let outputs = check(&report);
    for ((name, sums), l) in outputs.iter().zip(report["layouts"].as_array().unwrap()) {
        // The two warm-up frames (sequences 0 and 1) run but are left out of the statistics.
        let measured: Vec<u64> = sums.keys().copied().collect();
        assert_eq!(measured, (2..2 + FRAMES).collect::<Vec<_>>(), "{name}");
        let first = l["first_frame_e2e_ms"].as_f64();
        assert!(first.is_some_and(|ms| ms > 0.0), "{name}: {first:?}");
    }
    // Looped frames have their own frame ids (their own noise), so the grids differ.
    let distinct: std::collections::BTreeSet<&String> = outputs[0].1.values().collect();
    assert!(
        distinct.len() > 1,
        "every frame has the same labels: {distinct:?}"
    );
}

#[test]
fn an_unreadable_frame_is_dropped_with_its_reason_in_every_layout() {
    // The demo's three frames with the second one truncated: the loop of 6 holds it twice.
    let root = scratch("bp", "bad");
    let images = demo_sequence(&root, "08", &[("000000", "000000"), ("000002", "000002")]);
    let png = std::fs::read(format!("{ROOT}/{DEMO}/image_2/000001.png")).unwrap();
    std::fs::write(images.join("000001.png"), &png[..png.len() / 3]).unwrap();
    let report = bench(root.to_str().unwrap(), "bad", 0);
    let outputs = check(&report);
    for (l, (name, sums)) in report["layouts"].as_array().unwrap().iter().zip(&outputs) {
        assert_eq!(
            l["dropped"]["total"].as_u64(),
            Some(2),
            "{name}: {}",
            l["dropped"]
        );
        assert_eq!(
            l["dropped"]["reasons"]["source-read"].as_u64(),
            Some(2),
            "{name}: {}",
            l["dropped"]
        );
        let delivered: Vec<u64> = sums.keys().copied().collect();
        assert_eq!(delivered, [0, 2, 3, 5], "{name}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn every_layout_applies_the_exact_image_shape_rule() {
    // Frame 0 is a small image, frames 1 and 2 the demo's (1226 x 370). By the per-sequence rule
    // frame 0 would set the size and 1, 2 be refused; with `source.exact-image-shape` and the
    // demo size configured, every layout refuses frame 0 (twice in the loop of 6) instead.
    let root = scratch("bp", "exact");
    let images = demo_sequence(&root, "08", &[("000001", "000001"), ("000002", "000002")]);
    write_png(&images.join("000000.png"), &RgbImage::new(320, 96)).unwrap();
    let config = root.join("pipeline.toml");
    let default = std::fs::read_to_string(format!("{ROOT}/config/pipeline.toml")).unwrap();
    let exact = default
        .replace("exact-image-shape = false", "exact-image-shape = true")
        .replace(
            "image-shape = [3, 376, 1241]",
            "image-shape = [3, 370, 1226]",
        );
    assert!(
        exact.contains("exact-image-shape = true") && exact.contains("[3, 370, 1226]"),
        "config/pipeline.toml's [source] lines changed: {default}"
    );
    std::fs::write(&config, exact).unwrap();
    let report = bench_with(
        root.to_str().unwrap(),
        "exact",
        0,
        &["--config", config.to_str().unwrap()],
    );
    let outputs = check(&report);
    for (l, (name, sums)) in report["layouts"].as_array().unwrap().iter().zip(&outputs) {
        assert_eq!(
            l["dropped"]["reasons"]["image-shape"].as_u64(),
            Some(2),
            "{name}: {}",
            l["dropped"]
        );
        assert_eq!(l["dropped"]["total"].as_u64(), Some(2), "{name}");
        let delivered: Vec<u64> = sums.keys().copied().collect();
        assert_eq!(delivered, [1, 2, 4, 5], "{name}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_weights_fail_before_any_process_starts() {
    let prefix = format!("fbp{}w_", std::process::id());
    let weights =
        std::env::temp_dir().join(format!("flowssc-bp-{}.safetensors", std::process::id()));
    std::fs::write(&weights, b"not a safetensors file").unwrap();
    let out = flowssc_command()
        .args(["bench", "pipeline", "--frames", "2", "--prefix", &prefix])
        .arg("--weights")
        .arg(&weights)
        .output()
        .expect("spawning flowssc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "bad weights accepted:\n{stderr}");
    assert!(
        stderr.contains(weights.to_str().unwrap()),
        "error does not name the file:\n{stderr}"
    );
    assert!(
        !stderr.contains("stage spawned"),
        "a stage started:\n{stderr}"
    );
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
    let _ = std::fs::remove_file(&weights);
}

/// The pids and command lines of `parent`'s child processes.
fn children_of(parent: u32) -> Vec<(i32, String)> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter_map(|pid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            // The fields after the command name, which sits in parentheses.
            let rest = &stat[stat.rfind(')')? + 2..];
            let ppid: u32 = rest.split(' ').nth(1)?.parse().ok()?;
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            (ppid == parent).then_some((pid, cmd))
        })
        .collect()
}

/// Polls `done` until it holds or `bound` passes; true when it held.
fn wait_for(bound: std::time::Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = std::time::Instant::now();
    while start.elapsed() < bound {
        if done() {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    done()
}

#[test]
fn a_paused_bench_loses_no_frame_of_the_pipelined_layout() {
    // The bench reads the output outside the pipeline's credit loop. Paused (SIGSTOP) while
    // the stages run on, it must make decode wait, not lose the oldest frames to a full
    // buffer, and its SIGCONT must not end any loop.
    let frames = 12u64;
    let prefix = format!("fbp{}pause_", std::process::id());
    let child = flowssc_command()
        .args([
            "bench", "pipeline", "--model", "tiny", "--json", "--warmup", "0",
        ])
        .args(["--frames", &frames.to_string(), "--prefix", &prefix])
        .args(["--data", &format!("{ROOT}/data/demo")])
        .env("FLOWSSC_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawning flowssc");
    let bench = child.id();
    let long = std::time::Duration::from_secs(120);
    let ingest = || {
        children_of(bench)
            .into_iter()
            .find(|(_, cmd)| cmd.contains("stage ingest"))
    };
    assert!(wait_for(long, || ingest().is_some()), "no ingest stage");
    let decode = children_of(bench)
        .into_iter()
        .find(|(_, cmd)| cmd.contains("stage decode"))
        .expect("a decode stage")
        .0;
    // SAFETY: `kill` on the pid of our own child, which we have not reaped.
    assert_eq!(unsafe { libc::kill(bench as i32, libc::SIGSTOP) }, 0);
    // Decode blocked on the paused bench (sleeping in iceoryx2's retry, not waiting for input),
    // or, were it not held back, every frame through and ingest gone.
    let blocked = || {
        std::fs::read_to_string(format!("/proc/{decode}/wchan"))
            .is_ok_and(|w| w.contains("nanosleep"))
    };
    let waited = wait_for(long, || blocked() || ingest().is_none());
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(bench as i32, libc::SIGCONT) }, 0);
    assert!(waited, "decode neither blocked nor finished");
    let out = child.wait_with_output().expect("waiting for flowssc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).expect("one JSON document");
    for l in report["layouts"].as_array().expect("layouts") {
        let sums = checksums(l);
        assert_eq!(
            sums.keys().copied().collect::<Vec<_>>(),
            (0..frames).collect::<Vec<_>>(),
            "{}: {}\n{stderr}",
            l["name"],
            l["dropped"]
        );
    }
    assert!(shm_files(&prefix).is_empty(), "left in /dev/shm");
}
