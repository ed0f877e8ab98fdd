//! The image size every frame of a KITTI sequence must have, shared by `flowssc infer` and the
//! pipeline's ingest stage so that both refuse the same frames.
//!
//! KITTI's sequences differ (1241x376, 1242x375, 1226x370), so the size is per sequence: that
//! of the sequence's first frame (in dataset order) whose PNG header reads and whose size is
//! plausible for a camera ([`plausible_image_size`]), so a broken 1x1 export as frame 0 never
//! makes every good frame after it look wrong. A frame of another size is refused (reason
//! `image-shape`): the coarse predictor projects with the sequence's calibration, which only
//! holds for that size.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use crate::SceneError;

/// The smallest width and height a camera frame may have.
pub const MIN_IMAGE_SIDE: u32 = 32;

/// Whether `width x height` can be a camera frame (both sides at least [`MIN_IMAGE_SIDE`]).
pub fn plausible_image_size(width: u32, height: u32) -> bool {
    width >= MIN_IMAGE_SIDE && height >= MIN_IMAGE_SIDE
}

/// The `(width, height)` of a PNG file from its header, without decoding the pixels.
pub fn png_size(path: &Path) -> Option<(u32, u32)> {
    let file = File::open(path).ok()?;
    let reader = png::Decoder::new(BufReader::new(file)).read_info().ok()?;
    Some(reader.info().size())
}

/// The size a frame must have, and where that rule comes from (for the drop message).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExpectedSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Where the size comes from, e.g. "the size of sequence 08's first readable frame 000000".
    pub origin: String,
}

impl ExpectedSize {
    /// The size of the first of `frames` (name, PNG path; in dataset order) of sequence `seq`
    /// whose header reads and whose size is plausible; `None` when there is none.
    pub fn of_sequence<'a>(
        seq: &str,
        frames: impl IntoIterator<Item = (&'a str, std::path::PathBuf)>,
    ) -> Option<Self> {
        frames.into_iter().find_map(|(frame, path)| {
            let (width, height) = png_size(&path).filter(|&(w, h)| plausible_image_size(w, h))?;
            Some(ExpectedSize {
                width,
                height,
                origin: format!("the size of sequence {seq}'s first readable frame {frame}"),
            })
        })
    }

    /// `Ok` when an image of `width x height` has this size, else why `path` is refused: the
    /// file, the size found and the size expected.
    pub fn check(&self, path: &Path, width: u32, height: u32) -> Result<(), SceneError> {
        if (width, height) == (self.width, self.height) {
            return Ok(());
        }
        Err(SceneError::format(
            path,
            "image size",
            format!("{}x{} ({})", self.width, self.height, self.origin),
            format!("{width}x{height}"),
        ))
    }
}

/// `Ok` when `width x height` is a plausible camera frame, else why `path` is refused.
pub fn check_plausible(path: &Path, width: u32, height: u32) -> Result<(), SceneError> {
    if plausible_image_size(width, height) {
        return Ok(());
    }
    Err(SceneError::format(
        path,
        "image size",
        format!("at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} pixels (a camera frame)"),
        format!("{width}x{height}"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_io::{RgbImage, write_png};

    #[test]
    fn the_reference_skips_unreadable_and_implausible_frames() {
        let dir = std::env::temp_dir().join(format!("flowssc-imsize-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let broken = dir.join("000000.png");
        std::fs::write(&broken, b"not a png").unwrap();
        let tiny = dir.join("000001.png");
        write_png(&tiny, &RgbImage::new(1, 1)).unwrap();
        let good = dir.join("000002.png");
        write_png(&good, &RgbImage::new(64, 40)).unwrap();
        let frames = [
            ("000000", broken),
            ("000001", tiny.clone()),
            ("000002", good),
        ];
        let expected =
            ExpectedSize::of_sequence("08", frames.iter().map(|(f, p)| (*f, p.clone()))).unwrap();
        assert_eq!((expected.width, expected.height), (64, 40));
        assert!(expected.origin.contains("sequence 08") && expected.origin.contains("000002"));
        assert!(expected.check(&tiny, 64, 40).is_ok());
        let err = expected.check(&tiny, 1, 1).unwrap_err().to_string();
        assert!(
            err.contains("000001.png") && err.contains("1x1") && err.contains("64x40"),
            "{err}"
        );
        assert!(
            check_plausible(&tiny, 1, 1)
                .unwrap_err()
                .to_string()
                .contains("at least 32x32")
        );
        assert!(check_plausible(&tiny, 32, 32).is_ok());
        assert_eq!(ExpectedSize::of_sequence("08", [("000001", tiny)]), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
