//! What a supervised run did: the frames' totals, each sequence number counted once, and
//! per-stage counters summed over every process that ran the stage (restarted ones included),
//! from the heartbeats the supervisor received.

use std::collections::{BTreeMap, BTreeSet};

use flowssc_wire::{
    DROP_REASONS, DropReason, FrameDone, Heartbeat, Stage, flags, reason_counts_text,
};
use serde::{Serialize, Serializer};

use flowssc_stage::Mode;

use crate::supervise::RunOutcome;

/// Counters of one stage over the whole run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct StageReport {
    /// The stage.
    #[serde(serialize_with = "stage_name")]
    pub stage: Stage,
    /// Frames published with a payload (DEGRADED ones included; forwarded tombstones not).
    pub frames_out: u64,
    /// Of `frames_out`, those flagged DEGRADED.
    pub frames_degraded: u64,
    /// Frames this stage dropped, indexed by [`DropReason`] code (JSON: an object keyed by
    /// reason name, reasons with a count only).
    #[serde(serialize_with = "reason_counts")]
    pub dropped: [u64; DROP_REASONS],
    /// Tombstones the stage published, by reason (JSON like `dropped`); at decode, with
    /// `frames_out`, every frame that went out.
    #[serde(serialize_with = "reason_counts")]
    pub tombstones: [u64; DROP_REASONS],
    /// Of `frames_out`, those the supervisor's standby published for decode while decode was
    /// silent (DEGRADED grids).
    pub standby_frames_out: u64,
    /// Of the tombstones, those the standby published, all reasons.
    pub standby_tombstones: u64,
    /// How often the supervisor restarted the stage.
    pub restarts: u32,
    /// Every process id that ran the stage, in start order.
    pub pids: Vec<u32>,
    /// CPU time and peak RSS of each stage process, from its last heartbeat the supervisor
    /// read (the supervisor's own standby is not in it).
    pub processes: Vec<ProcessFigures>,
}

/// CPU time and peak RSS of one stage process, as its last heartbeat reported them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ProcessFigures {
    /// Process id.
    pub pid: u32,
    /// User + system CPU time, microseconds.
    pub cpu_us: u64,
    /// Peak resident set, KiB.
    pub peak_rss_kib: u64,
}

impl StageReport {
    /// An empty report of `stage`.
    pub fn new(stage: Stage) -> Self {
        Self {
            stage,
            frames_out: 0,
            frames_degraded: 0,
            dropped: [0; DROP_REASONS],
            tombstones: [0; DROP_REASONS],
            standby_frames_out: 0,
            standby_tombstones: 0,
            restarts: 0,
            pids: Vec::new(),
            processes: Vec::new(),
        }
    }

    /// Frames dropped for any reason.
    pub fn frames_dropped(&self) -> u64 {
        self.dropped.iter().sum()
    }
}

/// What became of the frames of a run, each sequence number counted once.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct FrameTotals {
    /// Sequence numbers ingest sent (a dataset-mode replay is the same number again).
    pub frames_in: u64,
    /// Of those, published as a grid (DEGRADED ones included).
    pub frames_out: u64,
    /// Of `frames_out`, DEGRADED.
    pub frames_degraded: u64,
    /// Dropped frames per reason (JSON: an object keyed by reason name). `late` counts refined
    /// results discarded because their frame already went out DEGRADED: not lost frames, and
    /// not in [`FrameTotals::frames_dropped`].
    #[serde(serialize_with = "reason_counts")]
    pub dropped: [u64; DROP_REASONS],
}

impl FrameTotals {
    /// Frames lost, all reasons (every reason but `late`).
    pub fn frames_dropped(&self) -> u64 {
        DropReason::ALL
            .iter()
            .filter(|r| r.is_frame_loss())
            .map(|r| self.dropped[*r as usize])
            .sum()
    }

