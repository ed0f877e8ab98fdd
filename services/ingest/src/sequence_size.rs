//! The image size every frame of a KITTI sequence must have.
//!
//! KITTI's sequences differ (1241x376, 1242x375, 1226x370), so the size is per sequence: that
//! of the sequence's first readable frame (in dataset order, whatever frame a restarted ingest
//! resumes at), or a fixed size when the configuration gives one. A frame of another size is
//! refused (reason `image-shape`) even when it fits `transport.image.max-len`: the coarse stage
//! projects with the sequence's calibration, which only holds for that size.

use std::cell::RefCell;
use std::collections::HashMap;

use flowssc_scene::kitti::KittiRoot;

use crate::FrameRef;
use crate::png_frame::PngFrame;

/// The size a frame must have, and where that rule comes from (for the drop message).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ExpectedSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Where the size comes from, e.g. "the size of sequence 08's first readable frame 000000".
    pub origin: String,
}

impl ExpectedSize {
    /// Whether `frame` has this size.
    pub fn matches(&self, frame: &PngFrame) -> bool {
        (frame.width(), frame.height()) == (self.width, self.height)
    }

    /// Why `frame` is refused: the file, the size found and the size expected.
    pub fn mismatch(&self, frame: &PngFrame) -> String {
        format!(
            "{}: image of {}x{}, expected {}x{} ({})",
            frame.path().display(),
            frame.width(),
            frame.height(),
            self.width,
            self.height,
            self.origin
        )
    }
}

/// The expected size of each sequence, found once per sequence and kept.
#[derive(Debug, Default)]
pub(crate) struct SequenceSizes {
    /// A fixed `(width, height)` for every sequence, instead of each one's first frame.
    fixed: Option<(u32, u32)>,
    /// Per scene: the size of its first readable frame (`None`: no frame of it is readable).
    found: RefCell<HashMap<u32, Option<ExpectedSize>>>,
}

impl SequenceSizes {
    /// Every frame of every sequence must be `width x height`.
    pub fn fixed(width: u32, height: u32) -> Self {
        Self {
            fixed: Some((width, height)),
            found: RefCell::default(),
        }
    }

    /// The size frame `index` of `frames` must have; `None` when no frame of its sequence has
    /// a readable PNG header (then that frame itself is unreadable and dropped as such).
    pub fn expected(
        &self,
        data: &KittiRoot,
        frames: &[FrameRef],
        index: usize,
    ) -> Option<ExpectedSize> {
        if let Some((width, height)) = self.fixed {
            return Some(ExpectedSize {
                width,
                height,
                origin: "source.image-shape with source.exact-image-shape".into(),
            });
        }
        let scene = frames[index].scene;
        self.found
            .borrow_mut()
            .entry(scene)
            .or_insert_with(|| first_readable(data, frames, scene))
            .clone()
    }
}

/// The size of the first frame of `scene` (in `frames` order) whose PNG header reads.
fn first_readable(data: &KittiRoot, frames: &[FrameRef], scene: u32) -> Option<ExpectedSize> {
    frames.iter().filter(|f| f.scene == scene).find_map(|f| {
        let png = PngFrame::open(&data.image_path(&f.sequence, &f.frame)).ok()?;
        Some(ExpectedSize {
            width: png.width(),
            height: png.height(),
            origin: format!(
                "the size of sequence {}'s first readable frame {}",
                f.sequence, f.frame
            ),
        })
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use flowssc_scene::image_io::{RgbImage, write_png};
    use flowssc_supervisor::FrameSource;
    use flowssc_wire::{DropReason, FrameHeader};

    use crate::KittiSource;

    /// Writes `ROOT/sequences/SS/image_2/NNNNNN.png` of `w x h` (or a broken file for w = 0).
    fn frame(root: &Path, seq: &str, name: &str, w: u32, h: u32) {
        let dir = root.join("sequences").join(seq).join("image_2");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("{name}.png"));
        if w == 0 {
            std::fs::write(path, b"not a png").unwrap();
        } else {
            write_png(&path, &RgbImage::new(w, h)).unwrap();
        }
    }

    /// Loans as the ingest runtime does and fills; `Ok(dims)` or the drop. Either way the
    /// header names the frame (frame id, scene) for its grid or its tombstone.
    fn read(source: &mut KittiSource, index: u64) -> Result<Vec<u32>, (DropReason, String)> {
        let mut image = vec![0u8; source.image_len(index)];
        let mut header = FrameHeader::default();
        let filled = source.fill(index, &mut header, &mut image);
        let f = &source.frames[index as usize];
        assert_eq!((header.frame_id, header.scene), (f.frame_id, f.scene));
        filled
            .map(|()| header.dims().to_vec())
            .map_err(|e| (e.reason, e.message))
    }

    #[test]
    fn a_frame_of_another_size_than_its_sequence_is_refused() {
        let root = std::env::temp_dir().join(format!("flowssc-seqsize-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        // 08: broken, 8x4, 6x4 (smaller: fits max-len), 8x4; 09: 10x3 (another sequence size).
        frame(&root, "08", "000000", 0, 0);
        frame(&root, "08", "000001", 8, 4);
        frame(&root, "08", "000002", 6, 4);
        frame(&root, "08", "000003", 8, 4);
        frame(&root, "09", "000000", 10, 3);
        frame(&root, "09", "000001", 8, 4);

        // A resumed ingest asks for frame 3 first: the size still comes from frame 000001.
        let mut source = KittiSource::new(&root, 0, 1000).unwrap();
        assert_eq!(read(&mut source, 3), Ok(vec![4, 8, 3]));
        assert_eq!(read(&mut source, 0).unwrap_err().0, DropReason::SourceRead);
        assert_eq!(read(&mut source, 1), Ok(vec![4, 8, 3]));
        let (reason, message) = read(&mut source, 2).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        for part in [
            "08/000002",
            "000002.png",
            "6x4",
            "expected 8x4",
            "first readable frame 000001",
        ] {
            assert!(message.contains(part), "{part:?} missing: {message}");
        }
        assert_eq!(read(&mut source, 4), Ok(vec![3, 10, 3]));
        let (reason, message) = read(&mut source, 5).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        assert!(message.contains("expected 10x3"), "{message}");

        // A fixed size: only 8x4 images pass, in every sequence.
        let mut exact = KittiSource::new(&root, 0, 1000)
            .unwrap()
            .with_exact_size(8, 4);
        assert_eq!(read(&mut exact, 2).unwrap_err().0, DropReason::ImageShape);
        assert_eq!(read(&mut exact, 5), Ok(vec![4, 8, 3]));
        let (reason, message) = read(&mut exact, 4).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        assert!(message.contains("source.exact-image-shape"), "{message}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
