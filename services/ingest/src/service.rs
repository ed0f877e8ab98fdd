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
//! Live mode: latest frame wins. When frames queue up, the older ones are skipped unread.
//! Frames a producer numbered but ingest never saw (skipped, or overwritten in the service's
//! buffer) are counted as `overload` drops of ingest without a sequence number: they never
//! became pipeline frames.
//!
//! Dataset mode ([`ServiceSource::lossless`]): nothing is skipped. The producer numbers its
//! frames 0, 1, 2, ... and frame id `n` becomes sequence number `n`; it keeps at most
//! `flow.window` frames unacknowledged (the progress service's acknowledgements, as ingest's own
//! credits) and sends them again after a stage restart (control event REPLAY) or
//! `flow.replay-after` without progress. Ingest keeps a copy of each frame until it is
//! acknowledged, so a restart of a later stage is replayed from here, in order; a restarted
//! ingest gets them again from the producer. Duplicates and frames already finished are
//! dropped unread. Two copies per frame (into the kept copy, then into the image hop).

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
#[derive(Debug, Clone, thiserror::Error)]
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
    /// Dataset mode: the frames kept until acknowledged (`None` in live mode).
    kept: Option<KeptFrames>,
}

/// Dataset mode's copies of the frames received and not yet acknowledged, by frame id.
struct KeptFrames {
    frames: std::collections::BTreeMap<u64, KeptFrame>,
    /// Every frame id below this is finished (acknowledged).
    floor: u64,
    /// Frame ids at or above `floor + span` are not kept (the producer sends them again).
    span: u64,
    /// Buffers of acknowledged frames, for reuse.
    spare: Vec<Vec<u8>>,
    /// The floor at which a frame far ahead was last reported (one warning per floor).
    warned_at: Option<u64>,
}

