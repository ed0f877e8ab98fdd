//! Live-mode deadline fallback at the last stage (`flow.frame-deadline`): decode also
//! subscribes to the coarse service and holds the coarse samples of the frames in flight,
//! borrowed in place (at most `transport.coarse.max-borrowed` - 1 between wake-ups, so a borrow
//! is always free to receive the next one; no copies). A frame whose refined
//! labels are not out by capture time + deadline, or that a newer refined frame overtook (so
//! refine lost it, e.g. when it was stalled or restarted), goes out as its coarse labels flagged
//! DEGRADED: a consumer always gets a grid.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use flowssc_wire::{
    CoarseHop, DropReason, FrameHeader, Hop, TensorSample, TensorSubscriber, WireError, flags,
    now_ns,
};

use crate::claim::OutputClaim;
use crate::compute::{ComputeError, StageCompute};
use crate::runtime::{StageError, Transform};

/// How many recently degraded sequence numbers are remembered (a refined result of one that
/// arrives later is dropped as `late`; an older one was counted as a gap already).
const DEGRADED_MEMORY: usize = 64;

/// Decode's side of the output claim shared with the supervisor's standby.
pub(crate) struct DecodeClaim {
    shared: OutputClaim,
    /// The last sequence number this process claimed for itself.
    mine: Option<u64>,
}

impl DecodeClaim {
    /// Decode's handle on the claim file.
    pub(crate) fn new(shared: OutputClaim) -> Self {
        Self { shared, mine: None }
    }
}

/// The held coarse samples of the frames decode has not published yet. Each frame's deadline
/// is its capture time (wall clock, from the header) + `flow.frame-deadline`, turned once, at
/// receipt, into an instant of this process's monotonic clock: a wall-clock step while a frame
/// is held changes nothing about when it goes out DEGRADED.
pub struct Fallback<'a> {
    subscriber: &'a TensorSubscriber<CoarseHop>,
    /// Held samples with the monotonic instant each is due.
    held: VecDeque<(TensorSample<CoarseHop>, Instant)>,
    capacity: usize,
    deadline_ns: u64,
    /// Sequence numbers recently published DEGRADED, oldest first.
    degraded: VecDeque<u64>,
}

impl<'a> Fallback<'a> {
    /// Holds samples of `subscriber`, whose service allows `max_borrowed` (>= 2) borrows per
    /// subscriber: at most `max_borrowed - 1` between calls. A frame is due `deadline` after
    /// its capture.
    pub fn new(
        subscriber: &'a TensorSubscriber<CoarseHop>,
        max_borrowed: usize,
        deadline: Duration,
    ) -> Self {
        let capacity = max_borrowed.saturating_sub(1).max(1);
        Self {
            subscriber,
            held: VecDeque::with_capacity(capacity + 1),
            capacity,
            deadline_ns: u64::try_from(deadline.as_nanos()).unwrap_or(u64::MAX),
            degraded: VecDeque::with_capacity(DEGRADED_MEMORY),
        }
    }

    /// The coarse service's wake-up listener.
    /// Takes the queued coarse samples in. Frames at or before `published` are released at
    /// once; beyond the capacity the oldest is released (that frame loses its fallback, not its
    /// refined result).
    pub fn take_in(&mut self, published: Option<u64>) -> Result<(), WireError> {
        self.take_in_at(published, now_ns(), Instant::now())
    }

    /// [`Fallback::take_in`] with the clocks read at receipt given: `wall_ns` (as the
    /// header's capture time) and `mono` (what [`Fallback::next_due`] compares against).
    pub fn take_in_at(
        &mut self,
        published: Option<u64>,
        wall_ns: u64,
        mono: Instant,
    ) -> Result<(), WireError> {
        self.subscriber.clear_events()?;
        while let Some(sample) = self.subscriber.receive()? {
            if published.is_some_and(|p| sample.user_header().sequence <= p) {
                continue;
            }
            let due_wall = sample
                .user_header()
                .capture_ns
                .saturating_add(self.deadline_ns);
            let due = mono + Duration::from_nanos(due_wall.saturating_sub(wall_ns));
            self.held.push_back((sample, due));
            if self.held.len() > self.capacity
                && let Some((old, _)) = self.held.pop_front()
            {
                tracing::debug!(
                    seq = old.user_header().sequence,
                    "coarse fallback released unused (transport.coarse.max-borrowed - 1 held)"
                );
            }
        }
        Ok(())
    }

    /// The oldest held sample if it must go out now: a newer frame `overtaken_by` was
    /// published, or its deadline passed at the monotonic instant `now`.
    pub fn next_due(
        &mut self,
        overtaken_by: Option<u64>,
        now: Instant,
    ) -> Option<TensorSample<CoarseHop>> {
        let (sample, due) = self.held.front()?;
        let overtaken = overtaken_by.is_some_and(|s| sample.user_header().sequence < s);
        if overtaken || *due <= now {
            self.held.pop_front().map(|(sample, _)| sample)
        } else {
            None
        }
    }

