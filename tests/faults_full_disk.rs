//! A full output file system (issue 13), with the real `flowssc run` processes and `flowssc
//! infer` on the tiny model: each command runs in a private mount namespace over a 6 MiB tmpfs,
//! room for the first 4 MiB `.label` and not the second. Both must stop at the second frame
//! with exit 1 and an error naming the file and the cause, leave a manifest whose rows are
//! exactly what happened (frame 0 `ok`, frame 1 `dropped,write`), leave no partial or
//! temporary file, and write frame 0 byte-identical to an `infer` on a roomy disk.
//!
//! Needs `unshare` and `mount` (util-linux) and the right to mount a tmpfs in a new mount
//! namespace (root, or unprivileged user namespaces); where that is refused the test says so
//! and checks nothing else.

mod cli_support;

use std::path::Path;
use std::process::{Command, Output};

use cli_support::{BIN, ROOT, flowssc, output_text, scratch, tiny_weights};

const LABEL_BYTES: u64 = 2 * 256 * 256 * 32;
/// What the namespace script exits with when the tmpfs cannot be mounted.
const NO_MOUNT: i32 = 97;

/// Runs `flowssc ARGS` with a 6 MiB tmpfs mounted at `full` (in a mount namespace of its
/// own), then copies what it wrote under `full/o` to `keep/o`. `None` where no tmpfs can be
/// mounted here.
fn flowssc_on_full_disk(full: &Path, keep: &Path, args: &[&str]) -> Option<Output> {
    std::fs::create_dir_all(full).unwrap();
    let script = format!(
        "mount -t tmpfs -o size=6m tmpfs \"$1\" 2>/dev/null || exit {NO_MOUNT}\n\
         full=\"$1\"; keep=\"$2\"; shift 2\n\
         \"$@\"; rc=$?\n\
         cp -a \"$full/o\" \"$keep/o\" 2>/dev/null\n\
         exit $rc"
    );
    let mut cmd = Command::new("unshare");
    // As root a mount namespace is enough; otherwise map this user to root in a user namespace.
    let root = std::fs::read_to_string("/proc/self/status")
        .map(|s| {
            s.lines()
                .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false);
    cmd.args(if root {
        &["--mount"][..]
    } else {
        &["--user", "--map-root-user", "--mount"][..]
    });
    let out = cmd
        .args(["sh", "-c", &script, "sh"])
        .arg(full)
        .arg(keep)
        .arg(BIN)
        .args(args)
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "info")
        .output();
    match out {
        Ok(out) if out.status.code() != Some(NO_MOUNT) => Some(out),
        other => {
            eprintln!("skipped: cannot mount a tmpfs in a new mount namespace here ({other:?})");
            None
        }
    }
}

/// Frame 0 of the demo with the tiny model, written by `infer` on a disk with room.
fn reference_frame0(dir: &Path, weights: &Path) -> Vec<u8> {
    let out = dir.join("reference");
    flowssc(&[
        "infer",
        "--model",
        "tiny",
        "--data",
        "data/demo",
        "--max-frames",
        "1",
        "--weights",
        weights.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    std::fs::read(out.join("sequences/08/predictions/000000.label")).unwrap()
}

/// What the command left: exit 1, the error, a true manifest, frame 0 whole and nothing else.
fn check_stopped_at_frame_1(out: &Output, kept: &Path, reference: &[u8], want_error: &str) {
    let log = output_text(out);
    assert_eq!(out.status.code(), Some(1), "{log}");
    for want in [want_error, "000001.label", "No space left on device"] {
        assert!(log.contains(want), "`{want}` missing:\n{log}");
    }
    let seq = kept.join("o/sequences/08");
    let manifest = std::fs::read_to_string(seq.join("frames.csv")).unwrap();
    assert_eq!(
        manifest, "frame,status,reason\n000000,ok,\n000001,dropped,write\n",
        "{log}"
    );
    let mut files: Vec<(String, u64)> = std::fs::read_dir(seq.join("predictions"))
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                e.metadata().unwrap().len(),
            )
        })
        .collect();
    files.sort();
    assert_eq!(
        files,
        [("000000.label".to_owned(), LABEL_BYTES)],
        "partial or temporary files"
    );
    assert_eq!(
        std::fs::read(seq.join("predictions/000000.label")).unwrap(),
        reference,
        "frame 0 differs from infer's"
    );
}

/// Runs `flowssc COMMAND ... EXTRA` (tiny model, the demo, output on the full disk) and checks
/// that it stopped at frame 1 with `want_error`; returns the log.
fn stops_at_frame_1(tag: &str, command: &str, extra: &[&str], want_error: &str) -> Option<String> {
    let dir = scratch("full", tag);
    let weights = tiny_weights(&dir, 3);
    let reference = reference_frame0(&dir, &weights);
    let (full, keep) = (dir.join("full"), dir.join("keep"));
    std::fs::create_dir_all(&keep).unwrap();
    let out_root = format!("{}/o", full.display());
    let mut args = vec![command, "--model", "tiny", "--data", "data/demo"];
    args.extend(["--weights", weights.to_str().unwrap(), "--out", &out_root]);
    args.extend_from_slice(extra);
    let out = flowssc_on_full_disk(&full, &keep, &args)?;
    check_stopped_at_frame_1(&out, &keep, &reference, want_error);
    let _ = std::fs::remove_dir_all(&dir);
    Some(output_text(&out))
}

#[test]
fn a_full_disk_stops_run_at_the_frame_that_does_not_fit() {
    let prefix = format!("flowssc-full-{}", std::process::id());
    let want = "stopped the run: its output file system refuses writes";
    if let Some(log) = stops_at_frame_1("run", "run", &["--prefix", &prefix], want) {
        assert!(
            !log.contains("restarting"),
            "decode was restarted instead of stopping:\n{log}"
        );
    }
}

#[test]
fn a_full_disk_stops_infer_at_the_frame_that_does_not_fit() {
    let want = "stopped: the output file system refuses writes";
    stops_at_frame_1("infer", "infer", &["--fsync"], want);
}
