//! Live-mode deadline fallback across the real processes (TEST ONLY transform): while refine is
//! stopped (SIGSTOP) past its frame deadline, decode publishes each frame's coarse labels
//! flagged DEGRADED; the supervisor detects the stall and restarts refine, after which refined
//! frames flow again. Every output equals its frame's expected refined (or, when DEGRADED,
//! coarse) labels, no sequence number comes out twice, and /dev/shm is clean afterwards.

mod pipeline_support;

use std::time::{Duration, Instant};

use flowssc_supervisor::Mode;
use flowssc_supervisor::test_transform::{expected_coarse, expected_output};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{LabelsHop, TensorSubscriber, create_node, flags, open_tensor_service};
use pipeline_support::*;

/// What an output frame was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Refined,
    Degraded,
    Dropped,
}

/// One output frame: its sequence number, kind and whether its payload is the expected one.
#[derive(Debug, Clone, Copy)]
struct Out {
    sequence: u64,
    kind: Kind,
    correct: bool,
}

fn drain(
    sub: &TensorSubscriber<LabelsHop>,
    config: &flowssc_supervisor::PipelineConfig,
) -> Vec<Out> {
    let t = &config.transport;
    let image_len = config.source.image_shape.iter().product();
    let mut got = Vec::new();
    sub.clear_events().unwrap();
    while let Some(sample) = sub.receive().unwrap() {
        let h = *sample.user_header();
        let (kind, expected) = if h.has_flag(flags::DROPPED) {
            (Kind::Dropped, Vec::new())
        } else if h.has_flag(flags::DEGRADED) {
            let coarse = expected_coarse(h.frame_id, image_len, t.coarse.max_len);
            (Kind::Degraded, coarse)
        } else {
            let lens = [t.coarse.max_len, t.latent.max_len, t.labels.max_len];
            (Kind::Refined, expected_output(h.frame_id, image_len, lens))
        };
        let correct = sample.payload() == expected.as_slice()
            && (kind == Kind::Dropped || h.verify_checksum(sample.payload()) == Some(true));
        got.push(Out {
            sequence: h.sequence,
            kind,
            correct,
        });
    }
    got
}

#[test]
fn a_stalled_refine_yields_degraded_coarse_frames_then_refined_ones_again() {
    let mut config = test_config("degr", 0);
    config.mode = Mode::Live;
    config.source.rate_hz = 20.0;
    config.flow.frame_deadline = Duration::from_millis(300);
    config.transport.coarse.max_borrowed = 8;
    config.stages.refine.deadline = Duration::from_secs(3);
    let prefix = config.transport.prefix.clone();
    assert!(shm_files(&prefix).is_empty());
    let node = create_node(&config.transport, "flowssc-test-degraded").unwrap();
    let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
    let sub = service.subscriber().unwrap();
    let mut pipeline = Pipeline::start(&config);
    let mut outs: Vec<Out> = Vec::new();
    // Blocks on the output's wake-up until `done(outs)` or PATIENCE.
    let wait = |outs: &mut Vec<Out>, done: &dyn Fn(&[Out]) -> bool| -> bool {
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset.attach_notification(sub.listener()).unwrap();
        let give_up = Instant::now() + PATIENCE;
        loop {
            outs.extend(drain(&sub, &config));
            if done(outs) {
                return true;
            }
            if Instant::now() > give_up {
                return false;
            }
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_secs(1),
                )
                .unwrap();
        }
    };
    let count = |outs: &[Out], from: usize, kind: Kind| {
        outs[from.min(outs.len())..]
            .iter()
            .filter(|o| o.kind == kind)
            .count()
    };

    assert!(
        wait(&mut outs, &|o| count(o, 0, Kind::Refined) >= 5),
        "no refined frames: {outs:?}\n{}",
        pipeline.log()
    );
    let refine = pipeline.stage_pid("refine").expect("refine node");
    send_signal(refine, libc::SIGSTOP);
    let stopped_at = outs.len();
    assert!(
        wait(&mut outs, &|o| count(o, stopped_at, Kind::Degraded) >= 3),
        "no DEGRADED frames while refine is stopped: {outs:?}\n{}",
        pipeline.log()
    );
    // The supervisor kills and restarts the stopped refine; refined frames flow again.
    let degraded_at = outs.len();
    assert!(
        wait(&mut outs, &|o| count(o, degraded_at, Kind::Refined) >= 5),
        "no refined frames after the stall: {outs:?}\n{}",
        pipeline.log()
    );
    let log = pipeline.log();
    assert!(
        log.lines()
            .any(|l| l.contains("stalled") && l.contains("refine")),
        "the supervisor saw no stall of refine:\n{log}"
    );

    // The supervisor's run report (logged when it stops) sums each stage over its processes.
    pipeline.signal(libc::SIGTERM);
    assert!(pipeline.wait().is_some(), "the supervisor did not stop");
    outs.extend(drain(&sub, &config));
    let log = pipeline.log();
    let row = |stage: &str| -> Vec<u64> {
        let line = log
            .lines()
            .find(|l| l.trim_start().starts_with(stage) && l.starts_with("  "))
            .unwrap_or_else(|| panic!("no {stage} row in the run report:\n{log}"));
        line.split_whitespace()
            .skip(1)
            .take(4)
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let (refine, decode) = (row("refine"), row("decode"));
    assert!(refine[3] >= 1, "refine restarts {refine:?}\n{log}");
    let seen = |kind| outs.iter().filter(|o| o.kind == kind).count() as u64;
    // [out, degraded, dropped, restarts]; the consumer may miss the last frames, never more.
    assert!(
        decode[1] >= seen(Kind::Degraded),
        "decode {decode:?}\n{log}"
    );
    assert!(
        decode[0] >= seen(Kind::Degraded) + seen(Kind::Refined),
        "decode {decode:?}\n{log}"
    );

    for o in &outs {
        assert!(
            o.correct,
            "frame {} ({:?}) has the wrong payload",
            o.sequence, o.kind
        );
    }
    for pair in outs.windows(2) {
        assert!(
            pair[0].sequence < pair[1].sequence,
            "sequence {} after {}: published twice or out of order",
            pair[1].sequence,
            pair[0].sequence
        );
    }
    drop(pipeline);
    drop(sub);
    drop(service);
    drop(node);
    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}