    /// Records that `sequence` went out DEGRADED.
    pub fn mark_degraded(&mut self, sequence: u64) {
        if self.degraded.len() == DEGRADED_MEMORY {
            self.degraded.pop_front();
        }
        self.degraded.push_back(sequence);
    }

    /// Whether `sequence` recently went out DEGRADED.
    pub fn was_degraded(&self, sequence: u64) -> bool {
        self.degraded.contains(&sequence)
    }

    /// Releases the held samples of `sequence` and earlier (their frame went out).
    pub fn release_through(&mut self, sequence: u64) {
        while self
            .held
            .front()
            .is_some_and(|(s, _)| s.user_header().sequence <= sequence)
        {
            self.held.pop_front();
        }
    }
}

impl<C: StageCompute> Transform<'_, C> {
    /// Publishes the DEGRADED fallback of every held frame that is due (deadline passed, or
    /// overtaken by `overtaken_by`), oldest first.
    pub fn degrade_due(&mut self, overtaken_by: Option<u64>) -> Result<(), StageError> {
        self.follow_claim();
        let Some(fallback) = &mut self.fallback else {
            return Ok(());
        };
        fallback.take_in(self.live_last)?;
        let now = Instant::now();
        while let Some(coarse) = self
            .fallback
            .as_mut()
            .and_then(|f| f.next_due(overtaken_by, now))
        {
            self.publish_degraded(&coarse)?;
        }
        Ok(())
    }

    /// Live mode with the supervisor's standby: catches up with the output claim. Numbers
    /// claimed beyond this process's last frame went out from the standby (while this process
    /// was stalled, or before it started): they count as published, their refined results
    /// come late, and the next gap starts after them.
    pub fn follow_claim(&mut self) {
        if let Some(next) = self.claim.as_ref().map(|c| c.shared.next()) {
            self.continue_after(next);
        }
    }

    /// Continues after `next` - 1 if that is beyond this process's last frame (see
    /// [`Transform::follow_claim`]).
    fn continue_after(&mut self, next: u64) {
        let own_next = self.live_last.map_or(0, |last| last + 1);
        if next <= own_next {
            return;
        }
        tracing::info!(
            from = own_next,
            to = next,
            "the supervisor's standby published these sequence numbers; continuing after them"
        );
        if let Some(fallback) = &mut self.fallback {
            for seq in own_next.max(next.saturating_sub(DEGRADED_MEMORY as u64))..next {
                fallback.mark_degraded(seq);
            }
            fallback.release_through(next - 1);
        }
        self.live_last = Some(next - 1);
        self.gaps.skip_to(next);
    }

    /// At a frame's receipt: claims every number below `sequence` that nobody claimed yet
    /// (the frame's gap, which decode then tombstones: the gap starts where the claimed range
    /// starts, so the standby's frames are never tombstoned again); `false` when the standby
    /// already published `sequence` (the frame is then late). Always `true` without a claim.
    pub fn reserve_output(&mut self, sequence: u64) -> bool {
        let Some(claim) = &self.claim else {
            return true;
        };
        let shared = &claim.shared;
        match sequence.checked_sub(1) {
            Some(below) if shared.next() <= below => match shared.claim(below) {
                Some(first) => self.continue_after(first),
                None => self.follow_claim(),
            },
            _ => self.follow_claim(),
        }
        !self
            .claim
            .as_ref()
            .is_some_and(|c| c.shared.is_taken(sequence) && c.mine != Some(sequence))
    }

    /// Right before `sequence` goes out: claims it; `false` when the standby published it
    /// meanwhile (this process was stopped while computing it; the result is then late). The
    /// window between the claim and the send is a few instructions, so the output stays in
    /// order. Always `true` without a claim.
    pub fn claim_at_send(&mut self, sequence: u64) -> bool {
        let Some(claim) = &mut self.claim else {
            return true;
        };
        if claim.mine == Some(sequence) {
            return true;
        }
        match claim.shared.claim(sequence) {
            Some(first) => {
                if first < sequence {
                    tracing::debug!(first, seq = sequence, "numbers skipped at send");
                }
                claim.mine = Some(sequence);
                true
            }
            None => {
                tracing::debug!(
                    seq = sequence,
                    "the standby published this frame while it was computed"
                );
                self.follow_claim();
                false
            }
        }
    }

    /// Tells the compute about a frame just before it goes out (decode writes its `.label` and
    /// the manifest row); on a failure the caller drops the frame instead
    /// ([`Transform::drop_unwritten`]).
    pub fn pass_on(
        &mut self,
        header: &FrameHeader,
        output: &[<C::Out as Hop>::Elem],
    ) -> Result<(), ComputeError> {
        self.compute.publishing(header, output)
    }

    /// Publishes a frame's coarse labels as its output, flagged DEGRADED (the one payload copy
    /// of the fallback path: the coarse sample stays the coarse publisher's).
    fn publish_degraded(&mut self, coarse: &TensorSample<CoarseHop>) -> Result<(), StageError> {
        let input = *coarse.user_header();
        if self.live_last.is_some_and(|last| input.sequence <= last)
            || !self.reserve_output(input.sequence)
            || !self.claim_at_send(input.sequence)
        {
            return Ok(());
        }
        self.health.begin_frame()?;
        let index = self.stage.index();
        let mut header = FrameHeader::derive_from(&input);
        header.stage_start_ns[index] = now_ns();
        header.dtype = <C::Out as Hop>::DTYPE as u32;
        self.account_gap(&header)?;
        let bytes = coarse.payload();
        let elem = core::mem::size_of::<<C::Out as Hop>::Elem>();
        let loaned = if input.is_dropped() || !bytes.len().is_multiple_of(elem) {
            None
        } else {
            self.publisher.loan(bytes.len() / elem).ok()
        };
        let Some(mut out) = loaned else {
            if !input.is_dropped() {
                header.mark_dropped(DropReason::Transport);
            }
            tracing::warn!(seq = input.sequence, reason = %header.reason(), "no degraded fallback");
            if self.send_tombstone(&mut header)? {
                self.finish(&header)?;
            }
            if input.is_dropped() {
                return Ok(self.health.forwarded(input.sequence)?);
            }
            return Ok(self.health.dropped(DropReason::Transport)?);
        };
        bytemuck::cast_slice_mut::<_, u8>(out.payload_mut()).copy_from_slice(bytes);
        (header.shape, header.rank) = (input.shape, input.rank);
        header.flags |= flags::DEGRADED;
        header.stage_end_ns[index] = now_ns();
        if self.checksum {
            header.seal_checksum(bytes);
        }
        if let Err(err) = self.pass_on(&header, out.payload()) {
            drop(out);
            self.drop_unwritten(header, err)?;
            return Ok(());
        }
        *out.user_header_mut() = header;
        self.publisher.send_quiet(out)?;
        if let Some(fallback) = &mut self.fallback {
            fallback.mark_degraded(input.sequence);
        }
        tracing::info!(
            seq = input.sequence,
            "frame deadline missed: coarse labels published DEGRADED"
        );
        self.health
            .published(input.sequence, true, header.capture_ns)?;
        self.finish(&header)
    }
}

