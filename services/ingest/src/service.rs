//! The external-producer source (`source.kind = "service"`): camera frames that other processes
//! publish into the pipeline's `flowssc/camera` service ([`CameraHop`]), checked here before
//! they become pipeline frames.
//!
//! A producer loans a sample of `height * width * 3` bytes, writes the camera's u8 RGB image
//! into it in place (rows top to bottom, interleaved) and sends it with a [`FrameHeader`]:
//! version, dtype `U8`, shape `[height, width, 3]`, `frame_id` counting up by one per frame,
//! `capture_ns` (wall clock; 0 = unknown, ingest then stamps its own time), `scene` the camera
//! id (informational: the pipeline's output is sequence 00), optionally a checksum (required
//! with `flow.checksum`) and `LAST` on a stream's final frame. Every frame is checked like a
//! stage input ([`Admission`]) and against the size of `source.camera`; a refused one becomes a
//! counted tombstone (`bad-header` or `image-shape`) and the pipeline goes on. The image is
//! copied once, from the producer's sample into ingest's loan on the image hop.
//!
//! Latest frame wins: when frames queue up, the older ones are skipped unread. Frames a
//! producer numbered but ingest never saw (skipped, or overwritten in the service's buffer)
//! are counted as `overload` drops of ingest without a sequence number: they never became
//! pipeline frames.

use std::path::{Path, PathBuf};

use flowssc_scene::camera::Camera;
use flowssc_stage::{
    Admission, ComputeError, FieldError, FrameSource, HeaderFault, SetupError, SourceListener,
};
use flowssc_wire::{
    CameraHop, DType, DropReason, FrameHeader, IpcNode, Stage, TensorSample, TensorSubscriber,
    TransportConfig, WireError, flags, now_ns, open_tensor_service, service_name,
};

/// Frame-number jumps above this are a producer renumbering its frames, not frames lost.
const MAX_COUNTED_GAP: u64 = 1 << 20;

/// Why a producer's frame was refused.
#[derive(Debug, thiserror::Error)]
pub enum RefusedFrame {
    /// The header cannot be trusted (version, dtype, shape bounds, length, checksum).
    #[error("camera service `{service}`, producer frame {frame}: {fault}")]
    Header {
        /// The service name.
        service: String,
        /// The producer's frame id.
        frame: u64,
        /// What was wrong.
        #[source]
        fault: HeaderFault,
    },
    /// A tombstone: producers send images only.
    #[error(
        "camera service `{service}`, producer frame {frame}: marked DROPPED, expected an image"
    )]
    Tombstone {
        /// The service name.
        service: String,
        /// The producer's frame id.
        frame: u64,
    },
    /// Not the camera's size.
    #[error(
        "camera service `{service}`, producer frame {frame}: shape {found:?}, expected [{height}, {width}, 3] (the size in source.camera `{camera}`)"
    )]
    Size {
        /// The service name.
        service: String,
        /// The producer's frame id.
        frame: u64,
        /// The header's shape.
        found: Vec<u32>,
        /// The camera's height.
        height: u32,
        /// The camera's width.
        width: u32,
        /// The camera TOML.
        camera: PathBuf,
    },
}

/// A received frame's check: fine, or the reason and cause of its refusal.
type Verdict = Result<(), (DropReason, RefusedFrame)>;

/// Camera frames from external producers, checked and copied into the image hop.
pub struct ServiceSource {
    camera: PathBuf,
    width: u32,
    height: u32,
    admission: Admission,
    service: String,
    subscriber: Option<TensorSubscriber<CameraHop>>,
    /// The frame `ready` received and `fill` has not taken yet, with its check's verdict
    /// (checked once, on receipt: the checksum covers the whole image).
    pending: Option<(TensorSample<CameraHop>, Verdict)>,
    /// The last producer frame id received.
    last_frame: Option<u64>,
    /// Producer frames never received since the last `take_lost`.
    lost: u64,
    /// One past the stream's last frame, once a producer sent `LAST`.
    end: Option<u64>,
}

impl ServiceSource {
    /// A source for frames of the size of the camera TOML `camera`, at most `max_len` values,
    /// with a checksum on every frame when `checksum_required` (`flow.checksum`).
    pub fn new(camera: &Path, max_len: usize, checksum_required: bool) -> Result<Self, SetupError> {
        let cam = Camera::read_toml(camera)
            .map_err(|e| SetupError::new(Stage::Ingest, FieldError::new("source.camera", e)))?;
        let c = cam.config();
        let values = c.width as usize * c.height as usize * 3;
        if values > max_len {
            return Err(SetupError::new(
                Stage::Ingest,
                format!(
                    "source.camera `{}`: a {}x{} image is {values} values, expected at most {max_len} (transport.image.max-len)",
                    camera.display(),
                    c.width,
                    c.height
                ),
            ));
        }
        Ok(Self {
            camera: camera.to_owned(),
            width: c.width,
            height: c.height,
            admission: Admission {
                dtype: DType::U8,
                max_len,
                model_id: None,
                checksum_required,
            },
            service: service_name(<CameraHop as flowssc_wire::Hop>::NAME),
            subscriber: None,
            pending: None,
            last_frame: None,
            lost: 0,
            end: None,
        })
    }

