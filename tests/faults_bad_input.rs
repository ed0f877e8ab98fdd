//! Fault injection, bad input mid-stream (issue 5, scenario 4), with the real `flowssc run`
//! processes and the tiny model: a truncated PNG, an image of the wrong size, a sequence
//! without `calib.txt`, and external coarse files of the wrong size or with unknown ids. Each
//! bad frame is dropped with its reason (the printed run report counts it), is not written,
//! the good frames around it are written byte-identical to `flowssc infer`, the run exits 3
//! ("finished with dropped frames") and leaves nothing in /dev/shm. A `.label` that cannot be
//! written is a drop of its own (reason `write`) that leaves no partial file.

mod cli_support;

use std::path::Path;

use cli_support::{
    DEMO, DEMO_FRAMES, MODEL, ROOT, assert_same_files, demo_sequence, flowssc, flowssc_command,
    flowssc_exits, infer_args, run_args, scratch, shm_files,
};
use flowssc_scene::image_io::{RgbImage, write_png};

/// The prediction files of every sequence under `out`, as `(SS/NNNNNN.label, bytes)`, sorted
/// (not the shared `predictions`, which reads sequence 08 only: these tests also check that
/// the dropped sequence 09 writes nothing).
fn all_predictions(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let Ok(seqs) = std::fs::read_dir(out.join("sequences")) else {
        return files;
    };
    for seq in seqs {
        let seq = seq.unwrap().path();
        let Ok(preds) = std::fs::read_dir(seq.join("predictions")) else {
            continue;
        };
        for p in preds {
            let p = p.unwrap().path();
            if p.is_file() && p.extension().is_some_and(|x| x == "label") {
                let name = format!(
                    "{}/{}",
                    seq.file_name().unwrap().to_string_lossy(),
                    p.file_name().unwrap().to_string_lossy()
                );
                files.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

fn infer(data: &Path, out: &Path, extra: &[&str]) {
    flowssc(&infer_args(
        data.to_str().unwrap(),
        out.to_str().unwrap(),
        extra,
    ));
}

/// `flowssc run` over `data`, which drops frames (so it exits 3); returns its output (the run
/// report and the log).
fn run(tag: &str, data: &Path, out: &Path, extra: &[&str]) -> String {
    let prefix = format!("fbi{}{tag}_", std::process::id());
    let config = format!("{ROOT}/config/pipeline.toml");
    let args = run_args(
        &config,
        data.to_str().unwrap(),
        &prefix,
        out.to_str().unwrap(),
        extra,
    );
    let log = flowssc_exits(&args, 3);
    assert!(
        log.contains("finished with") && log.contains("frames dropped"),
        "the exit names the drops:\n{log}"
    );
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
    log
}

#[test]
fn bad_images_and_a_missing_calibration_drop_only_their_frames() {
    let dir = scratch("fbi", "img");
    // The run's data: good, truncated, good, too large (08); a sequence without calib (09).
    let bad = dir.join("bad");
    let images = demo_sequence(&bad, "08", &[("000000", "000000"), ("000002", "000002")]);
    let png = std::fs::read(Path::new(ROOT).join(DEMO).join("image_2/000001.png")).unwrap();
    std::fs::write(images.join("000001.png"), &png[..png.len() / 2]).unwrap();
    write_png(&images.join("000003.png"), &RgbImage::new(1300, 400)).unwrap();
    let images = demo_sequence(&bad, "09", &[("000000", "000000")]);
    std::fs::remove_file(images.with_file_name("calib.txt")).unwrap();
    // What infer writes for the good frames alone.
    let good = dir.join("good");
    demo_sequence(&good, "08", &[("000000", "000000"), ("000002", "000002")]);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    infer(&good, &infer_out, &[]);

    let log = run("img", &bad, &run_out, &[]);
    let expected = all_predictions(&infer_out);
    assert_eq!(expected.len(), 2);
    assert_same_files(&all_predictions(&run_out), &expected, &log);
    assert!(
        log.contains(
            "5 frames in, 2 out (0 degraded), 3 dropped (source-read 1, image-shape 1, calibration 1)"
        ),
        "run report:\n{log}"
    );
    assert!(
        log.contains("calib"),
        "the calibration drop names the file:\n{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_external_coarse_files_drop_only_their_frames() {
    let dir = scratch("fbi", "ext");
    let data = dir.join("data");
    demo_sequence(&data, "08", &DEMO_FRAMES);
    // Another method's predictions: good, of the wrong size, with an unknown label id.
    infer(&data, &dir.join("coarse"), &["--write-coarse"]);
    let coarse = dir.join("coarse/sequences/08/coarse");
    let preds = dir.join("external/sequences/08/predictions");
    std::fs::create_dir_all(&preds).unwrap();
    std::fs::copy(coarse.join("000000.label"), preds.join("000000.label")).unwrap();
    let label = std::fs::read(coarse.join("000001.label")).unwrap();
    std::fs::write(preds.join("000001.label"), &label[..1000]).unwrap();
    let mut label = std::fs::read(coarse.join("000002.label")).unwrap();
    label[..2].copy_from_slice(&2u16.to_le_bytes()); // no SemanticKITTI class has id 2
    std::fs::write(preds.join("000002.label"), &label).unwrap();
    let external = dir.join("external");
    let from = ["--coarse-from", external.to_str().unwrap()];
    // What infer writes for the good frame alone.
    let good = dir.join("good");
    demo_sequence(&good, "08", &[("000000", "000000")]);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    infer(&good, &infer_out, &from);

    let log = run("ext", &data, &run_out, &from);
    let expected = all_predictions(&infer_out);
    assert_eq!(expected.len(), 1);
    assert_same_files(&all_predictions(&run_out), &expected, &log);
    assert!(
        log.contains("3 frames in, 1 out (0 degraded), 2 dropped (coarse-input 2)"),
        "run report:\n{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unwritable_label_drops_its_frame_with_reason_write_and_leaves_no_partial_file() {
    let dir = scratch("fbi", "write");
    let data = dir.join("data");
    demo_sequence(&data, "08", &DEMO_FRAMES);
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    infer(&data, &infer_out, &[]);
    // Something the file system will not let a `.label` replace (even for root): a folder
    // with content where frame 1's file goes.
    let preds = run_out.join("sequences/08/predictions");
    std::fs::create_dir_all(preds.join("000001.label/in-the-way")).unwrap();

    let log = run("write", &data, &run_out, &[]);
    let mut expected = all_predictions(&infer_out);
    expected.retain(|(name, _)| name != "08/000001.label");
    assert_same_files(&all_predictions(&run_out), &expected, &log);
    assert!(
        log.contains("3 frames in, 2 out (0 degraded), 1 dropped (write 1)"),
        "run report:\n{log}"
    );
    let manifest = std::fs::read_to_string(run_out.join("sequences/08/frames.csv")).unwrap();
    assert!(
        manifest.contains("000001,dropped,write"),
        "manifest:\n{manifest}"
    );
    let names: Vec<String> = std::fs::read_dir(&preds)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.contains(".tmp")),
        "temporary files left: {names:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_data_folder_or_bad_isa_is_refused_before_any_stage_starts() {
    let dir = scratch("fbi", "nodata");
    let missing = dir.join("no-such-root");
    let prefix = format!("fbi{}nodata_", std::process::id());
    for cmd in ["run", "infer"] {
        let mut args = vec![cmd, "--data", missing.to_str().unwrap(), "--out"];
        let out = dir.join(cmd);
        args.push(out.to_str().unwrap());
        args.extend_from_slice(&MODEL);
        if cmd == "run" {
            args.extend_from_slice(&["--prefix", &prefix]);
        }
        let log = flowssc_exits(&args, 1);
        assert!(
            log.contains("no-such-root: expected a KITTI-layout folder"),
            "{cmd}: {log}"
        );
        assert!(!log.contains("restart"), "{cmd} started stages: {log}");
    }
    let out = flowssc_command()
        .args(["model-info", "--config", "tiny"])
        .env("FLOWSSC_ISA", "avx9000")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("FLOWSSC_ISA") && !err.contains("panicked"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
