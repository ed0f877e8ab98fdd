//! Wire layer of the FlowSSC pipeline over iceoryx2 shared memory.
//!
//! * [`FrameHeader`] (`flowssc.FrameHeaderV1`): the header every tensor sample carries; a
//!   dropped frame travels on as a header-only tombstone ([`flags::DROPPED`], [`DropReason`]).
//! * [`Hop`]s: `flowssc/image` (u8 RGB), `flowssc/coarse` (u8), `flowssc/latent` (f32) and
//!   `flowssc/labels` (u8, the output), each opened by [`open_tensor_service`] with the QoS of
//!   the `[transport]` config section, so every process asks for the same QoS;
//!   `flowssc/camera` (u8 RGB, [`CameraHop`]) is the input of external producers.
//! * Control plane: `flowssc/health` ([`Heartbeat`]), `flowssc/progress` ([`FrameDone`]) and
//!   `flowssc/control` (events).
//! * Every sample service has an event service of the same name; publishers notify after
//!   `send()` and receivers block on a `WaitSet` (no busy polling), run by [`run_event_loop`]
//!   (which ends on SIGTERM / SIGINT only, not on the EINTR of a SIGSTOP + SIGCONT).
//! * A pipeline's files live under its own iceoryx2 prefix ([`TransportConfig::prefix`]).

mod checksum;
mod control;
mod drop;
mod error;
mod event_loop;
mod header;
mod hop;
mod message;
mod node;
mod qos;
mod stage;
mod tensor;

pub use checksum::fnv1a64;
pub use control::{FrameDone, Heartbeat, StageState, control_event};
pub use drop::{DROP_REASONS, DropReason, reason_counts_text};
pub use error::WireError;
pub use event_loop::{run_event_loop, termination_requested};
pub use header::{DType, FrameHeader, HEADER_VERSION, MAX_RANK, MAX_SEQUENCE, MODEL_ID_LEN, flags};
pub use hop::{
    CameraHop, CoarseHop, Hop, ImageHop, LabelsHop, LatentHop, footprints, service_name,
};
pub use message::{
    CONTROL, HEALTH, MessagePoller, MessageReceiver, MessageSender, MessageService, PROGRESS,
    ReplayListener, attach_health, open_control, open_health, open_progress,
};
pub use node::{
    IpcNode, NodeInfo, cleanup_dead_nodes, create_node, iceoryx_config, list_nodes,
    release_namespace, shm_files,
};
pub use qos::{
    CHUNK_HEADER_ALIGN, CHUNK_HEADER_BYTES, HopQos, Overflow, PUBLISHER_MAX_LOANED,
    SEGMENT_OVERHEAD_MAX, TransportConfig,
};
pub use stage::{STAGE_COUNT, Stage};
pub use tensor::{
    NOTIFIER_DEAD_EVENT, Newest, TensorPublisher, TensorSample, TensorSampleMut, TensorService,
    TensorSubscriber, open_tensor_service,
};

/// Re-export of the iceoryx2 crate, so stages use the exact version the wire types were built for.
pub use iceoryx2;

/// Nanoseconds since the Unix epoch (the clock of every header and heartbeat timestamp).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
