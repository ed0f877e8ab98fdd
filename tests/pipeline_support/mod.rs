//! Shared helpers of the multi-process pipeline tests: an isolated pipeline (own iceoryx2
//! prefix, own config file), the real `flowssc stage supervisor` process, an output consumer
//! in the test process, and /dev/shm bookkeeping.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use flowssc_scene::Calib;
use flowssc_scene::camera::{Camera, Projection};
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_stage::{ComputeKind, Mode, PipelineConfig, SourceKind};
use flowssc_testkit::faults::release_path;
pub use flowssc_testkit::faults::{Hold, HoldPoint};
use flowssc_testkit::transform::pattern_into;
pub use flowssc_testkit::{TEST_FAULTS_ENV, TestFaults};
use flowssc_testkit::{expected_coarse, expected_output};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    FrameHeader, IpcNode, LabelsHop, TensorService, TensorSubscriber, create_node, flags,
    open_tensor_service,
};

// The one definition of the /dev/shm bookkeeping, shared with the tests that need no test-kit.
// A test file may also load `cli_support` itself (`mod cli_support;`): the two copies are the
// same file, so the duplicate is harmless.
#[allow(clippy::duplicate_mod)]
#[path = "../cli_support/mod.rs"]
mod cli_support;
/// The shared-memory files of a prefix.
pub use cli_support::shm_files;

/// Generous bound on every wait (loaded 2-core machines).
pub const PATIENCE: Duration = Duration::from_secs(120);

/// A camera folder `dir/images` (returned): the three demo frames and one image of the wrong
/// size (sorted last), and the demo calibration as a camera TOML, `dir/camera.toml`.
pub fn camera_folder(dir: &Path) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let demo = Path::new(cli_support::ROOT).join(cli_support::DEMO);
    for i in 0..3 {
        let name = format!("{i:06}.png");
        std::fs::copy(demo.join("image_2").join(&name), images.join(&name)).unwrap();
    }
    write_png(&images.join("zz-small.png"), &RgbImage::new(64, 32)).unwrap();
    let calib = Calib::read(&demo.join("calib.txt")).unwrap();
    Camera::from_calib(&calib, 1226, 370, Projection::Exact)
        .write_toml(&dir.join("camera.toml"))
        .unwrap();
    images
}

/// A small, fast test pipeline config with its own prefix.
pub fn test_config(tag: &str, frames: u64) -> PipelineConfig {
    let mut c = PipelineConfig {
        compute: ComputeKind::TestTransform,
        mode: Mode::Dataset,
        ..Default::default()
    };
    c.source.kind = SourceKind::TestPattern;
    c.source.frames = frames;
    c.source.image_shape = [3, 8, 10];
    c.flow.checksum = true;
    c.flow.heartbeat_interval = Duration::from_millis(100);
    c.flow.replay_after = Duration::from_secs(5);
    c.transport.prefix = format!("fps{}{tag}_", std::process::id());
    c.transport.image.max_len = 240;
    c.transport.coarse.max_len = 512;
    c.transport.latent.max_len = 96;
    c.transport.labels.max_len = 1000;
    // The test consumer must never lose a frame to overflow, however slowly it runs.
    c.transport.labels.buffer_size = 512;
    for stage in [
        &mut c.stages.ingest,
        &mut c.stages.coarse,
        &mut c.stages.refine,
        &mut c.stages.decode,
    ] {
        stage.threads = 1;
        stage.deadline = Duration::from_secs(60);
    }
    c.supervisor.restart_backoff = Duration::from_millis(50);
    c.supervisor.ready_timeout = PATIENCE;
    c
}

/// Writes `config` to `pipeline.toml` in the test's own folder (named by its prefix);
/// returns `(folder, file)`.
pub fn write_config(config: &PipelineConfig) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir()
        .join("flowssc-pipeline-tests")
        .join(&config.transport.prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("pipeline.toml");
    std::fs::write(&path, config.to_toml()).unwrap();
    (dir, path)
}

