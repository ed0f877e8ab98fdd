//! The frame header every tensor sample carries (`flowssc.FrameHeaderV1`).

use iceoryx2::prelude::ZeroCopySend;

use crate::checksum::fnv1a64;
use crate::drop::DropReason;
use crate::stage::STAGE_COUNT;

/// Version written into [`FrameHeader::version`]; bump with the type name on any layout change.
pub const HEADER_VERSION: u32 = 1;
/// Largest tensor rank a header can describe.
pub const MAX_RANK: usize = 6;
/// Bytes of the model/weights identity (e.g. a truncated SHA-256 of the weights file).
pub const MODEL_ID_LEN: usize = 32;
/// Largest sequence number a stage accepts (2^53: at 1 kHz, 285,000 years of frames); a
/// header beyond it is refused, so no gap arithmetic near `u64::MAX` can wrap.
pub const MAX_SEQUENCE: u64 = 1 << 53;

/// Element type of a payload, as a stable code on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DType {
    /// Unsigned 8-bit integers (label grids).
    U8 = 1,
    /// Unsigned 16-bit integers.
    U16 = 2,
    /// 32-bit IEEE floats (images, latents).
    F32 = 3,
}

impl DType {
    /// The dtype for a wire code, `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::U8),
            2 => Some(Self::U16),
            3 => Some(Self::F32),
            _ => None,
        }
    }
}

/// Bits of [`FrameHeader::flags`].
pub mod flags {
    /// The frame missed a deadline and carries a fallback (e.g. the coarse grid).
    pub const DEGRADED: u32 = 1 << 0;
    /// [`FrameHeader::checksum`](super::FrameHeader::checksum) is set.
    pub const CHECKSUM: u32 = 1 << 1;
    /// The frame was sent again after a stage restart (dataset-mode replay).
    pub const REPLAYED: u32 = 1 << 2;
    /// The frame is the last one of a finite source.
    pub const LAST: u32 = 1 << 3;
    /// A header-only tombstone (payload length 0, shape `[0]`: rank 1, no elements, at every
    /// stage): the frame was dropped for
    /// [`FrameHeader::drop_reason`](super::FrameHeader::drop_reason); later stages forward it
    /// without computing, so every sequence number reaches the output exactly once. It keeps the
    /// frame's identity (frame id, scene, sequence, timestamps).
    pub const DROPPED: u32 = 1 << 4;
}

/// Header of every tensor sample. Plain `#[repr(C)]` data, no padding: fields are ordered by
/// size (u64s, then u32s, then bytes), so a C `struct` or Python `ctypes.Structure` with the same
/// fields in the same order reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("flowssc.FrameHeaderV1")]
pub struct FrameHeader {
    /// Frame id within its scene (e.g. the KITTI frame number).
    pub frame_id: u64,
    /// Ingest's sequence number: 0, 1, 2, ... in send order, the same for a replayed frame.
    pub sequence: u64,
    /// Dataset mode: the oldest sequence number ingest had not yet seen completed when it sent
    /// this frame (keeps the output in order after restarts). Live mode: the frame's own
    /// sequence number, or, on the first frame a restarted stage publishes, the first number
    /// its predecessor did not publish (the numbers from there to this frame vanished with the
    /// restart: decode counts them as `restart`).
    pub ack_floor: u64,
    /// Capture (or read) time, nanoseconds since the Unix epoch.
    pub capture_ns: u64,
    /// Per-stage start times, ns since the Unix epoch, indexed by [`Stage`](crate::Stage); 0 = not run.
    pub stage_start_ns: [u64; STAGE_COUNT],
    /// Per-stage end times, ns since the Unix epoch, indexed by [`Stage`](crate::Stage); 0 = not run.
    pub stage_end_ns: [u64; STAGE_COUNT],
    /// FNV-1a 64 of the payload bytes, valid when [`flags::CHECKSUM`] is set.
    pub checksum: u64,
    /// Header layout version, [`HEADER_VERSION`].
    pub version: u32,
    /// Scene (KITTI sequence) number.
    pub scene: u32,
    /// Payload element type, a [`DType`] code.
    pub dtype: u32,
    /// Number of valid entries in [`FrameHeader::shape`].
    pub rank: u32,
    /// Tensor shape, outermost first; entries past `rank` are 0.
    pub shape: [u32; MAX_RANK],
    /// Bitfield of [`flags`].
    pub flags: u32,
    /// A [`DropReason`] code; 0 ([`DropReason::None`]) unless [`flags::DROPPED`] is set.
    pub drop_reason: u32,
    /// Identity of the model/weights that produced the payload (all zeros when none).
    pub model_id: [u8; MODEL_ID_LEN],
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            frame_id: 0,
            sequence: 0,
            ack_floor: 0,
            capture_ns: 0,
            stage_start_ns: [0; STAGE_COUNT],
            stage_end_ns: [0; STAGE_COUNT],
            checksum: 0,
            version: HEADER_VERSION,
            scene: 0,
            dtype: 0,
            rank: 0,
            shape: [0; MAX_RANK],
            flags: 0,
            drop_reason: 0,
            model_id: [0; MODEL_ID_LEN],
        }
    }
}

