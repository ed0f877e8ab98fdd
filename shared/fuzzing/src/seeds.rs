//! The seed corpus (`fuzz/corpus/TARGET/`): a few valid inputs per target, made with the
//! product's own writers, so a fuzzer starts from the accepted formats instead of noise.
//! `cargo run -p flowssc-fuzzing --example make_seeds` rewrites them.

use std::path::Path;

use flowssc_cli::commands::bench_pipeline::socket_runtime::write_frame;
use flowssc_scene::camera::{Camera, Projection};
use flowssc_scene::image_io::{RgbImage, encode_png};
use flowssc_scene::npy::{LabelEncoding, NpyDtype, encode_grid};
use flowssc_scene::voxel_io::{encode_label, encode_mask};
use flowssc_scene::{Calib, GridDims, LabelGrid, VoxelMask};
use flowssc_stage::default_config_text;
use flowssc_wire::{DType, FrameHeader, MODEL_ID_LEN};

/// A KITTI `calib.txt` (sequence 08's, as the demo data has it).
const CALIB: &str = "P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 \
0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 0.000000000000e+00 \
0.000000000000e+00 1.000000000000e+00 3.779761000000e-03\n\
Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 \
-7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 \
9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01\n";

/// One seed: the target, a file name, the bytes.
pub struct Seed {
    /// The target it feeds.
    pub target: &'static str,
    /// Its file name in `fuzz/corpus/TARGET/`.
    pub name: &'static str,
    /// The input.
    pub bytes: Vec<u8>,
}

fn seed(target: &'static str, name: &'static str, bytes: Vec<u8>) -> Seed {
    Seed {
        target,
        name,
        bytes,
    }
}

fn with_selector(selector: u8, bytes: &[u8]) -> Vec<u8> {
    let mut out = vec![selector];
    out.extend_from_slice(bytes);
    out
}

/// A 4x4x2 grid with every class and the ignore label (selector 1 in the voxel targets).
fn small_grid() -> LabelGrid {
    let dims = GridDims {
        nx: 4,
        ny: 4,
        nz: 2,
    };
    let values = (0..dims.len() as u8).map(|i| if i == 31 { 255 } else { i % 20 });
    LabelGrid::from_vec(dims, values.collect()).expect("32 values")
}

/// A tiny safetensors file: an f32 and a bf16 tensor and metadata.
fn small_safetensors() -> Vec<u8> {
    let mut header = String::from(
        r#"{"__metadata__":{"config":"tiny"},"a":{"dtype":"F32","shape":[2,2],"data_offsets":[0,16]},"b":{"dtype":"BF16","shape":[3],"data_offsets":[16,22]}}"#,
    );
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    for v in [1.0f32, -2.0, 0.5, 3.25] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&[0x80, 0x3f, 0x00, 0xc0, 0x00, 0x00]);
    out
}

/// Socket frames of one hop (`selector` as in the frame target): two good ones, each with its
/// checksum and the target's model id, then a tombstone.
fn frames(selector: u8, dtype: DType, shape: &[usize], elem: usize) -> Vec<u8> {
    let mut out = vec![selector];
    let len: usize = shape.iter().product();
    for sequence in 0..2u64 {
        let mut header = FrameHeader {
            sequence,
            frame_id: sequence,
            ack_floor: 0,
            dtype: dtype as u32,
            model_id: [0x5a; MODEL_ID_LEN],
            ..FrameHeader::default()
        };
        header.set_shape(shape);
        let payload: Vec<u8> = (0..len * elem).map(|i| (i % 7) as u8).collect();
        header.seal_checksum(&payload);
        write_frame(&mut out, &header, &payload).expect("writing to memory");
    }
    let mut tombstone = FrameHeader {
        sequence: 5,
        dtype: dtype as u32,
        ..FrameHeader::default()
    };
    tombstone.mark_dropped(flowssc_wire::DropReason::Overload);
    write_frame::<u8>(&mut out, &tombstone, &[]).expect("writing to memory");
    out
}

/// Every seed.
pub fn seed_corpus() -> Vec<Seed> {
    let origin = Path::new("seed");
    let calib = Calib::parse(CALIB, origin).expect("the seed calibration parses");
    let grid = small_grid();
    let label = encode_label(&grid, origin).expect("the seed grid encodes");
    let bits = (0..grid.dims().len()).map(|i| i % 3 == 0).collect();
    let mask = VoxelMask::from_vec(grid.dims(), bits).expect("one bit per voxel");
    let npy_u8 = encode_grid(&grid, NpyDtype::U8, LabelEncoding::ClassIndices, origin)
        .expect("the seed grid encodes as npy");
    let npy_ids = encode_grid(&grid, NpyDtype::U16, LabelEncoding::OriginalIds, origin)
        .expect("the seed grid encodes as npy");
    let image = RgbImage {
        width: 5,
        height: 3,
        pixels: (0..45).map(|i| (i * 5) as u8).collect(),
    };
    let png = encode_png(&image, origin).expect("the seed image encodes");
    let camera = Camera::from_calib(&calib, 1226, 370, Projection::Exact).to_toml();
    vec![
        seed("calib", "kitti-08", CALIB.as_bytes().to_vec()),
        seed("voxels", "label-4x4x2", with_selector(1, &label)),
        seed("voxels", "mask-4x4x2", with_selector(1, &encode_mask(&mask))),
        seed("npy", "u8-class-indices-4x4x2", with_selector(2, &npy_u8)),
        seed("npy", "u16-original-ids-4x4x2", with_selector(3, &npy_ids)),
        seed("png", "rgb-5x3", png),
        seed("camera_toml", "kitti-08", camera.into_bytes()),
        seed("pipeline_toml", "default", default_config_text().into_bytes()),
        seed("model_toml", "tiny", include_bytes!("../../../config/models/tiny.toml").to_vec()),
        seed("model_toml", "edge", include_bytes!("../../../config/models/edge.toml").to_vec()),
        seed("safetensors", "two-tensors", small_safetensors()),
        seed("frame", "image", frames(0b1100, DType::U8, &[3, 4, 3], 1)),
        seed("frame", "coarse", frames(0b1101, DType::U8, &[4, 4, 2], 1)),
        seed("frame", "latent", frames(0b1110, DType::F32, &[2, 3], 4)),
        seed("frame", "labels", frames(0b1111, DType::U8, &[8], 1)),
        seed(
            "run_files",
            "manifest",
            b"\0frame,status,reason\n000000,ok,\n000001,degraded,frame-deadline\n000002,dropped,image-shape\n".to_vec(),
        ),
        seed("run_files", "poison", b"\x013\n17\n".to_vec()),
    ]
}
