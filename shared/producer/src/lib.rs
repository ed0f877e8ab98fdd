//! Publish camera frames into a running FlowSSC pipeline whose source is `kind = "service"`.
//!
//! A camera driver (or any process) opens a [`CameraProducer`] with the pipeline's config,
//! loans a [`CameraFrame`] of the camera's size straight in shared memory, writes the u8 RGB
//! image into it (rows top to bottom, interleaved) and sends it with its capture time. The
//! pipeline's ingest checks every frame and sends it on; nothing is decoded, and the only copy
//! on the way to the coarse stage is ingest's, from this sample into the image hop.
//!
//! ```no_run
//! # fn main() -> Result<(), flowssc_producer::ProducerError> {
//! let config = flowssc_stage::PipelineConfig::from_file("config/pipeline-service.toml".as_ref())?;
//! let mut camera = flowssc_producer::CameraProducer::open(&config, "front")?;
//! let mut frame = camera.loan()?;
//! frame.fill(128); // the driver writes the image here
//! let id = camera.send(frame, flowssc_wire::now_ns())?;
//! # let _ = id; Ok(()) }
//! ```
//!
//! Frames are numbered by the producer (`frame_id`, one up per frame), so ingest can count the
//! ones it never saw; the camera id travels as the header's `scene`. In live mode the newest
//! frame wins: a producer faster than the pipeline loses its older frames, counted as
//! `overload` drops of ingest.

use std::ops::{Deref, DerefMut};
use std::path::PathBuf;

use flowssc_scene::SceneError;
use flowssc_scene::camera::Camera;
use flowssc_stage::{ConfigError, PipelineConfig, SourceKind};
use flowssc_wire::{
    CameraHop, FrameHeader, IpcNode, TensorPublisher, TensorSampleMut, TensorService, WireError,
    cleanup_dead_nodes, create_node, flags, open_tensor_service,
};

/// Why a producer could not open or send.
#[derive(Debug, thiserror::Error)]
pub enum ProducerError {
    /// The pipeline config could not be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The pipeline does not take frames from producers.
    #[error("source.kind: expected \"service\" (frames from producers), found {found}")]
    NotAService {
        /// The config's source kind.
        found: String,
    },
    /// `source.camera` is missing or unreadable.
    #[error("source.camera `{}`: {source}", path.display())]
    Camera {
        /// The camera TOML.
        path: PathBuf,
        /// What was wrong.
        #[source]
        source: SceneError,
    },
    /// The shared-memory transport failed.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// An image of another size than the camera's.
    #[error("image of {found} bytes, expected {expected} ({width}x{height} RGB, source.camera)")]
    Size {
        /// Bytes of one camera frame.
        expected: usize,
        /// Bytes given.
        found: usize,
        /// The camera's width.
        width: u32,
        /// The camera's height.
        height: u32,
    },
}

/// A publisher of camera frames into a pipeline's `flowssc/camera` service.
pub struct CameraProducer {
    publisher: TensorPublisher<CameraHop>,
    service: TensorService<CameraHop>,
    _node: IpcNode,
    width: u32,
    height: u32,
    camera_id: u32,
    checksum: bool,
    next_frame: u64,
}

/// A camera frame being written in place, in shared memory: `height * width * 3` bytes.
pub struct CameraFrame {
    sample: TensorSampleMut<CameraHop>,
}

impl Deref for CameraFrame {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.sample.payload()
    }
}

impl DerefMut for CameraFrame {
    fn deref_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }
}

impl CameraProducer {
    /// Opens the camera service of the pipeline `config` describes (its `transport.prefix`
    /// and QoS; the camera size from `source.camera`), as the iceoryx2 node
    /// `producer-<name>`, after cleaning up the nodes of dead processes (a crashed producer's
    /// publisher slot). The pipeline may start before or after the producer.
    pub fn open(config: &PipelineConfig, name: &str) -> Result<Self, ProducerError> {
        if config.source.kind != SourceKind::Service {
            return Err(ProducerError::NotAService {
                found: format!("{:?}", config.source.kind).to_lowercase(),
            });
        }
        let path = config.source.camera.clone().unwrap_or_default();
        let camera = Camera::read_toml(&path).map_err(|source| ProducerError::Camera {
            path: path.clone(),
            source,
        })?;
        let node = create_node(&config.transport, &format!("producer-{name}"))?;
        // A producer that crashed still holds its publisher slot until its node is cleaned up.
        cleanup_dead_nodes(&node);
        let service = open_tensor_service::<CameraHop>(&node, &config.transport)?;
        let publisher = service.publisher()?;
        Ok(Self {
            publisher,
            service,
            _node: node,
            width: camera.config().width,
            height: camera.config().height,
            camera_id: 0,
            checksum: config.flow.checksum,
            next_frame: 0,
        })
    }

    /// Whether a pipeline's ingest is connected to the camera service (frames sent while
    /// none is are lost).
    pub fn pipeline_connected(&self) -> bool {
        self.service.subscriber_count() > 0
    }

    /// Sets the camera id the frames carry (the header's `scene`; default 0).
    pub fn with_camera_id(mut self, id: u32) -> Self {
        self.camera_id = id;
        self
    }

    /// Starts the frame numbers at `frame` (e.g. a restarted driver continuing its count).
    pub fn starting_at(mut self, frame: u64) -> Self {
        self.next_frame = frame;
        self
    }

    /// The camera's `(width, height)`.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Bytes of one frame.
    pub fn frame_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Loans a frame of the camera's size in shared memory (its bytes are undefined until
    /// written).
    pub fn loan(&self) -> Result<CameraFrame, ProducerError> {
        let sample = self.publisher.loan(self.frame_len())?;
        Ok(CameraFrame { sample })
    }

    /// Sends `frame`, captured at `capture_ns` (nanoseconds since the Unix epoch; 0 lets the
    /// pipeline stamp its arrival); returns its frame id.
    pub fn send(&mut self, frame: CameraFrame, capture_ns: u64) -> Result<u64, ProducerError> {
        self.send_flagged(frame, capture_ns, 0)
    }

    /// Sends `frame` as the stream's last: the pipeline finishes after it.
    pub fn send_last(&mut self, frame: CameraFrame, capture_ns: u64) -> Result<u64, ProducerError> {
        self.send_flagged(frame, capture_ns, flags::LAST)
    }

    /// Copies `rgb` (the camera's size) into a loan and sends it; returns its frame id.
    pub fn publish(&mut self, rgb: &[u8], capture_ns: u64) -> Result<u64, ProducerError> {
        if rgb.len() != self.frame_len() {
            return Err(ProducerError::Size {
                expected: self.frame_len(),
                found: rgb.len(),
                width: self.width,
                height: self.height,
            });
        }
        let mut frame = self.loan()?;
        frame.copy_from_slice(rgb);
        self.send(frame, capture_ns)
    }

    fn send_flagged(
        &mut self,
        mut frame: CameraFrame,
        capture_ns: u64,
        extra: u32,
    ) -> Result<u64, ProducerError> {
        let id = self.next_frame;
        let mut header = FrameHeader {
            frame_id: id,
            capture_ns,
            scene: self.camera_id,
            dtype: flowssc_wire::DType::U8 as u32,
            ..FrameHeader::default()
        };
        header.set_shape(&[self.height as usize, self.width as usize, 3]);
        header.flags |= extra;
        if self.checksum {
            header.seal_checksum(frame.sample.payload());
        }
        *frame.sample.user_header_mut() = header;
        self.publisher.send(frame.sample)?;
        self.next_frame += 1;
        Ok(id)
    }
}
