//! Shared helpers of the tests that run the `flowssc` binary: the binary and repository paths,
//! running a command and checking its exit code, the tiny-model arguments, demo data sets,
//! scratch folders, the `.label` files a run wrote, and /dev/shm bookkeeping. Needs no cargo
//! feature (the test-kit-gated `pipeline_support` re-uses [`shm_files`] from here).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `flowssc` binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
/// The repository root (the commands run there).
pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// The bundled demo sequence, relative to [`ROOT`].
pub const DEMO: &str = "data/demo/sequences/08";
/// The demo's three frames, each copied under its own name (for [`demo_sequence`]).
pub const DEMO_FRAMES: [(&str, &str); 3] = [
    ("000000", "000000"),
    ("000001", "000001"),
    ("000002", "000002"),
];
/// The tiny model with deterministic random weights and two sampling steps.
pub const MODEL: [&str; 6] = ["--model", "tiny", "--seed", "3", "--steps", "2"];

/// A fresh, empty scratch folder `flowssc-PREFIX-PID-TAG` in the temp folder: `prefix` names
/// the test file, `tag` the test, the process id the test run.
pub fn scratch(prefix: &str, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-{prefix}-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `flowssc` as a command run in [`ROOT`], with nothing else set.
pub fn flowssc_command() -> Command {
    let mut cmd = Command::new(BIN);
    cmd.current_dir(ROOT);
    cmd
}

/// A finished command's stdout, a newline and its stderr.
pub fn output_text(out: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Runs `flowssc ARGS` in [`ROOT`] with `FLOWSSC_LOG=info` to completion; returns its output
/// ([`output_text`]); panics with it unless it exits with `code`.
pub fn flowssc_exits(args: &[&str], code: i32) -> String {
    let out = flowssc_command()
        .args(args)
        .env("FLOWSSC_LOG", "info")
        .output()
        .expect("spawning flowssc");
    let text = output_text(&out);
    assert_eq!(
        out.status.code(),
        Some(code),
        "flowssc {args:?}: {}\n{text}",
        out.status
    );
    text
}

/// [`flowssc_exits`] with exit code 0.
pub fn flowssc(args: &[&str]) -> String {
    flowssc_exits(args, 0)
}

/// `infer --data DATA MODEL --out OUT EXTRA`: the arguments of `flowssc infer` with [`MODEL`].
pub fn infer_args<'a>(data: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["infer", "--data", data];
    args.extend_from_slice(&MODEL);
    args.extend_from_slice(&["--out", out]);
    args.extend_from_slice(extra);
    args
}

/// `run --config CONFIG --data DATA MODEL --prefix PREFIX --out OUT EXTRA`: the arguments of
/// `flowssc run` with [`MODEL`].
pub fn run_args<'a>(
    config: &'a str,
    data: &'a str,
    prefix: &'a str,
    out: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec!["run", "--config", config, "--data", data];
    args.extend_from_slice(&MODEL);
    args.extend_from_slice(&["--prefix", prefix, "--out", out]);
    args.extend_from_slice(extra);
    args
}

/// `root/sequences/SEQ/image_2` (created, returned) with the demo's `calib.txt` beside it and
/// the demo frames `(from, to)` copied to `to.png`.
pub fn demo_sequence(root: &Path, seq: &str, frames: &[(&str, &str)]) -> PathBuf {
    let dir = root.join("sequences").join(seq);
    let images = dir.join("image_2");
    std::fs::create_dir_all(&images).unwrap();
    let demo = Path::new(ROOT).join(DEMO);
    std::fs::copy(demo.join("calib.txt"), dir.join("calib.txt")).unwrap();
    for (from, to) in frames {
        let src = demo.join("image_2").join(format!("{from}.png"));
        std::fs::copy(src, images.join(format!("{to}.png"))).unwrap();
    }
    images
}

/// `dir/tiny.safetensors`, tiny-model weights written by `flowssc init-weights` with `seed`.
pub fn tiny_weights(dir: &Path, seed: u64) -> PathBuf {
    let path = dir.join("tiny.safetensors");
    let seed = seed.to_string();
    flowssc(&[
        "init-weights",
        "--config",
        "tiny",
        "--seed",
        &seed,
        "--out",
        path.to_str().unwrap(),
    ]);
    path
}

/// The `.label` files of `out/sequences/08/predictions` as `(NNNNNN.label, bytes)`, sorted;
/// none where the folder is missing.
pub fn predictions(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(out.join("sequences/08/predictions"))
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "label"))
                .map(|p| {
                    let name = p.file_name().unwrap().to_string_lossy().into_owned();
                    (name, std::fs::read(&p).unwrap())
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Asserts that `got` has the files of `expected`, by name, each with the same bytes (what
/// `flowssc run` wrote against what `flowssc infer` wrote); `log` goes into the message.
pub fn assert_same_files(got: &[(String, Vec<u8>)], expected: &[(String, Vec<u8>)], log: &str) {
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(got), names(expected), "{log}");
    for ((name, a), (_, b)) in got.iter().zip(expected) {
        assert!(
            a == b,
            "{name}: flowssc run differs from flowssc infer\n{log}"
        );
    }
}

/// The files in /dev/shm whose names start with `prefix` (none where /dev/shm is unreadable).
// Not every test file that loads this module looks at /dev/shm.
#[allow(unused_imports)]
pub use flowssc_wire::shm_files;
