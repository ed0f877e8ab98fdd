//! What a layout measures: one [`FrameRecord`] per output frame (the header's timestamps plus
//! the consumer's receive time and a payload checksum), exact percentiles, and a sampler of the
//! bench's child processes (CPU time, peak RSS) and the prefix's shared-memory files.

use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use flowssc_wire::{DropReason, FrameHeader, STAGE_COUNT, fnv1a64};
use serde::Serialize;

/// One output frame as the consumer saw it.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    /// The output header (capture and per-stage start/end times, flags).
    pub header: FrameHeader,
    /// When the consumer had the whole frame, ns since the Unix epoch.
    pub received_ns: u64,
    /// FNV-1a 64 of the output labels (0 for a tombstone).
    pub checksum: u64,
}

impl FrameRecord {
    /// A record of `header` and its `labels`, received now.
    pub fn now(header: FrameHeader, labels: &[u8]) -> Self {
        Self {
            header,
            received_ns: flowssc_wire::now_ns(),
            checksum: if header.is_dropped() {
                0
            } else {
                fnv1a64(labels)
            },
        }
    }

    /// Milliseconds from the start of ingest to the consumer.
    pub fn end_to_end_ms(&self) -> f64 {
        ms(self.header.stage_start_ns[0], self.received_ns)
    }

    /// Milliseconds stage `i` spent on the frame.
    pub fn stage_ms(&self, i: usize) -> f64 {
        ms(self.header.stage_start_ns[i], self.header.stage_end_ns[i])
    }

    /// Milliseconds from the end of stage `i` to the start of the next stage (for the last
    /// stage: to the consumer's receive).
    pub fn hop_ms(&self, i: usize) -> f64 {
        let next = if i + 1 < STAGE_COUNT {
            self.header.stage_start_ns[i + 1]
        } else {
            self.received_ns
        };
        ms(self.header.stage_end_ns[i], next)
    }
}

fn ms(from: u64, to: u64) -> f64 {
    to.saturating_sub(from) as f64 / 1e6
}

/// Exact nearest-rank percentiles of a set of milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
    /// Smallest value.
    pub min: f64,
    /// Mean.
    pub mean: f64,
}

impl Percentiles {
    /// The percentiles of `values` (all zeros when empty).
    pub fn of(mut values: Vec<f64>) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        values.sort_by(f64::total_cmp);
        let rank = |q: f64| {
            let k = (q * values.len() as f64).ceil() as usize;
            values[k.clamp(1, values.len()) - 1]
        };
        Self {
            p50: rank(0.50),
            p90: rank(0.90),
            p99: rank(0.99),
            max: values[values.len() - 1],
            min: values[0],
            mean: values.iter().sum::<f64>() / values.len() as f64,
        }
    }
}

/// The frames a layout delivered: one record per sequence number (replays removed), grids
/// and tombstones apart, and the sequence numbers that never arrived.
#[derive(Debug, Default)]
pub struct Delivery {
    /// Grids, by sequence number.
    pub grids: BTreeMap<u64, FrameRecord>,
    /// Drops by reason name: tombstones' reasons, and "missing" for sequence numbers never seen.
    pub dropped: BTreeMap<String, u64>,
}

impl Delivery {
    /// Sorts `records` of the sequence numbers in `measured` (others, e.g. warm-up frames,
    /// are left out).
    pub fn from_records(records: Vec<FrameRecord>, measured: std::ops::Range<u64>) -> Self {
        let mut seen = BTreeMap::new();
        for r in records {
            seen.entry(r.header.sequence).or_insert(r);
        }
        let mut out = Self::default();
        for seq in measured {
            match seen.remove(&seq) {
                Some(r) if r.header.is_dropped() => {
                    let reason = r.header.reason();
                    let name = if reason == DropReason::None {
                        "unknown"
                    } else {
                        reason.name()
                    };
                    *out.dropped.entry(name.to_owned()).or_default() += 1;
                }
                Some(r) => {
                    out.grids.insert(seq, r);
                }
                None => *out.dropped.entry("missing".to_owned()).or_default() += 1,
            }
        }
        out
    }
}

