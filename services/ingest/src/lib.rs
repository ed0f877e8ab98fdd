//! The ingest stage's frame source for `compute = "model"`: every frame of a KITTI-layout root
//! (`ROOT/sequences/SS/image_2/NNNNNN.png`), in sequence then frame order.
//!
//! Each image goes onto the wire as `f32` RGB values 0..=255, interleaved (`[height, width, 3]`,
//! rows top to bottom), in the header's shape; the header's `scene` is the sequence number and
//! `frame_id` the frame number. The coarse stage reads the sequence's `calib.txt` itself (the
//! calibration is per sequence, so the file is its side channel).

use std::cell::RefCell;
use std::path::Path;

use flowssc_scene::image_io::{RgbImage, read_png};
use flowssc_scene::kitti::{KittiRoot, frame_name, list_frames, sequence_name};
use flowssc_supervisor::{ComputeError, FrameSource, SetupError};
use flowssc_wire::{DropReason, FrameHeader, Stage, now_ns};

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
pub fn list_dataset(root: &Path, limit: u64) -> Result<Vec<FrameRef>, String> {
    let data = KittiRoot::new(root);
    let sequences = data.list_sequences().map_err(|e| e.to_string())?;
    let mut frames = Vec::new();
    for sequence in sequences {
        let scene: u32 = sequence.parse().map_err(|_| {
            format!(
                "{}: sequence folder `{sequence}` is not a number",
                root.display()
            )
        })?;
        let dir = data.sequence_dir(&sequence).join("image_2");
        for frame in list_frames(&dir, "png").map_err(|e| e.to_string())? {
            let frame_id: u64 = frame
                .parse()
                .map_err(|_| format!("{}: frame `{frame}` is not a number", dir.display()))?;
            if sequence_name(scene) != sequence
                || u32::try_from(frame_id).map(frame_name).as_deref() != Ok(frame.as_str())
            {
                return Err(format!(
                    "{}: `{sequence}/{frame}` is not a two-digit sequence / six-digit frame name",
                    dir.display()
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
        return Err(format!(
            "{}: no frames (sequences/SS/image_2/*.png) found",
            root.display()
        ));
    }
    Ok(frames)
}

/// The KITTI frame source: decodes each PNG and writes it into the loaned image.
pub struct KittiSource {
    data: KittiRoot,
    frames: Vec<FrameRef>,
    max_len: usize,
    /// The image of the frame `image_len` was last asked about (decoded once per frame).
    decoded: RefCell<Option<(u64, Result<RgbImage, String>)>>,
}

impl KittiSource {
    /// A source over `root` (at most `limit` frames when not 0), refusing images of more than
    /// `max_len` values.
    pub fn new(root: &Path, limit: u64, max_len: usize) -> Result<Self, SetupError> {
        let frames = list_dataset(root, limit).map_err(|message| SetupError {
            stage: Stage::Ingest,
            message,
        })?;
        Ok(Self {
            data: KittiRoot::new(root),
            frames,
            max_len,
            decoded: RefCell::new(None),
        })
    }

    fn decode(&self, index: u64) {
        let mut cache = self.decoded.borrow_mut();
        if cache.as_ref().is_some_and(|(i, _)| *i == index) {
            return;
        }
        let f = &self.frames[index as usize];
        let image =
            read_png(&self.data.image_path(&f.sequence, &f.frame)).map_err(|e| e.to_string());
        *cache = Some((index, image));
    }
}

impl FrameSource for KittiSource {
    fn frame_count(&self) -> Option<u64> {
        Some(self.frames.len() as u64)
    }

    fn image_len(&self, index: u64) -> usize {
        self.decode(index);
        match &*self.decoded.borrow() {
            Some((_, Ok(image))) => image.pixels.len().clamp(1, self.max_len),
            _ => 1,
        }
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [f32],
    ) -> Result<(), ComputeError> {
        let f = self.frames[index as usize].clone();
        let fail = |reason, message: String| {
            ComputeError::new(
                f.frame_id,
                reason,
                format!("{}/{}: {message}", f.sequence, f.frame),
            )
        };
        self.decode(index);
        let decoded = self.decoded.borrow_mut().take();
        let rgb = match decoded {
            Some((_, Ok(rgb))) => rgb,
            Some((_, Err(e))) => return Err(fail(DropReason::SourceRead, e)),
            None => return Err(fail(DropReason::SourceRead, "image not decoded".into())),
        };
        if rgb.pixels.len() != image.len() {
            return Err(fail(
                DropReason::ImageShape,
                format!(
                    "image of {}x{} = {} values, expected at most {} (transport.image.max-len)",
                    rgb.width,
                    rgb.height,
                    rgb.pixels.len(),
                    self.max_len
                ),
            ));
        }
        for (dst, &src) in image.iter_mut().zip(&rgb.pixels) {
            *dst = f32::from(src);
        }
        header.frame_id = f.frame_id;
        header.scene = f.scene;
        header.capture_ns = now_ns();
        header.set_shape(&[rgb.height as usize, rgb.width as usize, 3]);
        Ok(())
    }
}
