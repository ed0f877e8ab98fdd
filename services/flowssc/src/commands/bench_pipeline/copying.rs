//! Layout "copying": the same four stage processes (same computes, same config) connected by
//! Unix domain sockets that copy every header and payload
//! (`super::socket_runtime`), to show what the zero-copy hops buy. The bench
//! spawns the stages as `flowssc bench socket-stage <stage>` children and reads the labels from
//! the last socket.

use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::socket_runtime::{
    accept, await_ready, connect, listen, read_frame, run_socket_ingest, run_socket_transform,
    signal_ready,
};
use anyhow::{Context, Result, bail};
use flowssc_coarse::ModelCoarse;
use flowssc_decode::ModelDecode;
use flowssc_refine::ModelRefine;
use flowssc_stage::{
    PipelineConfig, SUPERVISOR_PID_ENV, apply_stage_resources, exit_with_parent, supervisor_pid,
};
use flowssc_wire::{FrameHeader, Hop, LabelsHop, Stage};

use super::measurement::{FrameRecord, ProcSampler, own_cpu_seconds, reap};
use super::pipelined::PATIENCE;
use super::report::LayoutRun;
use super::setup::{BenchSetup, HOPS};

/// Arguments of the hidden `flowssc bench socket-stage` role.
#[derive(Debug, clap::Args)]
pub struct SocketStageArgs {
    /// The stage (ingest, coarse, refine, decode).
    pub stage: String,
    /// Pipeline config file.
    #[arg(long)]
    pub config: PathBuf,
    /// Folder of the hop sockets (`<hop>.sock`).
    #[arg(long)]
    pub dir: PathBuf,
}

fn socket(dir: &Path, hop: &str) -> PathBuf {
    dir.join(format!("{hop}.sock"))
}

