//! What a supervised run did: per-stage counters summed over every process that ran the stage
//! (restarted ones included), from the heartbeats the supervisor received.

use std::collections::BTreeMap;

use flowssc_wire::{DROP_REASONS, DropReason, Heartbeat, Stage};
use serde::{Serialize, Serializer};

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
    /// How often the supervisor restarted the stage.
    pub restarts: u32,
    /// Every process id that ran the stage, in start order.
    pub pids: Vec<u32>,
}

impl StageReport {
    /// An empty report of `stage`.
    pub fn new(stage: Stage) -> Self {
        Self {
            stage,
            frames_out: 0,
            frames_degraded: 0,
            dropped: [0; DROP_REASONS],
            restarts: 0,
            pids: Vec::new(),
        }
    }

    /// Frames dropped for any reason.
    pub fn frames_dropped(&self) -> u64 {
        self.dropped.iter().sum()
    }
}

/// The outcome and counters of a supervised run (`flowssc run` prints its [`Display`]).
///
/// [`Display`]: core::fmt::Display
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunReport {
    /// How the run ended.
    pub outcome: RunOutcome,
    /// One report per stage, in data-flow order.
    pub stages: Vec<StageReport>,
}

impl RunReport {
    /// The report of `stage`.
    pub fn stage(&self, stage: Stage) -> Option<&StageReport> {
        self.stages.iter().find(|s| s.stage == stage)
    }

    /// Frames the source delivered or dropped (ingest's output plus its drops).
    pub fn frames_in(&self) -> u64 {
        self.stage(Stage::Ingest)
            .map_or(0, |s| s.frames_out + s.frames_dropped())
    }

    /// Grids the pipeline published (DEGRADED ones included).
    pub fn frames_out(&self) -> u64 {
        self.stage(Stage::Decode).map_or(0, |s| s.frames_out)
    }

    /// Grids published DEGRADED (the coarse fallback).
    pub fn frames_degraded(&self) -> u64 {
        self.stage(Stage::Decode).map_or(0, |s| s.frames_degraded)
    }

    /// Drops per reason over every stage.
    pub fn dropped(&self) -> [u64; DROP_REASONS] {
        let mut total = [0; DROP_REASONS];
        for s in &self.stages {
            for (t, d) in total.iter_mut().zip(s.dropped) {
                *t += d;
            }
        }
        total
    }

    /// Restarts over every stage.
    pub fn restarts(&self) -> u32 {
        self.stages.iter().map(|s| s.restarts).sum()
    }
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

/// "source-read 1, late 2" (or "none").
fn reasons_text(dropped: &[u64; DROP_REASONS]) -> String {
    let parts: Vec<String> = DropReason::ALL
        .iter()
        .zip(dropped)
        .filter(|&(_, &n)| n > 0)
        .map(|(r, n)| format!("{r} {n}"))
        .collect();
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", ")
    }
}

impl core::fmt::Display for RunReport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let dropped = self.dropped();
        let outcome = match self.outcome {
            RunOutcome::Finished => "finished",
            RunOutcome::Stopped => "stopped",
        };
        writeln!(
            f,
            "run {}: {} frames in, {} out ({} degraded), {} dropped ({}), {} restarts",
            outcome,
            self.frames_in(),
            self.frames_out(),
            self.frames_degraded(),
            dropped.iter().sum::<u64>(),
            reasons_text(&dropped),
            self.restarts(),
        )?;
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
                reasons_text(&s.dropped)
            )?;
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

    /// Adds the counters of every recorded process of `report.stage` to `report`.
    pub(crate) fn add_to(&self, report: &mut StageReport) {
        let code = report.stage as u32;
        for ((_, _), beat) in self.latest.range((code, 0)..=(code, u32::MAX)) {
            report.frames_out += beat.frames_out;
            report.frames_degraded += beat.frames_degraded;
            for (t, d) in report.dropped.iter_mut().zip(beat.dropped) {
                *t += d;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        ledger.add_to(&mut r);
        assert_eq!(r.frames_out, 11);
        assert_eq!(r.dropped[DropReason::Late as usize], 3);
        assert_eq!(r.frames_dropped(), 3);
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
            stages: vec![ingest, decode],
        };
        let text = report.to_string();
        assert!(
            text.contains("5 frames in, 3 out (1 degraded), 1 dropped (source-read 1), 2 restarts"),
            "{text}"
        );
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["stages"][0]["stage"], "ingest");
        assert_eq!(json["stages"][0]["dropped"]["source-read"], 1);
        assert_eq!(json["outcome"], "finished");
    }
}