/// One received output frame.
#[derive(Debug, Clone)]
pub struct Received {
    /// Its header.
    pub header: FrameHeader,
    /// Whether the payload equals the test transform's expected output for its frame id (for
    /// a DEGRADED grid: its coarse labels), with an intact checksum; for a DROPPED tombstone,
    /// whether it is empty and has a reason.
    pub correct: bool,
}

/// A consumer of the output service, living in the test process.
pub struct Consumer {
    config: PipelineConfig,
    subscriber: TensorSubscriber<LabelsHop>,
    _service: TensorService<LabelsHop>,
    node: IpcNode,
    /// Everything received so far, in order.
    pub frames: Vec<Received>,
}

impl Consumer {
    /// Subscribes to the pipeline's output (before the pipeline starts, so nothing is missed).
    pub fn new(config: &PipelineConfig) -> Self {
        let node = create_node(&config.transport, "flowssc-test-consumer").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &config.transport).unwrap();
        let subscriber = service.subscriber().unwrap();
        Self {
            config: config.clone(),
            subscriber,
            _service: service,
            node,
            frames: Vec::new(),
        }
    }

    fn drain(
        subscriber: &TensorSubscriber<LabelsHop>,
        config: &PipelineConfig,
        frames: &mut Vec<Received>,
    ) {
        subscriber.clear_events().unwrap();
        let t = &config.transport;
        let image_len = config.source.image_shape.iter().product();
        while let Some(sample) = subscriber.receive().unwrap() {
            let header = *sample.user_header();
            // A DEGRADED grid must be the frame's coarse labels (the deadline fallback).
            let payload = sample.payload();
            let correct = if header.is_dropped() {
                // A tombstone: no payload, a reason.
                payload.is_empty() && header.reason() != flowssc_wire::DropReason::None
            } else if config.compute != ComputeKind::TestTransform {
                // The models' grids: the test checks them itself. (Recomputing the test
                // transform's chain here would only cost time, and on a loaded machine a live
                // source could then outpace this loop for ever.)
                true
            } else if header.has_flag(flags::DEGRADED) {
                let expected = expected_coarse(header.frame_id, image_len, t.coarse.max_len);
                payload == expected.as_slice() && header.verify_checksum(payload) != Some(false)
            } else {
                let lens = [t.coarse.max_len, t.latent.max_len, t.labels.max_len];
                payload == expected_output(header.frame_id, image_len, lens).as_slice()
                    && header.verify_checksum(payload) == Some(true)
                    && header.dims() == [t.labels.max_len as u32]
            };
            frames.push(Received { header, correct });
        }
    }

    /// Blocks (event-driven) until `done(frames)` holds or [`PATIENCE`] passes; returns whether
    /// it held.
    pub fn wait_until(&mut self, mut done: impl FnMut(&[Received]) -> bool) -> bool {
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset
            .attach_notification(self.subscriber.listener())
            .unwrap();
        let give_up = Instant::now() + PATIENCE;
        loop {
            Self::drain(&self.subscriber, &self.config, &mut self.frames);
            if done(&self.frames) {
                return true;
            }
            if Instant::now() > give_up {
                return false;
            }
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_secs(1),
                )
                .unwrap();
        }
    }

    /// Receives while `pipeline` runs, until its LAST frame arrives or the supervisor exits
    /// (live mode stops once ingest has sent its last frame, so frames still in flight may
    /// never come; a subscriber only connects while it receives, so it must receive during
    /// the run); returns the supervisor's exit status (bounded wait).
    pub fn receive_until_exit(&mut self, pipeline: &mut Pipeline) -> Option<ExitStatus> {
        let _ = self.wait_until(|got| {
            got.last().is_some_and(|f| f.header.has_flag(flags::LAST))
                || pipeline.child.try_wait().ok().flatten().is_some()
        });
        pipeline.wait()
    }

    /// Sequence numbers received, in order.
    pub fn sequences(&self) -> Vec<u64> {
        self.frames.iter().map(|f| f.header.sequence).collect()
    }

    /// Sequence numbers with consecutive re-sent duplicates removed (at-least-once delivery
    /// around a crash of the last stage), plus how many were removed.
    pub fn deduplicated(&self) -> (Vec<u64>, usize) {
        let mut out: Vec<u64> = Vec::new();
        let mut dups = 0;
        for f in &self.frames {
            if out.last() == Some(&f.header.sequence) && f.header.has_flag(flags::REPLAYED) {
                dups += 1;
            } else {
                out.push(f.header.sequence);
            }
        }
        (out, dups)
    }

    /// The consumer's node (e.g. for dead-node cleanup).
    pub fn node(&self) -> &IpcNode {
        &self.node
    }
}

