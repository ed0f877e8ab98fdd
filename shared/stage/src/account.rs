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

/// Most tombstones published for one gap range: the numbers just before the frame that ended
/// the gap. Older numbers of a longer range (a real pipeline never skips that many; a rogue
/// header might) are counted in one addition and logged, so a gap costs O(1), never one
/// sample per missing number.
pub const MAX_GAP_TOMBSTONES: u64 = 256;

/// Splits a gap `range` into the count of its numbers that are only counted and the numbers
/// that get a tombstone each (the last [`MAX_GAP_TOMBSTONES`]).
pub fn bounded_gap(range: std::ops::Range<u64>) -> (u64, std::ops::Range<u64>) {
    let first_published = range
        .start
        .max(range.end.saturating_sub(MAX_GAP_TOMBSTONES));
    (
        first_published.saturating_sub(range.start),
        first_published..range.end,
    )
}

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
            let (counted_only, published) = bounded_gap(range.clone());
            if counted_only > 0 {
                tracing::warn!(%reason, from = range.start, to = published.start, "{counted_only} skipped sequence numbers counted without tombstones");
                self.health.count_dropped(reason, counted_only);
            }
            for sequence in published {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_huge_gap_costs_a_bounded_number_of_tombstones_and_every_number_is_counted() {
        let (counted, published) = bounded_gap(10..20);
        assert_eq!((counted, published), (0, 10..20));
        let (counted, published) = bounded_gap(0..1 << 62);
        assert_eq!(published.end - published.start, MAX_GAP_TOMBSTONES);
        assert_eq!(published.end, 1 << 62);
        assert_eq!(counted + (published.end - published.start), 1 << 62);
        assert_eq!(bounded_gap(5..5), (0, 5..5));
    }
}
