//! External producers (`source.kind = "service"`) against a running pipeline (TEST ONLY
//! transform): frames published through the `flowssc-producer` crate flow end to end with their
//! producer's frame ids; a rogue publisher's frames (wrong size, wrong wire version) arrive as
//! counted tombstones and the pipeline goes on; frame numbers a producer skipped are counted as
//! ingest `overload` drops; a `flowssc produce` process killed mid-stream is replaced by another
//! without any stage restarting, and its `--last` frame ends the run. No timing is asserted.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use flowssc_producer::CameraProducer;
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_wire::{CameraHop, DropReason, FrameHeader, create_node, open_tensor_service};
use pipeline_support::*;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-service-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Waits (bounded) until the pipeline's ingest is connected to the camera service.
fn wait_connected(producer: &CameraProducer) -> bool {
    let give_up = Instant::now() + PATIENCE;
    while !producer.pipeline_connected() {
        if Instant::now() > give_up {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

/// The supervisor log's per-stage report row of `stage`.
fn report_row<'a>(log: &'a str, stage: &str) -> &'a str {
    let table = log.rsplit(" frames in, ").next().unwrap_or_default();
    table
        .lines()
        .find(|l| l.trim_start().starts_with(stage))
        .unwrap_or_default()
}

#[test]
fn producer_frames_flow_and_rogue_frames_become_counted_tombstones() {
    let dir = scratch("flow");
    let config = service_config("svc", &dir);
    config.validate(Path::new("service test")).unwrap();
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    let mut producer = CameraProducer::open(&config, "test").unwrap();
    assert!(wait_connected(&producer), "{}", pipeline.log());

    // A rogue publisher on the same service, writing headers by hand.
    let node = create_node(&config.transport, "rogue-producer").unwrap();
    let service = open_tensor_service::<CameraHop>(&node, &config.transport).unwrap();
    let rogue = service.publisher().unwrap();
    let send_rogue = |frame_id: u64, shape: &[usize], version: u32| {
        let len = shape.iter().product();
        let mut sample = rogue.loan(len).unwrap();
        sample.payload_mut().fill(7);
        let mut h = FrameHeader {
            frame_id,
            dtype: flowssc_wire::DType::U8 as u32,
            ..FrameHeader::default()
        };
        h.set_shape(shape);
        h.version = version;
        // The test config requires checksums (flow.checksum): the rogue's are right.
        h.seal_checksum(sample.payload());
        *sample.user_header_mut() = h;
        rogue.send(sample).unwrap();
    };

    // One frame at a time (each seen at the output before the next), so latest-frame-wins
    // never skips one: frames 0..3 from the producer, a wrong-sized and a wrong-version frame
    // from the rogue (numbered 3 and 4), then frames 10..12: numbers 5..9 were never seen.
    let mut expected = 0;
    let mut step = |consumer: &mut Consumer, send: &mut dyn FnMut()| {
        send();
        expected += 1;
        let n = expected;
        assert!(
            consumer.wait_until(|got| got.len() >= n),
            "frame {n} never came out: {:?}\n{}",
            consumer.sequences(),
            pipeline.log()
        );
    };
    for id in 0..3 {
        step(&mut consumer, &mut || {
            assert_eq!(producer.publish(&pattern(id), 0).unwrap(), id);
        });
    }
    step(&mut consumer, &mut || send_rogue(3, &[4, 5, 3], 1));
    step(&mut consumer, &mut || {
        send_rogue(4, &[HEIGHT as usize, WIDTH as usize, 3], 9)
    });
    let mut producer = producer.starting_at(10);
    for id in 10..13 {
        step(&mut consumer, &mut || {
            assert_eq!(producer.publish(&pattern(id), 0).unwrap(), id);
        });
    }
    // The wrong size is refused by the producer crate itself.
    assert!(producer.publish(&[0u8; 12], 0).is_err());

    let frames = &consumer.frames;
    let log = pipeline.log();
    assert!(frames.iter().all(|f| f.correct), "{frames:?}\n{log}");
    let ids: Vec<(u64, DropReason)> = frames
        .iter()
        .map(|f| (f.header.frame_id, f.header.reason()))
        .collect();
    assert_eq!(
        ids,
        vec![
            (0, DropReason::None),
            (1, DropReason::None),
            (2, DropReason::None),
            (3, DropReason::ImageShape),
            (4, DropReason::BadHeader),
            (10, DropReason::None),
            (11, DropReason::None),
            (12, DropReason::None),
        ],
        "{log}"
    );
    assert_eq!(consumer.sequences(), (0..8).collect::<Vec<_>>());
    assert!(
        log.contains("producer frame 3: shape [4, 5, 3], expected [8, 10, 3]"),
        "{log}"
    );
    assert!(log.contains("header version 9"), "{log}");

    // Still running after the rogue frames; a clean stop reports ingest's drops.
    assert!(pipeline.child.try_wait().unwrap().is_none(), "{log}");
    pipeline.signal(libc::SIGTERM);
    assert!(
        pipeline.wait().is_some_and(|s| s.success()),
        "{}",
        pipeline.log()
    );
    let log = pipeline.log();
    let ingest = report_row(&log, "ingest");
    assert!(
        ingest.contains("overload 5")
            && ingest.contains("image-shape 1")
            && ingest.contains("bad-header 1"),
        "ingest row `{ingest}`\n{log}"
    );
    assert!(log.contains("8 frames in"), "{log}");
    drop((pipeline, producer, rogue, service, node));
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_producer_process_is_replaced_without_a_stage_restart() {
    let dir = scratch("kill");
    let config = service_config("svck", &dir);
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for id in 0..20u64 {
        let mut img = RgbImage::new(WIDTH, HEIGHT);
        img.pixels.copy_from_slice(&pattern(id));
        write_png(&images.join(format!("{id:06}.png")), &img).unwrap();
    }
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    let (_, config_path) = write_config(&config);
    let produce = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_flowssc"))
            .args(["produce", "--config"])
            .arg(&config_path)
            .arg("--images")
            .arg(&images)
            .args(["--rate-hz", "20"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut first = produce(&["--loop", "--name", "first"]);
    let grids = |got: &[Received]| got.iter().filter(|f| !f.header.is_dropped()).count();
    assert!(
        consumer.wait_until(|got| grids(got) >= 3),
        "{:?}\n{}",
        consumer.sequences(),
        pipeline.log()
    );
    first.kill().unwrap();
    first.wait().unwrap();
    let before = consumer.frames.len();

    // The replacement numbers its frames from 0 again (images 0..4) and ends the run.
    let second = produce(&["--frames", "5", "--last", "--name", "second"]);
    let status = consumer.receive_until_exit(&mut pipeline);
    let out = second.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("produced 5 frames"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let log = pipeline.log();
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert!(log.contains("0 restarts"), "{log}");
    // One process per stage: a finished ingest is not started again while the run drains.
    assert_eq!(log.matches("stage spawned").count(), 4, "{log}");
    // Every output is the right grid of its frame id, in order, and the run ended only once
    // the replacement's last frame (numbered from 0 again: 4) was out.
    assert!(consumer.frames.len() > before);
    let last = &consumer.frames.last().unwrap().header;
    assert!(
        last.frame_id == 4 && !last.is_dropped() && last.has_flag(flowssc_wire::flags::LAST),
        "{last:?}\n{log}"
    );
    assert!(
        consumer.frames.iter().all(|f| f.correct),
        "{:?}\n{log}",
        consumer.frames
    );
    let sequences = consumer.sequences();
    assert!(sequences.windows(2).all(|w| w[0] < w[1]), "{sequences:?}");
    drop(pipeline);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}
