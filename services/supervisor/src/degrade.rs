//! Live-mode deadline fallback at the last stage (`flow.frame-deadline`): decode also
//! subscribes to the coarse service and holds the coarse samples of the frames in flight,
//! borrowed in place (at most `transport.coarse.max-borrowed`, no copies). A frame whose refined
//! labels are not out by capture time + deadline, or that a newer refined frame overtook (so
//! refine lost it, e.g. when it was stalled or restarted), goes out as its coarse labels flagged
//! DEGRADED: a consumer always gets a grid.

use std::collections::VecDeque;
use std::time::Duration;

use flowssc_wire::{CoarseHop, TensorSample, TensorSubscriber, WireError};

/// The held coarse samples of the frames decode has not published yet.
pub(crate) struct Fallback<'a> {
    subscriber: &'a TensorSubscriber<CoarseHop>,
    held: VecDeque<TensorSample<CoarseHop>>,
    capacity: usize,
    deadline_ns: u64,
}

impl<'a> Fallback<'a> {
    /// Holds at most `capacity` samples of `subscriber` (its service's max-borrowed); a frame
    /// is due `deadline` after its capture.
    pub(crate) fn new(
        subscriber: &'a TensorSubscriber<CoarseHop>,
        capacity: usize,
        deadline: Duration,
    ) -> Self {
        Self {
            subscriber,
            held: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
            deadline_ns: u64::try_from(deadline.as_nanos()).unwrap_or(u64::MAX),
        }
    }

    /// The coarse service's wake-up listener.
    /// Takes the queued coarse samples in. Frames at or before `published` are released at
    /// once; when `capacity` samples are held, the oldest is released first (that frame loses
    /// its fallback, not its refined result).
    pub(crate) fn take_in(&mut self, published: Option<u64>) -> Result<(), WireError> {
        self.subscriber.clear_events()?;
        while let Some(sample) = self.subscriber.receive()? {
            if published.is_some_and(|p| sample.user_header().sequence <= p) {
                continue;
            }
            if self.held.len() == self.capacity
                && let Some(old) = self.held.pop_front()
            {
                tracing::debug!(
                    seq = old.user_header().sequence,
                    "coarse fallback released unused (transport.coarse.max-borrowed held)"
                );
            }
            self.held.push_back(sample);
        }
        Ok(())
    }

    /// The oldest held sample if it must go out now: a newer frame `overtaken_by` was
    /// published, or its deadline passed at `now_ns`.
    pub(crate) fn next_due(
        &mut self,
        overtaken_by: Option<u64>,
        now_ns: u64,
    ) -> Option<TensorSample<CoarseHop>> {
        let header = self.held.front()?.user_header();
        let overtaken = overtaken_by.is_some_and(|s| header.sequence < s);
        let late = header.capture_ns.saturating_add(self.deadline_ns) <= now_ns;
        if overtaken || late {
            self.held.pop_front()
        } else {
            None
        }
    }

    /// Releases the held samples of `sequence` and earlier (their frame went out).
    pub(crate) fn release_through(&mut self, sequence: u64) {
        while self
            .held
            .front()
            .is_some_and(|s| s.user_header().sequence <= sequence)
        {
            self.held.pop_front();
        }
    }
}
