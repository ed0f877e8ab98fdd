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

    /// Shared-memory bytes one publisher of elements of `elem_size` bytes maps: chunk size x
    /// samples, where a chunk is the payload rounded up to the 64-byte alignment plus the user
    /// header (iceoryx2's own small chunk header is not included).
    pub fn footprint_bytes(&self, elem_size: usize) -> usize {
        let payload = (self.max_len * elem_size).div_ceil(PAYLOAD_ALIGNMENT) * PAYLOAD_ALIGNMENT;
        (payload + core::mem::size_of::<FrameHeader>()) * self.samples_per_publisher()
    }
}

/// Loans a publisher may hold at once (a stage writes one output at a time).
pub const PUBLISHER_MAX_LOANED: usize = 1;
/// Alignment of every tensor payload, so `f32`/SIMD views need no copy.
pub const PAYLOAD_ALIGNMENT: usize = 64;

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
    /// Camera image hop (f32, C x H x W), ingest -> coarse.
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
            // KITTI colour image cropped to 370 x 1220, 3 channels.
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
        let chunk = 1024 + core::mem::size_of::<FrameHeader>();
        assert_eq!(q.footprint_bytes(1), chunk * 19);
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
