//! Live-mode deadline fallback across the real processes (TEST ONLY transform): while refine is
//! stopped (SIGSTOP) past its frame deadline, decode publishes each frame's coarse labels
//! flagged DEGRADED; the supervisor detects the stall and restarts refine, after which refined
//! frames flow again; a refine slower than the deadline gets every frame degraded and its late
//! results dropped as `late`. Every output equals its frame's expected refined (or, when
//! DEGRADED, coarse) labels, no sequence number comes out twice, and /dev/shm is clean
//! afterwards.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::time::{Duration, Instant};

use flowssc_stage::{Mode, PipelineConfig};
use flowssc_testkit::faults::Slow;
use flowssc_testkit::{expected_coarse, expected_output};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    IpcNode, LabelsHop, TensorService, TensorSubscriber, create_node, flags, open_tensor_service,
};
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

fn drain(sub: &TensorSubscriber<LabelsHop>, config: &flowssc_stage::PipelineConfig) -> Vec<Out> {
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

/// A live test pipeline with a frame deadline and an output consumer in the test process.
struct Live {
    config: PipelineConfig,
    pipeline: Pipeline,
    sub: TensorSubscriber<LabelsHop>,
    _service: TensorService<LabelsHop>,
    _node: IpcNode,
    outs: Vec<Out>,
}

impl Live {
    fn start(tag: &str, configure: impl FnOnce(&mut PipelineConfig, &mut TestFaults)) -> Self {
        let mut config = test_config(tag, 0);
        config.mode = Mode::Live;
        config.source.rate_hz = 20.0;
        config.flow.frame_deadline = Duration::from_millis(300);
        config.transport.coarse.max_borrowed = 8;
        let mut faults = TestFaults::default();
        configure(&mut config, &mut faults);
        assert!(shm_files(&config.transport.prefix).is_empty());
        let node = create_node(&config.transport, "flowssc-test-degraded").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
        let sub = service.subscriber().unwrap();
        let pipeline = Pipeline::start_with_faults(&config, &faults);
        Self {
            config,
            pipeline,
            sub,
            _service: service,
            _node: node,
            outs: Vec::new(),
        }
    }

    /// Blocks on the output's wake-up until `n` more frames of `kind` arrived (bounded by
    /// PATIENCE); returns whether they did.
    fn wait_for(&mut self, n: usize, kind: Kind) -> bool {
        let from = self.outs.len();
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset.attach_notification(self.sub.listener()).unwrap();
        let give_up = Instant::now() + PATIENCE;
        loop {
            self.outs.extend(drain(&self.sub, &self.config));
            if self.outs[from..].iter().filter(|o| o.kind == kind).count() >= n {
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
    }

    fn seen(&self, kind: Kind) -> u64 {
        self.outs.iter().filter(|o| o.kind == kind).count() as u64
    }

    /// Stops the pipeline; returns its log (with the supervisor's run report at the end).
    fn stop(&mut self) -> String {
        self.pipeline.signal(libc::SIGTERM);
        assert!(
            self.pipeline.wait().is_some(),
            "the supervisor did not stop"
        );
        self.outs.extend(drain(&self.sub, &self.config));
        self.pipeline.log()
    }

    /// Every output had the expected payload, and sequence numbers only increased.
    /// Every sequence number from the first one received to the last went out, as a grid or a
    /// tombstone (the consumer keeps receiving and its buffer never overflows).
    fn assert_every_frame_accounted(&self) {
        for pair in self.outs.windows(2) {
            assert_eq!(
                pair[1].sequence,
                pair[0].sequence + 1,
                "sequence numbers between {} and {} never went out: {:?}",
                pair[0].sequence,
                pair[1].sequence,
                self.outs
            );
        }
    }

    fn assert_outputs_sound(&self) {
        for o in &self.outs {
            assert!(
                o.correct,
                "frame {} ({:?}): wrong payload",
                o.sequence, o.kind
            );
        }
        for pair in self.outs.windows(2) {
            assert!(
                pair[0].sequence < pair[1].sequence,
                "sequence {} after {}: published twice or out of order",
                pair[1].sequence,
                pair[0].sequence
            );
        }
    }

    /// Drops everything and asserts that /dev/shm holds nothing of the prefix.
    fn assert_clean(self) {
        let transport = self.config.transport.clone();
        drop(self);
        let _ = flowssc_wire::release_namespace(&transport);
        let left = shm_files(&transport.prefix);
        assert!(left.is_empty(), "shared memory left behind: {left:?}");
    }
}

/// `[out, degraded, dropped, restarts]` and the reasons text of a stage's run-report row.
fn report_row(log: &str, stage: &str) -> (Vec<u64>, String) {
    let line = log
        .lines()
        .find(|l| l.starts_with("  ") && l.trim_start().starts_with(stage))
        .unwrap_or_else(|| panic!("no {stage} row in the run report:\n{log}"));
    let mut fields = line.split_whitespace().skip(1);
    let counts = fields
        .by_ref()
        .take(4)
        .map(|v| v.parse().unwrap())
        .collect();
    (counts, fields.collect::<Vec<_>>().join(" "))
}

#[test]
fn a_stalled_refine_yields_degraded_coarse_frames_then_refined_ones_again() {
    let mut live = Live::start("degr", |c, _| {
        c.stages.refine.deadline = Duration::from_secs(3)
    });
    assert!(
        live.wait_for(5, Kind::Refined),
        "no refined frames: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    let refine = live.pipeline.stage_pid("refine").expect("refine node");
    send_signal(refine, libc::SIGSTOP);
    assert!(
        live.wait_for(3, Kind::Degraded),
        "no DEGRADED frames while refine is stopped: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    // The supervisor kills and restarts the stopped refine; refined frames flow again.
    assert!(
        live.wait_for(5, Kind::Refined),
        "no refined frames after the stall: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    let log = live.stop();
    assert!(
        log.lines()
            .any(|l| l.contains("stalled") && l.contains("refine")),
        "the supervisor saw no stall of refine:\n{log}"
    );
    // The run report sums each stage over its processes; the consumer may miss the last
    // frames, never see more than decode published.
    let (refine, _) = report_row(&log, "refine");
    assert!(refine[3] >= 1, "refine restarts {refine:?}\n{log}");
    let (decode, _) = report_row(&log, "decode");
    assert!(
        decode[1] >= live.seen(Kind::Degraded),
        "decode {decode:?}\n{log}"
    );
    let delivered = live.seen(Kind::Degraded) + live.seen(Kind::Refined);
    assert!(decode[0] >= delivered, "decode {decode:?}\n{log}");
    live.assert_outputs_sound();
    live.assert_clean();
}

#[test]
fn a_refine_slower_than_the_deadline_gets_its_late_results_dropped() {
    let mut live = Live::start("late", |c, faults| {
        c.source.rate_hz = 10.0;
        c.flow.frame_deadline = Duration::from_millis(100);
        faults.slow.push(Slow {
            stage: "refine".into(),
            per_frame: Duration::from_millis(400),
        });
    });
    assert!(
        live.wait_for(8, Kind::Degraded),
        "no DEGRADED frames: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    let log = live.stop();
    let (decode, reasons) = report_row(&log, "decode");
    assert!(
        reasons.contains("late"),
        "decode {decode:?} {reasons}\n{log}"
    );
    assert_eq!(
        live.seen(Kind::Refined),
        0,
        "every refined result is late: {:?}",
        live.outs
    );
    live.assert_outputs_sound();
    live.assert_clean();
}

#[test]
fn after_an_ingest_restart_live_sequence_numbers_keep_increasing() {
    let mut live = Live::start("ingr", |_, _| {});
    assert!(live.wait_for(5, Kind::Refined), "{}", live.pipeline.log());
    let ingest = live.pipeline.stage_pid("ingest").expect("ingest node");
    send_signal(ingest, libc::SIGKILL);
    // The restarted ingest resumes after the last published frame (the supervisor tells it),
    // so decode, which publishes increasing sequence numbers only, does not wait for it.
    assert!(
        live.wait_for(5, Kind::Refined),
        "no frames after the ingest restart: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    let log = live.stop();
    let (ingest, _) = report_row(&log, "ingest");
    assert!(ingest[3] >= 1, "ingest restarts {ingest:?}\n{log}");
    live.assert_outputs_sound();
    live.assert_every_frame_accounted();
    live.assert_clean();
}

#[test]
fn after_a_decode_restart_live_sequence_numbers_keep_increasing() {
    let mut live = Live::start("decr", |_, _| {});
    assert!(live.wait_for(5, Kind::Refined), "{}", live.pipeline.log());
    let decode = live.pipeline.stage_pid("decode").expect("decode node");
    send_signal(decode, libc::SIGKILL);
    // The restarted decode continues after the last frame its predecessor published (the
    // supervisor tells it), so no sequence number goes out twice.
    assert!(
        live.wait_for(5, Kind::Refined),
        "no frames after the decode restart: {:?}\n{}",
        live.outs,
        live.pipeline.log()
    );
    let log = live.stop();
    let (decode, _) = report_row(&log, "decode");
    assert!(decode[3] >= 1, "decode restarts {decode:?}\n{log}");
    // What the killed decode never published goes out as `restart` tombstones.
    live.assert_every_frame_accounted();
    live.assert_outputs_sound();
    live.assert_clean();
}
