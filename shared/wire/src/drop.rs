//! Why a frame was dropped: a stable code carried in the
//! [`FrameHeader::drop_reason`](crate::FrameHeader::drop_reason) of a tombstone sample and
//! counted per reason in every [`Heartbeat`](crate::Heartbeat).

/// Number of [`DropReason`] codes, [`DropReason::None`] included: the length of the per-reason
/// counter arrays.
pub const DROP_REASONS: usize = 14;

/// Why a frame did not produce a (possibly degraded) grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum DropReason {
    /// Not dropped.
    None = 0,
    /// Unreadable, truncated or corrupt image file.
    SourceRead = 1,
    /// Image of the wrong size.
    ImageShape = 2,
    /// Missing or bad calibration.
    Calibration = 3,
    /// External coarse file missing, of the wrong size or with unknown ids.
    CoarseInput = 4,
    /// Any other compute failure.
    Compute = 5,
    /// Live mode: superseded by a newer frame (latest-frame-wins gap).
    Overload = 6,
    /// The result came after its DEGRADED fallback was already published.
    Late = 7,
    /// Loaning or sending a sample failed.
    Transport = 8,
    /// Live mode: lost inside a stage process that died or was restarted (in its queue or in
    /// flight, or sent while it was down).
    Restart = 9,
    /// The frame's output file (`.label`, manifest row) could not be written: a full or
    /// read-only disk. The frame is not counted as out.
    Write = 10,
    /// The received header cannot be trusted: wrong version or dtype, a shape beyond the
    /// hop's bounds, a payload of another length than the shape, a bad or missing checksum,
    /// or a sequence number beyond [`MAX_SEQUENCE`](crate::MAX_SEQUENCE).
    BadHeader = 11,
    /// The frame was computed by another model (its `model_id` is not the stage's own).
    ForeignModel = 12,
    /// Dataset mode: the frame crashed its stage `supervisor.poison-after` times and is
    /// quarantined (sent on as a tombstone) so the run goes on.
    Poison = 13,
}

impl DropReason {
    /// Every reason, in code order ([`DropReason::None`] first).
    pub const ALL: [DropReason; DROP_REASONS] = [
        Self::None,
        Self::SourceRead,
        Self::ImageShape,
        Self::Calibration,
        Self::CoarseInput,
        Self::Compute,
        Self::Overload,
        Self::Late,
        Self::Transport,
        Self::Restart,
        Self::Write,
        Self::BadHeader,
        Self::ForeignModel,
        Self::Poison,
    ];

    /// The wire code (index into per-reason counters).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The reason of a wire code, `None` (the Option) for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// Kebab-case name, as in logs, reports and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::SourceRead => "source-read",
            Self::ImageShape => "image-shape",
            Self::Calibration => "calibration",
            Self::CoarseInput => "coarse-input",
            Self::Compute => "compute",
            Self::Overload => "overload",
            Self::Late => "late",
            Self::Transport => "transport",
            Self::Restart => "restart",
            Self::Write => "write",
            Self::BadHeader => "bad-header",
            Self::ForeignModel => "foreign-model",
            Self::Poison => "poison",
        }
    }

    /// Whether a count of this reason is a lost frame: every reason but [`DropReason::None`]
    /// and [`DropReason::Late`] (a late refined result whose frame already went out DEGRADED,
    /// so the frame itself is delivered).
    pub fn is_frame_loss(self) -> bool {
        !matches!(self, Self::None | Self::Late)
    }
}

/// Per-reason counts as text, "source-read 1, late 2" ("none" when all are 0): the form of the
/// run report and of `infer`'s summary.
pub fn reason_counts_text(counts: &[u64; DROP_REASONS]) -> String {
    let parts: Vec<String> = DropReason::ALL
        .iter()
        .zip(counts)
        .filter(|&(_, &n)| n > 0)
        .map(|(r, n)| format!("{r} {n}"))
        .collect();
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", ")
    }
}

impl core::fmt::Display for DropReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_index_the_counters() {
        for (i, r) in DropReason::ALL.iter().enumerate() {
            assert_eq!(r.code() as usize, i);
            assert_eq!(DropReason::from_code(r.code()), Some(*r));
        }
        assert_eq!(DropReason::from_code(DROP_REASONS as u32), None);
        assert_eq!(DropReason::from_code(u32::MAX), None);
    }

    #[test]
    fn names_are_distinct_kebab_case() {
        let names: std::collections::BTreeSet<_> =
            DropReason::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names.len(), DROP_REASONS);
        assert!(
            names
                .iter()
                .all(|n| n.chars().all(|c| c.is_ascii_lowercase() || c == '-'))
        );
        assert_eq!(DropReason::Late.to_string(), "late");
        assert_eq!(DropReason::Restart.to_string(), "restart");
    }

    #[test]
    fn only_real_reasons_but_late_are_frame_losses() {
        let losses: Vec<_> = DropReason::ALL
            .into_iter()
            .filter(|r| !r.is_frame_loss())
            .collect();
        assert_eq!(losses, [DropReason::None, DropReason::Late]);
    }

    #[test]
    fn a_tombstone_is_a_zero_length_loan_that_arrives_with_its_reason() {
        use crate::{CoarseHop, FrameHeader, TransportConfig, create_node, open_tensor_service};
        let mut transport = TransportConfig {
            prefix: format!("fwd{}_", std::process::id()),
            ..TransportConfig::default()
        };
        transport.coarse.max_len = 64;
        {
            let node = create_node(&transport, "drop-test").unwrap();
            let service = open_tensor_service::<CoarseHop>(&node, &transport).unwrap();
            let publisher = service.publisher().unwrap();
            let subscriber = service.subscriber().unwrap();
            let mut sample = publisher.loan(0).unwrap();
            let mut header = FrameHeader {
                sequence: 7,
                ..FrameHeader::default()
            };
            header.mark_dropped(DropReason::CoarseInput);
            *sample.user_header_mut() = header;
            assert_eq!(publisher.send(sample).unwrap(), 1);
            let got = subscriber.receive().unwrap().expect("the tombstone");
            assert!(got.payload().is_empty());
            assert_eq!(got.user_header().sequence, 7);
            assert_eq!(got.user_header().reason(), DropReason::CoarseInput);
        }
        crate::release_namespace(&transport).unwrap();
    }
}