    /// Frames sent that have no outcome: in flight when a run was stopped (0 for a finished
    /// one).
    pub fn in_flight(&self) -> u64 {
        self.frames_in
            .saturating_sub(self.frames_out + self.frames_dropped())
    }
}

/// The outcome and counters of a supervised run (`flowssc run` prints its [`Display`]).
///
/// [`Display`]: core::fmt::Display
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunReport {
    /// How the run ended.
    pub outcome: RunOutcome,
    /// What became of the frames, each sequence number once.
    pub frames: FrameTotals,
    /// One report per stage, in data-flow order: per-process counters summed, so a frame a
    /// stage processed again (a dataset-mode replay) counts again there.
    pub stages: Vec<StageReport>,
    /// Failures of the supervisor's standby (a loan or send that failed while it published
    /// for a silent decode), each logged; the run went on.
    pub standby_failures: u64,
}

impl RunReport {
    /// The report of `stage`.
    pub fn stage(&self, stage: Stage) -> Option<&StageReport> {
        self.stages.iter().find(|s| s.stage == stage)
    }

    /// Sequence numbers the source sent (each once).
    pub fn frames_in(&self) -> u64 {
        self.frames.frames_in
    }

    /// Grids the pipeline published (DEGRADED ones included), each sequence number once.
    pub fn frames_out(&self) -> u64 {
        self.frames.frames_out
    }

    /// Grids published DEGRADED (the coarse fallback).
    pub fn frames_degraded(&self) -> u64 {
        self.frames.frames_degraded
    }

    /// Drops per reason, each sequence number once (`late`: discarded late results).
    pub fn dropped(&self) -> [u64; DROP_REASONS] {
        self.frames.dropped
    }

    /// Restarts over every stage.
    pub fn restarts(&self) -> u32 {
        self.stages.iter().map(|s| s.restarts).sum()
    }
}

/// The first outcome decode acknowledged (progress service) of each sequence number: a
/// dataset-mode frame sent again after a restart, or published twice around a crash of decode,
/// counts once.
#[derive(Debug, Default)]
pub(crate) struct Outcomes {
    seen: SeenSequences,
    totals: FrameTotals,
}

/// The sequence numbers with an outcome, in memory bounded by how far out of order they come:
/// every number below `below`, and the ones above it in `above`. Decode publishes in order, so
/// `above` stays small however long the run.
#[derive(Debug, Default)]
struct SeenSequences {
    below: u64,
    above: BTreeSet<u64>,
}

impl SeenSequences {
    /// Adds `sequence`; `false` when it was there already.
    fn insert(&mut self, sequence: u64) -> bool {
        if sequence < self.below || !self.above.insert(sequence) {
            return false;
        }
        while self.above.remove(&self.below) {
            self.below += 1;
        }
        true
    }
}

impl Outcomes {
    /// Records an acknowledgement (ignored when its sequence number has an outcome already).
    pub(crate) fn record(&mut self, done: &FrameDone) {
        if !self.seen.insert(done.sequence) {
            return;
        }
        let t = &mut self.totals;
        if done.flags & flags::DROPPED != 0 {
            let reason = DropReason::from_code(done.drop_reason).unwrap_or(DropReason::Compute);
            t.dropped[reason as usize] += 1;
        } else {
            t.frames_out += 1;
            t.frames_degraded += u64::from(done.flags & flags::DEGRADED != 0);
        }
    }

    /// The totals so far (`frames_in` left 0).
    pub(crate) fn totals(&self) -> &FrameTotals {
        &self.totals
    }
}

