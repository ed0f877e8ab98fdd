//! Bad input mid-stream (issue 6): an image smaller than `transport.image.max-len` but of
//! another size than its sequence's frames, with the real `flowssc run` processes and the tiny
//! model. It is dropped with reason `image-shape` and a log line naming the file, the size found
//! and the size expected; the frames around it are written byte-identical to `flowssc infer`,
//! and the run exits 3 (finished with dropped frames).
//! Its tombstone reaches the output with the frame's identity (scene, frame id) and shape `[0]`.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod cli_support;
mod pipeline_support;

use std::path::{Path, PathBuf};

use cli_support::{
    ROOT, assert_same_files, demo_sequence, flowssc, flowssc_exits, infer_args, predictions,
    run_args, scratch, shm_files,
};
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_stage::ComputeKind;
use flowssc_wire::DropReason;
use pipeline_support::{Consumer, Pipeline, assert_clean, test_config};

/// Asserts that `out/sequences/08/predictions` holds nothing but `.label` files: the shared
/// [`predictions`] reads those alone, and these tests compare the whole folder.
fn assert_labels_only(out: &Path) {
    let files: Vec<String> = std::fs::read_dir(out.join("sequences/08/predictions"))
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    assert!(
        files.iter().all(|n| n.ends_with(".label")),
        "{}: {files:?}",
        out.display()
    );
}

/// `dir/bad`: sequence 08 of the demo's 1226x370 frames 000000 and 000002 around a 640x200
/// frame 000001 (fits `max-len`).
fn bad_data(dir: &Path) -> PathBuf {
    let bad = dir.join("bad");
    let images = demo_sequence(&bad, "08", &[("000000", "000000"), ("000002", "000002")]);
    write_png(&images.join("000001.png"), &RgbImage::new(640, 200)).unwrap();
    bad
}

#[test]
fn a_small_image_of_another_size_mid_sequence_is_dropped_naming_its_sizes() {
    let dir = scratch("fis", "run");
    let bad = bad_data(&dir);
    let good = dir.join("good");
    demo_sequence(&good, "08", &[("000000", "000000"), ("000002", "000002")]);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    flowssc(&infer_args(
        good.to_str().unwrap(),
        infer_out.to_str().unwrap(),
        &[],
    ));

    let prefix = format!("fis{}_", std::process::id());
    let config = format!("{ROOT}/config/pipeline.toml");
    let (bad, run_out_arg) = (bad.to_str().unwrap(), run_out.to_str().unwrap());
    let log = flowssc_exits(&run_args(&config, bad, &prefix, run_out_arg, &[]), 3);

    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 2);
    assert_same_files(&predictions(&run_out), &expected, &log);
    assert_labels_only(&infer_out);
    assert_labels_only(&run_out);
    assert!(
        log.contains("3 frames in, 2 out (0 degraded), 1 dropped (image-shape 1)"),
        "run report:\n{log}"
    );
    let line = log
        .lines()
        .find(|l| l.contains("000001.png"))
        .unwrap_or_else(|| panic!("no log line names 000001.png:\n{log}"));
    for part in [
        "640x200",
        "expected 1226x370",
        "first readable frame 000000",
    ] {
        assert!(line.contains(part), "{part:?} missing from: {line}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_tombstone_reaches_the_output_with_its_scene_frame_and_shape() {
    let dir = scratch("fis", "out");
    let mut config = test_config("fisout", 0);
    config.compute = ComputeKind::Model;
    config.source = flowssc_stage::PipelineConfig::default().source;
    config.source.root = bad_data(&dir);
    config.transport.image.max_len = 3 * 376 * 1241;
    config.transport.coarse.max_len = 256 * 256 * 32;
    config.transport.latent.max_len = 64 * 144 * 144;
    config.transport.labels.max_len = 256 * 256 * 32;
    config.transport.labels.buffer_size = 8;
    config.model.config = "tiny".into();
    (config.model.seed, config.model.steps) = (3, 2);
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    assert!(
        consumer.wait_until(|got| got.len() >= 3),
        "got {:?}\n{}",
        consumer.sequences(),
        pipeline.log()
    );
    assert!(
        pipeline.wait().is_some_and(|s| s.success()),
        "{}",
        pipeline.log()
    );
    let headers: Vec<_> = consumer.frames.iter().map(|f| f.header).collect();
    assert_eq!(headers.len(), 3, "{headers:?}");
    for (h, frame_id) in headers.iter().zip(0u64..) {
        assert_eq!(
            (h.sequence, h.frame_id, h.scene),
            (frame_id, frame_id, 8),
            "{h:?}"
        );
    }
    let tomb = &headers[1];
    assert!(tomb.is_dropped(), "{tomb:?}");
    assert_eq!(tomb.reason(), DropReason::ImageShape);
    assert_eq!(
        tomb.dims(),
        &[0],
        "a tombstone's shape is [0] at the output too"
    );
    assert!(!headers[0].is_dropped() && !headers[2].is_dropped());
    // The tiny model's grid (32 x 32 x 8; upsampled only when written as `.label`).
    assert_eq!(headers[0].dims(), &[32, 32, 8]);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `dir/odd`: sequence 08 of a 1x1 frame 000000 (a broken export), the demo's 1226x370
/// frames 000000 and 000002 as 000001 and 000002, and a 1300x400 frame 000003.
fn odd_data(dir: &Path) -> PathBuf {
    let odd = dir.join("odd");
    let images = demo_sequence(&odd, "08", &[("000000", "000001"), ("000002", "000002")]);
    write_png(&images.join("000000.png"), &RgbImage::new(1, 1)).unwrap();
    write_png(&images.join("000003.png"), &RgbImage::new(1300, 400)).unwrap();
    odd
}

#[test]
fn infer_and_run_refuse_the_same_frames_and_an_implausible_first_frame_sets_no_size() {
    let dir = scratch("fis", "same");
    let odd = odd_data(&dir);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let odd = odd.to_str().unwrap();
    let infer_log = flowssc_exits(&infer_args(odd, infer_out.to_str().unwrap(), &[]), 3);

    let prefix = format!("fiss{}_", std::process::id());
    let config = format!("{ROOT}/config/pipeline.toml");
    let args = run_args(&config, odd, &prefix, run_out.to_str().unwrap(), &[]);
    let run_log = flowssc_exits(&args, 3);

    let manifest = "frame,status,reason\n000000,dropped,image-shape\n000001,ok,\n000002,ok,\n000003,dropped,image-shape\n";
    for (who, out, log) in [
        ("infer", &infer_out, &infer_log),
        ("run", &run_out, &run_log),
    ] {
        let found = std::fs::read_to_string(out.join("sequences/08/frames.csv")).unwrap();
        assert_eq!(found, manifest, "{who}:\n{log}");
        let names: Vec<String> = predictions(out).into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["000001.label", "000002.label"], "{who}:\n{log}");
        for (file, parts) in [
            (
                "000000.png",
                ["1x1", "expected 1226x370", "first readable frame 000001"],
            ),
            (
                "000003.png",
                [
                    "1300x400",
                    "expected 1226x370",
                    "first readable frame 000001",
                ],
            ),
        ] {
            let line = log
                .lines()
                .find(|l| l.contains(file))
                .unwrap_or_else(|| panic!("{who}: no line names {file}:\n{log}"));
            for part in parts {
                assert!(line.contains(part), "{who}: {part:?} missing from: {line}");
            }
        }
    }
    assert_same_files(&predictions(&run_out), &predictions(&infer_out), "");
    assert_labels_only(&infer_out);
    assert_labels_only(&run_out);
    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    let _ = std::fs::remove_dir_all(&dir);
}