/// One child process of the bench over a layout's run.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessUsage {
    /// Its role (`ingest`, `coarse`, ... or the command line's first words).
    pub role: String,
    /// Process id.
    pub pid: u32,
    /// User + system CPU seconds at the last sample.
    pub cpu_s: f64,
    /// Peak resident set (VmHWM) at the last sample, MiB.
    pub peak_rss_mib: f64,
}

/// Peak of the prefix's files in /dev/shm over the run.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ShmPeak {
    /// Most files seen at once.
    pub files: usize,
    /// Most bytes seen at once (file sizes; iceoryx2 sizes its segments generously and the
    /// files are sparse, see `allocated_bytes`).
    pub bytes: u64,
    /// Most bytes of those files backed by memory at once (allocated blocks).
    pub allocated_bytes: u64,
}

/// Samples the bench's children and /dev/shm every `period` on a thread of its own.
pub struct ProcSampler {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<(BTreeMap<u32, ProcessUsage>, ShmPeak)>,
}

impl ProcSampler {
    /// Starts sampling; `prefix` selects the /dev/shm files to count (none when `None`).
    pub fn start(prefix: Option<String>, period: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let me = std::process::id();
            let (mut procs, mut shm) = (BTreeMap::new(), ShmPeak::default());
            loop {
                for usage in children(me) {
                    procs.insert(usage.pid, usage);
                }
                let now = prefix.as_deref().map(shm_files).unwrap_or_default();
                shm.files = shm.files.max(now.files);
                shm.bytes = shm.bytes.max(now.bytes);
                shm.allocated_bytes = shm.allocated_bytes.max(now.allocated_bytes);
                if flag.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep(period);
            }
            (procs, shm)
        });
        Self { stop, thread }
    }

    /// Stops sampling; returns the last sample of every child seen, and the /dev/shm peak.
    pub fn finish(self) -> (Vec<ProcessUsage>, ShmPeak) {
        self.stop.store(true, Ordering::Relaxed);
        let (procs, shm) = self.thread.join().unwrap_or_default();
        (procs.into_values().collect(), shm)
    }
}

/// The prefix's files in /dev/shm now.
pub fn shm_files(prefix: &str) -> ShmPeak {
    let mut peak = ShmPeak::default();
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for entry in dir.filter_map(Result::ok) {
            if entry.file_name().to_string_lossy().starts_with(prefix) {
                let meta = entry.metadata();
                peak.files += 1;
                peak.bytes += meta.as_ref().map_or(0, |m| m.len());
                peak.allocated_bytes += meta.map_or(0, |m| m.blocks() * 512);
            }
        }
    }
    peak
}

/// User + system CPU seconds of this process so far, from `getrusage` (microsecond
/// resolution, where `/proc/self/stat` counts 10 ms ticks).
pub fn own_cpu_seconds() -> f64 {
    // SAFETY: rusage is plain old data; zeroed is a valid value for getrusage to overwrite.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF is valid and `usage` is a live, writable rusage.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return 0.0;
    }
    timeval_s(usage.ru_utime) + timeval_s(usage.ru_stime)
}

fn timeval_s(t: libc::timeval) -> f64 {
    t.tv_sec as f64 + t.tv_usec as f64 * 1e-6
}

/// User + system CPU seconds of a process from `/proc/<pid>/stat` (`self` for this process),
/// with its parent pid.
pub fn cpu_seconds(pid: &str) -> Option<(f64, u32)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name (which may contain spaces).
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // state(3) ppid(4) ... utime(14) stime(15), counted from 1 over the whole line.
    let ppid = fields.get(1)?.parse().ok()?;
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    // SAFETY: sysconf only reads a system constant.
    let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    Some(((utime + stime) as f64 / ticks, ppid))
}

