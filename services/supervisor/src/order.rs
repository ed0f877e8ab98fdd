//! Dataset-mode ordering at the last stage: publish each sequence number once, in order, even
//! when frames are lost and re-sent around a stage restart.

/// Decides which input frames the last stage publishes in dataset mode.
#[derive(Debug, Default, Clone)]
pub struct OrderGate {
    last: Option<u64>,
}

impl OrderGate {
    /// Whether the frame `sequence` (sent while `ack_floor` was ingest's oldest unfinished
    /// frame) is the next one to publish. A fresh gate starts at the frame ingest was waiting
    /// for; afterwards only `last + 1` passes, so gaps wait for the re-sent frame and earlier
    /// duplicates are dropped.
    pub fn admits(&self, sequence: u64, ack_floor: u64) -> bool {
        match self.last {
            Some(last) => sequence == last + 1,
            None => sequence == ack_floor,
        }
    }

    /// The last published sequence number, if any.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// Records that `sequence` was published.
    pub fn published(&mut self, sequence: u64) {
        self.last = Some(sequence);
    }
}

/// Live-mode gap counting: frames lost between consecutive received sequence numbers.
#[derive(Debug, Default, Clone)]
pub struct GapCounter {
    last: Option<u64>,
}

impl GapCounter {
    /// Frames skipped before `sequence` (0 for the first frame, a repeat or a restart of ingest).
    pub fn observe(&mut self, sequence: u64) -> u64 {
        let gap = match self.last {
            Some(last) if sequence > last => sequence - last - 1,
            _ => 0,
        };
        self.last = Some(sequence);
        gap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_frames_pass_and_gaps_wait_for_the_resend() {
        let mut g = OrderGate::default();
        assert!(!g.admits(1, 0), "a fresh gate waits for the ack floor");
        assert!(g.admits(0, 0));
        g.published(0);
        assert!(g.admits(1, 0));
        g.published(1);
        // Frame 2 lost; 3 and 4 arrive first and are refused.
        assert!(!g.admits(3, 1));
        assert!(!g.admits(4, 1));
        // The re-sent 2, 3, 4 pass; a late duplicate of 3 does not.
        assert!(g.admits(2, 2));
        g.published(2);
        assert!(g.admits(3, 2));
        g.published(3);
        assert!(!g.admits(3, 2));
        assert!(!g.admits(1, 1));
    }

    #[test]
    fn gaps_are_counted() {
        let mut c = GapCounter::default();
        assert_eq!(c.observe(5), 0);
        assert_eq!(c.observe(6), 0);
        assert_eq!(c.observe(9), 2);
        assert_eq!(c.observe(3), 0);
    }
}
