//! Transport settings every process of one pipeline must agree on (the `[transport]` config
//! section), and the shared-memory footprint they imply.

use core::time::Duration;

use serde::{Deserialize, Serialize};

use crate::header::FrameHeader;

/// What a publisher does when a subscriber's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Overflow {
    /// Safe overflow: the oldest buffered sample is replaced (latest frame wins); never blocks.
    LatestWins,
    /// No overflow: `send()` retries until delivered, but gives up on that subscriber after
    /// [`HopQos::backpressure_timeout`], so a dead or stuck subscriber never blocks forever.
    Backpressure,
}

/// Quality of service of one tensor hop (`[transport.image]`, `[transport.coarse]`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HopQos {
    /// Largest payload in elements; publishers pre-allocate (static allocation) chunks this big.
    pub max_len: usize,
    /// Samples a subscriber can have queued.
    pub buffer_size: usize,
    /// Samples a subscriber may hold (received, not yet dropped) at once.
    pub max_borrowed: usize,
    /// Subscribers the service admits (the next stage plus external consumers).
    pub max_subscribers: usize,
    /// Publishers the service admits (1 + spare for a restarted stage before cleanup).
    pub max_publishers: usize,
    /// Samples kept for late-joining subscribers.
    pub history: usize,
    /// Full-buffer policy.
    pub overflow: Overflow,
    /// Bound on a blocked `send()` per subscriber in [`Overflow::Backpressure`] mode.
    #[serde(with = "humantime_serde")]
    pub backpressure_timeout: Duration,
}

impl HopQos {
    /// A latest-frame-wins hop for payloads of up to `max_len` elements.
    pub fn latest_wins(max_len: usize) -> Self {
        Self {
            max_len,
            buffer_size: 4,
            max_borrowed: 2,
            max_subscribers: 3,
            max_publishers: 2,
            history: 0,
            overflow: Overflow::LatestWins,
            backpressure_timeout: Duration::from_secs(2),
        }
    }

    /// Samples one publisher's data segment holds:
    /// `max_subscribers * (buffer + borrowed) + history + max_loaned` (max_loaned = 1).
    pub fn samples_per_publisher(&self) -> usize {
        self.max_subscribers * (self.buffer_size + self.max_borrowed)
            + self.history
            + PUBLISHER_MAX_LOANED
    }

    /// Bytes of one chunk (one sample slot) of a publisher of `E` elements, exactly as iceoryx2
    /// 0.10 lays it out: its own sample header ([`CHUNK_HEADER_BYTES`]), the [`FrameHeader`],
    /// then `max_len` elements, rounded up to the chunk's alignment (the largest of the three
    /// parts' alignments). The payload therefore starts `align_of::<E>()`-aligned (8-aligned in
    /// practice), not cache-line aligned: see [`open_tensor_service`](crate::open_tensor_service).
    pub fn chunk_bytes<E>(&self) -> usize {
        let (elem_size, elem_align) = (core::mem::size_of::<E>(), core::mem::align_of::<E>());
        let align = elem_align
            .max(core::mem::align_of::<FrameHeader>())
            .max(CHUNK_HEADER_ALIGN);
        let headers = (CHUNK_HEADER_BYTES.next_multiple_of(core::mem::align_of::<FrameHeader>())
            + core::mem::size_of::<FrameHeader>())
        .next_multiple_of(elem_align);
        (headers + self.max_len * elem_size).next_multiple_of(align)
    }

    /// Shared-memory bytes one publisher's data segment holds: [`HopQos::chunk_bytes`] x
    /// [`HopQos::samples_per_publisher`]. The segment file is this plus a few hundred bytes of
    /// iceoryx2's allocator bookkeeping ([`SEGMENT_OVERHEAD_MAX`] at most).
    pub fn footprint_bytes<E>(&self) -> usize {
        self.chunk_bytes::<E>() * self.samples_per_publisher()
    }
}

/// Loans a publisher may hold at once (a stage writes one output at a time).
pub const PUBLISHER_MAX_LOANED: usize = 1;
/// Size of iceoryx2 0.10's own header in front of every publish-subscribe chunk (node id 16,
/// publisher id 16, element count 8, payload offset 8 bytes).
pub const CHUNK_HEADER_BYTES: usize = 48;
/// Alignment of iceoryx2 0.10's chunk header.
pub const CHUNK_HEADER_ALIGN: usize = 8;
/// Upper bound on what a data segment file holds beyond [`HopQos::footprint_bytes`] (the pool
/// allocator's and shared memory's bookkeeping, alignment slack; a few hundred bytes measured).
pub const SEGMENT_OVERHEAD_MAX: usize = 4096;

/// The `[transport]` section: the iceoryx2 namespace of one pipeline and the QoS of its hops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TransportConfig {
    /// iceoryx2 global prefix of every shared-memory file of this pipeline; two pipelines (or
    /// parallel tests) on one machine must use different prefixes.
    pub prefix: String,
    /// iceoryx2 root directory for node and service metadata (iceoryx2's default when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root_path: Option<String>,
    /// Nodes (processes) that may open one service.
    pub max_nodes: usize,
    /// Camera image hop (u8 RGB, H x W x 3), ingest -> coarse.
    pub image: HopQos,
    /// Coarse label hop (u8, X x Y x Z), coarse -> refine.
    pub coarse: HopQos,
    /// Latent hop (f32), refine -> decode.
    pub latent: HopQos,
    /// Output label hop (u8, X x Y x Z), decode -> consumers.
    pub labels: HopQos,
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            prefix: "flowssc_".to_owned(),
            root_path: None,
            max_nodes: 16,
            // The largest KITTI colour image, 1241 x 376 (sequences 00-02, 13-21), 3 channels.
            image: HopQos::latest_wins(3 * 376 * 1241),
            // 256 x 256 x 32 labels.
            coarse: HopQos::latest_wins(256 * 256 * 32),
            // 64-channel composed triplane canvas of 144 x 144.
            latent: HopQos::latest_wins(64 * 144 * 144),
            labels: HopQos::latest_wins(256 * 256 * 32),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprint_follows_the_formula() {
        let q = HopQos::latest_wins(1000);
        // 3 x (4 + 2) + 0 + 1 samples.
        assert_eq!(q.samples_per_publisher(), 19);
        // 48-byte iceoryx2 header + 184-byte frame header + 1000 bytes, 8-byte aligned.
        assert_eq!(core::mem::size_of::<FrameHeader>(), 184);
        assert_eq!(q.chunk_bytes::<u8>(), 1232);
        assert_eq!(q.footprint_bytes::<u8>(), 1232 * 19);
        // f32: 232 + 4000 = 4232, already a multiple of 8.
        assert_eq!(q.chunk_bytes::<f32>(), 4232);
        // 232 + 3 rounded up to the 8-byte chunk alignment.
        assert_eq!(HopQos::latest_wins(3).chunk_bytes::<u8>(), 240);
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = TransportConfig::default();
        let text = toml::to_string(&c).unwrap();
        let back: TransportConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let mut text = toml::to_string(&TransportConfig::default()).unwrap();
        text.push_str("\n[image2]\nmax-len = 1\n");
        let err = toml::from_str::<TransportConfig>(&text).unwrap_err();
        assert!(err.to_string().contains("image2"), "{err}");
    }
}
