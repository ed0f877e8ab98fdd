//! What `flowssc bench pipeline` reports: one [`LayoutReport`] per layout, the targets
//! next to the measurement, as JSON (`--json`) or a human table.

use std::collections::BTreeMap;

use flowssc_supervisor::RunReport;
use flowssc_wire::{STAGE_COUNT, Stage, footprints};
use serde::Serialize;

use super::measurement::{Delivery, FrameRecord, Percentiles, ProcessUsage, ShmPeak, peak_rss_mib};
use super::setup::{BenchSetup, HOPS};

/// The raw outcome of one layout.
pub struct LayoutRun {
    /// "pipelined", "sequential" or "copying".
    pub name: &'static str,
    /// Every output frame the consumer got (replays included).
    pub records: Vec<FrameRecord>,
    /// Wall seconds of the whole layout (process start-up included).
    pub wall_s: f64,
    /// CPU seconds of the bench process itself over the layout.
    pub bench_cpu_s: f64,
    /// The child processes (stages), last sample each.
    pub processes: Vec<ProcessUsage>,
    /// Peak of the prefix's /dev/shm files (shared-memory layouts).
    pub shm_peak: Option<ShmPeak>,
    /// The prefix's /dev/shm files after shutdown (shared-memory layouts).
    pub shm_left: Option<ShmPeak>,
    /// The supervisor's report (pipelined).
    pub run_report: Option<RunReport>,
}

/// Dropped frames of a layout.
#[derive(Debug, Serialize)]
pub struct Dropped {
    /// All of them.
    pub total: u64,
    /// By reason name (tombstones' reasons; "missing" = a sequence number that never arrived).
    pub reasons: BTreeMap<String, u64>,
}

/// One hop's transport overhead: end of the producing stage to start of the consumer's.
#[derive(Debug, Serialize)]
pub struct HopReport {
    /// Service (`image`, `coarse`, `latent`, `labels`).
    pub service: &'static str,
    /// Producing stage.
    pub from: &'static str,
    /// Consuming stage (`consumer` = the bench reading the output).
    pub to: &'static str,
    /// Payload bytes per frame.
    pub payload_bytes: u64,
    /// Overhead percentiles, ms (queueing behind the consumer's previous frame included).
    pub overhead_ms: Percentiles,
}

/// One process of a layout.
#[derive(Debug, Serialize)]
pub struct ProcessReport {
    /// Role (stage name, or `bench`).
    pub role: String,
    /// Process id.
    pub pid: u32,
    /// User + system CPU seconds over its life.
    pub cpu_s: f64,
    /// `cpu_s` over the layout's wall time (1.0 = one core busy).
    pub cpu_utilisation: f64,
    /// Peak resident set (VmHWM), MiB; for the bench, its peak so far.
    pub peak_rss_mib: f64,
}

/// Shared memory of a shared-memory layout.
#[derive(Debug, Serialize)]
pub struct SharedMemory {
    /// Computed footprint of one publisher per hop, bytes (`flowssc_wire::footprints`).
    pub footprint_bytes: u64,
    /// The same per service.
    pub per_service: BTreeMap<String, u64>,
    /// Most files of the prefix seen in /dev/shm at once.
    pub files_peak: usize,
    /// Most bytes of those files at once (their sizes; the files are sparse).
    pub file_bytes_peak: u64,
    /// Most bytes of those files backed by memory at once (allocated blocks).
    pub file_allocated_bytes_peak: u64,
    /// Files of the prefix left after shutdown (0 expected).
    pub files_left: usize,
}

/// The output checksum of one frame.
#[derive(Debug, Serialize)]
pub struct FrameChecksum {
    /// Sequence number.
    pub sequence: u64,
    /// Frame id.
    pub frame_id: u64,
    /// FNV-1a 64 of the output labels, hex.
    pub fnv1a64: String,
}