#[cfg(test)]
mod tests {
    use flowssc_wire::{
        FrameHeader, TensorPublisher, TransportConfig, create_node, open_tensor_service,
        release_namespace,
    };

    use super::*;

    fn send(publisher: &TensorPublisher<CoarseHop>, sequence: u64, capture_ns: u64) {
        let mut sample = publisher.loan(4).unwrap();
        sample.payload_mut().fill(sequence as u8);
        *sample.user_header_mut() = FrameHeader {
            sequence,
            capture_ns,
            ..FrameHeader::default()
        };
        publisher.send(sample).unwrap();
    }

    #[test]
    fn due_frames_come_out_oldest_first_and_published_ones_are_released() {
        let mut transport = TransportConfig {
            prefix: format!("fsd{}_", std::process::id()),
            ..TransportConfig::default()
        };
        transport.coarse.max_len = 4;
        transport.coarse.buffer_size = 8;
        transport.coarse.max_borrowed = 3;
        {
            let node = create_node(&transport, "degrade-test").unwrap();
            let service = open_tensor_service::<CoarseHop>(&node, &transport).unwrap();
            let publisher = service.publisher().unwrap();
            let subscriber = service.subscriber().unwrap();
            let mut fallback = Fallback::new(&subscriber, 3, Duration::from_nanos(100));
            let seq = |s: Option<TensorSample<CoarseHop>>| s.map(|s| s.user_header().sequence);
            // Captured at 1000, 1010, ...; 0 and 1 are already out; two are held, so 4 pushes
            // 2 out and 5 pushes 3 out.
            for seq in 0..6 {
                send(&publisher, seq, 1000 + 10 * seq);
            }
            // Received at wall time 1000, monotonic instant `base`: frame s is due at
            // base + 100 + 10 s ns.
            let base = Instant::now();
            let at = |ns: u64| base + Duration::from_nanos(ns);
            fallback.take_in_at(Some(1), 1000, base).unwrap();
            assert_eq!(
                seq(fallback.next_due(None, at(135))),
                None,
                "4 is due at 140"
            );
            assert_eq!(seq(fallback.next_due(Some(5), base)), Some(4), "overtaken");
            assert_eq!(seq(fallback.next_due(Some(5), base)), None);
            assert_eq!(seq(fallback.next_due(None, at(150))), Some(5));
            send(&publisher, 6, 1060);
            send(&publisher, 7, 1070);
            fallback.take_in_at(None, 1000, base).unwrap();
            fallback.release_through(6);
            assert_eq!(seq(fallback.next_due(None, at(1 << 40))), Some(7));
            assert_eq!(seq(fallback.next_due(None, at(1 << 40))), None);
            // The held sample is the coarse payload itself; once received, only the monotonic
            // instant decides (no later wall-clock reading is consulted).
            send(&publisher, 8, 1000);
            fallback.take_in_at(Some(7), 1000, base).unwrap();
            assert_eq!(seq(fallback.next_due(None, at(99))), None);
            let eight = fallback.next_due(None, at(100)).unwrap();
            assert_eq!(eight.payload(), &[8; 4]);
        }
        release_namespace(&transport).unwrap();
    }
}
