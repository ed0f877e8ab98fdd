//! DEGRADED frames in the output folder (`model.out`), with the real models (tiny config) in
//! live mode over a looping camera folder: while refine holds a frame past `flow.frame-deadline`,
//! decode publishes the coarse labels flagged DEGRADED AND writes them as that frame's `.label`;
//! the late refined result never overwrites it. `OUT/sequences/00/frames.csv` lists every output
//! frame as `ok`, `degraded` or `dropped` (a wrong-sized image: `image-shape`, no `.label`).
//! The `.label` bytes of every published grid equal the encoding of the grid the consumer got.
//! The same holds for the frames the supervisor's standby publishes (and writes) while decode
//! itself is stopped (SIGSTOP). No timing is asserted; every wait is on a condition, bounded
//! generously.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use flowssc_decode::{MANIFEST_NAME, read_manifest};
use flowssc_scene::grid_map::to_dataset_grid;
use flowssc_scene::voxel_io::encode_label;
use flowssc_stage::{ComputeKind, Mode, PipelineConfig, SourceKind, UNKNOWN_FRAME_ID};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    DropReason, FrameHeader, LabelsHop, TransportConfig, create_node, flags, open_tensor_service,
};
use pipeline_support::*;

/// The tiny model's grid (the DEGRADED coarse grid and the refined grid alike).
const GRID: [usize; 3] = [32, 32, 8];
/// The refine frame held past the deadline.
const HELD: u64 = 5;

/// One output frame as the consumer got it.
struct Got {
    header: FrameHeader,
    payload: Vec<u8>,
}

fn live_config(dir: &Path, tag: &str) -> PipelineConfig {
    let mut c = test_config(tag, 0);
    c.compute = ComputeKind::Model;
    c.mode = Mode::Live;
    c.source.kind = SourceKind::Camera;
    c.source.root = camera_folder(dir);
    c.source.camera = Some(dir.join("camera.toml"));
    c.source.repeat = true;
    c.source.rate_hz = 5.0;
    c.source.image_shape = [3, 376, 1241];
    c.model.config = "tiny".into();
    c.model.steps = 2;
    c.model.out = Some(dir.join("out"));
    c.flow.frame_deadline = Duration::from_secs(1);
    c.flow.heartbeat_interval = Duration::from_millis(200);
    let d = TransportConfig::default();
    let t = &mut c.transport;
    t.image.max_len = d.image.max_len;
    t.coarse.max_len = d.coarse.max_len;
    t.labels.max_len = d.labels.max_len;
    t.coarse.max_borrowed = 8;
    // Room for every refined result refine publishes in a burst once its hold ends: the held
    // frame's result must reach decode (to be counted `late`) even when decode runs behind on
    // a loaded machine, instead of being overwritten by a newer one (latest-wins).
    let tiny = flowssc_model::ModelConfig::load("tiny").unwrap();
    t.latent.max_len = tiny.num_queries() * tiny.triplane.channels;
    t.latent.buffer_size = 32;
    c
}

/// Receives every queued output frame into `got`.
fn drain(sub: &flowssc_wire::TensorSubscriber<LabelsHop>, got: &mut Vec<Got>) {
    sub.clear_events().unwrap();
    while let Some(sample) = sub.receive().unwrap() {
        got.push(Got {
            header: *sample.user_header(),
            payload: sample.payload().to_vec(),
        });
    }
}

fn status(h: &FrameHeader) -> &'static str {
    if h.is_dropped() {
        "dropped"
    } else if h.has_flag(flags::DEGRADED) {
        "degraded"
    } else {
        "ok"
    }
}

