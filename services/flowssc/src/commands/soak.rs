//! `flowssc soak`: a live pipeline under a seeded random schedule of faults (SIGKILL, or
//! SIGSTOP then SIGCONT, on random stage processes) for a while, with an in-process consumer
//! that verifies every output against the expected result for its frame id; prints the
//! invariant report (`--json`: one object) and exits non-zero when an output was corrupted,
//! shared memory leaked, or the supervisor did not shut down cleanly.
//!
//! The pipeline runs the TEST ONLY transform by default (fast, every output checkable bit for
//! bit); `--compute model` runs the models over a looped KITTI root and checks every output
//! against the same stage computes run one after another in this process.

mod chaos;
mod model;
mod report;
mod verify;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use flowssc_model::ModelConfig;
use flowssc_stage::{ComputeKind, Mode, PipelineConfig, SourceKind};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::iceoryx2::waitset::WaitSetRunResult;
use flowssc_wire::{DropReason, Stage, cleanup_dead_nodes, release_namespace, shm_files};

use chaos::{Chaos, Fault};
use model::{ModelChain, MutedStdout};
use report::{Percentiles, SoakReport};
use verify::{Expected, Ports, Verifier};

use crate::engine::resolve_weights;

/// What the stages compute during a soak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SoakCompute {
    /// TEST ONLY deterministic transform (default: fast, every output checkable; builds with
    /// the test-kit feature only).
    TestTransform,
    /// The FlowSSC models.
    Model,
}

/// Arguments of `flowssc soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// How long the pipeline runs under faults.
    #[arg(long, default_value = "10m", value_parser = humantime::parse_duration)]
    pub duration: Duration,
    /// Interval between two injected faults.
    #[arg(long, default_value = "2s", value_parser = humantime::parse_duration)]
    pub kill_every: Duration,
    /// Seed of the fault schedule (same seed, same choices).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// `flow.frame-deadline` (e.g. `300ms`): frames not out by capture + this go out DEGRADED,
    /// and the supervisor's standby publishes while decode is silent (default: the config's;
    /// 0 = off).
    #[arg(long, value_parser = humantime::parse_duration)]
    pub frame_deadline: Option<Duration>,
    /// What the stages compute.
    #[arg(long, value_enum, default_value = "test-transform")]
    pub compute: SoakCompute,
    /// Input frames per second (`source.rate-hz`; default 50, or 2 with `--compute model`).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Base pipeline config (mode, source and prefix are set by the soak).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// KITTI-layout root (`--compute model`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Model config (`--compute model`).
    #[arg(long)]
    pub model: Option<String>,
    /// Weights (`--compute model`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// iceoryx2 prefix (default: one of this process's own).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Keep the supervisor's and stages' log here (default: a temporary file, removed when
    /// the invariants hold).
    #[arg(long)]
    pub log_file: Option<PathBuf>,
}