/// The run's frame totals, each sequence number once. `frames_in`: the sequence numbers ingest
/// sent (numbered from 0, never reused for another frame). Dataset mode: the first outcome decode
/// acknowledged for each (a replayed frame is not counted again, nor its drop by a stage that
/// processed it twice). Live mode (no replays): what decode published, grids and tombstones by
/// reason (every sequence number goes out once, see `GapCounter`; a tombstone that a later
/// restart lost on its way is then counted as `restart` there, not twice), and `late` results
/// from every stage.
pub(crate) fn frame_totals(
    mode: Mode,
    ledger: &Ledger,
    outcomes: &Outcomes,
    stages: &[StageReport],
) -> FrameTotals {
    let frames_in = ledger.last_sequence(Stage::Ingest).map_or(0, |s| s + 1);
    if mode == Mode::Dataset {
        return FrameTotals {
            frames_in,
            ..outcomes.totals().clone()
        };
    }
    let mut totals = FrameTotals {
        frames_in,
        ..FrameTotals::default()
    };
    for s in stages {
        if s.stage == Stage::Decode {
            totals.frames_out = s.frames_out;
            totals.frames_degraded = s.frames_degraded;
            totals.dropped = s.tombstones;
        }
    }
    let late = DropReason::Late as usize;
    totals.dropped[late] = stages.iter().map(|s| s.dropped[late]).sum();
    totals
}

fn stage_name<S: Serializer>(stage: &Stage, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(stage.name())
}

fn reason_counts<S: Serializer>(dropped: &[u64; DROP_REASONS], s: S) -> Result<S::Ok, S::Error> {
    let map: BTreeMap<&str, u64> = DropReason::ALL
        .iter()
        .zip(dropped)
        .filter(|&(_, &n)| n > 0)
        .map(|(r, &n)| (r.name(), n))
        .collect();
    map.serialize(s)
}

impl core::fmt::Display for RunReport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let t = &self.frames;
        let outcome = match self.outcome {
            RunOutcome::Finished => "finished",
            RunOutcome::Stopped => "stopped",
        };
        let mut losses = t.dropped;
        let late = std::mem::take(&mut losses[DropReason::Late as usize]);
        write!(
            f,
            "run {}: {} frames in, {} out ({} degraded), {} dropped ({})",
            outcome,
            t.frames_in,
            t.frames_out,
            t.frames_degraded,
            t.frames_dropped(),
            reason_counts_text(&losses),
        )?;
        if t.in_flight() > 0 {
            write!(f, ", {} in flight at stop", t.in_flight())?;
        }
        if late > 0 {
            write!(f, ", {late} late results discarded")?;
        }
        write!(f, ", {} restarts", self.restarts())?;
        if self.standby_failures > 0 {
            write!(
                f,
                ", {} standby failures (logged; the run went on)",
                self.standby_failures
            )?;
        }
        writeln!(f)?;
        writeln!(
            f,
            "  {:<8} {:>8} {:>9} {:>8} {:>9}  dropped by reason",
            "stage", "out", "degraded", "dropped", "restarts"
        )?;
        for s in &self.stages {
            writeln!(
                f,
                "  {:<8} {:>8} {:>9} {:>8} {:>9}  {}",
                s.stage.name(),
                s.frames_out,
                s.frames_degraded,
                s.frames_dropped(),
                s.restarts,
                reason_counts_text(&s.dropped)
            )?;
        }
        for s in &self.stages {
            if s.standby_frames_out + s.standby_tombstones > 0 {
                writeln!(
                    f,
                    "  standby: the supervisor published {} of {}'s outputs while it was silent ({} DEGRADED grids, {} tombstones; in its row)",
                    s.standby_frames_out + s.standby_tombstones,
                    s.stage.name(),
                    s.standby_frames_out,
                    s.standby_tombstones,
                )?;
            }
        }
        Ok(())
    }
}

/// Per-stage accumulation of heartbeats: the latest beat of every process (counters are
/// cumulative per process), summed when the report is built.
#[derive(Debug, Default)]
pub(crate) struct Ledger {
    latest: BTreeMap<(u32, u32), Heartbeat>,
}

