//! Fault injection, scenario 6: live mode with input at about three times the sustainable rate
//! (refine made slow by a TEST ONLY hook). Latest frame wins: the pipeline keeps delivering
//! current frames, drops are counted with reason Overload (every input frame is delivered,
//! counted as dropped, or in flight), no stage crashes, and the stages' memory stays bounded
//! (RSS compared before/after with a generous factor, never a timing).
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::collections::HashMap;
use std::time::Duration;

use flowssc_stage::Mode;
use flowssc_testkit::faults::Slow;
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{DropReason, Heartbeat, Stage, create_node, open_health};
use pipeline_support::*;

#[test]
fn overload_drops_are_counted_and_memory_stays_bounded() {
    let mut config = test_config("overload", 0);
    config.mode = Mode::Live;
    // Refine sustains at most ~50 frames/s; ingest sends 150.
    config.source.rate_hz = 150.0;
    let mut faults = TestFaults::default();
    faults.slow.push(Slow {
        stage: "refine".into(),
        per_frame: Duration::from_millis(20),
    });
    let node = create_node(&config.transport, "flowssc-test-health").unwrap();
    let health = open_health(&node, &config.transport)
        .unwrap()
        .receiver()
        .unwrap();
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);

    assert!(
        consumer.wait_until(|got| got.len() >= 20),
        "{}",
        pipeline.log()
    );
    let before: Vec<(String, i32, u64)> = stage_pids(&config)
        .into_iter()
        .map(|(stage, pid)| {
            let rss = rss_kib(pid).expect("a live stage");
            (stage, pid, rss)
        })
        .collect();
    assert_eq!(before.len(), 4, "{before:?}");
    assert!(
        consumer.wait_until(|got| got.len() >= 170),
        "{}",
        pipeline.log()
    );
    for (stage, pid, rss) in &before {
        let now = rss_kib(*pid).unwrap_or_else(|| panic!("{stage} died\n{}", pipeline.log()));
        assert!(
            now <= 2 * rss + 16 * 1024,
            "{stage}: RSS grew from {rss} KiB to {now} KiB"
        );
    }
    // Deliveries continue after the measurement.
    let delivered = consumer.frames.len();
    assert!(
        consumer.wait_until(|got| got.len() >= delivered + 10),
        "{}",
        pipeline.log()
    );

    // Overload drops, counted by the stages (latest counter per process).
    let mut latest: HashMap<(u32, u32), Heartbeat> = HashMap::new();
    let overloaded = |latest: &HashMap<(u32, u32), Heartbeat>| {
        latest
            .values()
            .map(|b| b.dropped_for(DropReason::Overload))
            .sum::<u64>()
    };
    {
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset.attach_notification(health.listener()).unwrap();
        let give_up = std::time::Instant::now() + PATIENCE;
        while overloaded(&latest) == 0 && std::time::Instant::now() < give_up {
            health
                .drain(|b| {
                    latest.insert((b.pid, b.stage), b);
                })
                .unwrap();
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_secs(1),
                )
                .unwrap();
        }
    }
    assert!(
        overloaded(&latest) > 0,
        "no Overload drop counted: {latest:?}"
    );

    // Every input frame is accounted for: delivered, counted as dropped, or still in flight
    // (at most what the hops' queues and the stages hold, plus a few heartbeats of lag).
    health
        .drain(|b| {
            latest.insert((b.pid, b.stage), b);
        })
        .unwrap();
    let frames_in: u64 = latest
        .values()
        .filter(|b| b.stage == Stage::Ingest as u32)
        .map(|b| b.frames_out)
        .sum();
    let dropped: u64 = latest.values().map(|b| b.frames_dropped()).sum();
    assert!(consumer.wait_until(|_| true));
    let delivered = grids(&consumer);
    let t = &config.transport;
    let in_flight = (t.image.buffer_size + t.coarse.buffer_size + t.latent.buffer_size + 3) as u64;
    let lag = 8;
    assert!(
        delivered + dropped <= frames_in + lag
            && frames_in <= delivered + dropped + in_flight + lag,
        "in {frames_in}, delivered {delivered}, dropped {dropped}: {latest:?}"
    );

    pipeline.signal(libc::SIGTERM);
    let status = pipeline.wait();
    let log = pipeline.log();
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert!(!log.contains("stage failed"), "{log}");
    // Latest frame wins: strictly increasing sequence numbers (gaps, no repeats), all correct.
    // Superseded frames arrive as tombstones with reason Overload.
    let seqs = consumer.sequences();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
    assert!(
        consumer
            .frames
            .iter()
            .any(|f| f.header.reason() == DropReason::Overload),
        "no frame was superseded: {seqs:?}"
    );
    assert!(consumer.frames.iter().all(|f| f.correct));
    drop((health, node));
    assert_clean(&config, consumer);
}

/// Grids (not tombstones) the consumer received.
fn grids(consumer: &Consumer) -> u64 {
    consumer
        .frames
        .iter()
        .filter(|f| !f.header.is_dropped())
        .count() as u64
}
