//! Fault injection, scenario 7: external consumers of the output service cannot block the
//! pipeline. A slow consumer subscribes to `labels` and never reads (its queue overflows,
//! latest wins); a dead consumer (a child process) is SIGKILLed while holding borrowed samples.
//! The pipeline keeps delivering every frame to the test's own consumer, finishes, and leaves no
//! shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use flowssc_stage::PipelineConfig;
use flowssc_wire::{LabelsHop, create_node, open_tensor_service};
use pipeline_support::*;

/// Environment of the child process: `CONFIG_FILE;MARKER`.
const CHILD_ENV: &str = "FLOWSSC_TEST_HOLDING_CONSUMER";

/// Entry point of the dead-consumer child process (this test binary re-run with `CHILD_ENV`
/// set): borrows `max-borrowed` output samples, writes the marker and holds them until killed.
/// Without `CHILD_ENV` (a normal test run) it has nothing to do.
#[test]
fn holding_consumer_child() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let (config, marker) = spec.split_once(';').unwrap();
    let config = PipelineConfig::from_file(std::path::Path::new(config)).unwrap();
    let node = create_node(&config.transport, "flowssc-holding-consumer").unwrap();
    let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
    let subscriber = service.subscriber().unwrap();
    std::fs::write(format!("{marker}.subscribed"), b"").unwrap();
    let mut held = Vec::new();
    let give_up = Instant::now() + PATIENCE;
    while held.len() < config.transport.labels.max_borrowed && Instant::now() < give_up {
        match subscriber.receive().unwrap() {
            Some(sample) => held.push(sample),
            None => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    std::fs::write(marker, std::process::id().to_string()).unwrap();
    // Holds the samples until the parent's SIGKILL (bounded, in case the parent died).
    std::thread::sleep(PATIENCE);
    drop(held);
}

#[test]
fn slow_and_dead_output_consumers_never_block_the_pipeline() {
    // More frames than the slow consumer's queue holds, so it overflows.
    let mut config = test_config("consumers", 0);
    config.transport.labels.buffer_size = 64;
    config.source.frames = 200;
    // Paced, so the test's own consumer (same queue size) always keeps up.
    config.source.rate_hz = 200.0;
    let frames = config.source.frames;
    let dir = marker_dir(&config);
    // Decode holds frame 40 until the dead consumer is dead, so it dies mid-run.
    let decode_marker = dir.join("decode-40");
    let mut faults = TestFaults::default();
    faults.holds.push(hold(
        "decode",
        40,
        HoldPoint::Received,
        decode_marker.clone(),
    ));
    // Decode holds the last frame, so the slow consumer's queue is read while its publisher lives.
    let last_marker = dir.join("decode-last");
    faults.holds.push(hold(
        "decode",
        frames - 1,
        HoldPoint::Received,
        last_marker.clone(),
    ));
    let config_file = dir.join("child.toml");
    std::fs::write(&config_file, config.to_toml()).unwrap();

    let mut consumer = Consumer::new(&config);
    let slow_node = create_node(&config.transport, "flowssc-slow-consumer").unwrap();
    let slow_service = open_tensor_service::<LabelsHop>(&slow_node, &config.transport).unwrap();
    let slow = slow_service.subscriber().unwrap();

    let child_marker: PathBuf = dir.join("child-holding");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "holding_consumer_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(
            CHILD_ENV,
            format!("{};{}", config_file.display(), child_marker.display()),
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // The child subscribes before the pipeline starts, so it cannot miss the stream.
    let subscribed = PathBuf::from(format!("{}.subscribed", child_marker.display()));
    assert!(
        wait_for_marker_file(&subscribed),
        "the child never subscribed"
    );
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);

    assert!(
        consumer.wait_until(|_| child_marker.exists()),
        "the child never held two samples"
    );
    let holder = wait_for_marker(&child_marker).unwrap();
    assert_eq!(holder, child.id() as i32);
    // Waiting for a marker while draining the output, so the test's consumer never overflows.
    assert!(
        consumer.wait_until(|_| decode_marker.exists()),
        "{}",
        pipeline.log()
    );
    send_signal(holder, libc::SIGKILL);
    assert!(child.wait().unwrap().signal_is_kill());
    release(&decode_marker);

    assert!(
        consumer.wait_until(|_| last_marker.exists()),
        "{}",
        pipeline.log()
    );
    assert!(
        consumer.wait_until(|got| got.len() as u64 + 1 >= frames),
        "{}",
        pipeline.log()
    );
    // The slow consumer kept only the newest frames (its queue overflowed, latest wins).
    let mut kept = Vec::new();
    while let Some(sample) = slow.receive().unwrap() {
        kept.push(sample.user_header().sequence);
    }
    let newest = frames - 1 - config.transport.labels.buffer_size as u64..frames - 1;
    assert_eq!(kept, newest.collect::<Vec<_>>());
    release(&last_marker);

    let all = consumer.wait_until(|got| got.len() as u64 >= frames);
    let status = pipeline.wait();
    let log = pipeline.log();
    assert!(all, "got {:?}\n{log}", consumer.sequences().len());
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert!(!log.contains("stage failed"), "{log}");
    assert_eq!(consumer.sequences(), (0..frames).collect::<Vec<_>>());
    assert!(consumer.frames.iter().all(|f| f.correct));

    drop((slow, slow_service, slow_node));
    flowssc_wire::cleanup_dead_nodes(consumer.node());
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}

trait KilledBy {
    fn signal_is_kill(&self) -> bool;
}

impl KilledBy for std::process::ExitStatus {
    fn signal_is_kill(&self) -> bool {
        use std::os::unix::process::ExitStatusExt;
        self.signal() == Some(libc::SIGKILL)
    }
}

/// Waits (bounded) until `path` exists.
fn wait_for_marker_file(path: &std::path::Path) -> bool {
    let give_up = Instant::now() + PATIENCE;
    while Instant::now() < give_up {
        if path.exists() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}
