//! Ordering and accounting at the last stage. Dataset mode: publish each sequence number once,
//! in order, even when frames are lost and re-sent around a stage restart. Live mode: count
//! every sequence number that never arrived, with its reason.

use std::ops::Range;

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

/// Why the sequence numbers between two frames the last stage published never arrived: the
/// part a restarted stage vanished (`restart`) and the rest (`overload`, latest-frame-wins
/// overflow on a hop). Each range may be empty; `overload` comes first.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Gap {
    /// Superseded frames (reason `overload`).
    pub overload: Range<u64>,
    /// Frames lost inside a stage that died or was restarted (reason `restart`).
    pub restart: Range<u64>,
}

impl Gap {
    /// Frames in the gap.
    pub fn len(&self) -> u64 {
        (self.overload.end - self.overload.start) + (self.restart.end - self.restart.start)
    }

    /// Whether no frame is missing.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The reasons of the `skipped` numbers before a frame that carries the restart hint
    /// `restart_from` (its own sequence number when none): numbers from the hint on were lost
    /// inside a restarted stage (`restart`), earlier ones were superseded (`overload`).
    pub fn split(skipped: Range<u64>, restart_from: u64) -> Self {
        let (start, end) = (skipped.start, skipped.end.max(skipped.start));
        let at = restart_from.clamp(start, end);
        Self {
            overload: start..at,
            restart: at..end,
        }
    }
}

/// Live-mode accounting at the last stage, which publishes increasing sequence numbers only:
/// every sequence number it skips is counted once, as `overload` or `restart`.
///
/// A stage restarted in live mode marks the first frame it publishes with the start of the
/// range its restart vanished (`FrameHeader::ack_floor`, else equal to the frame's sequence):
/// skipped numbers from that hint on are `restart`, earlier ones `overload`.
#[derive(Debug, Default, Clone)]
pub struct GapCounter {
    /// The next sequence number expected.
    next: u64,
    /// A restarted last stage: the first number its predecessor did not publish (its first gap
    /// is all `restart`).
    resumed_at: Option<u64>,
}

impl GapCounter {
    /// The counter of a restarted last stage whose predecessor published every sequence
    /// number before `next` (the supervisor's resume hint).
    pub fn resumed(next: u64) -> Self {
        Self {
            next,
            resumed_at: Some(next),
        }
    }

    /// The sequence number after the last one published (0 before the first).
    pub fn next(&self) -> u64 {
        self.next
    }

    /// The frames skipped before `sequence`, which carries the restart hint `restart_from`
    /// (its own sequence number when none); nothing for a repeat or an older frame.
    pub fn observe(&mut self, sequence: u64, restart_from: u64) -> Gap {
        if sequence < self.next {
            return Gap::default();
        }
        let hint = match self.resumed_at.take() {
            Some(own) => own.min(restart_from),
            None => restart_from,
        };
        let gap = Gap::split(self.next..sequence, hint);
        self.next = sequence + 1;
        gap
    }

    /// Every number below `next` went out from another publisher (the supervisor's standby,
    /// which tombstoned what it skipped itself): the next gap starts at `next`. A restarted
    /// last stage whose first gap is still to come keeps counting that gap from `next` on as
    /// `restart` (its frames were lost with the old process); any other stage's next gap is
    /// `overload` unless the frame after it carries a restart hint.
    pub fn skip_to(&mut self, next: u64) {
        if next <= self.next {
            return;
        }
        self.next = next;
        if let Some(own) = &mut self.resumed_at {
            *own = (*own).max(next);
        }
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
    fn gaps_are_overload_unless_a_restart_hint_covers_them() {
        let mut c = GapCounter::default();
        assert!(c.observe(0, 0).is_empty());
        assert!(c.observe(1, 1).is_empty());
        let g = c.observe(4, 4);
        assert_eq!((g.overload, g.restart.is_empty()), (2..4, true));
        // A restarted stage vanished 7..10; 5 and 6 were superseded before.
        let g = c.observe(10, 7);
        assert_eq!((g.overload, g.restart), (5..7, 7..10));
        // A hint older than what was published covers only the skipped numbers.
        let g = c.observe(12, 3);
        assert_eq!((g.overload.is_empty(), g.restart), (true, 11..12));
        assert!(c.observe(12, 12).is_empty(), "a repeat");
        assert!(c.observe(9, 9).is_empty(), "an older frame");
        assert_eq!(c.next(), 13);
        // Nothing before the first frame arrived: lost, counted.
        assert_eq!(GapCounter::default().observe(3, 3).overload, 0..3);
    }

    #[test]
    fn a_restarted_last_stage_counts_its_first_gap_as_restart() {
        let mut c = GapCounter::resumed(20);
        assert_eq!(
            c.observe(19, 19),
            Gap::default(),
            "published by the predecessor"
        );
        let g = c.observe(25, 25);
        assert_eq!((g.overload.is_empty(), g.restart), (true, 20..25));
        assert_eq!(
            c.observe(28, 28).overload,
            26..28,
            "later gaps: overload again"
        );
        let mut c = GapCounter::resumed(20);
        assert!(c.observe(20, 20).is_empty());
    }

    #[test]
    fn a_split_puts_numbers_from_the_restart_hint_on_as_restart() {
        let g = Gap::split(3..9, 9);
        assert_eq!((g.overload, g.restart.is_empty()), (3..9, true), "no hint");
        assert_eq!(
            Gap::split(3..9, 5),
            Gap {
                overload: 3..5,
                restart: 5..9
            }
        );
        let g = Gap::split(3..9, 0);
        assert_eq!(
            (g.overload.is_empty(), g.restart),
            (true, 3..9),
            "hint before"
        );
        assert!(Gap::split(4..4, 2).is_empty());
        assert!(Gap::split(4..4, 7).is_empty());
    }

    #[test]
    fn after_the_standby_a_stalled_stage_counts_overload_and_a_restarted_one_restart() {
        // A stalled decode (never restarted) caught up with the standby's claim at 10: its
        // next gap is superseded frames, not a restart.
        let mut c = GapCounter::default();
        assert!(c.observe(0, 0).is_empty());
        c.skip_to(10);
        assert_eq!(c.next(), 10);
        let g = c.observe(13, 13);
        assert_eq!((g.overload, g.restart.is_empty()), (10..13, true));
        // ... unless the frame carries a restart hint of an upstream stage.
        c.skip_to(20);
        assert_eq!(
            c.observe(24, 22),
            Gap {
                overload: 20..22,
                restart: 22..24
            }
        );
        // A restarted decode (resumed at 5) whose lost frames the standby covered up to 8:
        // what its first gap still misses from 8 on was lost with the old process.
        let mut r = GapCounter::resumed(5);
        r.skip_to(8);
        let g = r.observe(11, 11);
        assert_eq!((g.overload.is_empty(), g.restart), (true, 8..11));
        assert_eq!(r.observe(14, 14).overload, 12..14, "later gaps: overload");
        // Catching up to an older claim changes nothing.
        let mut s = GapCounter::resumed(30);
        s.skip_to(12);
        assert_eq!((s.next(), s.observe(33, 33).restart), (30, 30..33));
        // The restart of a resumed stage already counted: a later standby episode is overload.
        let mut t = GapCounter::resumed(5);
        assert!(t.observe(5, 5).is_empty());
        t.skip_to(9);
        assert_eq!(t.observe(10, 10).overload, 9..10);
    }
}
