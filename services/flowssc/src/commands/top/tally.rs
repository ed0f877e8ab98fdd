//! What `flowssc top` keeps of the heartbeats: per stage process, its counters over a sliding
//! window, and the per-stage figures drawn from them (rate, frame time and age percentiles,
//! drops by reason, DEGRADED share, CPU). Pure bookkeeping: no iceoryx2, no terminal.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use flowssc_wire::{DROP_REASONS, DropReason, Heartbeat, Stage, StageState};
use serde::Serialize;

/// The counters of one heartbeat, stamped with the monitor's (monotonic) arrival time.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at: Instant,
    frames_out: u64,
    degraded: u64,
    dropped: u64,
    cpu_us: u64,
}

impl Sample {
    fn of(beat: &Heartbeat, at: Instant) -> Self {
        Self {
            at,
            frames_out: beat.frames_out,
            degraded: beat.frames_degraded,
            dropped: beat.frames_dropped(),
            cpu_us: beat.cpu_us,
        }
    }

    /// The counters of a process before its first heartbeat.
    fn zero(at: Instant) -> Self {
        Self {
            at,
            frames_out: 0,
            degraded: 0,
            dropped: 0,
            cpu_us: 0,
        }
    }
}

/// One published frame as its heartbeat told it: arrival, time in the stage, age.
#[derive(Debug, Clone, Copy)]
struct FrameTime {
    at: Instant,
    frame_ns: u64,
    age_ns: u64,
}

/// The heartbeats of one process (one stage, or the supervisor's standby).
#[derive(Debug)]
struct Process {
    last: Heartbeat,
    last_at: Instant,
    /// Samples in the window, plus the newest one before it (the baseline).
    samples: VecDeque<Sample>,
    /// Frames published in the window.
    frames: VecDeque<FrameTime>,
}

impl Process {
    fn new(beat: Heartbeat, at: Instant, born_after_attach: bool) -> Self {
        let mut samples = VecDeque::new();
        if born_after_attach {
            // Started while watched: every counter of its first beat falls in the window.
            samples.push_back(Sample::zero(at));
        }
        samples.push_back(Sample::of(&beat, at));
        let mut p = Self {
            last: beat,
            last_at: at,
            samples,
            frames: VecDeque::new(),
        };
        if born_after_attach && beat.frames_out > 0 {
            p.record_frame(&beat, at);
        }
        p
    }

    fn record_frame(&mut self, beat: &Heartbeat, at: Instant) {
        if beat.last_frame_ns != 0 || beat.last_age_ns != 0 {
            self.frames.push_back(FrameTime {
                at,
                frame_ns: beat.last_frame_ns,
                age_ns: beat.last_age_ns,
            });
        }
    }

    /// Takes a newer heartbeat; older or repeated ones (latest-wins reordering) are ignored.
    fn update(&mut self, beat: Heartbeat, at: Instant) {
        if beat.beat <= self.last.beat {
            return;
        }
        if beat.frames_out > self.last.frames_out {
            self.record_frame(&beat, at);
        }
        self.samples.push_back(Sample::of(&beat, at));
        self.last = beat;
        self.last_at = at;
    }

    /// Forgets what lies before `start`, keeping one sample before it as the baseline.
    fn prune(&mut self, start: Instant) {
        while self.samples.len() > 1 && self.samples[1].at <= start {
            self.samples.pop_front();
        }
        while self.frames.front().is_some_and(|f| f.at < start) {
            self.frames.pop_front();
        }
    }

    /// Counters gained since the window's start: (the earliest sample's time, deltas).
    fn gained(&self) -> (Instant, Sample) {
        let first = self
            .samples
            .front()
            .copied()
            .unwrap_or(Sample::zero(self.last_at));
        let last = Sample::of(&self.last, self.last_at);
        (
            first.at,
            Sample {
                at: self.last_at,
                frames_out: last.frames_out.saturating_sub(first.frames_out),
                degraded: last.degraded.saturating_sub(first.degraded),
                dropped: last.dropped.saturating_sub(first.dropped),
                cpu_us: last.cpu_us.saturating_sub(first.cpu_us),
            },
        )
    }
}