/// One kept frame: its header, image (empty if refused) and verdict.
struct KeptFrame {
    header: FrameHeader,
    image: Vec<u8>,
    verdict: Verdict,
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
            kept: None,
        })
    }

    /// Dataset mode: lossless and in order, frame id `n` as sequence number `n`, at most
    /// `window` frames in flight (`flow.window`; see the module docs).
    pub fn lossless(mut self, window: usize) -> Self {
        self.kept = Some(KeptFrames {
            frames: Default::default(),
            floor: 0,
            // The producer reads the same acknowledgements, possibly a little earlier.
            span: 2 * window.max(1) as u64,
            spare: Vec::new(),
            warned_at: None,
        });
        self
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

impl ServiceSource {
    /// Dataset mode's `ready`: keeps every new frame that arrived; whether frame `index` is
    /// among the kept ones.
    fn receive_kept(&mut self, index: u64) -> Result<bool, WireError> {
        let Some(subscriber) = &self.subscriber else {
            return Ok(false);
        };
        while let Some(sample) = subscriber.receive()? {
            let id = sample.user_header().frame_id;
            let Some(kept) = &mut self.kept else { break };
            if id < kept.floor || kept.frames.contains_key(&id) {
                continue; // finished, or a copy already kept (a producer's re-send)
            }
            if id >= kept.floor.saturating_add(kept.span) {
                // Once per floor: a producer numbering from elsewhere than the pipeline's next
                // frame (dataset mode numbers from 0) would otherwise wait for credit silently.
                if kept.warned_at != Some(kept.floor) {
                    kept.warned_at = Some(kept.floor);
                    tracing::warn!(
                        service = %self.service,
                        frame = id,
                        expected = kept.floor,
                        "camera frame far ahead of the next one the pipeline needs: not kept (dataset mode: a producer numbers its frames from 0, or from its resume point)"
                    );
                }
                continue;
            }
            let verdict = self.check(&sample);
            let Some(kept) = &mut self.kept else { break };
            let mut image = kept.spare.pop().unwrap_or_default();
            image.clear();
            if verdict.is_ok() {
                image.extend_from_slice(sample.payload());
            }
            let header = *sample.user_header();
            kept.frames.insert(
                id,
                KeptFrame {
                    header,
                    image,
                    verdict,
                },
            );
        }
        Ok(self
            .kept
            .as_ref()
            .is_some_and(|k| k.frames.contains_key(&index)))
    }

    /// Dataset mode's `fill`: frame `index` from its kept copy (kept until acknowledged, for
    /// a replay).
    fn fill_kept(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError> {
        let (height, width) = (self.height as usize, self.width as usize);
        let Some(frame) = self.kept.as_ref().and_then(|k| k.frames.get(&index)) else {
            return Err(ComputeError::new(
                index,
                DropReason::SourceRead,
                format!(
                    "camera service `{}`: frame {index} not received",
                    self.service
                ),
            ));
        };
        if frame.header.has_flag(flags::LAST) {
            self.end = Some(index + 1);
        }
        deliver(
            &self.service,
            [height, width, 3],
            &frame.header,
            frame.verdict.clone(),
            &frame.image,
            header,
            image,
        )
    }
}

impl KeptFrames {
    /// Lets the frames before `floor` go (their buffers kept for reuse).
    fn release_below(&mut self, floor: u64) {
        if floor <= self.floor {
            return;
        }
        self.floor = floor;
        let later = self.frames.split_off(&floor);
        let done = std::mem::replace(&mut self.frames, later);
        self.spare.extend(done.into_values().map(|f| f.image));
        self.spare.truncate(self.span as usize);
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

    fn ready(&mut self, index: u64) -> Result<bool, WireError> {
        if self.kept.is_some() {
            return self.receive_kept(index);
        }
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

    fn acknowledged(&mut self, first_unfinished: u64) {
        if let Some(kept) = &mut self.kept {
            kept.release_below(first_unfinished);
        }
    }

    fn image_len(&self, index: u64) -> usize {
        if let Some(kept) = &self.kept {
            return match kept.frames.get(&index) {
                Some(f) if f.verdict.is_ok() && self.frame_len() <= self.admission.max_len => {
                    self.frame_len()
                }
                _ => 1,
            };
        }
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
        if self.kept.is_some() {
            return self.fill_kept(index, header, image);
        }
        let Some((sample, verdict)) = self.pending.take() else {
            return Err(ComputeError::new(
                index,
                DropReason::SourceRead,
                "no camera frame received",
            ));
        };
        let h = *sample.user_header();
        if h.has_flag(flags::LAST) {
            self.end = Some(index + 1);
        }
        let shape = [self.height as usize, self.width as usize, 3];
        deliver(
            &self.service,
            shape,
            &h,
            verdict,
            sample.payload(),
            header,
            image,
        )
    }
}

/// Writes a received frame into the outgoing `header` and the image hop's loan `image`: its
/// identity first (so a refused frame's tombstone names the producer's frame), then the
/// verdict of its check, then the image of `shape`.
fn deliver(
    service: &str,
    shape: [usize; 3],
    received: &FrameHeader,
    verdict: Verdict,
    payload: &[u8],
    header: &mut FrameHeader,
    image: &mut [u8],
) -> Result<(), ComputeError> {
    let frame = received.frame_id;
    header.frame_id = frame;
    header.scene = 0;
    header.capture_ns = if received.capture_ns != 0 {
        received.capture_ns
    } else {
        now_ns()
    };
    verdict.map_err(|(reason, refused)| ComputeError::new(frame, reason, refused))?;
    if image.len() != payload.len() {
        return Err(ComputeError::new(
            frame,
            DropReason::ImageShape,
            format!(
                "camera service `{service}`, producer frame {frame}: {} values, the image hop's loan holds {} (transport.image.max-len)",
                payload.len(),
                image.len()
            ),
        ));
    }
    image.copy_from_slice(payload);
    header.set_shape(&shape);
    Ok(())
}
