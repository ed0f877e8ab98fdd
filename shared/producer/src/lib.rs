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
//!
//! In dataset mode (`mode = "dataset"`) nothing is lost: frames are numbered from 0 (frame id
//! `n` is the pipeline's sequence number `n`), [`CameraProducer::loan`] waits until fewer than
//! `flow.window` frames are unfinished, the producer keeps a copy of each until the pipeline
//! acknowledges it and sends them again after any stage restart; [`CameraProducer::finish`]
//! waits for the last one. A producer started again picks up where the pipeline is with
//! [`CameraProducer::resume_point`].

mod lossless;

use std::ops::{Deref, DerefMut};
use std::path::PathBuf;
use std::time::Duration;

use flowssc_scene::SceneError;
use flowssc_scene::camera::Camera;
use flowssc_stage::{ConfigError, Mode, PipelineConfig, SourceKind};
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
    /// Dataset mode: the pipeline finished no frame for too long to send the next one.
    #[error(
        "frame {frame}: no credit within {waited:?} (no pipeline's ingest connected, or the pipeline has finished only the frames before {acked} and takes at most flow.window more)"
    )]
    NoCredit {
        /// The frame waiting to be sent.
        frame: u64,
        /// The first frame id not finished.
        acked: u64,
        /// How long it waited.
        waited: Duration,
    },
    /// Dataset mode: frames sent were not all finished in time.
    #[error("the pipeline finished the frames before {acked} of {sent} sent within {waited:?}")]
    Unfinished {
        /// Frames sent.
        sent: u64,
        /// The first frame id not finished.
        acked: u64,
        /// How long it waited.
        waited: Duration,
    },
}

/// How long a dataset-mode producer waits for credit by default.
pub const DEFAULT_CREDIT_TIMEOUT: Duration = Duration::from_secs(120);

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
    /// Dataset mode: credits, copies and replays.
    lossless: Option<lossless::Lossless>,
    credit_timeout: Duration,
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
    /// publisher slot). The pipeline may start before or after the producer. In dataset mode
    /// it also reads the pipeline's acknowledgements and control events.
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
        let lossless = match config.mode {
            Mode::Dataset => Some(lossless::Lossless::open(&node, config)?),
            Mode::Live => None,
        };
        Ok(Self {
            publisher,
            service,
            _node: node,
            width: camera.config().width,
            height: camera.config().height,
            camera_id: 0,
            checksum: config.flow.checksum,
            next_frame: 0,
            lossless,
            credit_timeout: DEFAULT_CREDIT_TIMEOUT,
        })
    }

    /// Dataset mode: how long [`CameraProducer::loan`] waits for credit before it fails
    /// (default [`DEFAULT_CREDIT_TIMEOUT`]).
    pub fn with_credit_timeout(mut self, timeout: Duration) -> Self {
        self.credit_timeout = timeout;
        self
    }

    /// Whether the pipeline is in dataset mode (lossless: credits and replays).
    pub fn is_lossless(&self) -> bool {
        self.lossless.is_some()
    }

    /// Dataset mode: the first frame id the pipeline has not finished, as its acknowledgements
    /// say after waiting up to `wait` for them (a restarted producer continues there, see
    /// [`CameraProducer::starting_at`]; 0 for a pipeline that finished nothing yet). Live
    /// mode: the next frame id.
    pub fn resume_point(&mut self, wait: Duration) -> Result<u64, ProducerError> {
        let Some(lossless) = &mut self.lossless else {
            return Ok(self.next_frame);
        };
        Ok(lossless.first_unfinished(&self.publisher, wait)?)
    }

    /// Dataset mode: waits until the pipeline finished every frame sent (re-sending after a
    /// restart), at most `timeout`. Live mode: returns at once.
    pub fn finish(&mut self, timeout: Duration) -> Result<(), ProducerError> {
        match &mut self.lossless {
            Some(lossless) => lossless.wait_for_all(self.next_frame, &self.publisher, timeout),
            None => Ok(()),
        }
    }

    /// Dataset mode: how many times the frames in flight were sent again (after restarts).
    pub fn replays(&self) -> u64 {
        self.lossless.as_ref().map_or(0, |l| l.replays())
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

    /// Starts the frame numbers at `frame` (e.g. a restarted driver continuing its count; in
    /// dataset mode, its [`CameraProducer::resume_point`]).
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
    /// written). Dataset mode: first waits until a pipeline's ingest is connected and has credit
    /// for it.
    pub fn loan(&mut self) -> Result<CameraFrame, ProducerError> {
        if let Some(lossless) = &mut self.lossless {
            let service = &self.service;
            lossless.wait_for_credit(
                self.next_frame,
                &self.publisher,
                self.credit_timeout,
                || service.subscriber_count() > 0,
            )?;
        }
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
        if let Some(lossless) = &mut self.lossless {
            lossless.sent(header, frame.sample.payload());
        }
        self.publisher.send(frame.sample)?;
        self.next_frame += 1;
        Ok(id)
    }
}