/// VmHWM (peak resident set) of a process, MiB.
pub fn peak_rss_mib(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Waits for `child` and returns its exit status with its final usage from the kernel
/// (`wait4`'s rusage): exact even for a child that lived shorter than one sampling period.
pub fn reap(
    child: &mut std::process::Child,
    role: &str,
) -> std::io::Result<(std::process::ExitStatus, ProcessUsage)> {
    use std::os::unix::process::ExitStatusExt;
    let pid = child.id();
    let mut status: libc::c_int = 0;
    // SAFETY: rusage is plain old data that wait4 fills in; zeroed is a valid value.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: `pid` is our own unreaped child (std's `Child` has not waited for it), and
        // both out-pointers point at live locals of the right types.
        let got = unsafe { libc::wait4(pid as libc::pid_t, &mut status, 0, &mut usage) };
        if got == pid as libc::pid_t {
            break;
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
    Ok((
        std::process::ExitStatus::from_raw(status),
        ProcessUsage {
            role: role.to_owned(),
            pid,
            cpu_s: timeval_s(usage.ru_utime) + timeval_s(usage.ru_stime),
            // Linux reports ru_maxrss in KiB.
            peak_rss_mib: usage.ru_maxrss as f64 / 1024.0,
        },
    ))
}

/// The living children of process `parent`.
fn children(parent: u32) -> Vec<ProcessUsage> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for entry in dir.filter_map(Result::ok) {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(pid) = name.parse::<u32>() else {
            continue;
        };
        let Some((cpu_s, ppid)) = cpu_seconds(&name) else {
            continue;
        };
        if ppid != parent {
            continue;
        }
        // A zombie (exited, not yet reaped) has no VmHWM: its last living sample stands.
        if let Some(peak_rss_mib) = peak_rss_mib(&name) {
            out.push(ProcessUsage {
                role: role_of(&name),
                pid,
                cpu_s,
                peak_rss_mib,
            });
        }
    }
    out
}

/// The stage name from a child's command line (`flowssc stage coarse ...`,
/// `flowssc bench socket-stage coarse ...`), else its first two words.
fn role_of(pid: &str) -> String {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let words: Vec<String> = cmdline
        .split(|&b| b == 0)
        .map(|w| String::from_utf8_lossy(w).into_owned())
        .collect();
    match words
        .iter()
        .position(|w| w == "stage" || w == "socket-stage")
    {
        Some(i) if i + 1 < words.len() => words[i + 1].clone(),
        _ => words.iter().take(2).cloned().collect::<Vec<_>>().join(" "),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let p = Percentiles::of((1..=100).map(f64::from).collect());
        assert_eq!(
            (p.p50, p.p90, p.p99, p.max, p.min),
            (50.0, 90.0, 99.0, 100.0, 1.0)
        );
        let p = Percentiles::of(vec![3.0]);
        assert_eq!((p.p50, p.p99, p.max), (3.0, 3.0, 3.0));
        assert_eq!(Percentiles::of(Vec::new()).max, 0.0);
    }

    #[test]
    fn delivery_dedupes_replays_and_counts_gaps_and_tombstones() {
        let rec = |seq, dropped: bool| {
            let mut header = FrameHeader {
                sequence: seq,
                ..FrameHeader::default()
            };
            if dropped {
                header.mark_dropped(DropReason::SourceRead);
            }
            FrameRecord::now(header, &[1, 2, 3])
        };
        let d = Delivery::from_records(vec![rec(0, false), rec(0, false), rec(2, true)], 0..4);
        assert_eq!(d.grids.keys().copied().collect::<Vec<_>>(), [0]);
        assert_eq!(d.dropped.get("missing"), Some(&2));
        assert_eq!(d.dropped.get(DropReason::SourceRead.name()), Some(&1));
        // Warm-up frames (here sequences 0 and 1) are left out entirely.
        let d = Delivery::from_records(vec![rec(0, false), rec(2, true), rec(3, false)], 2..5);
        assert_eq!(d.grids.keys().copied().collect::<Vec<_>>(), [3]);
        assert_eq!(d.dropped.get(DropReason::SourceRead.name()), Some(&1));
        assert_eq!(d.dropped.get("missing"), Some(&1));
    }

    #[test]
    fn this_process_has_cpu_time_and_a_peak_rss() {
        assert!(cpu_seconds("self").is_some());
        assert!(peak_rss_mib("self").unwrap() > 0.0);
    }
}