/// Nearest-rank percentiles of one quantity over the window, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median; `None` without samples.
    pub p50: Option<f64>,
    /// 99th percentile; `None` without samples.
    pub p99: Option<f64>,
    /// Samples in the window.
    pub n: usize,
}

impl Percentiles {
    /// The percentiles of `values_ns` (reordered).
    pub fn of_ns(values_ns: &mut [u64]) -> Self {
        values_ns.sort_unstable();
        let rank = |q: f64| {
            let n = values_ns.len();
            let i = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
            values_ns[i] as f64 / 1e6
        };
        if values_ns.is_empty() {
            return Self::default();
        }
        Self {
            p50: Some(rank(0.5)),
            p99: Some(rank(0.99)),
            n: values_ns.len(),
        }
    }
}

/// One row of the monitor: a stage (all its processes seen) or the supervisor's standby.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageView {
    /// `ingest`, `coarse`, `refine`, `decode`, or `standby` (the supervisor's fallback decode).
    pub stage: String,
    /// The process of the newest heartbeat.
    pub pid: Option<u32>,
    /// Whether that process holds a live node of the pipeline.
    pub alive: bool,
    /// Its last reported state (`starting`, `ready`, `finished`, `stopping`), `none` before
    /// any heartbeat.
    pub state: String,
    /// Processes that ran the stage before the current one: the supervisor's count, or the
    /// process changes seen, whichever is more.
    pub restarts: u32,
    /// Frames published with a payload by the processes seen (since each started).
    pub frames_out: u64,
    /// Frames published per second over the window.
    pub rate_hz: f64,
    /// Time in the stage per published frame over the window.
    pub frame_ms: Percentiles,
    /// Age at this stage's output (capture to publish; at decode, end to end).
    pub age_ms: Percentiles,
    /// Frames dropped by this stage, by reason (reasons with none left out).
    pub dropped: BTreeMap<String, u64>,
    /// Frames dropped per second over the window.
    pub dropped_rate_hz: f64,
    /// Of the frames published in the window, the share flagged DEGRADED.
    pub degraded_share: f64,
    /// CPU time of the current process over the window, percent of one core.
    pub cpu_percent: f64,
    /// Peak resident set of the current process, MiB (its heartbeat).
    pub peak_rss_mib: f64,
    /// Current resident set of the current process, MiB (`/proc`, filled in by the monitor;
    /// `None` where unreadable or dead).
    pub rss_mib: Option<f64>,
    /// Milliseconds since the newest heartbeat arrived.
    pub since_beat_ms: Option<f64>,
    /// Milliseconds the current frame has been in the stage; `None` when idle.
    pub busy_ms: Option<f64>,
}

/// Every process's heartbeats as the monitor saw them.
#[derive(Debug)]
pub struct Tally {
    window: Duration,
    attached: Instant,
    /// Process ids alive when the monitor attached (their counters predate it).
    preexisting: Vec<u32>,
    /// The supervisor's pid: its heartbeats are the standby's.
    supervisor: Option<u32>,
    processes: BTreeMap<u32, Process>,
    /// Per row, the counters of processes that died and left the window.
    retired: BTreeMap<String, Retired>,
    /// Heartbeats taken.
    pub heartbeats: u64,
}

/// The last counters of processes no longer tracked.
#[derive(Debug, Default, Clone, Copy)]
struct Retired {
    processes: u32,
    frames_out: u64,
    dropped: [u64; DROP_REASONS],
}

/// The row a heartbeat belongs to.
fn row_of(beat: &Heartbeat, supervisor: Option<u32>) -> Option<String> {
    if Some(beat.pid) == supervisor {
        return Some("standby".into());
    }
    Stage::from_code(beat.stage).map(|s| s.name().to_owned())
}

