//! PNG reading: round trip, crop, truncated and garbage files.

use std::path::Path;

use flowssc_scene::image_io::*;
use proptest::prelude::*;

fn sample() -> RgbImage {
    let mut img = RgbImage::new(5, 3);
    for (n, v) in img.pixels.iter_mut().enumerate() {
        *v = (n * 7 % 256) as u8;
    }
    img
}

#[test]
fn round_trip_and_crop() {
    let img = sample();
    let bytes = encode_png(&img, Path::new("a.png")).unwrap();
    let back = decode_png(&bytes, Path::new("a.png")).unwrap();
    assert_eq!(back, img);
    let crop = img.crop_top_left(2, 2, Path::new("a.png")).unwrap();
    assert_eq!((crop.width, crop.height), (2, 2));
    assert_eq!(crop.get(1, 1), img.get(1, 1));
    assert_eq!(crop.get(0, 1), img.get(0, 1));
    let msg = img
        .crop_top_left(1220, 370, Path::new("a.png"))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("1220x370") && msg.contains("5x3"), "{msg}");
}

#[test]
fn grey_and_rgba_become_rgb() {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 2, 1);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        w.write_image_data(&[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    }
    assert_eq!(
        decode_png(&out, Path::new("x")).unwrap().pixels,
        vec![1, 2, 3, 5, 6, 7]
    );
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 2, 1);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().unwrap();
        w.write_image_data(&[0x12, 0x34, 0xAB, 0xCD]).unwrap();
    }
    assert_eq!(
        decode_png(&out, Path::new("x")).unwrap().pixels,
        vec![0x12, 0x12, 0x12, 0xAB, 0xAB, 0xAB]
    );
}

#[test]
fn truncated_file_is_an_error_naming_it() {
    let bytes = encode_png(&sample(), Path::new("a.png")).unwrap();
    for cut in [0, 8, 20, bytes.len() / 2, bytes.len() - 13] {
        let msg = decode_png(&bytes[..cut], Path::new("seq/image_2/000000.png"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("seq/image_2/000000.png") && msg.contains("PNG"),
            "{cut}: {msg}"
        );
    }
}

proptest! {
    #[test]
    fn never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        let _ = decode_png(&bytes, Path::new("fuzz"));
    }

    #[test]
    fn never_panics_on_mutations(pos in 0usize..120, byte in any::<u8>(), cut in 0usize..130) {
        let mut bytes = encode_png(&sample(), Path::new("a")).unwrap();
        if pos < bytes.len() { bytes[pos] = byte; }
        bytes.truncate(cut);
        let _ = decode_png(&bytes, Path::new("fuzz"));
    }
}
