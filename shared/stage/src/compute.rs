//! What a transform stage computes: the [`StageCompute`] trait the models implement.

use flowssc_wire::{DropReason, FrameHeader, Hop};

/// The cause of a [`ComputeError`] or [`SetupError`]: the typed error of the operation that
/// failed (a network's `ChainError`, a file reader's `SceneError`, ...), kept as the error's
/// `source()` so callers can downcast it and logs print the whole chain.
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A frame a stage could not process: the frame is dropped, counted under `reason` and travels
/// on as a tombstone; the stage goes on.
#[derive(Debug)]
pub struct ComputeError {
    /// Frame id of the input.
    pub frame_id: u64,
    /// Scene (sequence) of the input, where the frame had a header.
    pub scene: Option<u32>,
    /// Why the frame is dropped (the tombstone's and the counters' reason).
    pub reason: DropReason,
    /// What went wrong (expected versus found), typed.
    pub cause: Cause,
    /// The stage's output cannot be written at all (a full or read-only file system): in
    /// dataset mode the run stops instead of dropping every later frame the same way.
    pub stops_run: bool,
}

impl ComputeError {
    /// A failure of frame `frame_id` (before it has a header: a source read) for `reason`.
    pub fn new(frame_id: u64, reason: DropReason, cause: impl Into<Cause>) -> Self {
        Self {
            frame_id,
            scene: None,
            reason,
            cause: cause.into(),
            stops_run: false,
        }
    }

    /// A failure of the frame `header` describes, for `reason`.
    pub fn of_frame(header: &FrameHeader, reason: DropReason, cause: impl Into<Cause>) -> Self {
        Self {
            scene: Some(header.scene),
            ..Self::new(header.frame_id, reason, cause)
        }
    }

    /// The same failure, marked as one that stops a dataset-mode run ([`ComputeError::stops_run`]).
    pub fn stopping_run(mut self) -> Self {
        self.stops_run = true;
        self
    }
}

impl std::fmt::Display for ComputeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(scene) = self.scene {
            write!(f, "scene {scene} ")?;
        }
        write!(
            f,
            "frame {} ({}): {}",
            self.frame_id, self.reason, self.cause
        )
    }
}

impl std::error::Error for ComputeError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(self.cause.as_ref())
    }
}

/// One transform stage: reads the input sample in place and writes its output straight into
/// the loaned output sample (zero-copy: the output slice IS the shared-memory payload).
pub trait StageCompute {
    /// Input hop.
    type In: Hop;
    /// Output hop.
    type Out: Hop;

    /// The model id every input frame must carry; a frame of another model is refused as
    /// `foreign-model` before [`StageCompute::compute`] sees it. `None` (the default): any,
    /// as for camera images. Refine and decode return their own model's.
    fn input_model_id(&self) -> Option<[u8; flowssc_wire::MODEL_ID_LEN]> {
        None
    }

    /// Output elements for this input (at most the output hop's `max-len`).
    fn output_len(&self, input: &FrameHeader) -> Result<usize, ComputeError>;

    /// Computes one frame. `out_header` arrives with the input's identity and timings copied
    /// ([`FrameHeader::derive_from`]); the compute sets the shape (and model identity or flags).
    /// It must write every element of `output`.
    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[<Self::In as Hop>::Elem],
        out_header: &mut FrameHeader,
        output: &mut [<Self::Out as Hop>::Elem],
    ) -> Result<(), ComputeError>;

    /// Called just before a frame goes out, once it surely does (live mode: its sequence
    /// number is claimed, see `claim.rs`): a grid [`StageCompute::compute`] wrote, a DEGRADED
    /// fallback (`output` is the grid as it goes out) or a DROPPED tombstone (`output` empty);
    /// `header` is the outgoing one. An error is logged and the frame still goes out. The
    /// default does nothing; decode writes the `.label` file and the frame manifest of
    /// `model.out` here, so a result that turns out late never overwrites a published one.
    fn publishing(
        &mut self,
        header: &FrameHeader,
        output: &[<Self::Out as Hop>::Elem],
    ) -> Result<(), ComputeError> {
        let _ = (header, output);
        Ok(())
    }
}

