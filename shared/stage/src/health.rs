//! A stage's side of the health service: counters plus heartbeat sending.

use flowssc_wire::{DropReason, Heartbeat, MessageSender, Stage, StageState, WireError, now_ns};

/// Environment variable through which the supervisor tells a stage how many processes ran the
/// stage before it (reported in every heartbeat, so a monitor that attaches late sees restarts).
pub const RESTARTS_ENV: &str = "FLOWSSC_RESTARTS";

/// The restart count the supervisor passed; 0 without one.
fn restarts_from_env() -> u32 {
    std::env::var(RESTARTS_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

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
                restarts: restarts_from_env(),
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

    /// Ends a frame that went out with a payload as `sequence` (`degraded`: the fallback),
    /// captured at `capture_ns` (wall clock, 0 if unknown): records its time in this stage
    /// and its age.
    pub fn published(
        &mut self,
        sequence: u64,
        degraded: bool,
        capture_ns: u64,
    ) -> Result<(), WireError> {
        let now = now_ns();
        if self.beat.busy_since_ns != 0 {
            self.beat.last_frame_ns = now.saturating_sub(self.beat.busy_since_ns);
        }
        if capture_ns != 0 {
            self.beat.last_age_ns = now.saturating_sub(capture_ns);
        }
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