/// The soak's pipeline: live; the endless test pattern, or (`--compute model`) a looped KITTI
/// root of enough frames for the duration; short deadlines (without `--config`) so stalls are
/// caught; never giving up on restarts. `work` holds the looped root.
fn soak_config(args: &SoakArgs, work: &Path) -> Result<PipelineConfig> {
    let model = args.compute == SoakCompute::Model;
    let origin = args
        .config
        .as_deref()
        .unwrap_or(Path::new("<soak defaults>"));
    let mut c = match &args.config {
        Some(path) => PipelineConfig::from_file(path)?,
        None => soak_defaults(model),
    };
    c.mode = Mode::Live;
    if let Some(deadline) = args.frame_deadline {
        c.flow.frame_deadline = deadline;
    }
    let default_rate = if model { 2.0 } else { 50.0 };
    c.source.rate_hz = args.rate.unwrap_or(if c.source.rate_hz > 0.0 {
        c.source.rate_hz
    } else {
        default_rate
    });
    // A soak restarts stages hundreds of times: never give up.
    c.supervisor.max_restarts = u32::MAX / 2;
    c.transport.prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("flowssc_soak{}_", std::process::id()));
    if model {
        c.compute = ComputeKind::Model;
        c.source.kind = SourceKind::Kitti;
        if let Some(data) = &args.data {
            c.source.root = data.clone();
        }
        if let Some(name) = &args.model {
            c.model.config = name.clone();
        }
        let cfg = ModelConfig::load(&c.model.config)
            .with_context(|| format!("model.config: loading `{}`", c.model.config))?;
        let weights =
            resolve_weights(&cfg, args.weights.as_deref().or(c.model.weights.as_deref()))?;
        c.model.weights = Some(weights);
        c.model.out = None;
        let frames = (args.duration.as_secs_f64() * c.source.rate_hz).ceil() as u64 + 100;
        let looped = work.join("data");
        model::loop_root(&c.source.root, &looped, frames)
            .with_context(|| format!("looping the dataset {}", c.source.root.display()))?;
        c.source.root = looped;
        c.source.frames = frames;
    } else {
        if args.data.is_some() || args.model.is_some() || args.weights.is_some() {
            bail!("--data, --model and --weights need --compute model");
        }
        if !cfg!(feature = "test-kit") {
            bail!(
                "--compute test-transform is the test suite's stand-in, in builds with the test-kit feature only (cargo build --release --features test-kit); soak the models with --compute model --data ROOT"
            );
        }
        c.compute = ComputeKind::TestTransform;
        c.source.kind = SourceKind::TestPattern;
        c.source.frames = 0;
    }
    c.validate(origin)?;
    Ok(c)
}

/// Defaults without `--config`: fast heartbeats and restarts (healthy after 1 s of ready), 1 s
/// (test transform) or 5 s (model) stage deadlines, small hops for the test transform.
fn soak_defaults(model: bool) -> PipelineConfig {
    let mut c = PipelineConfig::default();
    if !model {
        c.source.image_shape = [3, 8, 10];
        let t = &mut c.transport;
        t.image.max_len = 240;
        t.coarse.max_len = 512;
        t.latent.max_len = 96;
        t.labels.max_len = 1000;
        t.labels.buffer_size = 512;
        c.flow.checksum = true;
    }
    let deadline = Duration::from_secs(if model { 5 } else { 1 });
    for stage in [
        &mut c.stages.ingest,
        &mut c.stages.coarse,
        &mut c.stages.refine,
        &mut c.stages.decode,
    ] {
        stage.threads = 1;
        stage.deadline = deadline;
    }
    c.flow.heartbeat_interval = Duration::from_millis(100);
    c.supervisor.restart_backoff = Duration::from_millis(50);
    c.supervisor.restart_backoff_max = Duration::from_millis(500);
    // The soak's faults are independent of what a stage does (one per `--kill-every` on a
    // random stage), not a crash loop: a process ready for 1 s has proved itself, so each
    // fault's restart is a first one (no backoff) unless it hits a process younger than that.
    c.supervisor.healthy_after = Duration::from_secs(1);
    c.supervisor.ready_timeout = Duration::from_secs(30);
    c.supervisor.shutdown_grace = Duration::from_secs(5);
    c
}