/// A running `flowssc stage supervisor` process with its log captured.
pub struct Pipeline {
    /// The config it runs.
    pub config: PipelineConfig,
    dir: PathBuf,
    log: PathBuf,
    /// The supervisor process.
    pub child: Child,
}

impl Pipeline {
    /// Writes the config and starts the supervisor.
    pub fn start(config: &PipelineConfig) -> Self {
        Self::start_with_faults(config, &TestFaults::default())
    }

    /// Writes the config and the faults file, and starts the supervisor with
    /// [`TEST_FAULTS_ENV`] naming it (every stage process inherits it).
    pub fn start_with_faults(config: &PipelineConfig, faults: &TestFaults) -> Self {
        let (dir, path) = write_config(config);
        let faults_path = dir.join("faults.toml");
        faults.write(&faults_path).unwrap();
        let log = dir.join("supervisor.log");
        let child = Command::new(env!("CARGO_BIN_EXE_flowssc"))
            .args(["stage", "supervisor", "--config"])
            .arg(&path)
            .env(TEST_FAULTS_ENV, &faults_path)
            .env("FLOWSSC_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        Self {
            config: config.clone(),
            dir,
            log,
            child,
        }
    }

    /// Waits (bounded) until `consumer` has received the last of `frames` sequence numbers and
    /// the supervisor has exited successfully; returns the log. Panics, with the log, otherwise.
    pub fn finish(&mut self, consumer: &mut Consumer, frames: u64) -> String {
        let all =
            consumer.wait_until(|got| got.last().is_some_and(|f| f.header.sequence + 1 == frames));
        let status = self.wait();
        let log = self.log();
        assert!(all, "got {:?}\n{log}", consumer.sequences());
        assert!(
            status.is_some_and(|s| s.success()),
            "supervisor: {status:?}\n{log}"
        );
        log
    }