impl FrameHeader {
    /// Sets `shape`/`rank`; returns `false` (and leaves the header unchanged) when the rank
    /// exceeds [`MAX_RANK`] or a dimension does not fit `u32`.
    pub fn set_shape(&mut self, dims: &[usize]) -> bool {
        if dims.len() > MAX_RANK || dims.iter().any(|&d| u32::try_from(d).is_err()) {
            return false;
        }
        self.shape = [0; MAX_RANK];
        for (slot, &d) in self.shape.iter_mut().zip(dims) {
            *slot = d as u32;
        }
        self.rank = dims.len() as u32;
        true
    }

    /// The valid part of `shape`.
    pub fn dims(&self) -> &[u32] {
        &self.shape[..(self.rank as usize).min(MAX_RANK)]
    }

    /// Number of elements the shape describes (1 for rank 0), saturating at `u64::MAX` for a
    /// shape no payload can have (see [`FrameHeader::checked_element_count`]).
    pub fn element_count(&self) -> u64 {
        self.checked_element_count().unwrap_or(u64::MAX)
    }

    /// Number of elements the shape describes, `None` when the rank exceeds [`MAX_RANK`] or
    /// the product overflows (a header no stage may trust).
    pub fn checked_element_count(&self) -> Option<u64> {
        if self.rank as usize > MAX_RANK {
            return None;
        }
        self.dims()
            .iter()
            .try_fold(1u64, |n, &d| n.checked_mul(u64::from(d)))
    }

