//! The run report counts every frame once, also when frames are sent again (dataset mode,
//! tiny model, external coarse files): decode is SIGKILLed while it holds frame 0, with the
//! tombstone of a bad coarse file (frame 1) queued behind it, so ingest re-sends frames 0..2
//! and coarse drops frame 1 a second time. The report still says 3 frames in, 2 out and 1
//! dropped, and the `.label` files equal `flowssc infer`'s.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const DEMO: &str = "data/demo/sequences/08";
const MODEL: [&str; 6] = ["--model", "tiny", "--seed", "3", "--steps", "2"];

fn flowssc(args: &[&str]) -> String {
    let out = Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "warn")
        .output()
        .expect("spawning flowssc");
    let text = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "flowssc {args:?}: {}\n{text}",
        out.status
    );
    text
}

fn labels(out: &Path) -> Vec<(String, Vec<u8>)> {
    let dir = out.join("sequences/08/predictions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(Result::ok)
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
    let images = data.join("sequences/08/image_2");
    std::fs::create_dir_all(&images).unwrap();
    let demo = Path::new(ROOT).join(DEMO);
    std::fs::copy(demo.join("calib.txt"), data.join("sequences/08/calib.txt")).unwrap();
    for f in ["000000", "000001", "000002"] {
        let png = format!("{f}.png");
        std::fs::copy(demo.join("image_2").join(&png), images.join(&png)).unwrap();
    }
    let coarse_out = dir.join("coarse");
    let (d, c) = (data.to_str().unwrap(), coarse_out.to_str().unwrap());
    flowssc(
        &[
            &["infer", "--data", d, "--out", c, "--write-coarse"],
            &MODEL[..],
        ]
        .concat(),
    );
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
    let dir = std::env::temp_dir().join(format!("flowssc-frep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (data, external) = dataset(&dir);
    let (d, e) = (data.to_str().unwrap(), external.to_str().unwrap());
    // What infer writes for the two good frames.
    let good = dir.join("good");
    let images = good.join("sequences/08/image_2");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::copy(
        data.join("sequences/08/calib.txt"),
        good.join("sequences/08/calib.txt"),
    )
    .unwrap();
    for png in ["000000.png", "000002.png"] {
        std::fs::copy(
            data.join("sequences/08/image_2").join(png),
            images.join(png),
        )
        .unwrap();
    }
    let infer_out = dir.join("infer");
    let (g, i) = (good.to_str().unwrap(), infer_out.to_str().unwrap());
    flowssc(
        &[
            &["infer", "--data", g, "--out", i, "--coarse-from", e],
            &MODEL[..],
        ]
        .concat(),
    );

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
    let mut run = Command::new(BIN)
        .args(["run", "--config", config.to_str().unwrap(), "--data", d])
        .args(MODEL)
        .args(["--coarse-from", e, "--prefix", &prefix])
        .args(["--out", run_out.to_str().unwrap()])
        .current_dir(ROOT)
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
    let expected = labels(&infer_out);
    assert_eq!(expected.len(), 2, "{log}");
    assert!(
        labels(&run_out) == expected,
        "flowssc run differs from flowssc infer\n{log}"
    );
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(Result::ok)
        .filter(|f| f.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(shm.is_empty(), "left in /dev/shm: {shm:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
