//! The tensor hops of the pipeline: one marker type per service, fixing its name, element type
//! and QoS section.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::header::DType;
use crate::qos::{HopQos, TransportConfig};

/// One tensor service of the pipeline.
pub trait Hop: 'static {
    /// Payload element type.
    type Elem: ZeroCopySend + bytemuck::Pod + Debug;
    /// Short name; the iceoryx2 service is `flowssc/<NAME>`.
    const NAME: &'static str;
    /// Wire dtype code of [`Hop::Elem`].
    const DTYPE: DType;
    /// This hop's QoS section of the transport config.
    fn qos(transport: &TransportConfig) -> &HopQos;
}

/// Camera images (u8 RGB interleaved, `[height, width, 3]`): ingest -> coarse.
pub struct ImageHop;
/// Camera frames from external producers (u8 RGB interleaved, `[height, width, 3]`, the
/// camera's size): any process -> ingest (`source.kind = "service"`). Same payload, header and
/// QoS as [`ImageHop`]; ingest checks every frame before it becomes a pipeline frame.
pub struct CameraHop;
/// Coarse label grids (u8): coarse -> refine.
pub struct CoarseHop;
/// Refined latents (f32): refine -> decode.
pub struct LatentHop;
/// Refined label grids (u8): decode -> any consumer (the pipeline's output).
pub struct LabelsHop;

impl Hop for ImageHop {
    type Elem = u8;
    const NAME: &'static str = "image";
    const DTYPE: DType = DType::U8;
    fn qos(transport: &TransportConfig) -> &HopQos {
        &transport.image
    }
}

impl Hop for CameraHop {
    type Elem = u8;
    const NAME: &'static str = "camera";
    const DTYPE: DType = DType::U8;
    fn qos(transport: &TransportConfig) -> &HopQos {
        &transport.image
    }
}

impl Hop for CoarseHop {
    type Elem = u8;
    const NAME: &'static str = "coarse";
    const DTYPE: DType = DType::U8;
    fn qos(transport: &TransportConfig) -> &HopQos {
        &transport.coarse
    }
}

impl Hop for LatentHop {
    type Elem = f32;
    const NAME: &'static str = "latent";
    const DTYPE: DType = DType::F32;
    fn qos(transport: &TransportConfig) -> &HopQos {
        &transport.latent
    }
}

impl Hop for LabelsHop {
    type Elem = u8;
    const NAME: &'static str = "labels";
    const DTYPE: DType = DType::U8;
    fn qos(transport: &TransportConfig) -> &HopQos {
        &transport.labels
    }
}

/// The iceoryx2 service name of a hop or control service: `flowssc/<name>`.
pub fn service_name(name: &str) -> String {
    format!("flowssc/{name}")
}

/// Shared-memory footprint of one publisher of each hop, `(service name, bytes)`.
pub fn footprints(transport: &TransportConfig) -> Vec<(String, usize)> {
    fn one<H: Hop>(t: &TransportConfig) -> (String, usize) {
        let bytes = H::qos(t).footprint_bytes::<H::Elem>();
        (service_name(H::NAME), bytes)
    }
    vec![
        one::<ImageHop>(transport),
        one::<CoarseHop>(transport),
        one::<LatentHop>(transport),
        one::<LabelsHop>(transport),
    ]
}
