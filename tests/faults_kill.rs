//! Fault injection, scenario 1 (TEST ONLY transform, dataset mode): every stage is SIGKILLed
//! while idle, while holding a received sample, and while holding a half-written loaned
//! sample, in repeated cycles. Each kill lands deterministically (the stage holds the frame
//! after touching a marker file; the test kills the pid the marker names). The run still
//! delivers every frame exactly once, as the single-process chain computes it, in order,
//! finishes, and leaves nothing in /dev/shm.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::PathBuf;

use pipeline_support::*;

/// One planned kill: wait for `marker`, optionally for the consumer to reach `after` frames,
/// then SIGKILL `victims` (by stage name; `None` = the marker's holder).
struct Kill {
    marker: PathBuf,
    /// Frames the consumer must hold (deduplicated) before the kill, so the victims are idle.
    idle_after: Option<u64>,
    /// Stages killed while idle before the holder itself.
    idle_victims: Vec<&'static str>,
}

#[test]
fn stages_killed_idle_holding_input_and_mid_write_lose_no_frame() {
    let frames = 48;
    let config = test_config("kill", frames);
    let dir = marker_dir(&config);
    let mut faults = TestFaults::default();
    let mut kills = Vec::new();
    let mut decode_kills = 0usize;
    for (cycle, base) in [4u64, 24].into_iter().enumerate() {
        let mut seq = base;
        for stage in ["coarse", "refine", "decode"] {
            for point in [HoldPoint::Received, HoldPoint::Loaned] {
                let marker = dir.join(format!("c{cycle}-{stage}-{point:?}"));
                faults.holds.push(hold(stage, seq, point, marker.clone()));
                kills.push(Kill {
                    marker,
                    idle_after: None,
                    idle_victims: vec![],
                });
                decode_kills += usize::from(stage == "decode");
                seq += 2;
            }
        }
        // Ingest mid-write (its loaned image half written).
        let marker = dir.join(format!("c{cycle}-ingest-loaned"));
        faults
            .holds
            .push(hold("ingest", seq, HoldPoint::Loaned, marker.clone()));
        kills.push(Kill {
            marker,
            idle_after: None,
            idle_victims: vec![],
        });
        seq += 4;
        // Ingest holds before loaning frame `seq`: once every earlier frame is out, the other
        // stages are idle; kill each of them, then ingest itself.
        let marker = dir.join(format!("c{cycle}-idle"));
        faults
            .holds
            .push(hold("ingest", seq, HoldPoint::Received, marker.clone()));
        kills.push(Kill {
            marker,
            idle_after: Some(seq),
            idle_victims: vec!["coarse", "refine", "decode"],
        });
        decode_kills += 1;
    }

    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);
    let mut killed = 0;
    for kill in &kills {
        let holder = wait_for_marker(&kill.marker);
        let holder = holder.unwrap_or_else(|| {
            panic!(
                "{} never reached: got {:?}\n{}",
                kill.marker.display(),
                consumer.sequences(),
                pipeline.log()
            )
        });
        if let Some(n) = kill.idle_after {
            assert!(
                consumer.wait_until(|got| got
                    .iter()
                    .map(|f| f.header.sequence + 1)
                    .max()
                    .is_some_and(|s| s >= n)),
                "frames before {n} never arrived: {:?}\n{}",
                consumer.sequences(),
                pipeline.log()
            );
            for victim in &kill.idle_victims {
                let pid = pipeline.stage_pid(victim).expect("stage node");
                receive_before_a_kill(&mut consumer);
                send_signal(pid, libc::SIGKILL);
                killed += 1;
                // Next victim only once this one is back, so each kill hits a served pipeline.
                assert!(
                    wait_for_restart(&pipeline, victim, pid),
                    "{victim} not restarted\n{}",
                    pipeline.log()
                );
            }
        }
        receive_before_a_kill(&mut consumer);
        send_signal(holder, libc::SIGKILL);
        killed += 1;
    }

    let log = pipeline.finish(&mut consumer, frames);
    assert_eq!(log.matches("stage failed").count(), killed, "{log}");
    // Every frame exactly once, in order: the consumer connected to every decode process
    // before it was killed, and each restarted ingest resumes after the last frame decode
    // published, also where decode was restarted just before.
    assert_eq!(
        consumer.sequences(),
        (0..frames).collect::<Vec<_>>(),
        "{decode_kills} decode kills\n{log}"
    );
    for f in &consumer.frames {
        assert!(
            f.correct,
            "frame {} corrupted or mixed\n{log}",
            f.header.frame_id
        );
    }
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Receives what the output holds so far, as a consumer that keeps receiving would have: it
/// connects the consumer to the current decode process, whose queued samples it then keeps
/// even if that process dies (iceoryx2 connects a subscriber only when it receives; the
/// samples of a decode it never connected to are lost with it, see
/// shared/wire/tests/vanished_publisher.rs).
fn receive_before_a_kill(consumer: &mut Consumer) {
    consumer.wait_until(|_| true);
}

/// Waits (bounded) until a process other than `old` serves `stage`.
fn wait_for_restart(pipeline: &Pipeline, stage: &str, old: i32) -> bool {
    let give_up = std::time::Instant::now() + PATIENCE;
    while std::time::Instant::now() < give_up {
        if stage_pids(&pipeline.config)
            .iter()
            .any(|(name, pid)| name == stage && *pid != old)
        {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    false
}

/// The progress service's history lives in decode's publisher and reaches a new subscriber
/// only when that publisher next sends, so after decode restarts and before it acknowledges a
/// frame, a restarted ingest finds no history; it resumes at the supervisor's hint (the last
/// frame decode published, from the heartbeats) instead of re-sending from frame 0.
#[test]
fn ingest_restarted_after_decode_resumes_after_the_last_acknowledged_frame() {
    let frames = 30;
    let config = test_config("kill2", frames);
    let dir = marker_dir(&config);
    let mut faults = TestFaults::default();
    let marker = dir.join("ingest-idle");
    faults
        .holds
        .push(hold("ingest", 10, HoldPoint::Received, marker.clone()));
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);
    let ingest = wait_for_marker(&marker).expect("ingest never held");
    assert!(
        consumer.wait_until(|got| got.len() >= 10),
        "{}",
        pipeline.log()
    );
    let decode = pipeline.stage_pid("decode").expect("decode node");
    send_signal(decode, libc::SIGKILL);
    assert!(
        wait_for_restart(&pipeline, "decode", decode),
        "{}",
        pipeline.log()
    );
    send_signal(ingest, libc::SIGKILL);
    let log = pipeline.finish(&mut consumer, frames);
    assert_eq!(
        consumer.sequences(),
        (0..frames).collect::<Vec<_>>(),
        "{log}"
    );
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}