const ROWS: [&str; 5] = ["ingest", "coarse", "refine", "decode", "standby"];

impl Tally {
    /// A tally over `window`, attached at `now` to a pipeline whose live processes are
    /// `preexisting`, supervised by `supervisor`.
    pub fn new(
        window: Duration,
        now: Instant,
        preexisting: Vec<u32>,
        supervisor: Option<u32>,
    ) -> Self {
        Self {
            window,
            attached: now,
            preexisting,
            supervisor,
            processes: BTreeMap::new(),
            retired: BTreeMap::new(),
            heartbeats: 0,
        }
    }

    /// A restarted supervisor's pid (its standby's heartbeats).
    pub fn set_supervisor(&mut self, pid: Option<u32>) {
        self.supervisor = pid;
    }

    /// Takes one heartbeat that arrived at `at`.
    pub fn take(&mut self, beat: Heartbeat, at: Instant) {
        self.heartbeats += 1;
        if row_of(&beat, self.supervisor).is_none() {
            return;
        }
        match self.processes.get_mut(&beat.pid) {
            Some(p) => p.update(beat, at),
            None => {
                let born = !self.preexisting.contains(&beat.pid);
                self.processes
                    .insert(beat.pid, Process::new(beat, at, born));
            }
        }
    }

    /// Drops samples older than the window and folds dead processes that left it into the
    /// retired counters; `alive(pid)` says whether a process still holds its node.
    pub fn prune(&mut self, now: Instant, alive: impl Fn(u32) -> bool) {
        let start = now.checked_sub(self.window).unwrap_or(self.attached);
        let supervisor = self.supervisor;
        let mut gone = Vec::new();
        for (pid, p) in &mut self.processes {
            p.prune(start);
            if !alive(*pid) && p.last_at < start {
                gone.push(*pid);
            }
        }
        for pid in gone {
            if let Some(p) = self.processes.remove(&pid)
                && let Some(row) = row_of(&p.last, supervisor)
            {
                let r = self.retired.entry(row).or_default();
                r.processes += 1;
                r.frames_out += p.last.frames_out;
                for (total, n) in r.dropped.iter_mut().zip(p.last.dropped) {
                    *total += n;
                }
            }
        }
    }

    /// The rows at `now`; `alive(pid)` as for [`Tally::prune`].
    pub fn rows(&self, now: Instant, alive: impl Fn(u32) -> bool) -> Vec<StageView> {
        ROWS.iter()
            .filter_map(|row| self.row(row, now, &alive))
            .collect()
    }

    /// How much of the window the monitor has watched, at `now`.
    pub fn covered(&self, now: Instant) -> Duration {
        now.saturating_duration_since(self.attached)
            .min(self.window)
    }

