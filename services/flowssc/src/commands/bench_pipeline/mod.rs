//! `flowssc bench pipeline`: one invocation runs the same frames and weights through three
//! layouts and reports latency, throughput, transport overhead, CPU, memory and drops:
//!
//! * `pipelined`: the real multi-process pipeline over iceoryx2 shared memory
//!   ([`pipelined`]), the bench reading the `labels` output service;
//! * `copying`: the same stage processes over copying Unix domain sockets ([`copying`]);
//! * `sequential`: the same computes one after another in this process ([`sequential`]).
//!
//! Timestamps come from the output headers (ingest start, per-stage start/end) and the bench's
//! receive time, all on the same clock ([`flowssc_wire::now_ns`]). A layout that dropped
//! frames still gets its figures printed, and the command then exits 3 (finished with dropped
//! frames), as `infer` and `run` do.

mod copying;
mod measurement;
mod pipelined;
mod report;
mod sequential;
mod setup;
pub mod socket_runtime;
mod table;

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};

pub use copying::{SocketStageArgs, run_stage as run_socket_stage};
pub use report::BenchReport;

/// Arguments of `flowssc bench pipeline`.
#[derive(Debug, clap::Args)]
pub struct PipelineArgs {
    /// Pipeline config file (transport QoS, stage threads and cores); without one (and no
    /// `config/pipeline.toml`), the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// KITTI-layout root whose frames are looped to `--frames` (default: the config's
    /// `source.root`, normally data/demo).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Model config: a preset (tiny, edge, paper) or a TOML file.
    #[arg(long, default_value = "tiny")]
    pub model: String,
    /// Weights (safetensors); default: deterministic random weights (seed 0).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Sampler steps; default: the config's `model.steps`.
    #[arg(long)]
    pub steps: Option<u32>,
    /// Frames per layout that are measured.
    #[arg(long, default_value_t = 30)]
    pub frames: u64,
    /// Frames run through each layout before the measured ones and left out of every
    /// statistic (first-frame page faults, lazy connections, cold caches); the first one's
    /// end-to-end latency is reported as `first_frame_e2e_ms`.
    #[arg(long, default_value_t = 2)]
    pub warmup: u64,
    /// Paced input: frames per second offered to each layout (steady input, for latency);
    /// default: as fast as each layout accepts (for throughput).
    #[arg(long)]
    pub rate: Option<f64>,
    /// iceoryx2 prefix of the pipelined layout (default: `flowssc_bench<pid>_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs the benchmark.
pub fn run(args: PipelineArgs) -> Result<()> {
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    let setup = setup::BenchSetup::new(&args)?;
    let report = {
        // The decode computes print a line per frame to stdout; keep stdout for the report.
        let _quiet = StdoutToStderr::new()?;
        let mut layouts = Vec::new();
        for layout in [pipelined::run, copying::run, sequential::run] {
            let run = layout(&setup)?;
            tracing::info!(
                layout = run.name,
                frames = run.records.len(),
                wall_s = run.wall_s,
                "layout done"
            );
            layouts.push(report::LayoutReport::new(run, &setup));
        }
        BenchReport::new(&setup, layouts)
    };
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &report).context("writing the JSON report")?;
        writeln!(out)?;
    } else {
        write!(out, "{}", report.table())?;
    }
    out.flush()?;
    // Figures over fewer frames than asked for are still printed, but the status says so.
    let dropped: u64 = report.layouts.iter().map(|l| l.dropped.total).sum();
    if dropped > 0 {
        return Err(crate::exit::DroppedFrames {
            dropped,
            frames: report.frames_requested * report.layouts.len() as u64,
        }
        .into());
    }
    Ok(())
}

/// Points file descriptor 1 at stderr (for this process and the children it spawns) until
/// dropped.
struct StdoutToStderr {
    saved: libc::c_int,
}

impl StdoutToStderr {
    fn new() -> Result<Self> {
        std::io::stdout().flush()?;
        // SAFETY: dup/dup2 only take descriptor numbers; 1 and 2 are open in every process
        // started normally, and `saved` is a fresh descriptor this guard owns.
        let saved = unsafe { libc::dup(1) };
        // SAFETY: as above.
        if saved < 0 || unsafe { libc::dup2(2, 1) } < 0 {
            return Err(std::io::Error::last_os_error()).context("redirecting stdout");
        }
        Ok(Self { saved })
    }
}

impl Drop for StdoutToStderr {
    fn drop(&mut self) {
        let _ = std::io::stdout().flush();
        // SAFETY: `saved` is the descriptor dup'ed in `new`, owned by this guard and closed once.
        unsafe {
            libc::dup2(self.saved, 1);
            libc::close(self.saved);
        }
    }
}
