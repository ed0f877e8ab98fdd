//! An 8-bit RGB raster and its PNG encoding.

use std::path::Path;

use crate::error::{Result, SceneError, read_file, write_file};

/// An 8-bit RGB image, rows top to bottom, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl RgbImage {
    /// An image filled with one colour.
    pub fn filled(width: usize, height: usize, colour: [u8; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&colour);
        }
        RgbImage {
            width,
            height,
            data,
        }
    }

    /// Wraps interleaved RGB bytes; `None` when the length is not `width * height * 3`.
    pub fn from_vec(width: usize, height: usize, data: Vec<u8>) -> Option<Self> {
        (data.len() == width * height * 3).then_some(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Interleaved RGB bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }

    /// Colour of pixel (x, y); `None` outside the image.
    pub fn get(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        (x < self.width && y < self.height).then(|| {
            let o = (y * self.width + x) * 3;
            [self.data[o], self.data[o + 1], self.data[o + 2]]
        })
    }

    /// Sets pixel (x, y); ignored outside the image.
    pub fn put(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        if x < self.width && y < self.height {
            let o = (y * self.width + x) * 3;
            self.data[o..o + 3].copy_from_slice(&colour);
        }
    }

    /// Fills the rectangle `[x, x + w) x [y, y + h)`, clipped to the image.
    pub fn fill_rect(&mut self, x: usize, y: usize, w: usize, h: usize, colour: [u8; 3]) {
        for yy in y..(y + h).min(self.height) {
            for xx in x..(x + w).min(self.width) {
                self.put(xx, yy, colour);
            }
        }
    }

    /// Copies `src` with its top-left corner at (x, y), clipped to this image.
    pub fn blit(&mut self, src: &RgbImage, x: usize, y: usize) {
        for sy in 0..src.height {
            for sx in 0..src.width {
                if let Some(c) = src.get(sx, sy) {
                    self.put(x + sx, y + sy, c);
                }
            }
        }
    }

    /// This image scaled to `height` pixels high, keeping the aspect ratio (nearest
    /// neighbour when enlarging, box average when shrinking).
    pub fn scaled_to_height(&self, height: usize) -> RgbImage {
        if height == self.height || self.height == 0 || self.width == 0 {
            return self.clone();
        }
        let width = ((self.width * height) as f64 / self.height as f64)
            .round()
            .max(1.0) as usize;
        let mut out = RgbImage::filled(width, height, [0, 0, 0]);
        let sx = self.width as f64 / width as f64;
        let sy = self.height as f64 / height as f64;
        for y in 0..height {
            let y0 = (y as f64 * sy) as usize;
            let y1 = (((y + 1) as f64 * sy).ceil() as usize).clamp(y0 + 1, self.height);
            for x in 0..width {
                let x0 = (x as f64 * sx) as usize;
                let x1 = (((x + 1) as f64 * sx).ceil() as usize).clamp(x0 + 1, self.width);
                let mut acc = [0u32; 3];
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        let o = (yy * self.width + xx) * 3;
                        for (a, &v) in acc.iter_mut().zip(&self.data[o..o + 3]) {
                            *a += u32::from(v);
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as u32;
                out.put(x, y, acc.map(|v| ((v + n / 2) / n) as u8));
            }
        }
        out
    }

    /// Encodes as an 8-bit RGB PNG.
    pub fn encode_png(&self, origin: &Path) -> Result<Vec<u8>> {
        let mut bytes = Vec::new();
        let fail = |e: png::EncodingError| {
            SceneError::format(
                origin,
                "PNG encoding",
                "an encodable RGB image",
                e.to_string(),
            )
        };
        {
            let mut encoder = png::Encoder::new(&mut bytes, self.width as u32, self.height as u32);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.set_compression(png::Compression::Fast);
            let mut writer = encoder.write_header().map_err(fail)?;
            writer.write_image_data(&self.data).map_err(fail)?;
            writer.finish().map_err(fail)?;
        }
        Ok(bytes)
    }

    /// Decodes a PNG (grey, grey+alpha, RGB or RGBA; 8 or 16 bits; palettes expanded) into
    /// 8-bit RGB, dropping alpha; errors name `origin`.
    pub fn decode_png(bytes: &[u8], origin: &Path) -> Result<RgbImage> {
        let fail = |e: png::DecodingError| {
            SceneError::format(origin, "PNG data", "a decodable PNG image", e.to_string())
        };
        let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().map_err(fail)?;
        let size = reader.output_buffer_size().ok_or_else(|| {
            SceneError::format(
                origin,
                "PNG header",
                "an image that fits in memory",
                "an oversized image",
            )
        })?;
        let mut buf = vec![0u8; size];
        let info = reader.next_frame(&mut buf).map_err(fail)?;
        let (w, h) = (info.width as usize, info.height as usize);
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => {
                return Err(SceneError::format(
                    origin,
                    "PNG colour type",
                    "grey, RGB or RGBA",
                    format!("{other:?}"),
                ));
            }
        };
        let mut data = Vec::with_capacity(w * h * 3);
        for px in buf[..info.buffer_size()].chunks_exact(channels) {
            match channels {
                1 | 2 => data.extend_from_slice(&[px[0]; 3]),
                _ => data.extend_from_slice(&px[..3]),
            }
        }
        Ok(RgbImage::from_vec(w, h, data).expect("sized"))
    }

    /// Reads a PNG file (see [`RgbImage::decode_png`]).
    pub fn read_png(path: &Path) -> Result<RgbImage> {
        Self::decode_png(&read_file(path)?, path)
    }

    /// Writes as an 8-bit RGB PNG, creating parent directories.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        write_file(path, &self.encode_png(path)?)
    }
}