#[test]
fn degraded_frames_are_written_as_labels_and_listed_in_the_manifest() {
    let dir = std::env::temp_dir().join(format!("flowssc-dgo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let markers = dir.join("markers");
    std::fs::create_dir_all(&markers).unwrap();
    let marker = markers.join("refine-held");
    let config = live_config(&dir, "dgo");
    let faults = TestFaults {
        holds: vec![hold("refine", HELD, HoldPoint::Received, marker.clone())],
        slow: vec![],
        crashes: vec![],
    };
    config.validate(Path::new("degraded-out test")).unwrap();
    let out = dir.join("out/sequences/00");

    let mut got = Vec::new();
    {
        let node = create_node(&config.transport, "flowssc-test-consumer").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
        let sub = service.subscriber().unwrap();
        let mut pipeline = Pipeline::start_with_faults(&config, &faults);
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset.attach_notification(sub.listener()).unwrap();
        let wait_until = |got: &mut Vec<Got>, done: &dyn Fn(&[Got]) -> bool| {
            let give_up = Instant::now() + PATIENCE;
            loop {
                drain(&sub, got);
                if done(got) {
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
        let count = |got: &[Got], s: &str, from: u64| {
            got.iter()
                .filter(|g| status(&g.header) == s && g.header.sequence >= from)
                .count()
        };
        assert!(
            wait_for_marker(&marker).is_some(),
            "refine never held\n{}",
            pipeline.log()
        );
        // Refine holds frame HELD: its frame and the next ones miss the deadline.
        let degraded = wait_until(&mut got, &|g| count(g, "degraded", HELD) >= 3);
        release(&marker);
        assert!(degraded, "no DEGRADED frames\n{}", pipeline.log());
        let last_degraded = got
            .iter()
            .filter(|g| status(&g.header) == "degraded")
            .map(|g| g.header.sequence)
            .max()
            .unwrap();
        let refined = wait_until(&mut got, &|g| {
            count(g, "ok", last_degraded + 1) >= 3
                && g.iter()
                    .any(|g| g.header.reason() == DropReason::ImageShape)
        });
        assert!(
            refined,
            "no refined frames or image-shape drops after the hold\n{}",
            pipeline.log()
        );
        pipeline.signal(libc::SIGTERM);
        assert!(pipeline.wait().is_some(), "the supervisor did not stop");
        drain(&sub, &mut got);
        let log = pipeline.log();
        // The run report's decode row counts the held frame's refined result as `late`.
        assert!(
            log.lines()
                .any(|l| l.trim_start().starts_with("decode") && l.contains("late")),
            "the held frame's refined result was not dropped as late:\n{log}"
        );
    }

    check_files(&got, &out, true);
    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&config.transport.prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every grid the consumer got is that frame's `.label`, byte for byte (a late refined result
/// did not overwrite a DEGRADED one: they differ, different networks), a dropped frame has no
/// `.label`, and the manifest lists every frame the consumer got with its status (`ordered`:
/// rows in frame order; two writers may interleave them otherwise).
fn check_files(got: &[Got], out: &Path, ordered: bool) {
    let mut by_frame: BTreeMap<String, &Got> = BTreeMap::new();
    // Tombstones of sequence numbers that never reached decode name no frame.
    for g in got.iter().filter(|g| g.header.frame_id != UNKNOWN_FRAME_ID) {
        let name = format!("{:06}", g.header.frame_id);
        let path = out.join("predictions").join(format!("{name}.label"));
        if g.header.is_dropped() {
            assert!(
                !path.exists(),
                "{}: a dropped frame has no .label",
                path.display()
            );
        } else {
            assert_eq!(g.header.dims(), &[32, 32, 8]);
            let expected =
                encode_label(&to_dataset_grid(&g.payload, GRID).unwrap(), &path).unwrap();
            let written = std::fs::read(&path)
                .unwrap_or_else(|e| panic!("{}: {e} ({})", path.display(), status(&g.header)));
            assert!(
                written == expected,
                "{}: .label differs from the published {} grid",
                path.display(),
                status(&g.header)
            );
        }
        assert!(
            by_frame.insert(name, g).is_none(),
            "frame id published twice"
        );
    }

    // The manifest lists every frame the consumer got, with its status, in order.
    let rows = read_manifest(&out.join(MANIFEST_NAME)).unwrap();
    let listed: BTreeMap<&str, (&str, &str)> = rows
        .iter()
        .map(|r| (r.frame.as_str(), (r.status.as_str(), r.reason.as_str())))
        .collect();
    assert_eq!(listed.len(), rows.len(), "a frame listed twice: {rows:?}");
    assert!(
        !ordered || rows.windows(2).all(|w| w[0].frame < w[1].frame),
        "rows out of order: {rows:?}"
    );
    for (name, g) in &by_frame {
        let expected = match status(&g.header) {
            "ok" => ("ok", ""),
            "degraded" => ("degraded", "frame-deadline"),
            _ => ("dropped", g.header.reason().name()),
        };
        assert_eq!(
            listed.get(name.as_str()),
            Some(&expected),
            "frame {name}: {rows:?}"
        );
    }
    let degraded_rows = rows.iter().filter(|r| r.status == "degraded").count();
    assert!(degraded_rows >= 3, "{rows:?}");
}

#[test]
fn frames_the_standby_publishes_while_decode_is_stopped_are_written_too() {
    let dir = std::env::temp_dir().join(format!("flowssc-dgs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let config = live_config(&dir, "dgs");
    config.validate(Path::new("standby-out test")).unwrap();
    let out = dir.join("out/sequences/00");

    let mut got = Vec::new();
    {
        let node = create_node(&config.transport, "flowssc-test-consumer").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
        let sub = service.subscriber().unwrap();
        let mut pipeline = Pipeline::start(&config);
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset.attach_notification(sub.listener()).unwrap();
        let wait_until = |got: &mut Vec<Got>, done: &dyn Fn(&[Got]) -> bool| {
            let give_up = Instant::now() + PATIENCE;
            loop {
                drain(&sub, got);
                if done(got) {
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
        let count = |got: &[Got], s: &str, from: usize| {
            got[from.min(got.len())..]
                .iter()
                .filter(|g| status(&g.header) == s)
                .count()
        };
        assert!(
            wait_until(&mut got, &|g| count(g, "ok", 0) >= 3),
            "no refined frames\n{}",
            pipeline.log()
        );
        let decode = pipeline.stage_pid("decode").expect("decode node");
        send_signal(decode, libc::SIGSTOP);
        let stopped_at = got.len();
        let degraded = wait_until(&mut got, &|g| count(g, "degraded", stopped_at) >= 3);
        send_signal(decode, libc::SIGCONT);
        assert!(
            degraded,
            "no DEGRADED frames while decode was stopped\n{}",
            pipeline.log()
        );
        let resumed_at = got.len();
        assert!(
            wait_until(&mut got, &|g| count(g, "ok", resumed_at) >= 3),
            "no refined frames after SIGCONT\n{}",
            pipeline.log()
        );
        pipeline.signal(libc::SIGTERM);
        assert!(pipeline.wait().is_some(), "the supervisor did not stop");
        drain(&sub, &mut got);
        let log = pipeline.log();
        assert!(
            log.contains("standby published"),
            "no standby frames:\n{log}"
        );
    }
    let seqs: Vec<u64> = got.iter().map(|g| g.header.sequence).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "a sequence number twice or out of order: {seqs:?}"
    );
    check_files(&got, &out, false);

    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&config.transport.prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