impl Ledger {
    /// Records a heartbeat of a process the supervisor spawned (a later beat of the same
    /// process replaces an earlier one; out-of-order older beats are ignored).
    pub(crate) fn record(&mut self, beat: Heartbeat) {
        let entry = self.latest.entry((beat.stage, beat.pid)).or_insert(beat);
        if beat.beat >= entry.beat {
            *entry = beat;
        }
    }

    /// The highest sequence number any process of `stage` reported as published.
    pub(crate) fn last_sequence(&self, stage: Stage) -> Option<u64> {
        let code = stage as u32;
        self.latest
            .range((code, 0)..=(code, u32::MAX))
            .map(|(_, beat)| beat.last_sequence)
            .filter(|&s| s != u64::MAX)
            .max()
    }

    /// Adds the counters of every recorded process of `report.stage` to `report`; those of
    /// `standby_pid` (the supervisor's own, its standby publishing for decode) also to the
    /// report's standby counts.
    pub(crate) fn add_to(&self, report: &mut StageReport, standby_pid: u32) {
        let code = report.stage as u32;
        for (&(_, pid), beat) in self.latest.range((code, 0)..=(code, u32::MAX)) {
            if pid == standby_pid {
                report.standby_frames_out += beat.frames_out;
                report.standby_tombstones += beat.tombstones_published();
            } else {
                report.processes.push(ProcessFigures {
                    pid,
                    cpu_us: beat.cpu_us,
                    peak_rss_kib: beat.peak_rss_kib,
                });
            }
            report.frames_out += beat.frames_out;
            report.frames_degraded += beat.frames_degraded;
            for (t, d) in report.dropped.iter_mut().zip(beat.dropped) {
                *t += d;
            }
            for (t, d) in report.tombstones.iter_mut().zip(beat.tombstones) {
                *t += d;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seen_sequences_count_each_number_once_in_bounded_memory() {
        let mut seen = SeenSequences::default();
        for n in 0..100_000 {
            assert!(seen.insert(n));
        }
        assert!(seen.above.is_empty() && seen.below == 100_000);
        assert!(!seen.insert(5), "a repeat");
        assert!(seen.insert(100_002));
        assert!(!seen.insert(100_002));
        assert!(seen.insert(100_001));
        assert!(seen.insert(100_000));
        assert_eq!((seen.below, seen.above.len()), (100_003, 0));
    }

    fn beat(stage: Stage, pid: u32, n: u64, out: u64, dropped_late: u64) -> Heartbeat {
        let mut b = Heartbeat {
            stage: stage as u32,
            pid,
            beat: n,
            frames_out: out,
            ..Heartbeat::default()
        };
        b.dropped[DropReason::Late as usize] = dropped_late;
        b
    }

    #[test]
    fn counters_sum_over_processes_and_keep_each_process_latest() {
        let mut ledger = Ledger::default();
        ledger.record(beat(Stage::Decode, 10, 5, 4, 1));
        ledger.record(beat(Stage::Decode, 10, 3, 2, 0)); // older, ignored
        ledger.record(beat(Stage::Decode, 11, 2, 7, 2)); // the restarted process
        ledger.record(beat(Stage::Refine, 12, 9, 100, 0));
        let mut r = StageReport::new(Stage::Decode);
        ledger.add_to(&mut r, 99);
        assert_eq!(r.frames_out, 11);
        assert_eq!(r.dropped[DropReason::Late as usize], 3);
        assert_eq!(r.frames_dropped(), 3);
        assert_eq!((r.standby_frames_out, r.standby_tombstones), (0, 0));
    }

    #[test]
    fn each_stage_process_reports_its_latest_cpu_and_rss_but_the_standby_does_not() {
        let mut ledger = Ledger::default();
        let with_usage = |pid, n, cpu_us, peak_rss_kib| Heartbeat {
            cpu_us,
            peak_rss_kib,
            ..beat(Stage::Decode, pid, n, 0, 0)
        };
        ledger.record(with_usage(10, 1, 500, 4000));
        ledger.record(with_usage(10, 2, 900, 4100));
        ledger.record(with_usage(11, 1, 300, 3900));
        ledger.record(with_usage(99, 1, 7000, 90000)); // the supervisor's standby
        let mut r = StageReport::new(Stage::Decode);
        ledger.add_to(&mut r, 99);
        let figures = |pid, cpu_us, peak_rss_kib| ProcessFigures {
            pid,
            cpu_us,
            peak_rss_kib,
        };
        assert_eq!(
            r.processes,
            [figures(10, 900, 4100), figures(11, 300, 3900)]
        );
    }

    #[test]
    fn the_standby_counts_in_decodes_row_and_is_named_in_the_summary() {
        let mut ledger = Ledger::default();
        let mut decode = beat(Stage::Decode, 10, 7, 5, 0);
        decode.tombstones[DropReason::Overload as usize] = 1;
        ledger.record(decode);
        let mut standby = beat(Stage::Decode, 99, 4, 3, 0);
        standby.frames_degraded = 3;
        standby.tombstones[DropReason::Overload as usize] = 2;
        standby.tombstones[DropReason::Restart as usize] = 1;
        ledger.record(standby);
        let mut r = StageReport::new(Stage::Decode);
        ledger.add_to(&mut r, 99);
        assert_eq!((r.frames_out, r.frames_degraded), (8, 3));
        assert_eq!(r.tombstones[DropReason::Overload as usize], 3);
        assert_eq!((r.standby_frames_out, r.standby_tombstones), (3, 3));
        let mut ingest = StageReport::new(Stage::Ingest);
        ingest.frames_out = 12;
        let stages = [ingest, r];
        let mut b = beat(Stage::Ingest, 1, 1, 12, 0);
        b.last_sequence = 11;
        ledger.record(b);
        let frames = frame_totals(Mode::Live, &ledger, &Outcomes::default(), &stages);
        assert_eq!((frames.frames_out, frames.frames_dropped()), (8, 4));
        assert_eq!(frames.in_flight(), 0, "every number accounted for");
        let report = RunReport {
            outcome: RunOutcome::Stopped,
            frames,
            stages: stages.to_vec(),
            standby_failures: 0,
        };
        let text = report.to_string();
        assert!(
            text.contains("standby: the supervisor published 6 of decode's outputs while it was silent (3 DEGRADED grids, 3 tombstones; in its row)"),
            "{text}"
        );
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["stages"][1]["standby_frames_out"], 3);
        assert!(
            !RunReport {
                stages: vec![StageReport::new(Stage::Decode)],
                ..report
            }
            .to_string()
            .contains("standby")
        );
    }

    #[test]
    fn the_last_sequence_is_the_highest_over_processes_and_ignores_silent_ones() {
        let mut ledger = Ledger::default();
        assert_eq!(ledger.last_sequence(Stage::Decode), None);
        let mut fresh = beat(Stage::Decode, 20, 1, 0, 0);
        fresh.last_sequence = u64::MAX; // nothing published yet
        ledger.record(fresh);
        assert_eq!(ledger.last_sequence(Stage::Decode), None);
        for (pid, seq) in [(21, 41), (22, 17)] {
            let mut b = beat(Stage::Decode, pid, 1, 1, 0);
            b.last_sequence = seq;
            ledger.record(b);
        }
        let mut other = beat(Stage::Refine, 23, 1, 1, 0);
        other.last_sequence = 99;
        ledger.record(other);
        assert_eq!(ledger.last_sequence(Stage::Decode), Some(41));
    }

    #[test]
    fn the_summary_names_every_count() {
        let mut ingest = StageReport::new(Stage::Ingest);
        ingest.frames_out = 4;
        ingest.dropped[DropReason::SourceRead as usize] = 1;
        let mut decode = StageReport::new(Stage::Decode);
        decode.frames_out = 3;
        decode.frames_degraded = 1;
        decode.restarts = 2;
        let report = RunReport {
            outcome: RunOutcome::Finished,
            frames: FrameTotals {
                frames_in: 4,
                frames_out: 3,
                frames_degraded: 1,
                dropped: ingest.dropped,
            },
            stages: vec![ingest, decode],
            standby_failures: 0,
        };
        let text = report.to_string();
        assert!(
            text.contains("4 frames in, 3 out (1 degraded), 1 dropped (source-read 1), 2 restarts"),
            "{text}"
        );
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["stages"][0]["stage"], "ingest");
        assert_eq!(json["stages"][0]["dropped"]["source-read"], 1);
        assert_eq!(json["frames"]["frames_in"], 4);
        assert_eq!(json["frames"]["dropped"]["source-read"], 1);
        assert_eq!(json["outcome"], "finished");
        assert_eq!(json["standby_failures"], 0);
    }

    #[test]
    fn each_sequence_number_counts_once_with_its_first_outcome() {
        let done = |sequence, flags, reason: DropReason| FrameDone {
            sequence,
            frame_id: sequence,
            flags,
            drop_reason: reason.code(),
        };
        let mut o = Outcomes::default();
        o.record(&done(0, 0, DropReason::None));
        o.record(&done(1, flags::DROPPED, DropReason::CoarseInput));
        o.record(&done(2, flags::DEGRADED, DropReason::None));
        // Sent again after a restart: already counted.
        o.record(&done(
            1,
            flags::DROPPED | flags::REPLAYED,
            DropReason::CoarseInput,
        ));
        o.record(&done(0, flags::REPLAYED, DropReason::None));
        let t = FrameTotals {
            frames_in: 4,
            ..o.totals().clone()
        };
        assert_eq!((t.frames_out, t.frames_degraded), (2, 1));
        assert_eq!(t.dropped[DropReason::CoarseInput as usize], 1);
        assert_eq!((t.frames_dropped(), t.in_flight()), (1, 1));
        let mut late = t.clone();
        late.dropped[DropReason::Late as usize] = 3;
        assert_eq!(late.frames_dropped(), 1, "late results are not lost frames");
        let report = RunReport {
            outcome: RunOutcome::Stopped,
            frames: late,
            stages: vec![],
            standby_failures: 0,
        };
        assert!(
            report.to_string().starts_with(
                "run stopped: 4 frames in, 2 out (1 degraded), 1 dropped (coarse-input 1), 1 in flight at stop, 3 late results discarded, 0 restarts"
            ),
            "{report}"
        );
    }

    #[test]
    fn live_totals_are_what_decode_put_out_plus_late_results() {
        let mut ingest = StageReport::new(Stage::Ingest);
        ingest.frames_out = 9;
        let mut coarse = StageReport::new(Stage::Coarse);
        // Refused by coarse, and its tombstone lost with a restarted refine: decode counted
        // that frame as `restart`, so the coarse count is not added again.
        coarse.dropped[DropReason::CoarseInput as usize] = 1;
        let mut decode = StageReport::new(Stage::Decode);
        decode.frames_out = 6;
        decode.frames_degraded = 2;
        decode.dropped[DropReason::Late as usize] = 2;
        decode.tombstones[DropReason::Restart as usize] = 3;
        let mut ledger = Ledger::default();
        let mut b = beat(Stage::Ingest, 1, 1, 9, 0);
        b.last_sequence = 8;
        ledger.record(b);
        let stages = [ingest, coarse, decode];
        let t = frame_totals(Mode::Live, &ledger, &Outcomes::default(), &stages);
        assert_eq!((t.frames_in, t.frames_out, t.frames_degraded), (9, 6, 2));
        assert_eq!(t.dropped[DropReason::Restart as usize], 3);
        assert_eq!(t.dropped[DropReason::CoarseInput as usize], 0);
        assert_eq!((t.frames_dropped(), t.in_flight()), (3, 0));
        assert_eq!(t.dropped[DropReason::Late as usize], 2);
    }
}