/// The wake-up listener of a source fed by another process ([`FrameSource::connect`]).
pub type SourceListener =
    flowssc_wire::iceoryx2::port::listener::Listener<flowssc_wire::iceoryx2::prelude::ipc::Service>;

/// A frame source for the ingest stage: fills the loaned image in place.
///
/// File sources (KITTI roots, camera folders) can fill any frame at any time. A source fed by
/// another process (`source.kind = "service"`) opens its input in [`FrameSource::connect`],
/// wakes the ingest loop through the listener it returns and says with
/// [`FrameSource::ready`] whether a frame has arrived.
pub trait FrameSource {
    /// Frames available (`None` = endless).
    fn frame_count(&self) -> Option<u64>;

    /// Opens what the source reads from on the ingest's own node, once, before the first
    /// frame; returns the listener whose events say a frame may have arrived (the ingest loop
    /// waits on it). File sources have nothing to open.
    fn connect(
        &mut self,
        node: &flowssc_wire::IpcNode,
        transport: &flowssc_wire::TransportConfig,
    ) -> Result<Option<SourceListener>, flowssc_wire::WireError> {
        let _ = (node, transport);
        Ok(None)
    }

    /// Whether frame `index` can be filled now (file sources: always). A live source fills
    /// whatever frame arrived last, whatever the index.
    fn ready(&mut self, index: u64) -> Result<bool, flowssc_wire::WireError> {
        let _ = index;
        Ok(true)
    }

    /// Every frame before `first_unfinished` is out of the pipeline (dataset mode's
    /// acknowledgements): a source that keeps frames for re-sending may let those go. The
    /// default keeps nothing.
    fn acknowledged(&mut self, first_unfinished: u64) {
        let _ = first_unfinished;
    }

    /// Frames the source lost before they became pipeline frames (e.g. an external
    /// producer's frames overwritten in the input service's buffer), since the last call:
    /// counted by ingest as [`DropReason::Overload`] without a sequence number.
    fn take_lost(&mut self) -> u64 {
        0
    }

    /// Image elements of frame `index` (at most the image hop's `max-len`).
    fn image_len(&self, index: u64) -> usize;

    /// Writes frame `index` into `image` (every element) and sets the header's frame id, scene,
    /// shape and capture time.
    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError>;
}

/// Where the supervisor's standby frames (DEGRADED grids while decode is silent) are also written (e.g. `model.out`'s `.label` files and
/// manifest, see `flowssc_decode::StandbyFiles`), just before each goes out.
pub trait StandbySink: Send {
    /// A frame the standby publishes: `labels` is its DEGRADED grid as it goes out, empty for a
    /// DROPPED tombstone (`header` says which). An error is logged; the frame still goes out.
    fn publishing(&mut self, header: &FrameHeader, labels: &[u8]) -> Result<(), Cause>;
}

/// A stage compute that could not be built (bad model config, weights, data root).
#[derive(Debug, thiserror::Error)]
#[error("stage {stage}: {cause}")]
pub struct SetupError {
    /// The stage.
    pub stage: flowssc_wire::Stage,
    /// What went wrong (the file, field, expected and found value where known), typed.
    #[source]
    pub cause: Cause,
}

impl SetupError {
    /// The failure of `stage` to start, caused by `cause`.
    pub fn new(stage: flowssc_wire::Stage, cause: impl Into<Cause>) -> Self {
        Self {
            stage,
            cause: cause.into(),
        }
    }
}

/// A failure tied to one config field (`source.camera`, `model.config`, ...): the field, then
/// the typed cause.
#[derive(Debug, thiserror::Error)]
#[error("{field}: {cause}")]
pub struct FieldError {
    /// The config field, as the TOML spells it.
    pub field: &'static str,
    /// What went wrong with it.
    #[source]
    pub cause: Cause,
}

impl FieldError {
    /// The failure `cause` of `field`.
    pub fn new(field: &'static str, cause: impl Into<Cause>) -> Self {
        Self {
            field,
            cause: cause.into(),
        }
    }
}
