//! The supervisor's standby output publisher (live mode, `flow.frame-deadline` set, TEST ONLY
//! transform): while decode itself is stopped (SIGSTOP), DEGRADED frames (each one its frame's
//! coarse labels) keep arriving at an output consumer; after SIGCONT, or after the supervisor
//! restarts the stalled decode, refined frames resume. No sequence number comes out twice or
//! out of order, every payload is the expected one, the run report counts every output
//! exactly once, the standby's included, and neither shared memory nor the output claim file
//! is left behind. Every wait is on a condition with a generous bound; no timing
//! is asserted.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::time::Duration;

use flowssc_stage::{Mode, PipelineConfig};
use flowssc_wire::flags;
use pipeline_support::*;

/// A live test pipeline with a frame deadline and the default hold of one coarse frame
/// (`transport.coarse.max-borrowed` = 2) in decode's fallback and in the standby.
fn live_config(tag: &str, decode_deadline: Duration) -> PipelineConfig {
    let mut c = test_config(tag, 0);
    c.mode = Mode::Live;
    c.source.rate_hz = 20.0;
    c.flow.frame_deadline = Duration::from_millis(300);
    c.stages.decode.deadline = decode_deadline;
    c
}

fn refined(f: &Received) -> bool {
    !f.header.is_dropped() && !f.header.has_flag(flags::DEGRADED)
}

fn degraded(f: &Received) -> bool {
    f.header.has_flag(flags::DEGRADED)
}

