//! Layout "pipelined": the real multi-process pipeline over iceoryx2 shared memory. The
//! supervisor runs in a thread of this process and spawns the four `flowssc stage` processes;
//! the bench subscribes to the `labels` output service like any external consumer and keeps
//! each output header (capture and per-stage timestamps).

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use flowssc_supervisor::{Launcher, RunReport, Supervisor};
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    LabelsHop, TensorSubscriber, create_node, open_tensor_service, release_namespace,
};

use super::measurement::{FrameRecord, ProcSampler, ProcessUsage, own_cpu_seconds, shm_files};
use super::report::LayoutRun;
use super::setup::BenchSetup;

/// Longest a layout may run before the bench gives up.
pub const PATIENCE: Duration = Duration::from_secs(600);

/// Runs the pipelined layout.
pub fn run(setup: &BenchSetup) -> Result<LayoutRun> {
    let transport = setup.config.transport.clone();
    let before = shm_files(&transport.prefix);
    if before.files > 0 {
        bail!(
            "/dev/shm already holds {} files of prefix {}; pick another --prefix",
            before.files,
            transport.prefix
        );
    }
    let cpu0 = own_cpu_seconds();
    let start = Instant::now();
    let sampler = ProcSampler::start(Some(transport.prefix.clone()), Duration::from_millis(50));
    let outcome = (|| -> Result<_> {
        let node = create_node(&transport, "flowssc-bench")?;
        let labels = open_tensor_service::<LabelsHop>(&node, &transport)?;
        let subscriber = labels.subscriber()?;
        let launcher = Launcher {
            exe: std::env::current_exe().context("cannot find the flowssc executable")?,
            args: vec!["stage".into()],
            config_path: setup.config_path.clone(),
        };
        let supervisor = Supervisor::new(setup.config.clone(), launcher);
        let thread = std::thread::spawn(move || supervisor.run_reporting());
        let mut records = Vec::new();
        let waited = consume(&subscriber, &mut records, || thread.is_finished());
        let report = thread
            .join()
            .map_err(|_| anyhow::anyhow!("the supervisor thread panicked"))?
            .context("pipelined layout: the supervisor failed")?;
        waited?;
        drain(&subscriber, &mut records)?;
        Ok((records, report))
    })();
    let wall_s = start.elapsed().as_secs_f64();
    let (sampled, shm_peak) = sampler.finish();
    // The bench's own node kept the prefix in use when the supervisor tried to release it.
    let released = release_namespace(&transport);
    let (records, report) = outcome?;
    let processes = with_heartbeat_figures(sampled, &report);
    released?;
    let left = shm_files(&transport.prefix);
    Ok(LayoutRun {
        name: "pipelined",
        records,
        wall_s,
        bench_cpu_s: own_cpu_seconds() - cpu0,
        processes,
        shm_peak: Some(shm_peak),
        shm_left: Some(left),
        run_report: Some(report),
    })
}

/// Blocks on the output service's wake-ups and a short interval, recording every frame, until
/// `done()` or [`PATIENCE`].
fn consume(
    subscriber: &TensorSubscriber<LabelsHop>,
    records: &mut Vec<FrameRecord>,
    done: impl Fn() -> bool,
) -> Result<()> {
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("bench wait set: {e:?}"))?;
    let _frames = waitset
        .attach_notification(subscriber.listener())
        .map_err(|e| anyhow::anyhow!("bench wait set: {e:?}"))?;
    let _tick = waitset
        .attach_interval(Duration::from_millis(20))
        .map_err(|e| anyhow::anyhow!("bench wait set: {e:?}"))?;
    let start = Instant::now();
    let mut failure = None;
    flowssc_wire::run_event_loop(&waitset, |_| {
        // Drain on every tick too: iceoryx2 0.10 connects this subscriber to decode's new
        // publisher only in `receive()`, and decode's backpressure only holds for a connected
        // subscriber (to an unconnected one, samples past its buffer are discarded). Receiving
        // while the stages start connects it long before the first frame.
        if let Err(e) = drain(subscriber, records) {
            failure = Some(e);
            return CallbackProgression::Stop;
        }
        if done() || start.elapsed() > PATIENCE {
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("bench wait set: {e:?}"))?;
    match failure {
        Some(e) => Err(e),
        None if !done() => bail!(
            "pipelined layout stopped before the pipeline finished (SIGINT/SIGTERM, or more than {PATIENCE:?})"
        ),
        None => Ok(()),
    }
}

/// Records every queued output frame.
fn drain(subscriber: &TensorSubscriber<LabelsHop>, records: &mut Vec<FrameRecord>) -> Result<()> {
    subscriber.clear_events()?;
    while let Some(sample) = subscriber.receive()? {
        records.push(FrameRecord::now(*sample.user_header(), sample.payload()));
    }
    Ok(())
}

/// The sampled stage processes, completed from the stages' own last heartbeats: a process the
/// 50 ms sampler never saw alive (a short run on a loaded machine) is added with its role, and
/// each figure is the larger of the two (the sampler's last look may predate the heartbeat's, or
/// follow it).
fn with_heartbeat_figures(mut sampled: Vec<ProcessUsage>, report: &RunReport) -> Vec<ProcessUsage> {
    for stage in &report.stages {
        for figures in &stage.processes {
            let cpu_s = figures.cpu_us as f64 * 1e-6;
            let peak_rss_mib = figures.peak_rss_kib as f64 / 1024.0;
            match sampled.iter_mut().find(|p| p.pid == figures.pid) {
                Some(p) => {
                    p.cpu_s = p.cpu_s.max(cpu_s);
                    p.peak_rss_mib = p.peak_rss_mib.max(peak_rss_mib);
                    p.role = stage.stage.name().to_owned();
                }
                None => sampled.push(ProcessUsage {
                    role: stage.stage.name().to_owned(),
                    pid: figures.pid,
                    cpu_s,
                    peak_rss_mib,
                }),
            }
        }
    }
    sampled
}
