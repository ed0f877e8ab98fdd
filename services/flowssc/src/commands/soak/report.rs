//! The soak's invariant report (`--json`: one object).

use serde::Serialize;

/// Nearest-rank percentiles of the recovery times.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub count: usize,
}

impl Percentiles {
    /// Percentiles of `samples` (all zero when empty).
    pub fn of(mut samples: Vec<f64>) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_by(f64::total_cmp);
        let rank = |q: f64| {
            samples[((q * samples.len() as f64).ceil() as usize).clamp(1, samples.len()) - 1]
        };
        Self {
            p50: rank(0.5),
            p99: rank(0.99),
            max: samples[samples.len() - 1],
            count: samples.len(),
        }
    }
}

/// What a soak did and whether the invariants held.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Seed of the fault schedule.
    pub seed: u64,
    /// Seconds the pipeline ran.
    pub duration_s: f64,
    /// Frames the source published (ingest's counters over every ingest process).
    pub frames_in: u64,
    /// Grids the consumer received (DEGRADED included).
    pub frames_out: u64,
    /// Of those, DEGRADED (the coarse fallback).
    pub degraded: u64,
    /// Frames dropped: the tombstones decode published, each sequence number once (the stage
    /// where a frame was lost counted it; `late` results are not lost frames, not in here).
    pub dropped: u64,
    /// Drop counts per reason (reasons with a count only; `late` included).
    pub dropped_by_reason: std::collections::BTreeMap<&'static str, u64>,
    /// Grids decode published, from its counters (DEGRADED included).
    pub published: u64,
    /// Header-only tombstones the consumer received (live mode: one per dropped frame).
    pub tombstones: u64,
    /// Of those, per reason.
    pub tombstones_by_reason: std::collections::BTreeMap<&'static str, u64>,
    /// Frames ingest published after the last one decode published: in flight when the
    /// pipeline stopped.
    pub in_flight_at_stop: u64,
    /// `frames_in - published - dropped - in_flight_at_stop`: frames the pipeline cannot account
    /// for (must be 0).
    pub unaccounted: i64,
    /// Frames ingest published that the consumer never saw, as a grid or a tombstone.
    pub missing_at_consumer: u64,
    /// Of those, frames decode did publish (`missing_at_consumer - in_flight_at_stop`): lost to
    /// this consumer alone (iceoryx2 0.10 connects a subscriber to a restarted decode lazily,
    /// see docs/faults-and-soak.md; or the consumer's own buffer overflowed).
    pub lost_at_consumer: u64,
    /// Sequence numbers the consumer received more than once (must be 0).
    pub duplicates: u64,
    /// Grids that differ from the expected result of their frame id (must be 0).
    pub corrupted: u64,
    /// Grids compared with the expected result of their frame id.
    pub verified: u64,
    /// Grids only checksummed (the model's checks are held to a share of a core).
    pub unverified: u64,
    /// SIGKILLs injected.
    pub kills: u64,
    /// SIGSTOP/SIGCONT stalls injected.
    pub stalls: u64,
    /// Faults injected per stage.
    pub faults_by_stage: std::collections::BTreeMap<&'static str, u64>,
    /// Stage processes started beyond the first four (restarts after kills and stalls).
    pub restarts: u64,
    /// Time from a fault to the first delivered frame captured after it, ms.
    pub recovery_ms: Percentiles,
    /// The same after the kills only (the supervisor sees the death and restarts at once).
    pub recovery_kill_ms: Percentiles,
    /// After each kill: until the stage's new process reported ready (spawn, model load,
    /// ports).
    pub restart_ready_ms: Percentiles,
    /// After each kill: until the stage's new process had sent its first frame out (ready,
    /// then the first input through it).
    pub restart_output_ms: Percentiles,
    /// The same after the stalls only (at least the stage's deadline: a stopped process is
    /// only known dead when its heartbeats are missing for that long).
    pub recovery_stall_ms: Percentiles,
    /// The longest wait between two grids the soak's consumer received (ms; 0 with fewer than
    /// two): how long the output went dark.
    pub max_output_gap_ms: f64,
    /// Of decode's outputs (grids and tombstones, in `published` and `dropped`), those the
    /// supervisor's standby published while decode was silent (`--frame-deadline`).
    pub standby_published: u64,
    /// Shared-memory files of the soak's prefix before the run.
    pub shm_files_before: usize,
    /// ... and after shutdown (must not exceed `shm_files_before`).
    pub shm_files_after: usize,
    /// Whether the supervisor shut down cleanly (exit 0).
    pub supervisor_clean_exit: bool,
}

impl SoakReport {
    /// Whether every invariant held.
    pub fn passed(&self) -> bool {
        self.corrupted == 0
            && self.unaccounted == 0
            && self.duplicates == 0
            && self.shm_files_after <= self.shm_files_before
            && self.supervisor_clean_exit
    }
}

impl core::fmt::Display for SoakReport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let r = &self.recovery_ms;
        writeln!(f, "soak (seed {}): {:.1} s", self.seed, self.duration_s)?;
        writeln!(
            f,
            "  frames in {}  out {} (published {})  degraded {}  dropped {} {:?}",
            self.frames_in,
            self.frames_out,
            self.published,
            self.degraded,
            self.dropped,
            self.dropped_by_reason,
        )?;
        writeln!(
            f,
            "  tombstones {} {:?}  in flight at stop {}  unaccounted {}  missing at consumer {} (lost at consumer {})  duplicates {}",
            self.tombstones,
            self.tombstones_by_reason,
            self.in_flight_at_stop,
            self.unaccounted,
            self.missing_at_consumer,
            self.lost_at_consumer,
            self.duplicates
        )?;
        writeln!(
            f,
            "  faults: {} kills, {} stalls; restarts {}; recovery ms p50 {:.1} p99 {:.1} max {:.1} ({} samples); standby published {}",
            self.kills,
            self.stalls,
            self.restarts,
            r.p50,
            r.p99,
            r.max,
            r.count,
            self.standby_published
        )?;
        let (k, st) = (&self.recovery_kill_ms, &self.recovery_stall_ms);
        writeln!(
            f,
            "  recovery after kills ms p50 {:.1} p99 {:.1} max {:.1} ({}); after stalls p50 {:.1} p99 {:.1} max {:.1} ({})",
            k.p50, k.p99, k.max, k.count, st.p50, st.p99, st.max, st.count
        )?;
        let (r, o) = (&self.restart_ready_ms, &self.restart_output_ms);
        writeln!(
            f,
            "  killed stage's new process: ready ms p50 {:.1} p99 {:.1} max {:.1} ({}); first frame out p50 {:.1} p99 {:.1} max {:.1} ({}); longest gap between grids {:.1} ms",
            r.p50, r.p99, r.max, r.count, o.p50, o.p99, o.max, o.count, self.max_output_gap_ms
        )?;
        writeln!(
            f,
            "  corrupted {} (grids verified {}, only checksummed {})  shm files before {} after {}  supervisor clean exit {}",
            self.corrupted,
            self.verified,
            self.unverified,
            self.shm_files_before,
            self.shm_files_after,
            self.supervisor_clean_exit
        )?;
        write!(
            f,
            "  invariants: {}",
            if self.passed() { "PASS" } else { "FAIL" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let p = Percentiles::of((1..=100).map(f64::from).collect());
        assert_eq!((p.p50, p.p99, p.max, p.count), (50.0, 99.0, 100.0, 100));
        let one = Percentiles::of(vec![3.0]);
        assert_eq!((one.p50, one.p99), (3.0, 3.0));
        assert_eq!(Percentiles::of(vec![]).count, 0);
    }
}