    fn row(&self, row: &str, now: Instant, alive: &impl Fn(u32) -> bool) -> Option<StageView> {
        let procs: Vec<&Process> = self
            .processes
            .values()
            .filter(|p| row_of(&p.last, self.supervisor).as_deref() == Some(row))
            .collect();
        let retired = self.retired.get(row).copied().unwrap_or_default();
        if procs.is_empty() && retired.processes == 0 && row == "standby" {
            return None;
        }
        let current = procs.iter().max_by_key(|p| p.last_at);
        let mut gained = Sample::zero(now);
        let mut earliest = now;
        let (mut frame_ns, mut age_ns) = (Vec::new(), Vec::new());
        let mut dropped = retired.dropped;
        let mut frames_out = retired.frames_out;
        for p in &procs {
            let (from, g) = p.gained();
            earliest = earliest.min(from);
            gained.frames_out += g.frames_out;
            gained.degraded += g.degraded;
            gained.dropped += g.dropped;
            frame_ns.extend(
                p.frames
                    .iter()
                    .filter(|f| f.frame_ns > 0)
                    .map(|f| f.frame_ns),
            );
            age_ns.extend(p.frames.iter().filter(|f| f.age_ns > 0).map(|f| f.age_ns));
            frames_out += p.last.frames_out;
            for (total, n) in dropped.iter_mut().zip(p.last.dropped) {
                *total += n;
            }
        }
        let span = now
            .saturating_duration_since(earliest)
            .min(self.window)
            .as_secs_f64();
        let per_s = |n: u64| if span > 0.0 { n as f64 / span } else { 0.0 };
        let seen = procs.len() as u32 + retired.processes;
        let (pid, state, restarts, cpu, rss, since, busy) = match current {
            Some(p) => {
                let (from, g) = p.gained();
                let cpu_span = p.last_at.saturating_duration_since(from).as_secs_f64();
                let busy = (p.last.busy_since_ns != 0).then(|| {
                    flowssc_wire::now_ns().saturating_sub(p.last.busy_since_ns) as f64 / 1e6
                });
                (
                    Some(p.last.pid),
                    StageState::from_code(p.last.state).map_or("unknown", state_name),
                    p.last.restarts.max(seen.saturating_sub(1)),
                    if cpu_span > 0.0 {
                        g.cpu_us as f64 / 1e4 / cpu_span
                    } else {
                        0.0
                    },
                    p.last.peak_rss_kib as f64 / 1024.0,
                    Some(now.saturating_duration_since(p.last_at).as_secs_f64() * 1e3),
                    busy,
                )
            }
            None => (None, "none", seen.saturating_sub(1), 0.0, 0.0, None, None),
        };
        Some(StageView {
            stage: row.to_owned(),
            pid,
            alive: pid.is_some_and(alive),
            state: state.to_owned(),
            restarts,
            frames_out,
            rate_hz: per_s(gained.frames_out),
            frame_ms: Percentiles::of_ns(&mut frame_ns),
            age_ms: Percentiles::of_ns(&mut age_ns),
            dropped: DropReason::ALL
                .iter()
                .zip(dropped)
                .filter(|(_, n)| *n > 0)
                .map(|(r, n)| (r.name().to_owned(), n))
                .collect(),
            dropped_rate_hz: per_s(gained.dropped),
            degraded_share: if gained.frames_out > 0 {
                gained.degraded as f64 / gained.frames_out as f64
            } else {
                0.0
            },
            cpu_percent: cpu,
            peak_rss_mib: rss,
            rss_mib: None,
            since_beat_ms: since,
            busy_ms: busy,
        })
    }
}