/// The process state letter of `/proc/PID/stat` (`T` = stopped), if it exists.
fn process_state(pid: i32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

/// Polls `done` until it holds or [`PATIENCE`] passes; returns whether it held.
fn wait_for_condition(mut done: impl FnMut() -> bool) -> bool {
    let give_up = std::time::Instant::now() + PATIENCE;
    while !done() {
        if std::time::Instant::now() > give_up {
            return false;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    true
}

/// Every frame had its expected payload (DEGRADED: its coarse labels), sequence numbers only
/// increased (none published twice), and every number from the first received to the last
/// went out (a grid, a DEGRADED grid or a tombstone), whoever published it.
fn assert_sound(consumer: &Consumer, log: &str) {
    for f in &consumer.frames {
        assert!(f.correct, "wrong payload: {:?}\n{log}", f.header);
    }
    let seqs = consumer.sequences();
    for pair in seqs.windows(2) {
        assert!(
            pair[0] < pair[1],
            "sequence {} after {}: published twice or out of order: {seqs:?}\n{log}",
            pair[1],
            pair[0]
        );
    }
    if let (Some(first), Some(last)) = (seqs.first(), seqs.last()) {
        assert_eq!(
            seqs.len() as u64,
            last - first + 1,
            "sequence numbers missing: {seqs:?}\n{log}"
        );
    }
}

/// The numbers after `key` in `text` ("... 12 out" -> `number_before(text, " out")`).
fn number_before(text: &str, key: &str) -> u64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("no `{key}` in {text}"));
    let digits: String = text[..at]
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .collect();
    digits.chars().rev().collect::<String>().parse().unwrap()
}

/// The run report in the supervisor's log counts what went out exactly: its grids, DEGRADED
/// grids and tombstones are the consumer's (every sequence number once, whoever published
/// it), and its standby line names the standby's share: some DEGRADED grids, no more grids or
/// tombstones than the consumer got.
fn assert_report_counts(consumer: &Consumer, log: &str) {
    let summary = log
        .lines()
        .find(|l| l.starts_with("run stopped:"))
        .unwrap_or_else(|| panic!("no run report:\n{log}"));
    let (out, degraded_out, dropped) = (
        number_before(summary, " out ("),
        number_before(summary, " degraded)"),
        number_before(summary, " dropped"),
    );
    let got = |p: fn(&Received) -> bool| consumer.frames.iter().filter(|f| p(f)).count() as u64;
    let tombstones = got(|f| f.header.is_dropped());
    let grids = consumer.frames.len() as u64 - tombstones;
    assert_eq!(
        (out, degraded_out, dropped),
        (grids, got(degraded), tombstones),
        "the report's (out, degraded, dropped) are not what went out: {summary}\n{log}"
    );
    assert_eq!(
        out + dropped,
        consumer.sequences().len() as u64,
        "{summary}"
    );
    let standby = log
        .lines()
        .find(|l| l.contains("standby: the supervisor published"))
        .unwrap_or_else(|| panic!("the report does not name the standby:\n{log}"));
    let (total, standby_grids, standby_tombstones) = (
        number_before(standby, " of decode's outputs"),
        number_before(standby, " DEGRADED grids"),
        number_before(standby, " tombstones;"),
    );
    assert_eq!(total, standby_grids + standby_tombstones, "{standby}");
    assert!(standby_grids >= 5, "{standby}\n{log}");
    assert!(
        standby_grids <= degraded_out && standby_tombstones <= dropped,
        "{standby}\n{summary}"
    );
}

/// Stops decode, waits for DEGRADED frames from the standby while it is stopped, then
/// `recover`s it and waits for refined frames again; returns the supervisor's log.
fn stop_decode_then(tag: &str, decode_deadline: Duration, resume: bool) {
    let config = live_config(tag, decode_deadline);
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    let count = |got: &[Received], from: usize, p: fn(&Received) -> bool| {
        got[from.min(got.len())..].iter().filter(|f| p(f)).count()
    };
    assert!(
        consumer.wait_until(|got| count(got, 0, refined) >= 5),
        "no refined frames\n{}",
        pipeline.log()
    );
    let decode = pipeline.stage_pid("decode").expect("decode node");
    // Decode's heartbeat counting a frame goes out before the frame's wake-up
    // (`TensorPublisher::send_quiet`), but a consumer draining its queue may take a frame sent
    // after the one that woke it, in the microseconds before that frame's heartbeat: a decode
    // stopped there and then killed as stalled would never report it (README, accounting:
    // left out). So stop decode only once a new frame has arrived here and decode's main thread
    // is asleep again (blocked waiting for its next input, its sends and heartbeat done).
    let seen = consumer.frames.len();
    assert!(
        consumer.wait_until(|got| got.len() > seen),
        "no new frame before the stop\n{}",
        pipeline.log()
    );
    assert!(
        wait_for_condition(|| process_state(decode) == Some('S')),
        "decode never went back to waiting for input: {:?}",
        process_state(decode)
    );
    send_signal(decode, libc::SIGSTOP);
    let stopped_at = consumer.frames.len();
    let arrived = consumer.wait_until(|got| count(got, stopped_at, degraded) >= 5);
    let state = process_state(decode);
    if resume {
        send_signal(decode, libc::SIGCONT);
    }
    assert!(
        arrived,
        "no DEGRADED frames while decode was stopped: {:?}\n{}",
        consumer.sequences(),
        pipeline.log()
    );
    if resume {
        assert_eq!(state, Some('T'), "decode was not stopped the whole time");
    }
    let recovered_at = consumer.frames.len();
    assert!(
        consumer.wait_until(|got| count(got, recovered_at, refined) >= 5),
        "no refined frames after decode {}: {:?}\n{}",
        if resume { "resumed" } else { "was restarted" },
        consumer.sequences(),
        pipeline.log()
    );
    pipeline.signal(libc::SIGTERM);
    assert!(pipeline.wait().is_some(), "the supervisor did not stop");
    consumer.wait_until(|_| true);
    let log = pipeline.log();
    assert!(
        log.contains("standby published"),
        "the standby published nothing:\n{log}"
    );
    let decode_failed = log
        .lines()
        .any(|l| l.contains("stage failed") && l.contains("decode"));
    if resume {
        // SIGSTOP + SIGCONT makes a blocked epoll_wait return EINTR (signal(7)): that is no
        // termination request, and decode goes on as the same process.
        assert!(!decode_failed, "decode failed after its SIGCONT:\n{log}");
    } else {
        assert!(
            log.lines()
                .any(|l| l.contains("stalled") && l.contains("decode")),
            "the supervisor saw no stall of decode:\n{log}"
        );
    }
    assert_sound(&consumer, &log);
    assert_report_counts(&consumer, &log);
    assert!(
        supervisor_run_dirs(pipeline.child.id()).is_empty(),
        "the supervisor's run directory (with the output claim file) was left behind"
    );
    drop(pipeline);
    assert_clean(&config, consumer);
}

#[test]
fn a_stopped_decode_is_covered_by_the_standby_until_it_resumes() {
    // The stall deadline is far: decode is resumed, never restarted.
    stop_decode_then("fbcont", Duration::from_secs(60), true);
}

#[test]
fn a_stopped_decode_is_covered_by_the_standby_until_its_restart() {
    stop_decode_then("fbrest", Duration::from_secs(2), false);
}

/// The private run directories (`flowssc-supervisor-PID-*`) the supervisor `pid` left in the
/// temp dir or `$XDG_RUNTIME_DIR`.
fn supervisor_run_dirs(pid: u32) -> Vec<std::path::PathBuf> {
    let stem = format!("flowssc-supervisor-{pid}-");
    let bases = [
        Some(std::env::temp_dir()),
        std::env::var_os("XDG_RUNTIME_DIR").map(Into::into),
    ];
    bases
        .into_iter()
        .flatten()
        .filter_map(|base| std::fs::read_dir(base).ok())
        .flat_map(|dir| dir.filter_map(Result::ok))
        .filter(|e| e.file_name().to_string_lossy().starts_with(&stem))
        .map(|e| e.path())
        .collect()
}
