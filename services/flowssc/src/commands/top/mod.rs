//! `flowssc top`: a live monitor of a running pipeline, attached by its iceoryx2 prefix.
//!
//! It reads what the stages already publish, the heartbeats on the health service, through a
//! subscriber without a wake-up listener (so no stage wakes anyone more on its account, and a
//! slow monitor only loses old heartbeats: the counters they carry are cumulative), plus the
//! node list and /dev/shm. Nothing in the pipeline changes or restarts; many monitors may
//! attach (the health service takes up to four readers, the supervisor one of them).

mod probe;
mod tally;
mod view;

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use flowssc_stage::PipelineConfig;
use flowssc_wire::{TransportConfig, attach_health, create_node, termination_requested};
use serde::Serialize;

pub use probe::ShmUse;
pub use tally::{Percentiles, StageView, Tally};

/// How often heartbeats are read between two refreshes.
const POLL: Duration = Duration::from_millis(50);

/// Arguments of `flowssc top`.
#[derive(clap::Args)]
pub struct TopArgs {
    /// Pipeline config whose `[transport]` the pipeline runs with (its prefix and limits);
    /// without it, the defaults (`flowssc gen-config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The pipeline's iceoryx2 prefix (`transport.prefix`), instead of the config's.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Time between two refreshes.
    #[arg(long, default_value = "1s", value_parser = humantime::parse_duration)]
    pub interval: Duration,
    /// Span of the rates and percentiles.
    #[arg(long, default_value = "10s", value_parser = humantime::parse_duration)]
    pub window: Duration,
    /// One JSON object per refresh on stdout (JSON lines) instead of the terminal view.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many refreshes (0: until `q`, Ctrl-C or SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
}

/// One refresh: the pipeline as the monitor sees it (the `--json` line).
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// The pipeline's iceoryx2 prefix.
    pub prefix: String,
    /// Seconds since the monitor attached.
    pub attached_s: f64,
    /// Seconds of the window the rates and percentiles cover so far.
    pub window_s: f64,
    /// Live nodes of the pipeline (the monitor's own not counted).
    pub nodes_alive: usize,
    /// Dead nodes not yet cleaned up (a crashed process's leftovers).
    pub nodes_dead: usize,
    /// The supervisor's pid, when one is alive.
    pub supervisor_pid: Option<u32>,
    /// The supervisor's current resident set, MiB (`/proc`; `None` where unreadable).
    pub supervisor_rss_mib: Option<f64>,
    /// The pipeline's shared-memory files.
    pub shm: ShmUse,
    /// Heartbeats read since attaching.
    pub heartbeats: u64,
    /// One row per stage, in data-flow order, then the standby if it ever published.
    pub stages: Vec<StageView>,
}

/// The transport of the pipeline to watch.
fn transport(args: &TopArgs) -> anyhow::Result<TransportConfig> {
    let mut transport = match &args.config {
        Some(path) => PipelineConfig::from_file(path)?.transport,
        None => PipelineConfig::default().transport,
    };
    if let Some(prefix) = &args.prefix {
        transport.prefix = prefix.clone();
    }
    if args.interval.is_zero() || args.window.is_zero() {
        bail!("--interval and --window: expected more than 0s");
    }
    Ok(transport)
}

/// Where the snapshots go.
enum Output {
    Json(std::io::Stdout),
    Screen(view::Screen),
}

impl Output {
    fn show(&mut self, snapshot: &Snapshot, args: &TopArgs) -> anyhow::Result<()> {
        match self {
            Output::Json(out) => {
                let mut out = out.lock();
                serde_json::to_writer(&mut out, snapshot)?;
                writeln!(out)?;
                out.flush()?;
                Ok(())
            }
            Output::Screen(screen) => screen.draw(snapshot, args.interval, args.window),
        }
    }

    /// Waits up to `timeout`; `true` when the user asked to quit.
    fn wait(&mut self, timeout: Duration) -> anyhow::Result<bool> {
        match self {
            Output::Json(_) => {
                std::thread::sleep(timeout);
                Ok(false)
            }
            Output::Screen(_) => view::quit_requested(timeout),
        }
    }
}

/// Runs the subcommand.
pub fn run(args: TopArgs) -> anyhow::Result<()> {
    let transport = transport(&args)?;
    let me = std::process::id();
    let nodes = probe::nodes(&transport)?;
    let live: Vec<u32> = nodes
        .iter()
        .filter(|n| n.alive && n.pid as u32 != me)
        .map(|n| n.pid as u32)
        .collect();
    if live.is_empty() {
        bail!(
            "transport.prefix `{}`: no running pipeline (no live node in its iceoryx2 namespace); give the prefix of a running one (--prefix, or --config with its pipeline TOML)",
            transport.prefix
        );
    }
    let node = create_node(&transport, "flowssc-top")?;
    let health = attach_health(&node, &transport)
        .and_then(|service| service.poller())
        .with_context(|| {
            format!(
                "transport.prefix `{}`: cannot read the pipeline's heartbeats",
                transport.prefix
            )
        })?;
    let attached = Instant::now();
    let mut tally = Tally::new(args.window, attached, live, probe::supervisor_pid(&nodes));
    let mut output = if args.json {
        Output::Json(std::io::stdout())
    } else {
        Output::Screen(view::Screen::open()?)
    };
    let mut shown = 0;
    let mut next = attached + args.interval;
    loop {
        if termination_requested() {
            break;
        }
        health.drain(|beat| tally.take(beat, Instant::now()))?;
        let now = Instant::now();
        if now >= next {
            let snapshot = snapshot(&transport, &mut tally, attached, now, me)?;
            output.show(&snapshot, &args)?;
            shown += 1;
            if args.count > 0 && shown >= args.count {
                break;
            }
            next = (next + args.interval).max(now);
        }
        if output.wait(POLL.min(next.saturating_duration_since(Instant::now())))? {
            break;
        }
    }
    Ok(())
}

/// The pipeline now: the tally's rows plus the node list, current RSS and shared memory.
fn snapshot(
    transport: &TransportConfig,
    tally: &mut Tally,
    attached: Instant,
    now: Instant,
    me: u32,
) -> anyhow::Result<Snapshot> {
    let nodes = probe::nodes(transport)?;
    let supervisor = probe::supervisor_pid(&nodes);
    tally.set_supervisor(supervisor);
    let alive = |pid: u32| probe::is_alive(&nodes, pid);
    tally.prune(now, alive);
    let mut stages = tally.rows(now, alive);
    for row in &mut stages {
        row.rss_mib = row.pid.filter(|_| row.alive).and_then(probe::rss_mib);
    }
    let others = || nodes.iter().filter(|n| n.pid as u32 != me);
    Ok(Snapshot {
        prefix: transport.prefix.clone(),
        attached_s: now.saturating_duration_since(attached).as_secs_f64(),
        window_s: tally.covered(now).as_secs_f64(),
        nodes_alive: others().filter(|n| n.alive).count(),
        nodes_dead: others().filter(|n| !n.alive).count(),
        supervisor_pid: supervisor,
        supervisor_rss_mib: supervisor.and_then(probe::rss_mib),
        shm: probe::shm_use(&transport.prefix),
        heartbeats: tally.heartbeats,
        stages,
    })
}