/// Runs the copying layout.
pub fn run(setup: &BenchSetup) -> Result<LayoutRun> {
    let dir = setup.work.join("sockets");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let labels_path = socket(&dir, LabelsHop::NAME);
    let listener = listen(Stage::Decode, &labels_path)?;
    let cpu0 = own_cpu_seconds();
    let start = Instant::now();
    let sampler = ProcSampler::start(None, Duration::from_millis(50));
    let mut children = Vec::new();
    let outcome = (|| -> Result<Vec<FrameRecord>> {
        for stage in [Stage::Decode, Stage::Refine, Stage::Coarse, Stage::Ingest] {
            children.push((stage, spawn(stage, &setup.config_path, &dir)?));
        }
        let mut stream = accept_within(&listener, &labels_path, &mut children)?;
        signal_ready(Stage::Decode, &mut stream)?;
        let max_len = setup.config.transport.labels.max_len;
        let (mut header, mut labels) = (FrameHeader::default(), Vec::<u8>::new());
        let mut records = Vec::new();
        loop {
            match read_frame(&mut stream, &mut header, &mut labels, max_len)
                .context("copying layout: reading the labels socket")?
            {
                Ok(true) => records.push(FrameRecord::now(header, &labels)),
                Ok(false) => break,
                Err(found) => bail!("labels frame of {found} bytes, max-len {max_len}"),
            }
        }
        Ok(records)
    })();
    let mut failed = Vec::new();
    let mut reaped = Vec::new();
    for (stage, mut child) in children {
        if outcome.is_err() {
            let _ = child.kill();
        }
        match reap(&mut child, stage.name()) {
            Ok((status, usage)) => {
                reaped.push(usage);
                if !status.success() {
                    failed.push(format!("{stage} {status}"));
                }
            }
            Err(e) => failed.push(format!("{stage} {e}")),
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    // The kernel's final figures for every stage; the sampler for anything else it saw.
    let (sampled, _) = sampler.finish();
    let others: Vec<_> = sampled
        .into_iter()
        .filter(|s| !reaped.iter().any(|p| p.pid == s.pid))
        .collect();
    let mut processes = reaped;
    processes.extend(others);
    let records = outcome?;
    if !failed.is_empty() {
        bail!("copying layout: stages failed: {}", failed.join(", "));
    }
    Ok(LayoutRun {
        name: "copying",
        records,
        wall_s,
        bench_cpu_s: own_cpu_seconds() - cpu0,
        processes,
        shm_peak: None,
        shm_left: None,
        run_report: None,
    })
}

fn spawn(stage: Stage, config: &Path, dir: &Path) -> Result<Child> {
    let exe = std::env::current_exe().context("cannot find the flowssc executable")?;
    Command::new(&exe)
        .args(["bench", "socket-stage", stage.name(), "--config"])
        .arg(config)
        .arg("--dir")
        .arg(dir)
        .env(SUPERVISOR_PID_ENV, std::process::id().to_string())
        // The decode compute prints a line per frame; the bench prints its own report.
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("spawning socket stage {stage} ({})", exe.display()))
}

/// Accepts decode's connection, failing early when a stage exits first.
fn accept_within(
    listener: &UnixListener,
    path: &Path,
    children: &mut [(Stage, Child)],
) -> Result<std::os::unix::net::UnixStream> {
    listener.set_nonblocking(true)?;
    let start = Instant::now();
    loop {
        match listener.accept() {
            Ok((stream, _)) => {
                stream.set_nonblocking(false)?;
                return Ok(stream);
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e).with_context(|| format!("accepting on {}", path.display())),
        }
        for (stage, child) in children.iter_mut() {
            if let Some(status) = child.try_wait()? {
                bail!("socket stage {stage} exited before connecting: {status}");
            }
        }
        if start.elapsed() > PATIENCE {
            bail!(
                "no socket stage connected to {} within {PATIENCE:?}",
                path.display()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The hidden role: one stage of the copying layout. Binds its input socket, connects its
/// output, builds its compute, waits for its consumer to be ready, accepts its producer, then
/// processes frames until its input ends.
pub fn run_stage(args: SocketStageArgs) -> Result<()> {
    let config = PipelineConfig::from_file(&args.config)?;
    let Some(stage) = Stage::from_name(&args.stage) else {
        bail!(
            "unknown stage `{}`: expected ingest, coarse, refine or decode",
            args.stage
        );
    };
    if let Some(pid) = supervisor_pid() {
        exit_with_parent(pid)?;
    }
    apply_stage_resources(config.stages.get(stage))?;
    let i = stage.index();
    let input = match stage {
        Stage::Ingest => None,
        _ => {
            let path = socket(&args.dir, HOPS[i - 1].0);
            Some((listen(stage, &path)?, path))
        }
    };
    let mut output = connect(stage, &socket(&args.dir, HOPS[i].0), PATIENCE)?;
    let t = &config.transport;
    macro_rules! serve {
        ($compute:expr, $max_len:expr) => {{
            let compute = $compute;
            await_ready(stage, &mut output)?;
            let (listener, path) = input.expect("transform stages have an input");
            let mut stream = accept(stage, &listener, &path)?;
            signal_ready(stage, &mut stream)?;
            run_socket_transform(stage, compute, stream, output, $max_len)?
        }};
    }
    let frames = match stage {
        Stage::Ingest => {
            let source = crate::commands::stage::kitti_source(&config, 0)?;
            let frames = flowssc_stage::FrameSource::frame_count(&source).unwrap_or(0);
            await_ready(stage, &mut output)?;
            run_socket_ingest(source, frames, config.source.rate_hz, output)?
        }
        Stage::Coarse => serve!(ModelCoarse::new(&config)?, t.image.max_len),
        Stage::Refine => serve!(ModelRefine::new(&config)?, t.coarse.max_len),
        Stage::Decode => serve!(ModelDecode::new(&config)?, t.latent.max_len),
    };
    tracing::debug!(%stage, frames, "socket stage done");
    Ok(())
}
