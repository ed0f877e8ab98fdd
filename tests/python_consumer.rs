//! The Python consumer (`python/flowssc_consumer.py`, iceoryx2's own Python bindings from PyPI)
//! against a live pipeline (TEST ONLY transform): it opens the output service with our type
//! names and QoS, and sees every frame exactly once with the right header fields and payload
//! checksums. The virtual environment lives under the cargo target dir and is reused; the test
//! is skipped (saying why) only when `python3 -m venv` itself is unavailable.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

use flowssc_testkit::expected_output;
use flowssc_wire::{flags, fnv1a64};
use pipeline_support::*;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const BINDINGS: &str = "iceoryx2==0.10.0";

/// Serialises the venv set-up between this binary's tests (they run in parallel).
static VENV: Mutex<()> = Mutex::new(());

/// The venv's python with the bindings installed, or `None` (printed why) without venv.
fn python_with_bindings() -> Option<PathBuf> {
    let _setup = VENV.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-iceoryx2-0.10.0");
    let python = venv.join("bin/python");
    if !python.exists() {
        match Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .output()
        {
            Ok(out) if out.status.success() => {}
            Ok(out) => {
                eprintln!(
                    "SKIPPED: `python3 -m venv` is unavailable: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let _ = std::fs::remove_dir_all(&venv);
                return None;
            }
            Err(e) => {
                eprintln!("SKIPPED: cannot run python3: {e}");
                return None;
            }
        }
    }
    let has = Command::new(&python)
        .args(["-c", "import iceoryx2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has {
        let out = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", BINDINGS])
            .output()
            .expect("running pip");
        assert!(
            out.status.success(),
            "pip install {BINDINGS} failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Some(python)
}

fn script() -> PathBuf {
    Path::new(ROOT).join("python/flowssc_consumer.py")
}

#[test]
fn the_consumer_validates_grids_checksums_and_tombstones() {
    let Some(python) = python_with_bindings() else {
        return;
    };
    let out = Command::new(&python)
        .arg(script())
        .arg("--self-test")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("\"passed\""),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_python_consumer_sees_every_frame_of_a_live_pipeline() {
    let Some(python) = python_with_bindings() else {
        return;
    };
    let frames = 12u64;
    let config = test_config("py", frames);
    // The Rust consumer creates the output service before anyone publishes, so the Python
    // one (which opens the existing service) misses nothing.
    let mut rust = Consumer::new(&config);
    let mut child = Command::new(&python)
        .arg(script())
        .args(["--prefix", &config.transport.prefix])
        .args(["--frames", &frames.to_string(), "--expect-rank", "1"])
        .args(["--timeout", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().map(Result::unwrap).unwrap_or_default();
    if !first.contains("\"ready\"") {
        let _ = child.kill();
        let out = child.wait_with_output().unwrap();
        panic!(
            "the Python consumer did not open the service: {first}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut pipeline = Pipeline::start(&config);
    // The Rust consumer receives while the pipeline runs: iceoryx2 0.10 connects a subscriber
    // to a publisher when it next receives, so one that waited until after the run (decode
    // gone) would see nothing. (The Python consumer's dozen lines fit the pipe meanwhile.)
    let rust_got_all = rust.wait_until(|got| got.len() as u64 >= frames);
    let records: Vec<serde_json::Value> = lines
        .map(|l| serde_json::from_str(&l.unwrap()).expect("one JSON object per line"))
        .collect();
    let status = child.wait().unwrap();
    assert!(
        rust_got_all,
        "the Rust consumer got {:?}; Python printed {records:?}\n{}",
        rust.sequences(),
        pipeline.log()
    );
    assert!(
        pipeline.wait().is_some_and(|s| s.success()),
        "{}",
        pipeline.log()
    );
    assert!(status.success(), "consumer: {status}\n{records:?}");

    let done = records.last().expect("a final line");
    assert_eq!(done["done"], true);
    assert_eq!(done["valid"], true, "{records:?}");
    let got: Vec<&serde_json::Value> = records
        .iter()
        .filter(|r| r.get("sequence").is_some())
        .collect();
    assert_eq!(got.len() as u64, frames, "{records:?}");
    let t = &config.transport;
    let image_len = config.source.image_shape.iter().product();
    for (i, (py, rs)) in got.iter().zip(&rust.frames).enumerate() {
        let h = &rs.header;
        assert_eq!(py["sequence"], i as u64);
        assert_eq!(py["sequence"], h.sequence);
        assert_eq!(py["frame_id"], h.frame_id);
        assert_eq!(py["scene"], h.scene);
        assert_eq!(py["shape"], serde_json::json!([t.labels.max_len]));
        assert_eq!(py["dtype"], "U8");
        assert_eq!(py["payload_len"], t.labels.max_len);
        assert_eq!(py["checksum_ok"], true);
        assert_eq!(py["drop_reason"], "none");
        assert!(h.has_flag(flags::CHECKSUM));
        let hex: String = h.model_id.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(py["model_id"], hex);
        // The bytes Python read in place hash to what the test transform must deliver.
        let expected = expected_output(
            h.frame_id,
            image_len,
            [t.coarse.max_len, t.latent.max_len, t.labels.max_len],
        );
        assert_eq!(
            py["fnv1a64"],
            format!("{:016x}", fnv1a64(&expected)),
            "frame {i}"
        );
        assert!(rs.correct);
    }
    drop(pipeline);
    assert_clean(&config, rust);
}

/// The Python producer (`python/flowssc_producer.py`) feeds a live pipeline whose source is
/// `kind = "service"`: its frames (raw RGB files of the test pattern, checksummed as the
/// config asks) come out as the test transform's grids of their frame ids, and its `--last`
/// frame ends the run.
#[test]
fn the_python_producer_feeds_a_running_pipeline() {
    let Some(python) = python_with_bindings() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("flowssc-pyproducer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = service_config("pyp", &dir);
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let frames = 6u64;
    for id in 0..frames {
        std::fs::write(images.join(format!("{id:06}.rgb")), pattern(id)).unwrap();
    }
    let (_, config_path) = write_config(&config);
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    let producer = spawn_python_producer(&python, &config_path, &images, "10");
    let status = consumer.receive_until_exit(&mut pipeline);
    let out = producer.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("\"sent\": 6"),
        "{stdout}{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        pipeline.log()
    );
    let log = pipeline.log();
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    // The run ends once every frame ingest sent is out: six outcomes, the grids right (a stage
    // that fell behind on a loaded machine skips a frame as `overload`), the last one a grid.
    assert!(log.contains("6 frames in"), "{log}");
    assert_eq!(
        consumer.sequences(),
        (0..frames).collect::<Vec<_>>(),
        "{log}"
    );
    for f in &consumer.frames {
        let skipped = f.header.reason() == flowssc_wire::DropReason::Overload;
        assert!(
            f.correct && (skipped || !f.header.is_dropped()),
            "{f:?}\n{log}"
        );
    }
    let last = &consumer.frames.last().unwrap().header;
    assert!(
        last.frame_id == frames - 1 && !last.is_dropped() && last.has_flag(flags::LAST),
        "{last:?}"
    );
    drop(pipeline);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Python producer against a dataset-mode pipeline is lossless: ingest is SIGKILLed while
/// writing frame 4 (its kept copies die with it), the producer sends its frames in flight
/// again on the supervisor's REPLAY, and every frame comes out once, in order, none dropped.
#[test]
fn the_python_producer_is_lossless_in_dataset_mode() {
    let Some(python) = python_with_bindings() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("flowssc-pyproducer-ds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut config = service_config("pypd", &dir);
    config.mode = flowssc_stage::Mode::Dataset;
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let frames = 10u64;
    for id in 0..frames {
        std::fs::write(images.join(format!("{id:06}.rgb")), pattern(id)).unwrap();
    }
    let markers = marker_dir(&config);
    let marker = markers.join("ingest-4");
    let mut faults = TestFaults::default();
    faults
        .holds
        .push(hold("ingest", 4, HoldPoint::Loaned, marker.clone()));
    let (_, config_path) = write_config(&config);
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);
    let producer = spawn_python_producer(&python, &config_path, &images, "0");
    let Some(pid) = wait_for_marker(&marker) else {
        let mut producer = producer;
        let _ = producer.kill();
        let out = producer.wait_with_output().unwrap();
        panic!(
            "ingest never held frame 4: {}{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            pipeline.log()
        );
    };
    consumer.wait_until(|_| true);
    send_signal(pid, libc::SIGKILL);
    let status = consumer.receive_until_exit(&mut pipeline);
    let out = producer.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let log = pipeline.log();
    assert!(
        out.status.success() && stdout.contains("\"done\": true, \"sent\": 10"),
        "{stdout}{}\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!stdout.contains("\"replays\": 0"), "{stdout}\n{log}");
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert_eq!(
        consumer.deduplicated().0,
        (0..frames).collect::<Vec<_>>(),
        "{log}"
    );
    assert!(
        consumer
            .frames
            .iter()
            .all(|f| f.correct && !f.header.is_dropped()),
        "{:?}\n{log}",
        consumer.frames
    );
    drop(pipeline);
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&markers);
}

/// Starts `python/flowssc_producer.py` on `config`, sending the frames of `images` at `rate`
/// per second (0: as fast as the pipeline takes them) with the last one flagged LAST.
fn spawn_python_producer(
    python: &Path,
    config: &Path,
    images: &Path,
    rate: &str,
) -> std::process::Child {
    Command::new(python)
        .arg(Path::new(ROOT).join("python/flowssc_producer.py"))
        .arg("--config")
        .arg(config)
        .arg("--images")
        .arg(images)
        .args(["--rate-hz", rate, "--last"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}
