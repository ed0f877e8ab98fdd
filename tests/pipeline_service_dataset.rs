//! External producers in dataset mode (`mode = "dataset"`, `source.kind = "service"`, TEST
//! ONLY transform): lossless. A `flowssc-producer` crate producer's frames all come out, once,
//! in order, with their ids, although coarse, decode and ingest are SIGKILLed mid-frame (the
//! producer sends its frames in flight again after each restart); a `flowssc produce` process
//! killed while waiting for credit is replaced by another that continues where the pipeline
//! is, and no frame is lost or doubled. No timing is asserted.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use flowssc_producer::CameraProducer;
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_stage::{Mode, PipelineConfig};
use flowssc_wire::flags;
use pipeline_support::*;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-service-ds-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A producer-fed pipeline in dataset mode.
fn dataset_config(tag: &str, dir: &Path) -> PipelineConfig {
    let mut config = service_config(tag, dir);
    config.mode = Mode::Dataset;
    config.validate(Path::new("dataset service test")).unwrap();
    config
}

/// Every output: its frame's right grid, none dropped, sequence numbers 0..frames once each
/// (re-sent duplicates removed), frame id = sequence number, the last one flagged LAST.
fn assert_lossless(consumer: &Consumer, frames: u64, log: &str) {
    let (sequences, _) = consumer.deduplicated();
    assert_eq!(sequences, (0..frames).collect::<Vec<_>>(), "{log}");
    assert!(
        consumer
            .frames
            .iter()
            .all(|f| f.correct && !f.header.is_dropped() && f.header.frame_id == f.header.sequence),
        "{:?}\n{log}",
        consumer.frames
    );
    let last = &consumer.frames.last().unwrap().header;
    assert!(last.has_flag(flags::LAST), "{last:?}\n{log}");
}

#[test]
fn producer_frames_survive_kills_of_coarse_decode_and_ingest() {
    let frames = 16u64;
    let dir = scratch("kills");
    let config = dataset_config("svds", &dir);
    let markers = marker_dir(&config);
    let mut faults = TestFaults::default();
    let plan = [
        ("coarse", 3, HoldPoint::Received),
        ("decode", 7, HoldPoint::Loaned),
        // Ingest's kept copies die with it: the producer must send its frames again.
        ("ingest", 11, HoldPoint::Loaned),
    ];
    let mut kills = Vec::new();
    for (stage, seq, point) in plan {
        let marker = markers.join(format!("{stage}-{seq}"));
        faults.holds.push(hold(stage, seq, point, marker.clone()));
        kills.push(marker);
    }
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);

    // The producer lives on its own thread (iceoryx2 ports stay on the thread that made them).
    let producer_config = config.clone();
    let producer = std::thread::spawn(move || -> Result<u64, String> {
        let mut camera = CameraProducer::open(&producer_config, "dataset")
            .map_err(|e| e.to_string())?
            .with_credit_timeout(PATIENCE);
        assert!(camera.is_lossless());
        for id in 0..frames {
            let mut frame = camera.loan().map_err(|e| e.to_string())?;
            frame.copy_from_slice(&pattern(id));
            let sent = if id + 1 == frames {
                camera.send_last(frame, 0)
            } else {
                camera.send(frame, 0)
            };
            assert_eq!(sent.map_err(|e| e.to_string())?, id);
        }
        camera.finish(PATIENCE).map_err(|e| e.to_string())?;
        Ok(camera.replays())
    });

    for marker in &kills {
        let pid = wait_for_marker(marker)
            .unwrap_or_else(|| panic!("no hold at {}\n{}", marker.display(), pipeline.log()));
        // Receive first, as a consumer that keeps receiving would: iceoryx2 connects a
        // subscriber to a (decode) process only in a receive, and the samples of one it never
        // connected to die with it.
        consumer.wait_until(|_| true);
        send_signal(pid, libc::SIGKILL);
    }
    let status = consumer.receive_until_exit(&mut pipeline);
    let log = pipeline.log();
    let replays = producer.join().unwrap();
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert_lossless(&consumer, frames, &log);
    assert!(
        replays.as_ref().is_ok_and(|&r| r >= 1),
        "producer: {replays:?}\n{log}"
    );
    assert!(log.contains("3 restarts"), "{log}");
    drop(pipeline);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&markers);
}

#[test]
fn a_killed_produce_process_is_continued_by_another_without_loss() {
    let frames = 12u64;
    let dir = scratch("produce");
    let config = dataset_config("svdp", &dir);
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for id in 0..frames {
        let mut img = RgbImage::new(WIDTH, HEIGHT);
        img.pixels.copy_from_slice(&pattern(id));
        write_png(&images.join(format!("{id:06}.png")), &img).unwrap();
    }
    // Decode holds frame 5, so the first producer runs out of credit and waits, then dies.
    let markers = marker_dir(&config);
    let marker = markers.join("decode-5");
    let mut faults = TestFaults::default();
    faults
        .holds
        .push(hold("decode", 5, HoldPoint::Received, marker.clone()));
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);
    let (_, config_path) = write_config(&config);
    let produce = |name: &str| {
        Command::new(env!("CARGO_BIN_EXE_flowssc"))
            .args(["produce", "--config"])
            .arg(&config_path)
            .arg("--images")
            .arg(&images)
            .args(["--rate-hz", "0", "--last", "--name", name])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut first = produce("first");
    assert!(
        wait_for_marker(&marker).is_some(),
        "decode never held frame 5\n{}",
        pipeline.log()
    );
    first.kill().unwrap();
    first.wait().unwrap();
    release(&marker);

    let second = produce("second");
    let status = consumer.receive_until_exit(&mut pipeline);
    let out = second.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let log = pipeline.log();
    assert!(
        out.status.success() && stdout.contains("every one finished by the pipeline"),
        "{stdout}{}\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert_lossless(&consumer, frames, &log);
    assert!(log.contains("0 restarts"), "{log}");
    drop(pipeline);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&markers);
}