/// Everything measured for one layout.
#[derive(Debug, Serialize)]
pub struct LayoutReport {
    /// "pipelined", "sequential" or "copying".
    pub name: &'static str,
    /// Output grids delivered among the measured frames (= frames requested - dropped.total).
    pub frames: u64,
    /// End-to-end latency of the very first (warm-up) frame, ms: the cold start a freshly
    /// started pipeline pays once (absent when there was no warm-up or it was dropped).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_frame_e2e_ms: Option<f64>,
    /// Dropped frames.
    pub dropped: Dropped,
    /// `frames` over `measured_s`.
    pub throughput_fps: f64,
    /// Outputs per second between the first and the last output (`frames - 1` intervals): the
    /// rate once the pipeline is full.
    pub steady_fps: f64,
    /// First ingest start to last output received, seconds.
    pub measured_s: f64,
    /// Whole layout including process start-up, seconds.
    pub wall_s: f64,
    /// Ingest start to the consumer's receive, ms.
    pub e2e_ms: Percentiles,
    /// Time inside each stage, ms, keyed by stage name.
    pub stages: BTreeMap<&'static str, Percentiles>,
    /// Transport overhead per hop (empty for the sequential layout).
    pub hops: Vec<HopReport>,
    /// CPU and memory per process.
    pub processes: Vec<ProcessReport>,
    /// CPU seconds of every process of the layout per delivered frame.
    pub cpu_s_per_frame: f64,
    /// Shared memory (pipelined only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shared_memory: Option<SharedMemory>,
    /// The supervisor's per-stage counters (pipelined only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub run_report: Option<RunReport>,
    /// Output checksum per delivered frame, by sequence number.
    pub checksums: Vec<FrameChecksum>,
}

/// The targets next to what was measured (reported, never asserted).
#[derive(Debug, Serialize)]
pub struct Targets {
    /// Input rate, frames/s (0 = as fast as accepted; the p99/p50 target assumes steady input).
    pub rate_hz: f64,
    /// Largest pipelined hop overhead p50 over the pipelined frame period (target <= 0.01); the
    /// p50 includes waiting behind the consumer's previous frame.
    pub transport_overhead_over_frame_time: f64,
    /// The same with each hop's smallest overhead (the transport alone, no queueing).
    pub transport_overhead_min_over_frame_time: f64,
    /// Cores used for the ideal throughput.
    pub cores: usize,
    /// Sum of stage CPU seconds per frame (sequential layout, this process's CPU time).
    pub stage_cpu_s_per_frame: f64,
    /// `cores / stage_cpu_s_per_frame`, frames/s.
    pub ideal_fps: f64,
    /// Pipelined steady rate (`steady_fps`: first to last output, the pipeline full) over
    /// `ideal_fps` (target >= 0.9).
    pub pipelined_over_ideal: f64,
    /// Pipelined `throughput_fps` (first ingest start to last output, the pipeline's fill
    /// included: short runs read low) over `ideal_fps`.
    pub pipelined_throughput_over_ideal: f64,
    /// Pipelined end-to-end p99 over p50 (target <= 1.2).
    pub e2e_p99_over_p50: f64,
}

/// The whole report (`--json` prints it as one document).
#[derive(Debug, Serialize)]
pub struct BenchReport {
    /// The CPU's model name (`/proc/cpuinfo`).
    pub cpu: String,
    /// The kernel path the stages ran (`FLOWSSC_ISA` or the best this CPU has).
    pub isa: &'static str,
    /// Model config name.
    pub model: String,
    /// Measured frames each layout ran (after the warm-up).
    pub frames_requested: u64,
    /// Warm-up frames each layout ran first, left out of the statistics.
    pub warmup: u64,
    /// The layouts, in the order they ran.
    pub layouts: Vec<LayoutReport>,
    /// The targets.
    pub targets: Targets,
}