    /// Whether a flag bit from [`flags`] is set.
    pub fn has_flag(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    /// Computes the payload checksum, stores it and sets [`flags::CHECKSUM`].
    pub fn seal_checksum(&mut self, payload: &[u8]) {
        self.checksum = fnv1a64(payload);
        self.flags |= flags::CHECKSUM;
    }

    /// `None` when no checksum is set, otherwise whether `payload` matches it.
    pub fn verify_checksum(&self, payload: &[u8]) -> Option<bool> {
        self.has_flag(flags::CHECKSUM)
            .then(|| fnv1a64(payload) == self.checksum)
    }

    /// Whether this is a tombstone ([`flags::DROPPED`]).
    pub fn is_dropped(&self) -> bool {
        self.has_flag(flags::DROPPED)
    }

    /// The drop reason of a tombstone ([`DropReason::None`] otherwise or for an unknown code).
    pub fn reason(&self) -> DropReason {
        if self.is_dropped() {
            DropReason::from_code(self.drop_reason).unwrap_or(DropReason::None)
        } else {
            DropReason::None
        }
    }

    /// Turns this header into a tombstone's: sets [`flags::DROPPED`] and the reason, shape `[0]`
    /// (no elements) and clears the checksum.
    pub fn mark_dropped(&mut self, reason: DropReason) {
        self.flags = (self.flags | flags::DROPPED) & !flags::CHECKSUM;
        self.drop_reason = reason.code();
        self.checksum = 0;
        self.set_shape(&[0]);
    }

    /// Copies the identity fields (frame, sequence, timing, scene, model) from an input header,
    /// leaving shape, dtype and checksum to the producer of the new payload. Keeps the DEGRADED,
    /// REPLAYED, LAST and DROPPED flags and the drop reason; a tombstone's header keeps the
    /// tombstone shape `[0]`.
    pub fn derive_from(input: &FrameHeader) -> Self {
        let mut header = Self {
            frame_id: input.frame_id,
            sequence: input.sequence,
            ack_floor: input.ack_floor,
            capture_ns: input.capture_ns,
            stage_start_ns: input.stage_start_ns,
            stage_end_ns: input.stage_end_ns,
            scene: input.scene,
            flags: input.flags & (flags::DEGRADED | flags::REPLAYED | flags::LAST | flags::DROPPED),
            drop_reason: input.drop_reason,
            model_id: input.model_id,
            ..Self::default()
        };
        if header.is_dropped() {
            header.set_shape(&[0]);
        }
        header
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_has_no_padding() {
        let fields = 8 * (5 + 2 * STAGE_COUNT) + 4 * (6 + MAX_RANK) + MODEL_ID_LEN;
        assert_eq!(core::mem::size_of::<FrameHeader>(), fields);
        assert_eq!(core::mem::align_of::<FrameHeader>(), 8);
    }

    #[test]
    fn shape_round_trips_and_rejects_bad_rank() {
        let mut h = FrameHeader::default();
        assert!(h.set_shape(&[256, 256, 32]));
        assert_eq!(h.dims(), &[256, 256, 32]);
        assert_eq!(h.element_count(), 256 * 256 * 32);
        assert!(!h.set_shape(&[1; MAX_RANK + 1]));
        assert_eq!(h.dims(), &[256, 256, 32]);
        assert!(!h.set_shape(&[usize::MAX]));
        assert!(h.set_shape(&[]));
        assert_eq!(h.element_count(), 1);
    }

    #[test]
    fn element_counts_of_hostile_shapes_are_refused_not_wrapped() {
        let mut h = FrameHeader::default();
        assert!(h.set_shape(&[256, 256, 32]));
        assert_eq!(h.checked_element_count(), Some(256 * 256 * 32));
        h.rank = MAX_RANK as u32;
        h.shape = [u32::MAX; MAX_RANK];
        assert_eq!(h.checked_element_count(), None);
        assert_eq!(h.element_count(), u64::MAX);
        h.rank = 7;
        assert_eq!(h.checked_element_count(), None);
    }

    #[test]
    fn checksum_detects_a_flipped_byte() {
        let mut h = FrameHeader::default();
        let mut data = vec![7u8; 1000];
        assert_eq!(h.verify_checksum(&data), None);
        h.seal_checksum(&data);
        assert_eq!(h.verify_checksum(&data), Some(true));
        data[999] ^= 1;
        assert_eq!(h.verify_checksum(&data), Some(false));
    }

    #[test]
    fn a_tombstone_keeps_its_reason_through_derive() {
        let mut h = FrameHeader::default();
        h.seal_checksum(b"abc");
        assert_eq!(h.reason(), DropReason::None);
        h.scene = 8;
        h.frame_id = 12;
        h.mark_dropped(DropReason::Calibration);
        assert!(h.is_dropped() && !h.has_flag(flags::CHECKSUM));
        assert_eq!((h.dims(), h.element_count()), (&[0u32][..], 0));
        let d = FrameHeader::derive_from(&h);
        assert!(d.is_dropped());
        assert_eq!(d.reason(), DropReason::Calibration);
        assert_eq!((d.dims(), d.scene, d.frame_id), (&[0u32][..], 8, 12));
        // A live frame's derived header has no shape until its producer sets one.
        let mut live = FrameHeader::default();
        live.set_shape(&[3, 4]);
        assert_eq!(FrameHeader::derive_from(&live).rank, 0);
    }

    #[test]
    fn dtype_codes_round_trip() {
        for d in [DType::U8, DType::U16, DType::F32] {
            assert_eq!(DType::from_code(d as u32), Some(d));
        }
        assert_eq!(DType::from_code(0), None);
    }
}
