//! The ingest stage's frame source for `compute = "model"`: every frame of a KITTI-layout root
//! (`ROOT/sequences/SS/image_2/NNNNNN.png`), in sequence then frame order.
//!
//! Each image is decoded straight into the loaned sample as `u8` RGB, interleaved
//! (`[height, width, 3]`, rows top to bottom), in the header's shape; the header's `scene` is
//! the sequence number and `frame_id` the frame number. The coarse stage reads the sequence's
//! `calib.txt` itself (the calibration is per sequence, so the file is its side channel).
//! Every frame of a sequence must have that sequence's image size (see `sequence_size`).
//! [`CameraSource`] plays a folder of images as a live camera; [`ServiceSource`] takes the
//! frames other processes publish into the `flowssc/camera` service.

mod camera;
mod png_frame;
mod sequence_size;
mod service;

pub use camera::CameraSource;
pub use png_frame::PngFrame;
pub use service::{RefusedFrame, ServiceSource};

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use flowssc_scene::SceneError;
use flowssc_scene::kitti::{KittiRoot, frame_name, list_frames, sequence_name};
use flowssc_stage::{Cause, ComputeError, FrameSource, SetupError};
use flowssc_wire::{DropReason, FrameHeader, Stage, now_ns};

use flowssc_scene::image_size::{ExpectedSize, check_plausible};
use sequence_size::{FrameSize, SequenceSizes};

/// One frame of the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// Sequence folder name, e.g. `08`.
    pub sequence: String,
    /// Frame file stem, e.g. `000123`.
    pub frame: String,
    /// Sequence number (the header's `scene`).
    pub scene: u32,
    /// Frame number (the header's `frame_id`).
    pub frame_id: u64,
}

/// Lists every frame of a KITTI-layout root (at most `limit` when it is not 0).
pub fn list_dataset(root: &Path, limit: u64) -> Result<Vec<FrameRef>, SceneError> {
    let data = KittiRoot::new(root);
    let sequences = data.list_sequences()?;
    let mut frames = Vec::new();
    for sequence in sequences {
        let scene: u32 = sequence.parse().map_err(|_| {
            SceneError::format(root, "sequence folder", "a number", format!("`{sequence}`"))
        })?;
        let dir = data.sequence_dir(&sequence).join("image_2");
        for frame in list_frames(&dir, "png")? {
            let frame_id: u64 = frame.parse().map_err(|_| {
                SceneError::format(&dir, "frame name", "a number", format!("`{frame}`"))
            })?;
            if sequence_name(scene) != sequence
                || u32::try_from(frame_id).map(frame_name).as_deref() != Ok(frame.as_str())
            {
                return Err(SceneError::format(
                    &dir,
                    "frame name",
                    "a two-digit sequence / six-digit frame name",
                    format!("`{sequence}/{frame}`"),
                ));
            }
            frames.push(FrameRef {
                sequence: sequence.clone(),
                frame,
                scene,
                frame_id,
            });
        }
    }
    if limit > 0 {
        frames.truncate(limit as usize);
    }
    if frames.is_empty() {
        return Err(SceneError::format(
            root,
            "frames",
            "at least one sequences/SS/image_2/*.png",
            "none",
        ));
    }
    Ok(frames)
}

/// A frame's PNG, opened when its size was asked for (`image_len`) and decoded by `fill`.
type Pending = RefCell<Option<(u64, Result<PngFrame, SceneError>)>>;

/// Opens frame `index`'s PNG into `pending` unless it is already there.
fn open_pending(pending: &Pending, index: u64, path: impl FnOnce() -> PathBuf) {
    let mut slot = pending.borrow_mut();
    if slot.as_ref().is_none_or(|(i, _)| *i != index) {
        *slot = Some((index, PngFrame::open(&path())));
    }
}

/// The loan size for the pending frame: its RGB bytes, within `1..=max_len` (a frame of the
/// wrong size, or not of the `expected` size, gets a small loan and `fill` refuses it).
fn pending_len(pending: &Pending, max_len: usize, expected: Option<&ExpectedSize>) -> usize {
    match &*pending.borrow() {
        Some((_, Ok(frame))) if expected.is_none_or(|e| e.matches(frame)) => {
            frame.rgb_len().clamp(1, max_len)
        }
        _ => 1,
    }
}

