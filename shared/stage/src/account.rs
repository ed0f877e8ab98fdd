//! Live-mode accounting of frames that never reach the last stage: every sequence number ingest
//! published goes out exactly once, as a grid, a DEGRADED grid or a DROPPED tombstone.
//!
//! Decode publishes increasing sequence numbers only; before each frame it publishes one
//! header-only tombstone per skipped number and counts it: `restart` for the range a restarted
//! stage vanished (the restarted stage marks it, see [`GapCounter`](crate::GapCounter)), `overload` for the rest.

use flowssc_wire::{DropReason, FrameHeader, Hop, StageState, now_ns};

use crate::compute::StageCompute;
use crate::runtime::{StageError, Transform};

/// Frame id of a tombstone for a frame that never reached decode (its id is unknown there).
pub const UNKNOWN_FRAME_ID: u64 = u64::MAX;

impl<C: StageCompute> Transform<'_, C> {
    /// A restarted coarse or refine (live mode): marks its first frame at or after its resume
    /// point with the start of the range the restart vanished, in `ack_floor` (which is the
    /// frame's own sequence number otherwise in live mode).
    pub(crate) fn mark_restart(&mut self, header: &mut FrameHeader) {
        if let Some(from) = self.restart_from
            && header.sequence >= from
        {
            header.ack_floor = header.ack_floor.min(from);
            self.restart_from = None;
        }
    }

    /// Live mode, last stage: before the frame of `header` goes out, publishes and counts a
    /// tombstone for every sequence number skipped since the last frame that went out. Call it
    /// once per outgoing frame, before loaning its sample.
    pub(crate) fn account_gap(&mut self, header: &FrameHeader) -> Result<(), StageError> {
        if !self.live_out {
            return Ok(());
        }
        let gap = self.gaps.observe(header.sequence, header.ack_floor);
        if gap.is_empty() {
            return Ok(());
        }
        let last = header.sequence - 1;
        tracing::debug!(overload = ?gap.overload, restart = ?gap.restart, "frames that never arrived");
        for (range, reason) in [
            (gap.overload, DropReason::Overload),
            (gap.restart, DropReason::Restart),
        ] {
            for sequence in range {
                self.publish_vanished(header, sequence, reason)?;
            }
        }
        // The counters and the resume point go out now: the frame itself may take long.
        self.health.mark_sequence(last);
        Ok(self.health.send(StageState::Ready)?)
    }

    fn publish_vanished(
        &mut self,
        next: &FrameHeader,
        sequence: u64,
        reason: DropReason,
    ) -> Result<(), StageError> {
        let index = self.stage.index();
        let mut header = FrameHeader {
            frame_id: UNKNOWN_FRAME_ID,
            sequence,
            ack_floor: sequence,
            scene: next.scene,
            dtype: <C::Out as Hop>::DTYPE as u32,
            model_id: next.model_id,
            ..FrameHeader::default()
        };
        header.mark_dropped(reason);
        header.stage_end_ns[index] = now_ns();
        match self.publisher.loan(0) {
            Ok(mut out) => {
                *out.user_header_mut() = header;
                self.publisher.send_quiet(out)?;
                self.health.count_dropped(reason, 1);
                self.health.count_tombstone(reason);
            }
            Err(e) => {
                tracing::warn!(seq = sequence, %reason, "cannot send the tombstone: {e}");
                self.health.count_dropped(DropReason::Transport, 1);
            }
        }
        Ok(())
    }
}