/// The lower-case name of a [`StageState`].
fn state_name(state: StageState) -> &'static str {
    match state {
        StageState::Starting => "starting",
        StageState::Ready => "ready",
        StageState::Finished => "finished",
        StageState::Stopping => "stopping",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn beat(stage: Stage, pid: u32, n: u64, out: u64) -> Heartbeat {
        Heartbeat {
            stage: stage as u32,
            pid,
            beat: n,
            frames_out: out,
            state: StageState::Ready as u32,
            ..Heartbeat::default()
        }
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    #[test]
    fn the_rate_counts_frames_over_the_window_not_since_the_process_started() {
        let t0 = Instant::now();
        let mut tally = Tally::new(Duration::from_secs(2), t0, vec![7], None);
        // A process that had published 1000 frames before the monitor attached.
        for i in 0..=40 {
            tally.take(
                beat(Stage::Coarse, 7, 100 + i, 1000 + i * 5),
                ms(t0, i * 100),
            );
        }
        let now = ms(t0, 4000);
        tally.prune(now, |_| true);
        let rows = tally.rows(now, |_| true);
        let coarse = rows.iter().find(|r| r.stage == "coarse").unwrap();
        // 5 frames per 100 ms = 50 Hz over the last 2 s (the baseline sample at 2.0 s).
        assert!((coarse.rate_hz - 50.0).abs() < 1.0, "{}", coarse.rate_hz);
        assert_eq!(coarse.frames_out, 1200);
        assert_eq!(coarse.restarts, 0);
        assert!(rows.iter().all(|r| r.stage != "standby"));
    }

    #[test]
    fn a_restarted_process_is_a_restart_and_its_frames_count_from_zero() {
        let t0 = Instant::now();
        let mut tally = Tally::new(Duration::from_secs(10), t0, vec![7], None);
        tally.take(beat(Stage::Decode, 7, 10, 500), ms(t0, 0));
        tally.take(beat(Stage::Decode, 7, 11, 510), ms(t0, 1000));
        // Killed; the supervisor's replacement (restarts = 1) publishes 20 frames.
        let mut fresh = beat(Stage::Decode, 8, 1, 20);
        fresh.restarts = 1;
        tally.take(fresh, ms(t0, 2000));
        let now = ms(t0, 2000);
        let alive = |pid: u32| pid == 8;
        let rows = tally.rows(now, alive);
        let decode = rows.iter().find(|r| r.stage == "decode").unwrap();
        assert_eq!(
            (decode.pid, decode.alive, decode.restarts),
            (Some(8), true, 1)
        );
        assert_eq!(decode.frames_out, 530);
        // 10 frames of the old process and 20 of the new one in 2 s.
        assert!((decode.rate_hz - 15.0).abs() < 0.01, "{}", decode.rate_hz);
    }

    #[test]
    fn dead_processes_leave_the_window_but_keep_their_counts() {
        let t0 = Instant::now();
        let mut tally = Tally::new(Duration::from_secs(1), t0, vec![], None);
        let mut b = beat(Stage::Ingest, 5, 1, 3);
        b.dropped[DropReason::SourceRead as usize] = 2;
        tally.take(b, ms(t0, 0));
        let now = ms(t0, 5000);
        tally.prune(now, |_| false);
        let rows = tally.rows(now, |_| false);
        let ingest = rows.iter().find(|r| r.stage == "ingest").unwrap();
        assert_eq!(ingest.pid, None);
        assert_eq!(ingest.frames_out, 3);
        assert_eq!(ingest.dropped.get("source-read"), Some(&2));
        assert_eq!(ingest.rate_hz, 0.0);
    }

    #[test]
    fn frame_times_and_degraded_share_come_from_the_frames_in_the_window() {
        let t0 = Instant::now();
        let mut tally = Tally::new(Duration::from_secs(60), t0, vec![], Some(99));
        for i in 1..=100u64 {
            let mut b = beat(Stage::Refine, 3, i, i);
            b.last_frame_ns = i * 1_000_000;
            b.last_age_ns = i * 2_000_000;
            b.frames_degraded = i / 4;
            tally.take(b, ms(t0, i * 10));
        }
        // An older beat arriving late changes nothing.
        tally.take(beat(Stage::Refine, 3, 50, 50), ms(t0, 1001));
        let mut standby = beat(Stage::Decode, 99, 1, 1);
        standby.frames_degraded = 1;
        tally.take(standby, ms(t0, 1002));
        let rows = tally.rows(ms(t0, 1002), |_| true);
        let refine = rows.iter().find(|r| r.stage == "refine").unwrap();
        assert_eq!(refine.frame_ms.n, 100);
        assert_eq!(refine.frame_ms.p50, Some(50.0));
        assert_eq!(refine.frame_ms.p99, Some(99.0));
        assert_eq!(refine.age_ms.p50, Some(100.0));
        assert!((refine.degraded_share - 0.25).abs() < 1e-9);
        let standby = rows.iter().find(|r| r.stage == "standby").unwrap();
        assert_eq!(standby.frames_out, 1);
        assert!(
            rows.iter()
                .find(|r| r.stage == "decode")
                .unwrap()
                .pid
                .is_none()
        );
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        assert_eq!(Percentiles::of_ns(&mut []), Percentiles::default());
        let p = Percentiles::of_ns(&mut [3_000_000, 1_000_000, 2_000_000]);
        assert_eq!((p.p50, p.p99, p.n), (Some(2.0), Some(3.0), 3));
    }
}