impl LayoutReport {
    /// Summarises one layout's run.
    pub fn new(run: LayoutRun, setup: &BenchSetup) -> Self {
        let first_frame_e2e_ms = run
            .records
            .iter()
            .find(|r| r.header.sequence == 0 && !r.header.is_dropped())
            .map(FrameRecord::end_to_end_ms);
        let delivery = Delivery::from_records(run.records, setup.warmup..setup.frames);
        let grids: Vec<&FrameRecord> = delivery.grids.values().collect();
        let col =
            |f: &dyn Fn(&FrameRecord) -> f64| Percentiles::of(grids.iter().map(|r| f(r)).collect());
        let first = grids
            .iter()
            .map(|r| r.header.stage_start_ns[0])
            .min()
            .unwrap_or(0);
        let last = grids.iter().map(|r| r.received_ns).max().unwrap_or(0);
        let first_out = grids.iter().map(|r| r.received_ns).min().unwrap_or(0);
        let span_s = last.saturating_sub(first_out) as f64 / 1e9;
        let measured_s = last.saturating_sub(first) as f64 / 1e9;
        let frames = grids.len() as u64;
        let stages = Stage::ALL
            .iter()
            .map(|s| (s.name(), col(&|r| r.stage_ms(s.index()))))
            .collect();
        let hops = if run.name == "sequential" {
            Vec::new()
        } else {
            (0..STAGE_COUNT)
                .map(|i| HopReport {
                    service: HOPS[i].0,
                    from: HOPS[i].1,
                    to: HOPS[i].2,
                    payload_bytes: setup.hop_bytes[i],
                    overhead_ms: col(&|r| r.hop_ms(i)),
                })
                .collect()
        };
        let util = |cpu_s: f64| {
            if run.wall_s > 0.0 {
                cpu_s / run.wall_s
            } else {
                0.0
            }
        };
        let mut processes: Vec<ProcessReport> = run
            .processes
            .iter()
            .map(|p| ProcessReport {
                role: p.role.clone(),
                pid: p.pid,
                cpu_s: p.cpu_s,
                cpu_utilisation: util(p.cpu_s),
                peak_rss_mib: p.peak_rss_mib,
            })
            .collect();
        processes.push(ProcessReport {
            role: "bench".into(),
            pid: std::process::id(),
            cpu_s: run.bench_cpu_s,
            cpu_utilisation: util(run.bench_cpu_s),
            peak_rss_mib: peak_rss_mib("self").unwrap_or(0.0),
        });
        let cpu_total: f64 = processes.iter().map(|p| p.cpu_s).sum();
        let shared_memory = run.shm_peak.map(|peak| {
            let per_service: BTreeMap<String, u64> = footprints(&setup.config.transport)
                .into_iter()
                .map(|(s, b)| (s, b as u64))
                .collect();
            SharedMemory {
                footprint_bytes: per_service.values().sum(),
                per_service,
                files_peak: peak.files,
                file_bytes_peak: peak.bytes,
                file_allocated_bytes_peak: peak.allocated_bytes,
                files_left: run.shm_left.map_or(0, |l| l.files),
            }
        });
        let checksums = grids
            .iter()
            .map(|r| FrameChecksum {
                sequence: r.header.sequence,
                frame_id: r.header.frame_id,
                fnv1a64: format!("{:016x}", r.checksum),
            })
            .collect();
        Self {
            name: run.name,
            frames,
            first_frame_e2e_ms: first_frame_e2e_ms.filter(|_| setup.warmup > 0),
            dropped: Dropped {
                total: delivery.dropped.values().sum(),
                reasons: delivery.dropped,
            },
            throughput_fps: if measured_s > 0.0 {
                frames as f64 / measured_s
            } else {
                0.0
            },
            steady_fps: if span_s > 0.0 {
                (frames - 1) as f64 / span_s
            } else {
                0.0
            },
            measured_s,
            wall_s: run.wall_s,
            e2e_ms: col(&|r| r.end_to_end_ms()),
            stages,
            hops,
            processes,
            cpu_s_per_frame: if frames > 0 {
                cpu_total / frames as f64
            } else {
                0.0
            },
            shared_memory,
            run_report: run.run_report,
            checksums,
        }
    }
}

impl BenchReport {
    /// The report of `layouts`, with the targets computed from the pipelined and sequential ones.
    pub fn new(setup: &BenchSetup, layouts: Vec<LayoutReport>) -> Self {
        let find = |name| layouts.iter().find(|l| l.name == name);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        let (mut overhead, mut overhead_min, mut fps, mut steady, mut p99_p50) =
            (0.0, 0.0, 0.0, 0.0, 0.0);
        if let Some(p) = find("pipelined") {
            let period_ms = ratio(1e3, p.throughput_fps);
            let worst = |f: fn(&Percentiles) -> f64| {
                p.hops.iter().map(|h| f(&h.overhead_ms)).fold(0.0, f64::max)
            };
            overhead = ratio(worst(|o| o.p50), period_ms);
            overhead_min = ratio(worst(|o| o.min), period_ms);
            fps = p.throughput_fps;
            steady = p.steady_fps;
            p99_p50 = ratio(p.e2e_ms.p99, p.e2e_ms.p50);
        }
        let cpu = find("sequential").map_or(0.0, |s| s.cpu_s_per_frame);
        let ideal = ratio(cores as f64, cpu);
        let targets = Targets {
            rate_hz: setup.rate_hz,
            transport_overhead_over_frame_time: overhead,
            transport_overhead_min_over_frame_time: overhead_min,
            cores,
            stage_cpu_s_per_frame: cpu,
            ideal_fps: ideal,
            pipelined_over_ideal: ratio(steady, ideal),
            pipelined_throughput_over_ideal: ratio(fps, ideal),
            e2e_p99_over_p50: p99_p50,
        };
        Self {
            cpu: flowssc_kernels::cpu_model(),
            isa: flowssc_kernels::Isa::active().name(),
            model: setup.model.clone(),
            frames_requested: setup.frames - setup.warmup,
            warmup: setup.warmup,
            layouts,
            targets,
        }
    }
}
