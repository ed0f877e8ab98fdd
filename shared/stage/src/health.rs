//! A stage's side of the health service: counters plus heartbeat sending.

use flowssc_wire::{DropReason, Heartbeat, MessageSender, Stage, StageState, WireError, now_ns};

/// CPU microseconds (user + system) and peak RSS KiB of this process so far; zeros if
/// `getrusage` fails.
fn own_usage() -> (u64, u64) {
    // SAFETY: rusage is plain old data; zeroed is a valid value for getrusage to overwrite.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF is valid and `usage` is a live, writable rusage.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return (0, 0);
    }
    let us = |t: libc::timeval| t.tv_sec.max(0) as u64 * 1_000_000 + t.tv_usec.max(0) as u64;
    (
        us(usage.ru_utime) + us(usage.ru_stime),
        usage.ru_maxrss.max(0) as u64,
    )
}

/// Counters and the heartbeat sender of one stage process.
pub struct HealthReporter {
    sender: MessageSender<Heartbeat>,
    beat: Heartbeat,
}

impl HealthReporter {
    /// A reporter for `stage` that has sent nothing yet.
    pub fn new(sender: MessageSender<Heartbeat>, stage: Stage) -> Self {
        Self {
            sender,
            beat: Heartbeat {
                pid: std::process::id(),
                stage: stage as u32,
                state: StageState::Starting as u32,
                last_sequence: u64::MAX,
                ..Heartbeat::default()
            },
        }
    }

    /// Sends a heartbeat in `state`, with this process's CPU time and peak RSS so far.
    pub fn send(&mut self, state: StageState) -> Result<(), WireError> {
        self.beat.state = state as u32;
        self.beat.beat += 1;
        self.beat.timestamp_ns = now_ns();
        (self.beat.cpu_us, self.beat.peak_rss_kib) = own_usage();
        self.sender.send(self.beat)
    }

    /// Marks the start of a frame (and tells the supervisor, so a stuck compute is visible).
    pub fn begin_frame(&mut self) -> Result<(), WireError> {
        self.beat.busy_since_ns = now_ns();
        self.send(StageState::Ready)
    }

    /// Ends a frame that went out with a payload as `sequence` (`degraded`: the fallback).
    pub fn published(&mut self, sequence: u64, degraded: bool) -> Result<(), WireError> {
        self.beat.frames_out += 1;
        self.beat.frames_degraded += u64::from(degraded);
        self.beat.last_sequence = sequence;
        self.idle()
    }

    /// Ends a frame that was already dropped upstream and went on as a tombstone (not counted
    /// again: the stage that dropped it did).
    pub fn forwarded(&mut self, sequence: u64) -> Result<(), WireError> {
        self.beat.last_sequence = sequence;
        self.idle()
    }

    /// Ends a frame this stage dropped for `reason`.
    pub fn dropped(&mut self, reason: DropReason) -> Result<(), WireError> {
        self.count_dropped(reason, 1);
        self.idle()
    }

    /// Ends a frame without counting it (e.g. one refused until its re-send arrives).
    pub fn idle(&mut self) -> Result<(), WireError> {
        self.beat.busy_since_ns = 0;
        self.send(StageState::Ready)
    }

    /// Counts `n` frames dropped for `reason` without sending a heartbeat (e.g. live-mode
    /// gaps).
    pub fn count_dropped(&mut self, reason: DropReason, n: u64) {
        self.beat.dropped[reason as usize] += n;
    }

    /// Counts a tombstone this process published (without sending a heartbeat; the one that
    /// ends the frame carries it).
    pub fn count_tombstone(&mut self, reason: DropReason) {
        self.beat.tombstones[reason as usize] += 1;
    }

    /// Records `sequence` as the last one that went out, without sending a heartbeat (e.g.
    /// the tombstones of frames that never arrived).
    pub fn mark_sequence(&mut self, sequence: u64) {
        self.beat.last_sequence = sequence;
    }

    /// The counters so far.
    pub fn current(&self) -> &Heartbeat {
        &self.beat
    }
}
