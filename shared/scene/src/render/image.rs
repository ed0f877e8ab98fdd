//! Drawing on the crate's RGB image type ([`crate::image_io::RgbImage`], which also reads and
//! writes PNG): filled canvases, pixels, rectangles, copies and scaling for the pictures.

pub use crate::image_io::RgbImage;

/// Drawing operations on an [`RgbImage`] with `usize` coordinates; everything is clipped to the
/// image.
pub trait Raster: Sized {
    /// An image filled with one colour.
    fn filled(width: usize, height: usize, colour: [u8; 3]) -> Self;
    /// Width in pixels.
    fn cols(&self) -> usize;
    /// Height in pixels.
    fn rows(&self) -> usize;
    /// Colour of pixel (x, y); `None` outside the image.
    fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]>;
    /// Sets pixel (x, y); ignored outside the image.
    fn put(&mut self, x: usize, y: usize, colour: [u8; 3]);
    /// Fills the rectangle `[x, x + w) x [y, y + h)`.
    fn fill_rect(&mut self, x: usize, y: usize, w: usize, h: usize, colour: [u8; 3]) {
        for yy in y..(y + h).min(self.rows()) {
            for xx in x..(x + w).min(self.cols()) {
                self.put(xx, yy, colour);
            }
        }
    }
    /// Copies `src` with its top-left corner at (x, y).
    fn blit(&mut self, src: &Self, x: usize, y: usize) {
        for sy in 0..src.rows() {
            for sx in 0..src.cols() {
                if let Some(c) = src.pixel(sx, sy) {
                    self.put(x + sx, y + sy, c);
                }
            }
        }
    }
    /// This image scaled to `height` pixels high, keeping the aspect ratio (nearest neighbour
    /// when enlarging, box average when shrinking).
    fn scaled_to_height(&self, height: usize) -> Self;
}

impl Raster for RgbImage {
    fn filled(width: usize, height: usize, colour: [u8; 3]) -> Self {
        let mut pixels = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            pixels.extend_from_slice(&colour);
        }
        RgbImage {
            width: width as u32,
            height: height as u32,
            pixels,
        }
    }

    fn cols(&self) -> usize {
        self.width as usize
    }

    fn rows(&self) -> usize {
        self.height as usize
    }

    fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        (x < self.cols() && y < self.rows()).then(|| {
            let o = (y * self.cols() + x) * 3;
            [self.pixels[o], self.pixels[o + 1], self.pixels[o + 2]]
        })
    }

    fn put(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        if x < self.cols() && y < self.rows() {
            let o = (y * self.cols() + x) * 3;
            self.pixels[o..o + 3].copy_from_slice(&colour);
        }
    }

    fn scaled_to_height(&self, height: usize) -> Self {
        let (sw, sh) = (self.cols(), self.rows());
        if height == sh || sh == 0 || sw == 0 {
            return self.clone();
        }
        let width = ((sw * height) as f64 / sh as f64).round().max(1.0) as usize;
        let mut out = RgbImage::filled(width, height, [0, 0, 0]);
        let fx = sw as f64 / width as f64;
        let fy = sh as f64 / height as f64;
        for y in 0..height {
            let y0 = (y as f64 * fy) as usize;
            let y1 = (((y + 1) as f64 * fy).ceil() as usize).clamp(y0 + 1, sh);
            for x in 0..width {
                let x0 = (x as f64 * fx) as usize;
                let x1 = (((x + 1) as f64 * fx).ceil() as usize).clamp(x0 + 1, sw);
                let mut acc = [0u32; 3];
                for yy in y0..y1 {
                    let o = (yy * sw + x0) * 3;
                    for px in self.pixels[o..o + (x1 - x0) * 3].chunks_exact(3) {
                        for (a, &v) in acc.iter_mut().zip(px) {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_averages_blocks_and_keeps_the_aspect_ratio() {
        let mut img = RgbImage::filled(4, 2, [0, 0, 0]);
        img.fill_rect(0, 0, 2, 2, [200, 100, 0]);
        let half = img.scaled_to_height(1);
        assert_eq!((half.cols(), half.rows()), (2, 1));
        assert_eq!(half.pixel(0, 0), Some([200, 100, 0]));
        assert_eq!(half.pixel(1, 0), Some([0, 0, 0]));
        let double = img.scaled_to_height(4);
        assert_eq!((double.cols(), double.rows()), (8, 4));
        assert_eq!(double.pixel(3, 3), Some([200, 100, 0]));
    }

    #[test]
    fn drawing_is_clipped() {
        let mut img = RgbImage::filled(3, 3, [1, 1, 1]);
        img.fill_rect(2, 2, 10, 10, [9, 9, 9]);
        img.put(5, 5, [7, 7, 7]);
        assert_eq!(img.pixel(2, 2), Some([9, 9, 9]));
        assert_eq!(img.pixel(1, 2), Some([1, 1, 1]));
        assert_eq!(img.pixel(3, 0), None);
    }
}