/// SIGTERM, then (after `grace`) SIGKILL; true when it exited 0 within the grace period.
fn stop(child: &mut Child, grace: Duration) -> bool {
    // SAFETY: kill() takes a pid and a signal number; the pid is our own unreaped child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let give_up = Instant::now() + grace;
    while Instant::now() < give_up {
        if let Ok(Some(status)) = child.try_wait() {
            return status.success();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}

/// Runs the subcommand.
pub fn run(args: SoakArgs) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("flowssc-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = soak_config(&args, &dir)?;
    let prefix = config.transport.prefix.clone();
    let shm_before = shm_files(&prefix).len();
    let config_path = dir.join("pipeline.toml");
    std::fs::write(&config_path, config.to_toml())?;
    let log_path = args
        .log_file
        .clone()
        .unwrap_or_else(|| dir.join("supervisor.log"));

    let ports = Ports::new(&config)?;
    let (expected, muted) = match config.compute {
        ComputeKind::Model => (
            Expected::Model(Box::new(ModelChain::new(&config)?)),
            MutedStdout::new(),
        ),
        ComputeKind::TestTransform => (Expected::test_transform(&config), None),
    };
    let mut verifier = Verifier::new(expected);
    let exe = std::env::current_exe().context("cannot find the flowssc executable")?;
    let mut supervisor = Command::new(exe)
        .args(["stage", "supervisor", "--config"])
        .arg(&config_path)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log_path)?)
        .spawn()
        .context("spawning the supervisor")?;
    tracing::info!(pid = supervisor.id(), log = %log_path.display(), seed = args.seed, "soak started");

    let max_stall = 2 * Stage::ALL
        .iter()
        .map(|s| config.stages.get(*s).deadline)
        .max()
        .unwrap_or_default();
    let mut chaos = Chaos::new(args.seed, args.kill_every, max_stall);
    let start = Instant::now();
    let end = start + args.duration;
    let early_exit = {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("wait set: {e:?}"))?;
        let _labels = waitset
            .attach_notification(ports.labels_listener())
            .map_err(|e| anyhow::anyhow!("wait set: {e:?}"))?;
        let _health = waitset
            .attach_notification(ports.health_listener())
            .map_err(|e| anyhow::anyhow!("wait set: {e:?}"))?;
        loop {
            verifier.drain(&ports)?;
            chaos.step(&config.transport);
            let now = Instant::now();
            if now >= end {
                break None;
            }
            if let Some(status) = supervisor.try_wait()? {
                // A model soak's looped dataset can run out when the pipeline outpaces the rate.
                tracing::warn!(%status, "soak: the supervisor exited before the end");
                break Some(status.success());
            }
            let timeout = chaos
                .next_wake()
                .min(end - now)
                .clamp(Duration::from_millis(1), Duration::from_millis(100));
            let result = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                .map_err(|e| anyhow::anyhow!("wait set: {e:?}"))?;
            // An EINTR that is no SIGINT / SIGTERM (e.g. SIGCONT) only waits again.
            let interrupted =
                result == WaitSetRunResult::Interrupt && flowssc_wire::termination_requested();
            if result == WaitSetRunResult::TerminationRequest || interrupted {
                tracing::warn!("soak interrupted; shutting down");
                break None;
            }
        }
    };
    let ran = start.elapsed();
    chaos.resume_all();
    let grace = config.supervisor.shutdown_grace + Duration::from_secs(30);
    let clean_exit = early_exit.unwrap_or_else(|| stop(&mut supervisor, grace));
    verifier.drain(&ports)?;

    let report = build_report(&args, ran, &verifier, &chaos, shm_before, clean_exit);
    let report = SoakReport {
        restarts: report
            .restarts
            .saturating_sub(verifier.beats_from(supervisor.id())),
        standby_published: verifier.standby_published(supervisor.id()),
        ..report
    };
    cleanup_dead_nodes(ports.node());
    drop(ports);
    if let Err(e) = release_namespace(&config.transport) {
        tracing::warn!("cannot release the soak's prefix: {e}");
    }
    let report = SoakReport {
        shm_files_after: shm_files(&prefix).len(),
        ..report
    };
    drop(muted);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{report}");
    }
    if !report.passed() {
        bail!(
            "soak invariants failed (corrupted {}, shm files {} -> {}, clean exit {}); supervisor log: {}",
            report.corrupted,
            report.shm_files_before,
            report.shm_files_after,
            report.supervisor_clean_exit,
            log_path.display()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn build_report(
    args: &SoakArgs,
    ran: Duration,
    verifier: &Verifier,
    chaos: &Chaos,
    shm_before: usize,
    clean_exit: bool,
) -> SoakReport {
    let seen = &verifier.seen;
    let counters = verifier.counters();
    let frames_in = counters.frames_in;
    let dropped = counters.dropped;
    let dropped_total = verify::frame_losses(&dropped);
    let dropped_by_reason = DropReason::ALL
        .iter()
        .filter(|r| dropped[**r as usize] > 0)
        .map(|r| (r.name(), dropped[*r as usize]))
        .collect();
    let after = |last: Option<u64>| last.map_or(0, |s| s + 1);
    let decoded = after(counters.decode_last);
    let in_flight_at_stop = after(counters.ingest_last).saturating_sub(decoded);
    let seen_in = seen.sequences.range(..frames_in).count() as u64;
    let seen_decoded = seen.sequences.range(..decoded).count() as u64;
    // Recovery: from each fault to the first delivery of a frame captured after it.
    let recovery: Vec<(Fault, f64)> = chaos
        .injected
        .iter()
        .filter_map(|fault| {
            seen.deliveries
                .iter()
                .find(|(_, capture_ns)| *capture_ns > fault.at_ns)
                .map(|(at, _)| {
                    let ms = at.saturating_duration_since(fault.at).as_secs_f64() * 1e3;
                    (fault.fault, ms)
                })
        })
        .collect();
    let recovery_of = |kind: Option<Fault>| {
        let of_kind = recovery
            .iter()
            .filter(|(f, _)| kind.is_none_or(|k| *f == k));
        Percentiles::of(of_kind.map(|(_, ms)| *ms).collect())
    };
    let kill_restarts = || {
        chaos
            .injected
            .iter()
            .filter(|f| f.fault == Fault::Kill)
            .map(|f| verifier.restart_times(f.stage, f.pid as u32, f.at))
    };
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let restart_ready_ms =
        Percentiles::of(kill_restarts().filter_map(|(r, _)| r).map(ms).collect());
    let restart_output_ms =
        Percentiles::of(kill_restarts().filter_map(|(_, o)| o).map(ms).collect());
    let processes: BTreeSet<(Stage, i32)> = chaos
        .seen_pids
        .iter()
        .copied()
        .chain(verifier.processes())
        .collect();
    let kills = chaos
        .injected
        .iter()
        .filter(|f| f.fault == Fault::Kill)
        .count() as u64;
    SoakReport {
        seed: args.seed,
        duration_s: ran.as_secs_f64(),
        frames_in,
        frames_out: seen.frames_out,
        degraded: seen.degraded,
        dropped: dropped_total,
        dropped_by_reason,
        published: counters.published,
        tombstones: seen.tombstones,
        tombstones_by_reason: seen.tombstones_by_reason.clone(),
        in_flight_at_stop,
        unaccounted: frames_in as i64
            - (counters.published + dropped_total + in_flight_at_stop) as i64,
        missing_at_consumer: frames_in - seen_in,
        lost_at_consumer: decoded - seen_decoded,
        duplicates: seen.duplicates,
        corrupted: seen.corrupted,
        verified: seen.verified,
        unverified: seen.unverified,
        kills,
        stalls: chaos.injected.len() as u64 - kills,
        faults_by_stage: chaos.injected.iter().fold(Default::default(), |mut m, f| {
            *m.entry(f.stage.name()).or_default() += 1;
            m
        }),
        restarts: processes.len().saturating_sub(Stage::ALL.len()) as u64,
        recovery_ms: recovery_of(None),
        recovery_kill_ms: recovery_of(Some(Fault::Kill)),
        restart_ready_ms,
        restart_output_ms,
        recovery_stall_ms: recovery_of(Some(Fault::Stall)),
        max_output_gap_ms: longest_gap_ms(&seen.deliveries),
        standby_published: 0,
        shm_files_before: shm_before,
        shm_files_after: 0,
        supervisor_clean_exit: clean_exit,
    }
}

/// The longest time between two consecutive receptions in `deliveries` (ms; 0 for fewer than
/// two).
fn longest_gap_ms(deliveries: &[(Instant, u64)]) -> f64 {
    deliveries
        .windows(2)
        .map(|w| w[1].0.saturating_duration_since(w[0].0).as_secs_f64() * 1e3)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_gap_is_the_widest_space_between_consecutive_grids() {
        let t0 = Instant::now();
        let at = |ms: u64| (t0 + Duration::from_millis(ms), 0);
        assert_eq!(longest_gap_ms(&[]), 0.0);
        assert_eq!(longest_gap_ms(&[at(5)]), 0.0);
        let gap = longest_gap_ms(&[at(0), at(100), at(350), at(400)]);
        assert!((gap - 250.0).abs() < 1e-6, "{gap}");
    }
}
