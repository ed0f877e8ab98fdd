//! Small control-plane messages: stage heartbeats and completed-frame acknowledgements.

use iceoryx2::prelude::ZeroCopySend;

use crate::drop::{DROP_REASONS, DropReason};

/// Life-cycle state a stage reports in its [`Heartbeat`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StageState {
    /// Ports are being created.
    Starting = 0,
    /// All ports exist; the stage waits for or processes frames.
    Ready = 1,
    /// A finite source has delivered (and seen completed) every frame.
    Finished = 2,
    /// The stage is shutting down.
    Stopping = 3,
}

impl StageState {
    /// The state for a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Starting),
            1 => Some(Self::Ready),
            2 => Some(Self::Finished),
            3 => Some(Self::Stopping),
            _ => None,
        }
    }
}

/// Liveness and progress report a stage publishes on the health service: on every heartbeat
/// interval tick and around every frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("flowssc.HeartbeatV4")]
pub struct Heartbeat {
    /// Send time, ns since the Unix epoch.
    pub timestamp_ns: u64,
    /// Heartbeats sent by this process so far.
    pub beat: u64,
    /// Frames this process has published with a payload (DEGRADED ones included; forwarded
    /// tombstones not).
    pub frames_out: u64,
    /// Of `frames_out`, those flagged DEGRADED (the coarse fallback after a missed deadline).
    pub frames_degraded: u64,
    /// Frames this process dropped, indexed by [`DropReason`] code. A drop is counted by the
    /// process where it happened, not by the stages that forward its tombstone.
    pub dropped: [u64; DROP_REASONS],
    /// Header-only tombstones this process published, indexed by [`DropReason`] code: the
    /// frames it passed on as dropped (its own drops, forwarded ones and, at the last stage in
    /// live mode, those of frames that never arrived). At the last stage, `frames_out` plus these
    /// is every sequence number that went out.
    pub tombstones: [u64; DROP_REASONS],
    /// Start of the frame being processed, ns since the Unix epoch; 0 when idle.
    pub busy_since_ns: u64,
    /// Sequence number of the last frame published, `u64::MAX` before the first.
    pub last_sequence: u64,
    /// User + system CPU time of the sender so far, microseconds (`getrusage`).
    pub cpu_us: u64,
    /// Peak resident set of the sender so far, KiB (`getrusage`'s `ru_maxrss`).
    pub peak_rss_kib: u64,
    /// How long the last frame published with a payload took in this stage, ns (from the
    /// heartbeat that began it to the one that ended it); 0 before the first.
    pub last_frame_ns: u64,
    /// Age of the last frame published with a payload when it went out, ns since its capture
    /// (the header's `capture_ns`, wall clock); 0 before the first or without a capture time.
    pub last_age_ns: u64,
    /// Process id of the sender.
    pub pid: u32,
    /// [`Stage`](crate::Stage) code of the sender.
    pub stage: u32,
    /// [`StageState`] code.
    pub state: u32,
    /// Processes of this stage the supervisor started before the sender (0 for the first, and
    /// for a process no supervisor started).
    pub restarts: u32,
}

impl Heartbeat {
    /// Frames dropped for any reason.
    pub fn frames_dropped(&self) -> u64 {
        self.dropped.iter().sum()
    }

    /// Frames dropped for `reason`.
    pub fn dropped_for(&self, reason: DropReason) -> u64 {
        self.dropped[reason as usize]
    }

    /// Tombstones published, all reasons.
    pub fn tombstones_published(&self) -> u64 {
        self.tombstones.iter().sum()
    }
}

/// Acknowledgement the last stage publishes on the progress service after each output frame:
/// ingest's credit window (dataset mode) and resume point after a restart.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("flowssc.FrameDoneV1")]
pub struct FrameDone {
    /// Sequence number of the completed frame.
    pub sequence: u64,
    /// Frame id of the completed frame.
    pub frame_id: u64,
    /// The output header's flags.
    pub flags: u32,
    /// The output header's drop reason (a tombstone's [`DropReason`] code, else 0).
    pub drop_reason: u32,
}

/// Event ids on the control event service (supervisor -> stages).
pub mod control_event {
    /// A stage was restarted and is ready again: ingest re-sends unacknowledged frames.
    pub const REPLAY: usize = 1;
}
