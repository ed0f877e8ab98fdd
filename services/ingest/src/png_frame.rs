//! PNG camera frames decoded straight into a caller's buffer (the loaned shared-memory image),
//! as 8-bit RGB interleaved `[height, width, 3]`, rows top to bottom.
//!
//! The rules are those of `flowssc_scene::image_io::decode_png` (any colour type and bit depth,
//! normalised to 8 bits; grey replicated to RGB; alpha dropped; a size limit so a hostile header
//! cannot demand gigabytes); every error names the file. RGB images decode in place with no
//! intermediate buffer; grey images decode into the front of the buffer and are widened in
//! place; only images with alpha go through a reusable staging buffer (the decoded frame is
//! larger than the RGB output).

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use flowssc_scene::SceneError;

/// Largest decoded image accepted (bytes), as `flowssc_scene::image_io` does.
const MAX_DECODED_BYTES: usize = 1 << 28;

/// A PNG whose header has been read: its size is known, the pixels are not decoded yet.
pub struct PngFrame {
    path: PathBuf,
    reader: png::Reader<BufReader<File>>,
    width: u32,
    height: u32,
    channels: usize,
}

impl core::fmt::Debug for PngFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PngFrame")
            .field("path", &self.path)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("channels", &self.channels)
            .finish()
    }
}

fn bad(path: &Path, found: impl core::fmt::Display) -> SceneError {
    SceneError::format(path, "PNG", "a complete PNG image", found.to_string())
}

impl PngFrame {
    /// Opens `path` and reads the PNG header (size, colour type).
    pub fn open(path: &Path) -> Result<Self, SceneError> {
        let file = File::open(path).map_err(|e| SceneError::io(path, "read", e))?;
        let mut decoder = png::Decoder::new_with_limits(
            BufReader::new(file),
            png::Limits {
                bytes: MAX_DECODED_BYTES,
            },
        );
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let reader = decoder.read_info().map_err(|e| bad(path, e))?;
        let (color, depth) = reader.output_color_type();
        let channels = match color {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => return Err(bad(path, "an unexpanded palette")),
        };
        if depth != png::BitDepth::Eight {
            return Err(bad(path, format!("{depth:?} samples after normalisation")));
        }
        let (width, height) = reader.info().size();
        let size = reader
            .output_buffer_size()
            .filter(|&s| s <= MAX_DECODED_BYTES)
            .ok_or_else(|| bad(path, "an image too large to decode"))?;
        if size != width as usize * height as usize * channels {
            return Err(bad(
                path,
                format!("{size} decoded bytes for {width}x{height}"),
            ));
        }
        Ok(Self {
            path: path.to_owned(),
            reader,
            width,
            height,
            channels,
        })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes of the RGB output, `width * height * 3`.
    pub fn rgb_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Decodes the pixels into `rgb` (exactly [`PngFrame::rgb_len`] bytes). `staging` is only
    /// used (and grown once) for images with an alpha channel.
    pub fn decode_into(mut self, rgb: &mut [u8], staging: &mut Vec<u8>) -> Result<(), SceneError> {
        let n = self.width as usize * self.height as usize;
        if rgb.len() != n * 3 {
            return Err(SceneError::format(
                &self.path,
                "decoded image",
                format!("a buffer of {} values", rgb.len()),
                format!("{}x{} = {} values", self.width, self.height, n * 3),
            ));
        }
        let decoded = n * self.channels;
        let path = self.path.clone();
        let mut frame = |buf: &mut [u8]| -> Result<(), SceneError> {
            let info = self.reader.next_frame(buf).map_err(|e| bad(&path, e))?;
            if info.line_size != self.width as usize * self.channels {
                return Err(bad(&path, format!("rows of {} bytes", info.line_size)));
            }
            Ok(())
        };
        match self.channels {
            3 => frame(rgb)?,
            1 | 2 => {
                // Decode into the front, then widen from the back so no source byte is
                // overwritten before it is read (destination index 3i >= source index ci).
                let c = self.channels;
                frame(&mut rgb[..decoded])?;
                for i in (0..n).rev() {
                    let grey = rgb[i * c];
                    rgb[i * 3..i * 3 + 3].fill(grey);
                }
            }
            _ => {
                staging.resize(decoded, 0);
                frame(staging)?;
                for (dst, src) in rgb.chunks_exact_mut(3).zip(staging.chunks_exact(4)) {
                    dst.copy_from_slice(&src[..3]);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowssc_scene::image_io::read_png;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("flowssc-png-{}-{tag}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Writes a `w x h` PNG of `color`/`depth` with deterministic sample bytes.
    fn write(path: &Path, w: u32, h: u32, color: png::ColorType, depth: png::BitDepth) {
        let samples = match color {
            png::ColorType::Grayscale | png::ColorType::Indexed => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
        };
        let bits = depth as usize * samples * w as usize;
        let row = bits.div_ceil(8);
        let data: Vec<u8> = (0..row * h as usize)
            .map(|i| (i * 37 % 251) as u8)
            .collect();
        let file = File::create(path).unwrap();
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(color);
        enc.set_depth(depth);
        if color == png::ColorType::Indexed {
            enc.set_palette((0..768).map(|i| (i % 256) as u8).collect::<Vec<_>>());
        }
        let mut writer = enc.write_header().unwrap();
        writer.write_image_data(&data).unwrap();
        writer.finish().unwrap();
    }

    #[test]
    fn every_colour_type_matches_the_scene_reader() {
        use png::{BitDepth as D, ColorType as C};
        let dir = scratch("types");
        let cases = [
            (C::Rgb, D::Eight),
            (C::Rgb, D::Sixteen),
            (C::Rgba, D::Eight),
            (C::Grayscale, D::Eight),
            (C::Grayscale, D::One),
            (C::Grayscale, D::Sixteen),
            (C::GrayscaleAlpha, D::Eight),
            (C::Indexed, D::Eight),
            (C::Indexed, D::Four),
        ];
        let mut staging = Vec::new();
        for (k, (color, depth)) in cases.into_iter().enumerate() {
            for (w, h) in [(1, 1), (7, 3), (17, 5)] {
                let path = dir.join(format!("{k}-{w}x{h}.png"));
                write(&path, w, h, color, depth);
                let expected = read_png(&path).unwrap();
                let frame = PngFrame::open(&path).unwrap();
                assert_eq!((frame.width(), frame.height()), (w, h));
                let mut rgb = vec![0u8; frame.rgb_len()];
                frame.decode_into(&mut rgb, &mut staging).unwrap();
                assert_eq!(rgb, expected.pixels, "{color:?} {depth:?} {w}x{h}");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn truncated_missing_and_wrong_size_name_the_file() {
        let dir = scratch("bad");
        let path = dir.join("cut.png");
        write(&path, 16, 16, png::ColorType::Rgb, png::BitDepth::Eight);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = PngFrame::open(&path)
            .and_then(|f| f.decode_into(&mut [0; 768], &mut Vec::new()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("cut.png") && err.contains("PNG"), "{err}");

        std::fs::write(&path, b"not a png").unwrap();
        let err = PngFrame::open(&path).unwrap_err().to_string();
        assert!(err.contains("cut.png"), "{err}");

        let err = PngFrame::open(&dir.join("absent.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("absent.png"), "{err}");

        let ok = dir.join("ok.png");
        write(&ok, 4, 2, png::ColorType::Rgb, png::BitDepth::Eight);
        let err = PngFrame::open(&ok)
            .unwrap()
            .decode_into(&mut [0; 23], &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(err.contains("ok.png") && err.contains("4x2"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