    /// Bytes of one camera frame.
    fn frame_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Counts the producer frames between the last one received and `frame`.
    fn note_frame(&mut self, frame: u64) {
        if let Some(last) = self.last_frame {
            match frame.checked_sub(last) {
                Some(step @ 2..) if step - 1 <= MAX_COUNTED_GAP => self.lost += step - 1,
                Some(1) => {}
                _ => tracing::info!(
                    last,
                    frame,
                    "a camera producer renumbered its frames (restarted?)"
                ),
            }
        }
        self.last_frame = Some(frame);
    }

    /// Checks a producer's frame before its payload is used.
    fn check(&self, sample: &TensorSample<CameraHop>) -> Verdict {
        let h = sample.user_header();
        let payload = sample.payload();
        let frame = h.frame_id;
        let service = || self.service.clone();
        self.admission
            .check(h, payload, payload.len())
            .map_err(|fault| {
                let reason = fault.reason();
                (
                    reason,
                    RefusedFrame::Header {
                        service: service(),
                        frame,
                        fault,
                    },
                )
            })?;
        if h.is_dropped() {
            return Err((
                DropReason::BadHeader,
                RefusedFrame::Tombstone {
                    service: service(),
                    frame,
                },
            ));
        }
        if h.dims() != [self.height, self.width, 3] {
            return Err((
                DropReason::ImageShape,
                RefusedFrame::Size {
                    service: service(),
                    frame,
                    found: h.dims().to_vec(),
                    height: self.height,
                    width: self.width,
                    camera: self.camera.clone(),
                },
            ));
        }
        Ok(())
    }
}

impl FrameSource for ServiceSource {
    fn frame_count(&self) -> Option<u64> {
        self.end
    }

    fn connect(
        &mut self,
        node: &IpcNode,
        transport: &TransportConfig,
    ) -> Result<Option<SourceListener>, WireError> {
        let service = open_tensor_service::<CameraHop>(node, transport)?;
        let listener = service.listener()?;
        self.subscriber = Some(service.subscriber()?);
        tracing::info!(
            service = service.name(),
            width = self.width,
            height = self.height,
            "waiting for camera producers"
        );
        Ok(Some(listener))
    }

    fn ready(&mut self) -> Result<bool, WireError> {
        if self.pending.is_some() {
            return Ok(true);
        }
        let Some(subscriber) = &self.subscriber else {
            return Ok(false);
        };
        let Some(newest) = subscriber.receive_newest()? else {
            return Ok(false);
        };
        self.note_frame(newest.sample.user_header().frame_id);
        let verdict = self.check(&newest.sample);
        self.pending = Some((newest.sample, verdict));
        Ok(true)
    }

    fn take_lost(&mut self) -> u64 {
        std::mem::take(&mut self.lost)
    }

    fn image_len(&self, _index: u64) -> usize {
        match &self.pending {
            Some((_, Ok(()))) if self.frame_len() <= self.admission.max_len => self.frame_len(),
            _ => 1,
        }
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError> {
        let Some((sample, verdict)) = self.pending.take() else {
            return Err(ComputeError::new(
                index,
                DropReason::SourceRead,
                "no camera frame received",
            ));
        };
        let h = *sample.user_header();
        // Identity first, so a refused frame's tombstone names the producer's frame.
        header.frame_id = h.frame_id;
        header.scene = 0;
        header.capture_ns = if h.capture_ns != 0 {
            h.capture_ns
        } else {
            now_ns()
        };
        if h.has_flag(flags::LAST) {
            self.end = Some(index + 1);
        }
        verdict.map_err(|(reason, refused)| ComputeError::new(h.frame_id, reason, refused))?;
        if image.len() != sample.payload().len() {
            return Err(ComputeError::new(
                h.frame_id,
                DropReason::ImageShape,
                format!(
                    "camera service `{}`, producer frame {}: {} values, the image hop's loan holds {} (transport.image.max-len)",
                    self.service,
                    h.frame_id,
                    sample.payload().len(),
                    image.len()
                ),
            ));
        }
        image.copy_from_slice(sample.payload());
        header.set_shape(&[self.height as usize, self.width as usize, 3]);
        Ok(())
    }
}
