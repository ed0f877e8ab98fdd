//! The live camera source (`source.kind = "camera"`): a folder of images (`ROOT/*.png`, in name
//! order) played as a camera, once or looping (`source.loop`), at the ingest's `rate-hz`.
//!
//! Frame `n` of the stream is image `n mod count`; its header gets `scene = 0` and
//! `frame_id = n`, so looping frames stay distinct downstream. Each image is decoded straight
//! into the loaned sample, as for the KITTI source. In live mode the transport's safe overflow
//! makes it latest-frame-wins; the coarse stage checks each image against the camera
//! calibration (`source.camera`).

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use flowssc_scene::SceneError;
use flowssc_scene::kitti::list_frames;
use flowssc_stage::{ComputeError, FrameSource, SetupError};
use flowssc_wire::{FrameHeader, Stage, now_ns};

use crate::{Pending, decode_pending, open_pending, pending_len};

/// A folder of PNG images played as a camera.
pub struct CameraSource {
    dir: PathBuf,
    images: Vec<String>,
    repeat: bool,
    limit: u64,
    max_len: usize,
    pending: Pending,
    staging: Vec<u8>,
}

impl CameraSource {
    /// Lists `dir/*.png`; `repeat` loops over them; `limit` (0 = none) bounds the frames
    /// delivered; images of more than `max_len` values are refused frame by frame.
    pub fn new(dir: &Path, repeat: bool, limit: u64, max_len: usize) -> Result<Self, SetupError> {
        let images = list_frames(dir, "png").map_err(|e| SetupError::new(Stage::Ingest, e))?;
        if images.is_empty() {
            return Err(SetupError::new(
                Stage::Ingest,
                SceneError::format(dir, "camera images", "at least one *.png", "none"),
            ));
        }
        Ok(Self {
            dir: dir.to_owned(),
            images,
            repeat,
            limit,
            max_len,
            pending: RefCell::new(None),
            staging: Vec::new(),
        })
    }

    /// The file of stream frame `index`.
    pub fn image_path(&self, index: u64) -> PathBuf {
        let name = &self.images[(index % self.images.len() as u64) as usize];
        self.dir.join(format!("{name}.png"))
    }

    fn open(&self, index: u64) {
        open_pending(&self.pending, index, || self.image_path(index));
    }
}

impl FrameSource for CameraSource {
    fn frame_count(&self) -> Option<u64> {
        match (self.repeat, self.limit) {
            (true, 0) => None,
            (true, n) => Some(n),
            (false, 0) => Some(self.images.len() as u64),
            (false, n) => Some(n.min(self.images.len() as u64)),
        }
    }

    fn image_len(&self, index: u64) -> usize {
        self.open(index);
        pending_len(&self.pending, self.max_len, None)
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError> {
        self.open(index);
        // Identity first, so a refused frame's tombstone names its frame too.
        header.frame_id = index;
        header.scene = 0;
        header.capture_ns = now_ns();
        let (height, width) = decode_pending(
            &self.pending,
            index,
            self.max_len,
            None,
            false,
            image,
            &mut self.staging,
        )
        .map_err(|(reason, cause)| ComputeError::new(index, reason, cause))?;
        header.set_shape(&[height, width, 3]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowssc_scene::image_io::{RgbImage, write_png};
    use flowssc_wire::DropReason;

    #[test]
    fn images_play_in_name_order_once_or_looping_and_bad_ones_are_dropped() {
        let dir = std::env::temp_dir().join(format!("flowssc-cam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, w) in [("b", 4), ("a", 4), ("c", 5)] {
            let mut img = RgbImage::new(w, 2);
            img.pixels.fill(name.as_bytes()[0]);
            write_png(&dir.join(format!("{name}.png")), &img).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), b"ignored").unwrap();
        let once = CameraSource::new(&dir, false, 0, 24).unwrap();
        assert_eq!(once.frame_count(), Some(3));
        assert_eq!(
            CameraSource::new(&dir, true, 0, 24).unwrap().frame_count(),
            None
        );
        assert_eq!(
            CameraSource::new(&dir, true, 7, 24).unwrap().frame_count(),
            Some(7)
        );

        let mut cam = CameraSource::new(&dir, true, 0, 24).unwrap();
        for (index, expect) in [(0u64, b'a'), (1, b'b'), (3, b'a'), (4, b'b')] {
            let len = cam.image_len(index);
            assert_eq!(len, 24);
            let mut buf = vec![0u8; len];
            let mut header = FrameHeader::default();
            cam.fill(index, &mut header, &mut buf).unwrap();
            assert!(buf.iter().all(|&v| v == expect), "frame {index}");
            assert_eq!((header.frame_id, header.dims()), (index, &[2u32, 4, 3][..]));
        }
        // `c.png` is 5x2 = 30 values, more than the hop's 24: refused, naming the file.
        let len = cam.image_len(2);
        let err = cam
            .fill(2, &mut FrameHeader::default(), &mut vec![0; len])
            .unwrap_err();
        assert_eq!(err.reason, DropReason::ImageShape);
        assert!(err.to_string().contains("c.png"), "{err}");

        std::fs::write(dir.join("a.png"), b"broken").unwrap();
        let len = cam.image_len(6);
        let err = cam
            .fill(6, &mut FrameHeader::default(), &mut vec![0; len])
            .unwrap_err();
        assert_eq!(err.reason, DropReason::SourceRead);
        assert!(err.to_string().contains("a.png"), "{err}");

        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        assert!(CameraSource::new(&empty, false, 0, 24).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
