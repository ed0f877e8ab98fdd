//! The trust boundary of a stage's input: every received header is checked before the payload
//! is touched. A header of another wire version or dtype, a shape beyond the hop's bounds
//! (checked arithmetic), a payload of another length than its shape, a bad or (with
//! `flow.checksum`) missing checksum, a frame of another model, or a sequence number beyond
//! [`MAX_SEQUENCE`] is refused with a reason ([`DropReason::BadHeader`] or
//! [`DropReason::ForeignModel`]); the runtime turns it into a counted tombstone, never a panic.

use flowssc_wire::{
    DType, DropReason, FrameHeader, HEADER_VERSION, MAX_RANK, MAX_SEQUENCE, MODEL_ID_LEN,
};

/// Why a received header was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HeaderFault {
    /// The wire version is not this build's.
    #[error("header version {found}, expected {HEADER_VERSION}")]
    Version {
        /// The header's version.
        found: u32,
    },
    /// The payload dtype is not the hop's.
    #[error("dtype code {found}, expected {expected} ({expected_name:?})")]
    Dtype {
        /// The header's dtype code.
        found: u32,
        /// The hop's code.
        expected: u32,
        /// The hop's dtype.
        expected_name: DType,
    },
    /// The shape's rank is above [`MAX_RANK`] or its element count overflows or exceeds the
    /// hop's `max-len`.
    #[error(
        "shape {shape:?} of rank {rank}: expected rank <= {MAX_RANK} and at most {max_len} elements (the hop's max-len)"
    )]
    Shape {
        /// The header's rank.
        rank: u32,
        /// The header's shape (all slots).
        shape: Vec<u32>,
        /// The hop's bound.
        max_len: usize,
    },
    /// The payload holds another number of elements than the shape describes.
    #[error("payload of {found} elements, the header's shape describes {expected}")]
    Length {
        /// Elements the shape describes.
        expected: u64,
        /// Elements received.
        found: usize,
    },
    /// The payload does not match its checksum.
    #[error("payload checksum mismatch")]
    Checksum,
    /// `flow.checksum = true` and the frame carries none.
    #[error("no payload checksum, expected one (flow.checksum = true)")]
    ChecksumMissing,
    /// The sequence number is beyond the wire's bound.
    #[error("sequence number {0}, expected at most {MAX_SEQUENCE}")]
    Sequence(u64),
    /// The frame was computed by another model.
    #[error("model id {found}, expected this stage's {expected}")]
    Model {
        /// The header's model id (hex, first 8 bytes).
        found: String,
        /// The stage's own (hex, first 8 bytes).
        expected: String,
    },
}

impl HeaderFault {
    /// The drop reason a refusal is counted under.
    pub fn reason(&self) -> DropReason {
        match self {
            HeaderFault::Model { .. } => DropReason::ForeignModel,
            _ => DropReason::BadHeader,
        }
    }
}

/// What a stage accepts on its input hop.
#[derive(Debug, Clone, Copy)]
pub struct Admission {
    /// The hop's dtype.
    pub dtype: DType,
    /// The hop's `max-len` (elements).
    pub max_len: usize,
    /// The model id frames must carry (`None`: any, e.g. camera images).
    pub model_id: Option<[u8; MODEL_ID_LEN]>,
    /// `flow.checksum`: every frame with a payload must carry a checksum.
    pub checksum_required: bool,
}

fn short_hex(id: &[u8; MODEL_ID_LEN]) -> String {
    id[..8].iter().map(|b| format!("{b:02x}")).collect()
}

