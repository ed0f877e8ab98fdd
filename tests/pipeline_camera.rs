//! The live camera source (`source.kind = "camera"`) with the real models (tiny config): a
//! folder of images plus a camera TOML, looping at `rate-hz`, latest frame wins. Frames flow end
//! to end carrying the model identity, and a frame whose image does not match the camera's size
//! arrives as a DROPPED tombstone with reason `image-shape` (counted, never a stall). No timing
//! is asserted.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::Path;
use std::time::Duration;

use flowssc_stage::{ComputeKind, Mode, PipelineConfig, SourceKind};
use flowssc_wire::{DropReason, MODEL_ID_LEN, TransportConfig, flags};
use pipeline_support::*;

fn camera_config(tag: &str, dir: &Path) -> PipelineConfig {
    let images = camera_folder(dir);
    let mut c = test_config(tag, 0);
    c.compute = ComputeKind::Model;
    c.mode = Mode::Live;
    c.source.kind = SourceKind::Camera;
    c.source.root = images;
    c.source.camera = Some(dir.join("camera.toml"));
    c.source.repeat = true;
    c.source.rate_hz = 20.0;
    c.source.image_shape = [3, 376, 1241];
    c.model.config = "tiny".into();
    c.model.steps = 2;
    // The model's hop sizes (the test config's are the test transform's).
    let d = TransportConfig::default();
    let t = &mut c.transport;
    t.image.max_len = d.image.max_len;
    t.coarse.max_len = d.coarse.max_len;
    t.latent.max_len = d.latent.max_len;
    t.labels.max_len = d.labels.max_len;
    c.flow.heartbeat_interval = Duration::from_millis(200);
    c
}

#[test]
fn a_looping_camera_folder_flows_and_a_wrong_sized_image_is_dropped_and_counted() {
    let dir = std::env::temp_dir().join(format!("flowssc-camera-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = camera_config("cam", &dir);
    config.validate(Path::new("camera test")).unwrap();
    let mut consumer = Consumer::new(&config);
    let pipeline = Pipeline::start(&config);

    let grids = |got: &[Received]| got.iter().filter(|f| !f.header.is_dropped()).count();
    let shape_drops = |got: &[Received]| {
        got.iter()
            .filter(|f| f.header.reason() == DropReason::ImageShape)
            .count()
    };
    let flowed = consumer.wait_until(|got| grids(got) >= 5 && shape_drops(got) >= 1);
    assert!(
        flowed,
        "grids {} image-shape drops {} sequences {:?}\n{}",
        grids(&consumer.frames),
        shape_drops(&consumer.frames),
        consumer.sequences(),
        pipeline.log()
    );
    let sequences = consumer.sequences();
    assert!(
        sequences.windows(2).all(|w| w[0] < w[1]),
        "live output is in order without duplicates: {sequences:?}"
    );
    for f in &consumer.frames {
        let h = &f.header;
        if h.is_dropped() && h.reason() == DropReason::Overload {
            // Superseded before it reached decode (latest frame wins): its id is unknown there.
            assert_eq!(h.frame_id, flowssc_stage::UNKNOWN_FRAME_ID, "{h:?}");
        } else if h.is_dropped() {
            // Only the small image is refused; the frame id says which file it was.
            assert_eq!(h.reason(), DropReason::ImageShape, "{h:?}");
            assert_eq!(h.frame_id % 4, 3, "{h:?}");
        } else {
            assert_eq!(h.dims(), &[32, 32, 8]);
            assert_ne!(h.model_id, [0; MODEL_ID_LEN], "no model identity: {h:?}");
            assert!(!h.has_flag(flags::DROPPED));
            assert!(h.frame_id % 4 != 3, "{h:?}");
        }
    }
    drop(pipeline);
    assert!(wait_for_no_alive_nodes(&config, "flowssc-test-consumer"));
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}
