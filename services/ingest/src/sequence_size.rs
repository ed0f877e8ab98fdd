//! The image size every frame of a KITTI sequence must have: the rule of
//! `flowssc_scene::image_size` (each sequence's first readable frame of a plausible size, in
//! dataset order, whatever frame a restarted ingest resumes at), or a fixed size when the
//! configuration gives one. A frame of another size is refused (reason `image-shape`) even when
//! it fits `transport.image.max-len`: the coarse stage projects with the sequence's
//! calibration, which only holds for that size.

use std::cell::RefCell;
use std::collections::HashMap;

use flowssc_scene::image_size::ExpectedSize;
use flowssc_scene::kitti::KittiRoot;

use crate::FrameRef;
use crate::png_frame::PngFrame;

/// A frame's size against the rule, in terms of the opened PNG.
pub(crate) trait FrameSize {
    /// Whether `frame` has this size.
    fn matches(&self, frame: &PngFrame) -> bool;
}

impl FrameSize for ExpectedSize {
    fn matches(&self, frame: &PngFrame) -> bool {
        self.check(frame.path(), frame.width(), frame.height())
            .is_ok()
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

/// The size of the first frame of `scene` (in `frames` order) whose PNG header reads and whose
/// size is plausible for a camera.
fn first_readable(data: &KittiRoot, frames: &[FrameRef], scene: u32) -> Option<ExpectedSize> {
    let of_scene: Vec<&FrameRef> = frames.iter().filter(|f| f.scene == scene).collect();
    let seq = &of_scene.first()?.sequence;
    ExpectedSize::of_sequence(
        seq,
        of_scene
            .iter()
            .map(|f| (f.frame.as_str(), data.image_path(&f.sequence, &f.frame))),
    )
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use flowssc_scene::image_io::{RgbImage, write_png};
    use flowssc_stage::FrameSource;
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
            .map_err(|e| (e.reason, e.to_string()))
    }

    #[test]
    fn a_frame_of_another_size_than_its_sequence_is_refused_and_a_broken_first_one_sets_no_size() {
        let root = std::env::temp_dir().join(format!("flowssc-seqsize-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        // 08: broken, 64x32, 48x32 (smaller: fits max-len), 64x32; 09: 80x40 (another sequence
        // size), 64x32; 10: 2x2 (a broken export: never the reference), 64x32.
        frame(&root, "08", "000000", 0, 0);
        frame(&root, "08", "000001", 64, 32);
        frame(&root, "08", "000002", 48, 32);
        frame(&root, "08", "000003", 64, 32);
        frame(&root, "09", "000000", 80, 40);
        frame(&root, "09", "000001", 64, 32);
        frame(&root, "10", "000000", 2, 2);
        frame(&root, "10", "000001", 64, 32);

        // A resumed ingest asks for frame 3 first: the size still comes from frame 000001.
        let mut source = KittiSource::new(&root, 0, 20_000).unwrap();
        assert_eq!(read(&mut source, 3), Ok(vec![32, 64, 3]));
        assert_eq!(read(&mut source, 0).unwrap_err().0, DropReason::SourceRead);
        assert_eq!(read(&mut source, 1), Ok(vec![32, 64, 3]));
        let (reason, message) = read(&mut source, 2).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        for part in [
            "scene 8 frame 2",
            "08/image_2/000002.png",
            "48x32",
            "expected 64x32",
            "first readable frame 000001",
        ] {
            assert!(message.contains(part), "{part:?} missing: {message}");
        }
        assert_eq!(read(&mut source, 4), Ok(vec![40, 80, 3]));
        let (reason, message) = read(&mut source, 5).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        assert!(message.contains("expected 80x40"), "{message}");
        let (reason, message) = read(&mut source, 6).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        assert!(
            message.contains("2x2") && message.contains("expected 64x32"),
            "{message}"
        );
        assert_eq!(read(&mut source, 7), Ok(vec![32, 64, 3]));

        // A fixed size: only 64x32 images pass, in every sequence.
        let mut exact = KittiSource::new(&root, 0, 20_000)
            .unwrap()
            .with_exact_size(64, 32);
        assert_eq!(read(&mut exact, 2).unwrap_err().0, DropReason::ImageShape);
        assert_eq!(read(&mut exact, 5), Ok(vec![32, 64, 3]));
        let (reason, message) = read(&mut exact, 4).unwrap_err();
        assert_eq!(reason, DropReason::ImageShape);
        assert!(message.contains("source.exact-image-shape"), "{message}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