/// Decodes the pending frame `index` straight into the loaned `image`; returns its
/// `(height, width)`, or why the frame is dropped (not of the `expected` size when one is
/// given, smaller than a camera frame with `plausible_only` (KITTI roots), or larger than
/// `max_len`).
fn decode_pending(
    pending: &Pending,
    index: u64,
    max_len: usize,
    expected: Option<&ExpectedSize>,
    plausible_only: bool,
    image: &mut [u8],
    staging: &mut Vec<u8>,
) -> Result<(usize, usize), (DropReason, Cause)> {
    let unreadable = |e: SceneError| (DropReason::SourceRead, Cause::from(e));
    let frame = match pending.borrow_mut().take() {
        Some((i, frame)) if i == index => frame.map_err(unreadable)?,
        _ => return Err((DropReason::SourceRead, "image not opened".into())),
    };
    let shape = |e: SceneError| (DropReason::ImageShape, Cause::from(e));
    if let Some(expected) = expected {
        expected
            .check(frame.path(), frame.width(), frame.height())
            .map_err(shape)?;
    }
    if plausible_only {
        check_plausible(frame.path(), frame.width(), frame.height()).map_err(shape)?;
    }
    if frame.rgb_len() != image.len() {
        return Err(shape(SceneError::format(
            frame.path(),
            "image size",
            format!("at most {max_len} values (transport.image.max-len)"),
            format!(
                "{}x{} = {} values",
                frame.width(),
                frame.height(),
                frame.rgb_len()
            ),
        )));
    }
    let dims = (frame.height() as usize, frame.width() as usize);
    frame.decode_into(image, staging).map_err(unreadable)?;
    Ok(dims)
}

/// The KITTI frame source: decodes each PNG straight into the loaned image.
pub struct KittiSource {
    data: KittiRoot,
    frames: Vec<FrameRef>,
    max_len: usize,
    /// The image size of each sequence.
    sizes: SequenceSizes,
    /// The PNG of the frame `image_len` was last asked about (opened once per frame).
    pending: Pending,
    /// Reused for PNGs with an alpha channel only.
    staging: Vec<u8>,
}

impl KittiSource {
    /// A source over `root` (at most `limit` frames when not 0), refusing images of more than
    /// `max_len` values and images of another size than their sequence's first readable frame.
    pub fn new(root: &Path, limit: u64, max_len: usize) -> Result<Self, SetupError> {
        let frames = list_dataset(root, limit).map_err(|e| SetupError::new(Stage::Ingest, e))?;
        Ok(Self {
            data: KittiRoot::new(root),
            frames,
            max_len,
            sizes: SequenceSizes::default(),
            pending: RefCell::new(None),
            staging: Vec::new(),
        })
    }

    /// Refuses every image that is not `width x height` (instead of each sequence's first
    /// readable frame's size): `source.exact-image-shape`.
    pub fn with_exact_size(mut self, width: u32, height: u32) -> Self {
        self.sizes = SequenceSizes::fixed(width, height);
        self
    }

    fn expected(&self, index: u64) -> Option<ExpectedSize> {
        self.sizes
            .expected(&self.data, &self.frames, index as usize)
    }

    fn open(&self, index: u64) {
        let f = &self.frames[index as usize];
        open_pending(&self.pending, index, || {
            self.data.image_path(&f.sequence, &f.frame)
        });
    }
}

impl FrameSource for KittiSource {
    fn frame_count(&self) -> Option<u64> {
        Some(self.frames.len() as u64)
    }

    fn image_len(&self, index: u64) -> usize {
        self.open(index);
        pending_len(&self.pending, self.max_len, self.expected(index).as_ref())
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError> {
        self.open(index);
        let expected = self.expected(index);
        let f = &self.frames[index as usize];
        // Identity first, so a refused frame's tombstone names its frame and scene too.
        header.frame_id = f.frame_id;
        header.scene = f.scene;
        header.capture_ns = now_ns();
        let (height, width) = decode_pending(
            &self.pending,
            index,
            self.max_len,
            expected.as_ref(),
            true,
            image,
            &mut self.staging,
        )
        .map_err(|(reason, cause)| ComputeError {
            scene: Some(f.scene),
            ..ComputeError::new(f.frame_id, reason, cause)
        })?;
        header.set_shape(&[height, width, 3]);
        Ok(())
    }
}
