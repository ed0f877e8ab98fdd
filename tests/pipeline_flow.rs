//! End-to-end runs of the real pipeline processes (TEST ONLY transform): dataset mode is
//! lossless and in order, a SIGKILLed stage is restarted and the run still delivers every frame,
//! and a finished run leaves no shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use pipeline_support::*;

#[test]
fn dataset_mode_delivers_every_frame_in_order() {
    let frames = 40;
    let config = test_config("flow", frames);
    assert!(shm_files(&config.transport.prefix).is_empty());
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);

    pipeline.finish(&mut consumer, frames);
    assert_eq!(consumer.sequences(), (0..frames).collect::<Vec<_>>());
    for f in &consumer.frames {
        assert!(f.correct, "frame {} payload differs", f.header.frame_id);
        assert_eq!(f.header.frame_id, f.header.sequence);
        assert!(
            f.header.stage_end_ns.iter().all(|&t| t > 0),
            "{:?}",
            f.header
        );
    }
    assert_clean(&config, consumer);
}

#[test]
fn a_killed_stage_is_restarted_and_no_frame_is_lost() {
    let frames = 120;
    let mut config = test_config("kill", frames);
    // Paced, so the kills land mid-stream.
    config.source.rate_hz = 20.0;
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);

    let mut kills = 0;
    for (stage, after) in [
        ("coarse", 10),
        ("refine", 30),
        ("decode", 50),
        ("ingest", 70),
    ] {
        assert!(
            consumer.wait_until(|got| got.len() >= after),
            "stuck before killing {stage}: {:?}\n{}",
            consumer.sequences(),
            pipeline.log()
        );
        let pid = pipeline.stage_pid(stage).expect("stage node");
        send_signal(pid, libc::SIGKILL);
        kills += 1;
    }
    let log = pipeline.finish(&mut consumer, frames);
    assert_eq!(log.matches("stage failed").count(), kills, "{log}");

    let (sequences, duplicates) = consumer.deduplicated();
    assert_eq!(sequences, (0..frames).collect::<Vec<_>>(), "{log}");
    // At-least-once only around the last stage's crash (output sent, acknowledgement not).
    assert!(duplicates <= 1, "{duplicates} duplicates");
    assert!(consumer.frames.iter().all(|f| f.correct));
    assert_clean(&config, consumer);
}
