//! Camera frames: reading PNG (`image_2/NNNNNN.png`) as 8-bit RGB, the MonoScene crop, and
//! writing RGB PNG. Truncated or corrupt files are an error naming the file, never a panic.

use std::io::Cursor;
use std::path::Path;

use crate::error::{Result, SceneError, read_file, write_file};

/// Largest decoded image accepted (bytes), so a hostile header cannot demand gigabytes.
const MAX_DECODED_BYTES: usize = 1 << 28;

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes, rows top to bottom.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Self {
        RgbImage {
            width,
            height,
            pixels: vec![0; width as usize * height as usize * 3],
        }
    }

    /// The pixel at (x, y); `None` outside.
    pub fn get(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let n = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[n], self.pixels[n + 1], self.pixels[n + 2]])
    }

    /// The top-left `width x height` region (MonoScene / VoxFormer `img[:370, :1220]`); an image
    /// smaller than that is an error naming `origin`.
    pub fn crop_top_left(&self, width: u32, height: u32, origin: &Path) -> Result<RgbImage> {
        if width > self.width || height > self.height {
            return Err(SceneError::format(
                origin,
                "image size",
                format!("at least {width}x{height} for the crop"),
                format!("{}x{}", self.width, self.height),
            ));
        }
        let mut out = Vec::with_capacity(width as usize * height as usize * 3);
        let row = self.width as usize * 3;
        for y in 0..height as usize {
            out.extend_from_slice(&self.pixels[y * row..y * row + width as usize * 3]);
        }
        Ok(RgbImage {
            width,
            height,
            pixels: out,
        })
    }
}

/// Decodes PNG bytes (any colour type and bit depth) to 8-bit RGB; alpha is dropped.
pub fn decode_png(bytes: &[u8], origin: &Path) -> Result<RgbImage> {
    let bad = |found: String| SceneError::format(origin, "PNG", "a complete PNG image", found);
    let mut decoder = png::Decoder::new_with_limits(
        Cursor::new(bytes),
        png::Limits {
            bytes: MAX_DECODED_BYTES,
        },
    );
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .filter(|&s| s <= MAX_DECODED_BYTES)
        .ok_or_else(|| bad("an image too large to decode".into()))?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(e.to_string()))?;
    let (width, height) = (info.width, info.height);
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err(bad("an unexpanded palette".into())),
    };
    let n = width as usize * height as usize;
    let data = &buf[..(n * channels).min(buf.len())];
    if data.len() != n * channels || info.line_size != width as usize * channels {
        return Err(bad(format!(
            "{} decoded bytes for {width}x{height}",
            data.len()
        )));
    }
    let mut pixels = Vec::with_capacity(n * 3);
    for px in data.chunks_exact(channels) {
        match channels {
            1 | 2 => pixels.extend_from_slice(&[px[0], px[0], px[0]]),
            _ => pixels.extend_from_slice(&px[..3]),
        }
    }
    Ok(RgbImage {
        width,
        height,
        pixels,
    })
}

/// Reads a PNG file as 8-bit RGB.
pub fn read_png(path: &Path) -> Result<RgbImage> {
    decode_png(&read_file(path)?, path)
}

/// Encodes an RGB image as PNG; an inconsistent pixel buffer is an error naming `origin`.
pub fn encode_png(image: &RgbImage, origin: &Path) -> Result<Vec<u8>> {
    let expected = image.width as usize * image.height as usize * 3;
    if image.pixels.len() != expected || image.width == 0 || image.height == 0 {
        return Err(SceneError::format(
            origin,
            "pixels",
            format!(
                "{expected} bytes for a non-empty {}x{} RGB image",
                image.width, image.height
            ),
            format!("{} bytes", image.pixels.len()),
        ));
    }
    let mut out = Vec::new();
    let err = |e: png::EncodingError| SceneError::format(origin, "PNG", "encodable", e.to_string());
    let mut encoder = png::Encoder::new(&mut out, image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(err)?;
    writer.write_image_data(&image.pixels).map_err(err)?;
    writer.finish().map_err(err)?;
    Ok(out)
}

/// Writes an RGB image as PNG, creating parent directories.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    write_file(path, &encode_png(image, path)?)
}
