//! Fault injection, scenario 1 with the real models: `flowssc run` (dataset mode, tiny config,
//! deterministic random weights) over the bundled demo while refine is SIGKILLed mid-write on
//! frame 1 and decode while holding its received latent of frame 2. The frames in flight are
//! processed again after each restart: every `.label` is still written, byte-identical to the
//! single-process `flowssc infer`, the run exits 0 and leaves no shared memory behind.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod cli_support;
mod pipeline_support;

use std::path::Path;
use std::process::Stdio;

use cli_support::{
    ROOT, assert_same_files, flowssc, flowssc_command, infer_args, predictions, run_args, scratch,
    shm_files,
};
use flowssc_stage::PipelineConfig;
use pipeline_support::{
    HoldPoint, TEST_FAULTS_ENV, TestFaults, hold, send_signal, wait_for_marker,
};

#[test]
fn model_run_with_killed_stages_writes_what_infer_writes() {
    let dir = scratch("fkm", "kill");
    let (run_out, infer_out) = (dir.join("run"), dir.join("infer"));
    let data = format!("{ROOT}/data/demo");
    flowssc(&infer_args(&data, infer_out.to_str().unwrap(), &[]));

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
    let args = run_args(
        config_path.to_str().unwrap(),
        &data,
        &prefix,
        run_out.to_str().unwrap(),
        &[],
    );
    let mut run = flowssc_command()
        .args(args)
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
    assert_same_files(&predictions(&run_out), &expected, &log);
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
