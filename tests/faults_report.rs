//! The run report counts every frame once, also when frames are sent again (dataset mode,
//! tiny model, external coarse files): decode is SIGKILLed while it holds frame 0, with the
//! tombstone of a bad coarse file (frame 1) queued behind it, so ingest re-sends frames 0..2
//! and coarse drops frame 1 a second time. The report still says 3 frames in, 2 out and 1
//! dropped, and the `.label` files equal `flowssc infer`'s.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod cli_support;

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use cli_support::{
    DEMO_FRAMES, ROOT, assert_same_files, demo_sequence, flowssc, flowssc_command, infer_args,
    predictions, run_args, scratch, shm_files,
};

fn wait_for(path: &Path, patience: Duration) -> bool {
    let give_up = Instant::now() + patience;
    while Instant::now() < give_up {
        if path.exists() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Three demo frames and another method's coarse predictions, the one of frame 1 truncated.
fn dataset(dir: &Path) -> (PathBuf, PathBuf) {
    let data = dir.join("data");
    demo_sequence(&data, "08", &DEMO_FRAMES);
    let coarse_out = dir.join("coarse");
    let (d, c) = (data.to_str().unwrap(), coarse_out.to_str().unwrap());
    flowssc(&infer_args(d, c, &["--write-coarse"]));
    let coarse = coarse_out.join("sequences/08/coarse");
    let external = dir.join("external");
    let preds = external.join("sequences/08/predictions");
    std::fs::create_dir_all(&preds).unwrap();
    for f in ["000000", "000002"] {
        let name = format!("{f}.label");
        std::fs::copy(coarse.join(&name), preds.join(&name)).unwrap();
    }
    let label = std::fs::read(coarse.join("000001.label")).unwrap();
    std::fs::write(preds.join("000001.label"), &label[..1000]).unwrap();
    (data, external)
}

#[test]
fn a_replayed_bad_frame_and_re_sent_frames_are_counted_once() {
    let dir = scratch("frep", "replay");
    let (data, external) = dataset(&dir);
    let (d, e) = (data.to_str().unwrap(), external.to_str().unwrap());
    // What infer writes for the two good frames.
    let good = dir.join("good");
    demo_sequence(&good, "08", &[("000000", "000000"), ("000002", "000002")]);
    let infer_out = dir.join("infer");
    let (g, i) = (good.to_str().unwrap(), infer_out.to_str().unwrap());
    flowssc(&infer_args(g, i, &["--coarse-from", e]));

    // Decode holds frame 0 (received) until killed; frames 1 and 2 queue behind it.
    let marker = dir.join("decode-holds-0");
    let config = Path::new(ROOT).join("config/pipeline.toml");
    let faults = dir.join("faults.toml");
    std::fs::write(
        &faults,
        format!(
            "holds = [{{ stage = \"decode\", sequence = 0, point = \"received\", marker = \"{}\", hold = \"2m\" }}]\n",
            marker.display()
        ),
    )
    .unwrap();
    let prefix = format!("frep{}_", std::process::id());
    let run_out = dir.join("run");
    let args = run_args(
        config.to_str().unwrap(),
        d,
        &prefix,
        run_out.to_str().unwrap(),
        &["--coarse-from", e],
    );
    let mut run = flowssc_command()
        .args(args)
        .env("FLOWSSC_LOG", "info")
        .env("FLOWSSC_TEST_FAULTS", &faults)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(dir.join("run.log")).unwrap())
        .spawn()
        .expect("spawning flowssc run");
    let held = wait_for(&marker, Duration::from_secs(120));
    let log = || std::fs::read_to_string(dir.join("run.log")).unwrap_or_default();
    if !held {
        let _ = run.kill();
        panic!("decode never held frame 0\n{}", log());
    }
    // Frame 1's coarse file is refused before decode is killed (the drop is counted once here,
    // then once more when frame 1 is sent again).
    let give_up = Instant::now() + Duration::from_secs(120);
    while !log().contains("frame dropped") && Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid: i32 = std::fs::read_to_string(&marker)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    // SAFETY: kill() takes a pid and a signal number; the pid is the held decode stage's.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let out = run.wait_with_output().expect("flowssc run");
    let report = String::from_utf8_lossy(&out.stdout).into_owned();
    // Frame 1 is dropped (its coarse file is refused): finished with dropped frames, exit 3.
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}\n{report}\n{}",
        out.status,
        log()
    );
    let log = log();
    assert_eq!(log.matches("stage failed").count(), 1, "{log}");
    assert!(
        log.matches("frame dropped").count() >= 2,
        "coarse refused frame 1 only once (no re-send happened?)\n{log}"
    );
    assert!(
        report.contains(
            "run finished: 3 frames in, 2 out (0 degraded), 1 dropped (coarse-input 1), 1 restarts"
        ),
        "run report:\n{report}\n{log}"
    );
    // The per-stage rows count what each stage did, replays included: coarse refused frame 1
    // twice (what the summary used to add up).
    let coarse_row = report
        .lines()
        .find(|l| l.trim_start().starts_with("coarse"));
    assert!(
        coarse_row.is_some_and(|row| row.ends_with("coarse-input 2")),
        "run report:\n{report}"
    );
    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 2, "{log}");
    assert_same_files(&predictions(&run_out), &expected, &log);
    let shm = shm_files(&prefix);
    assert!(shm.is_empty(), "left in /dev/shm: {shm:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
