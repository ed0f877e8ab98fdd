//! Fault injection, scenario 1 with the real models: `flowssc run` (dataset mode, tiny config,
//! deterministic random weights) over the bundled demo while refine is SIGKILLed mid-write on
//! frame 1 and decode while holding its received latent of frame 2. The frames in flight are
//! processed again after each restart: every `.label` is still written, byte-identical to the
//! single-process `flowssc infer`, the run exits 0 and leaves no shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use flowssc_stage::PipelineConfig;
use pipeline_support::{
    HoldPoint, TEST_FAULTS_ENV, TestFaults, hold, send_signal, shm_files, wait_for_marker,
};

const BIN: &str = env!("CARGO_BIN_EXE_flowssc");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-fkm-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The demo's prediction files under `out`, sorted, with their bytes.
fn predictions(out: &Path) -> Vec<(String, Vec<u8>)> {
    let dir = out.join("sequences/08/predictions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "label"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    files.sort();
    files
}

#[test]
fn model_run_with_killed_stages_writes_what_infer_writes() {
    let dir = scratch("kill");
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let data = format!("{ROOT}/data/demo");
    let common = [
        "--data", &data, "--model", "tiny", "--seed", "3", "--steps", "2",
    ];
    let infer = Command::new(BIN)
        .arg("infer")
        .args(common)
        .arg("--out")
        .arg(&infer_out)
        .current_dir(ROOT)
        .output()
        .unwrap();
    assert!(
        infer.status.success(),
        "{}",
        String::from_utf8_lossy(&infer.stderr)
    );

    let config =
        PipelineConfig::from_file(Path::new(&format!("{ROOT}/config/pipeline.toml"))).unwrap();
    let refine_marker = dir.join("refine-1");
    let decode_marker = dir.join("decode-2");
    let mut faults = TestFaults::default();
    faults
        .holds
        .push(hold("refine", 1, HoldPoint::Loaned, refine_marker.clone()));
    faults.holds.push(hold(
        "decode",
        2,
        HoldPoint::Received,
        decode_marker.clone(),
    ));
    let config_path = dir.join("pipeline.toml");
    std::fs::write(&config_path, config.to_toml()).unwrap();
    let faults_path = dir.join("faults.toml");
    faults.write(&faults_path).unwrap();
    let prefix = format!("ffkm{}_", std::process::id());
    let log_path = dir.join("run.log");
    let mut run = Command::new(BIN)
        .arg("run")
        .args(common)
        .arg("--config")
        .arg(&config_path)
        .args(["--prefix", &prefix])
        .arg("--out")
        .arg(&run_out)
        .current_dir(ROOT)
        .env("FLOWSSC_LOG", "info")
        .env(TEST_FAULTS_ENV, &faults_path)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log_path).unwrap())
        .spawn()
        .unwrap();
    let log = || std::fs::read_to_string(&log_path).unwrap_or_default();
    for marker in [&refine_marker, &decode_marker] {
        let pid = wait_for_marker(marker)
            .unwrap_or_else(|| panic!("{} never reached\n{}", marker.display(), log()));
        send_signal(pid, libc::SIGKILL);
    }
    let status = run.wait().unwrap();
    let log = log();
    assert!(status.success(), "flowssc run: {status}\n{log}");
    assert_eq!(log.matches("stage failed").count(), 2, "{log}");

    let expected = predictions(&infer_out);
    assert_eq!(expected.len(), 3, "the demo has 3 frames");
    let got = predictions(&run_out);
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&expected), "{log}");
    for ((name, a), (_, b)) in got.iter().zip(&expected) {
        assert!(a == b, "{name}: differs from flowssc infer\n{log}");
    }
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