    /// The supervisor's (and its stages') log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits (bounded) for the supervisor to exit.
    pub fn wait(&mut self) -> Option<ExitStatus> {
        let give_up = Instant::now() + PATIENCE;
        while Instant::now() < give_up {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// Sends a signal to the supervisor.
    pub fn signal(&self, sig: i32) {
        send_signal(self.child.id() as i32, sig);
    }

    /// The pid of the live node `flowssc-<stage>`, once it exists (bounded wait).
    pub fn stage_pid(&self, stage: &str) -> Option<i32> {
        let name = format!("flowssc-{stage}");
        let give_up = Instant::now() + PATIENCE;
        while Instant::now() < give_up {
            let nodes = flowssc_wire::list_nodes(&self.config.transport).unwrap();
            if let Some(n) = nodes.iter().find(|n| n.alive && n.name == name) {
                return Some(n.pid);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            send_signal(self.child.id() as i32, libc::SIGTERM);
            let _ = self.wait();
        }
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Sends `sig` to `pid`.
pub fn send_signal(pid: i32, sig: i32) {
    // SAFETY: kill() takes a pid and a signal number and touches no memory of ours.
    let rc = unsafe { libc::kill(pid, sig) };
    assert_eq!(rc, 0, "kill({pid}, {sig}) failed");
}

/// Waits (bounded) until no node of the pipeline other than `except` is alive.
pub fn wait_for_no_alive_nodes(config: &PipelineConfig, except: &str) -> bool {
    let give_up = Instant::now() + PATIENCE;
    while Instant::now() < give_up {
        let nodes = flowssc_wire::list_nodes(&config.transport).unwrap();
        if !nodes.iter().any(|n| n.alive && n.name != except) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Drops the consumer, releases the prefix and asserts that /dev/shm holds nothing of it.
pub fn assert_clean(config: &PipelineConfig, consumer: Consumer) {
    drop(consumer);
    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&config.transport.prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

/// A fresh folder for one test's marker files (removed by the test when it passes).
pub fn marker_dir(config: &PipelineConfig) -> PathBuf {
    let dir = std::env::temp_dir()
        .join("flowssc-fault-markers")
        .join(&config.transport.prefix);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A TEST ONLY hold of `stage` at `point` of frame `sequence`, marked by `marker` (see
/// `flowssc_testkit::faults`); it lasts until released or killed.
pub fn hold(stage: &str, sequence: u64, point: HoldPoint, marker: PathBuf) -> Hold {
    Hold {
        stage: stage.into(),
        sequence,
        point,
        marker,
        hold: PATIENCE,
    }
}

/// Waits (bounded) until a hold's marker exists; returns the pid of the holding process.
pub fn wait_for_marker(marker: &std::path::Path) -> Option<i32> {
    let give_up = Instant::now() + PATIENCE;
    while Instant::now() < give_up {
        if let Some(pid) = std::fs::read_to_string(marker)
            .ok()
            .and_then(|t| t.trim().parse().ok())
        {
            return Some(pid);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// Ends the hold of `marker` without killing the holder.
pub fn release(marker: &std::path::Path) {
    std::fs::write(release_path(marker), b"").unwrap();
}

/// Resident set size of a process in KiB (`/proc/PID/status` VmRSS), if it is alive.
pub fn rss_kib(pid: i32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Pids of the pipeline's alive stage nodes, by stage name.
pub fn stage_pids(config: &PipelineConfig) -> Vec<(String, i32)> {
    flowssc_wire::list_nodes(&config.transport)
        .unwrap()
        .into_iter()
        .filter(|n| n.alive)
        .filter_map(|n| Some((n.name.strip_prefix("flowssc-")?.to_owned(), n.pid)))
        .filter(|(name, _)| flowssc_wire::Stage::from_name(name).is_some())
        .collect()
}

/// Camera width of [`service_config`]'s pipelines.
pub const WIDTH: u32 = 10;
/// Camera height of [`service_config`]'s pipelines.
pub const HEIGHT: u32 = 8;

/// A live test pipeline fed by external producers (`source.kind = "service"`), with a
/// `WIDTH` x `HEIGHT` camera TOML in `dir`.
pub fn service_config(tag: &str, dir: &Path) -> PipelineConfig {
    std::fs::create_dir_all(dir).unwrap();
    let demo = Path::new(cli_support::ROOT).join(cli_support::DEMO);
    let calib = Calib::read(&demo.join("calib.txt")).unwrap();
    let camera = dir.join("camera.toml");
    Camera::from_calib(&calib, WIDTH, HEIGHT, Projection::Exact)
        .write_toml(&camera)
        .unwrap();
    let mut c = test_config(tag, 0);
    c.mode = Mode::Live;
    c.source.kind = SourceKind::Service;
    c.source.rate_hz = 0.0;
    c.source.camera = Some(camera);
    c.source.image_shape = [3, HEIGHT as usize, WIDTH as usize];
    c
}

/// The test pattern of frame `id`, the image the test transform's expected output is of.
pub fn pattern(id: u64) -> Vec<u8> {
    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    pattern_into(id, &mut rgb);
    rgb
}
