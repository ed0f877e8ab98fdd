//! DEGRADED output with the real models (tiny config), checked bit for bit: a live pipeline over
//! a KITTI root with `flow.frame-deadline`, refine held on one frame (TEST ONLY hook) until
//! DEGRADED frames came out. Every DEGRADED grid equals the coarse predictor's labels of its
//! frame id and every other grid the refined labels, both as the single-process `flowssc infer`
//! writes them (`--write-coarse`: the coarse labels too). No timing is asserted; every wait is on
//! a condition, bounded generously.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use flowssc_scene::grid_map::to_dataset_grid;
use flowssc_scene::voxel_io::encode_label;
use flowssc_stage::{ComputeKind, Mode, PipelineConfig, SourceKind};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{FrameHeader, LabelsHop, TransportConfig, create_node, flags};
use flowssc_wire::{TensorSubscriber, open_tensor_service};
use pipeline_support::*;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// The tiny model's grid.
const GRID: [usize; 3] = [32, 32, 8];
/// Frames of the KITTI root (the three demo images in turn, each frame id its own noise).
const FRAMES: u64 = 16;
/// The frame refine holds past the deadline.
const HELD: u64 = 3;
const SEED: u64 = 3;
const STEPS: u32 = 2;

/// A KITTI root of `FRAMES` frames of sequence 08.
fn kitti_root(dir: &Path) -> PathBuf {
    let root = dir.join("data");
    let seq = root.join("sequences/08");
    std::fs::create_dir_all(seq.join("image_2")).unwrap();
    let demo = Path::new(ROOT).join("data/demo/sequences/08");
    std::fs::copy(demo.join("calib.txt"), seq.join("calib.txt")).unwrap();
    for i in 0..FRAMES {
        let from = demo.join(format!("image_2/{:06}.png", i % 3));
        std::fs::copy(from, seq.join(format!("image_2/{i:06}.png"))).unwrap();
    }
    root
}

fn live_config(root: &Path) -> PipelineConfig {
    let mut c = test_config("dgm", FRAMES);
    c.compute = ComputeKind::Model;
    c.mode = Mode::Live;
    c.source.kind = SourceKind::Kitti;
    c.source.root = root.to_path_buf();
    c.source.rate_hz = 5.0;
    c.source.image_shape = [3, 376, 1241];
    c.model.config = "tiny".into();
    c.model.steps = STEPS;
    c.model.seed = SEED;
    c.flow.frame_deadline = Duration::from_secs(1);
    c.flow.heartbeat_interval = Duration::from_millis(200);
    let d = TransportConfig::default();
    let t = &mut c.transport;
    t.image.max_len = d.image.max_len;
    t.coarse.max_len = d.coarse.max_len;
    t.latent.max_len = d.latent.max_len;
    t.labels.max_len = d.labels.max_len;
    t.coarse.max_borrowed = 8;
    c
}

/// One grid as the consumer got it.
struct Got {
    header: FrameHeader,
    payload: Vec<u8>,
}

fn drain(sub: &TensorSubscriber<LabelsHop>, got: &mut Vec<Got>) {
    sub.clear_events().unwrap();
    while let Some(sample) = sub.receive().unwrap() {
        got.push(Got {
            header: *sample.user_header(),
            payload: sample.payload().to_vec(),
        });
    }
}

fn is(g: &Got, degraded: bool) -> bool {
    !g.header.is_dropped() && g.header.has_flag(flags::DEGRADED) == degraded
}

#[test]
fn degraded_frames_are_the_coarse_labels_and_the_others_the_refined_ones() {
    let dir = std::env::temp_dir().join(format!("flowssc-dgm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let root = kitti_root(&dir);
    let expected = dir.join("infer");
    let status = Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .args(["infer", "--data", root.to_str().unwrap()])
        .args(["--model", "tiny", "--seed", &SEED.to_string()])
        .args(["--steps", &STEPS.to_string(), "--write-coarse"])
        .args(["--out", expected.to_str().unwrap()])
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "warn")
        .status()
        .unwrap();
    assert!(status.success(), "flowssc infer: {status}");
    let marker = dir.join("refine-held");
    let config = live_config(&root);
    let faults = TestFaults {
        holds: vec![hold("refine", HELD, HoldPoint::Received, marker.clone())],
        slow: vec![],
        crashes: vec![],
    };
    config.validate(Path::new("degraded-model test")).unwrap();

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
                if done(got) || Instant::now() > give_up {
                    return done(got);
                }
                waitset
                    .wait_and_process_once_with_timeout(
                        |_| CallbackProgression::Continue,
                        Duration::from_millis(200),
                    )
                    .unwrap();
            }
        };
        assert!(
            wait_for_marker(&marker).is_some(),
            "refine never held\n{}",
            pipeline.log()
        );
        let degraded = wait_until(&mut got, &|g| g.iter().any(|g| is(g, true)));
        release(&marker);
        assert!(degraded, "no DEGRADED frame\n{}", pipeline.log());
        // The source ends after FRAMES frames; the pipeline finishes by itself.
        let give_up = Instant::now() + PATIENCE;
        let ended = loop {
            drain(&sub, &mut got);
            if pipeline.child.try_wait().unwrap().is_some() {
                break true;
            }
            if Instant::now() > give_up {
                break false;
            }
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(200),
                )
                .unwrap();
        };
        drain(&sub, &mut got);
        let log = pipeline.log();
        assert!(ended, "the pipeline did not finish\n{log}");
        assert!(
            got.iter().any(|g| is(g, false) && g.header.sequence > HELD),
            "no refined frame after the held one\n{log}"
        );
    }
    // The consumer node is gone: release the prefix (its node-counter file) and check nothing
    // of the pipeline is left in /dev/shm.
    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&config.transport.prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    for g in got.iter().filter(|g| !g.header.is_dropped()) {
        let h = &g.header;
        let degraded = h.has_flag(flags::DEGRADED);
        let kind = if degraded { "coarse" } else { "predictions" };
        let path = expected.join(format!("sequences/08/{kind}/{:06}.label", h.frame_id));
        assert_eq!(h.dims(), &[32, 32, 8], "{h:?}");
        let want = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let grid = encode_label(&to_dataset_grid(&g.payload, GRID).unwrap(), &path).unwrap();
        assert!(
            grid == want,
            "frame {} (sequence {}, {}): differs from infer's {kind}",
            h.frame_id,
            h.sequence,
            if degraded { "DEGRADED" } else { "refined" }
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
