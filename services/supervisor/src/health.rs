//! A stage's side of the health service: counters plus heartbeat sending.

use flowssc_wire::{Heartbeat, MessageSender, Stage, StageState, WireError, now_ns};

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

    /// Sends a heartbeat in `state`.
    pub fn send(&mut self, state: StageState) -> Result<(), WireError> {
        self.beat.state = state as u32;
        self.beat.beat += 1;
        self.beat.timestamp_ns = now_ns();
        self.sender.send(self.beat)
    }

    /// Marks the start of a frame (and tells the supervisor, so a stuck compute is visible).
    pub fn begin_frame(&mut self) -> Result<(), WireError> {
        self.beat.busy_since_ns = now_ns();
        self.send(StageState::Ready)
    }

    /// Marks the end of a frame: `published` = the frame went out with this sequence number.
    pub fn end_frame(&mut self, published: Option<u64>) -> Result<(), WireError> {
        self.beat.busy_since_ns = 0;
        match published {
            Some(seq) => {
                self.beat.frames_out += 1;
                self.beat.last_sequence = seq;
            }
            None => self.beat.frames_dropped += 1,
        }
        self.send(StageState::Ready)
    }

    /// Counts `n` frames lost upstream (sequence gaps in live mode).
    pub fn count_dropped(&mut self, n: u64) {
        self.beat.frames_dropped += n;
    }

    /// The counters so far.
    pub fn current(&self) -> &Heartbeat {
        &self.beat
    }
}