impl Admission {
    /// Checks `header` and its `payload` (`elements` elements of the hop's dtype) before any
    /// use. A tombstone (DROPPED, no payload) is checked for version, dtype and sequence only:
    /// it carries no shape, and a stage that failed a frame stamps no model id.
    pub fn check(
        &self,
        header: &FrameHeader,
        payload: &[u8],
        elements: usize,
    ) -> Result<(), HeaderFault> {
        if header.version != HEADER_VERSION {
            return Err(HeaderFault::Version {
                found: header.version,
            });
        }
        if header.sequence > MAX_SEQUENCE {
            return Err(HeaderFault::Sequence(header.sequence));
        }
        if header.dtype != self.dtype as u32 {
            return Err(HeaderFault::Dtype {
                found: header.dtype,
                expected: self.dtype as u32,
                expected_name: self.dtype,
            });
        }
        if header.is_dropped() && elements == 0 {
            return Ok(());
        }
        let count = header
            .checked_element_count()
            .filter(|&n| n <= self.max_len as u64)
            .ok_or_else(|| HeaderFault::Shape {
                rank: header.rank,
                shape: header.shape.to_vec(),
                max_len: self.max_len,
            })?;
        if count != elements as u64 {
            return Err(HeaderFault::Length {
                expected: count,
                found: elements,
            });
        }
        match header.verify_checksum(payload) {
            Some(false) => return Err(HeaderFault::Checksum),
            None if self.checksum_required => return Err(HeaderFault::ChecksumMissing),
            _ => {}
        }
        if let Some(own) = &self.model_id
            && header.model_id != *own
        {
            return Err(HeaderFault::Model {
                found: short_hex(&header.model_id),
                expected: short_hex(own),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowssc_wire::flags;

    const OWN: [u8; MODEL_ID_LEN] = [7; MODEL_ID_LEN];

    fn admission() -> Admission {
        Admission {
            dtype: DType::U8,
            max_len: 64,
            model_id: Some(OWN),
            checksum_required: false,
        }
    }

    fn good(payload: &[u8]) -> FrameHeader {
        let mut h = FrameHeader {
            dtype: DType::U8 as u32,
            model_id: OWN,
            ..FrameHeader::default()
        };
        assert!(h.set_shape(&[payload.len()]));
        h.seal_checksum(payload);
        h
    }

    #[test]
    fn a_good_header_passes_and_every_hostile_field_is_refused_with_its_reason() {
        let a = admission();
        let payload = [1u8; 16];
        assert_eq!(a.check(&good(&payload), &payload, 16), Ok(()));

        let fault = |edit: &dyn Fn(&mut FrameHeader), elements: usize| {
            let mut h = good(&payload);
            edit(&mut h);
            a.check(&h, &payload[..elements.min(16)], elements)
                .unwrap_err()
        };
        let version = fault(&|h| h.version = 99, 16);
        assert_eq!(version, HeaderFault::Version { found: 99 });
        assert!(matches!(
            fault(&|h| h.dtype = DType::F32 as u32, 16),
            HeaderFault::Dtype { .. }
        ));
        let huge = fault(
            &|h| {
                h.rank = MAX_RANK as u32;
                h.shape = [u32::MAX; MAX_RANK];
            },
            16,
        );
        assert!(matches!(huge, HeaderFault::Shape { .. }), "{huge}");
        assert!(matches!(
            fault(&|h| h.rank = 200, 16),
            HeaderFault::Shape { .. }
        ));
        assert!(matches!(
            fault(&|h| assert!(h.set_shape(&[65])), 16),
            HeaderFault::Shape { .. }
        ));
        assert_eq!(
            fault(&|_| {}, 15),
            HeaderFault::Length {
                expected: 16,
                found: 15
            }
        );
        assert_eq!(fault(&|h| h.checksum ^= 1, 16), HeaderFault::Checksum);
        assert_eq!(
            fault(&|h| h.sequence = 1 << 62, 16),
            HeaderFault::Sequence(1 << 62)
        );
        let foreign = fault(&|h| h.model_id = [9; MODEL_ID_LEN], 16);
        assert_eq!(foreign.reason(), DropReason::ForeignModel);
        assert!(
            foreign.to_string().contains("0909090909090909"),
            "{foreign}"
        );
        for f in [version, huge] {
            assert_eq!(f.reason(), DropReason::BadHeader);
        }
    }

    #[test]
    fn checksums_are_required_when_configured_and_tombstones_need_no_shape() {
        let mut a = admission();
        a.checksum_required = true;
        let payload = [3u8; 8];
        let mut h = good(&payload);
        h.flags &= !flags::CHECKSUM;
        assert_eq!(a.check(&h, &payload, 8), Err(HeaderFault::ChecksumMissing));

        let mut tomb = FrameHeader {
            dtype: DType::U8 as u32,
            ..FrameHeader::default()
        };
        tomb.mark_dropped(DropReason::Compute);
        assert_eq!(a.check(&tomb, &[], 0), Ok(()));
        tomb.version = 0;
        assert!(a.check(&tomb, &[], 0).is_err());
    }
}
