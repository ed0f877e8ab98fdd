//! TEST ONLY (`compute = "test-transform"`, `source.kind = "test-pattern"`): a deterministic
//! stand-in for the models that proves transport, ordering and supervision across real
//! processes. Every output element depends on a hash of the whole input, so a mixed, stale or
//! corrupted payload gives a different output; [`expected_output`] recomputes the chain.

use core::marker::PhantomData;

use flowssc_wire::{FrameHeader, Hop, Stage, fnv1a64, now_ns};

use flowssc_stage::{ComputeError, FrameSource, StageCompute};

/// Element types the test transform can produce from a 64-bit hash.
pub trait FromHash: Copy {
    /// A value from the hash (f32 in [0, 1), never NaN).
    fn from_hash(h: u64) -> Self;
}

impl FromHash for u8 {
    fn from_hash(h: u64) -> Self {
        (h >> 56) as u8
    }
}

impl FromHash for f32 {
    fn from_hash(h: u64) -> Self {
        (h >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn mix(mut x: u64) -> u64 {
    // splitmix64 finaliser.
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// Writes the test transform of `input` (bytes) for `stage` into `output`.
pub fn transform_into<T: FromHash>(stage: Stage, input: &[u8], output: &mut [T]) {
    let seed = fnv1a64(input) ^ ((stage as u64) << 56);
    for (j, out) in output.iter_mut().enumerate() {
        *out = T::from_hash(mix(seed ^ mix(j as u64)));
    }
}

/// Writes the test-pattern image of frame `index` into `image`.
pub fn pattern_into(index: u64, image: &mut [u8]) {
    let seed = mix(index.wrapping_add(0x5eed));
    for (j, px) in image.iter_mut().enumerate() {
        *px = u8::from_hash(mix(seed ^ j as u64));
    }
}

/// The output labels the test pipeline must deliver for frame `index`, given the element
/// counts of the image, coarse and latent hops and of the output.
pub fn expected_output(index: u64, image_len: usize, lens: [usize; 3]) -> Vec<u8> {
    let mut image = vec![0u8; image_len];
    pattern_into(index, &mut image);
    let mut coarse = vec![0u8; lens[0]];
    transform_into(Stage::Coarse, &image, &mut coarse);
    let mut latent = vec![0f32; lens[1]];
    transform_into(Stage::Refine, &coarse, &mut latent);
    let mut labels = vec![0u8; lens[2]];
    transform_into(Stage::Decode, bytemuck::cast_slice(&latent), &mut labels);
    labels
}

/// The coarse labels the test pipeline computes for frame `index` (what a DEGRADED output of
/// that frame must hold), given the element counts of the image and the coarse hop.
pub fn expected_coarse(index: u64, image_len: usize, coarse_len: usize) -> Vec<u8> {
    let mut image = vec![bytemuck::Zeroable::zeroed(); image_len];
    pattern_into(index, &mut image);
    let mut coarse = vec![0u8; coarse_len];
    transform_into(Stage::Coarse, bytemuck::cast_slice(&image), &mut coarse);
    coarse
}

/// The test-pattern frame source: `frames` synthetic images of `shape` (0 = endless).
pub struct TestPatternSource {
    frames: u64,
    shape: [usize; 3],
}

impl TestPatternSource {
    /// A source of `frames` images of `[channels, height, width]`.
    pub fn new(frames: u64, shape: [usize; 3]) -> Self {
        Self { frames, shape }
    }
}

impl FrameSource for TestPatternSource {
    fn frame_count(&self) -> Option<u64> {
        (self.frames > 0).then_some(self.frames)
    }

    fn image_len(&self, _index: u64) -> usize {
        self.shape.iter().product()
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [u8],
    ) -> Result<(), ComputeError> {
        pattern_into(index, image);
        header.frame_id = index;
        header.capture_ns = now_ns();
        header.set_shape(&self.shape);
        Ok(())
    }
}

/// The model id the test transform stamps on its outputs and, after coarse, requires on its
/// inputs (so the runtime's model-id check holds for test pipelines too).
pub const TEST_MODEL_ID: [u8; flowssc_wire::MODEL_ID_LEN] = *b"flowssc-test-transform-model-id!";

/// The test transform as a stage: output of the output hop's full `max-len`, rank 1.
pub struct HashTransform<In: Hop, Out: Hop> {
    stage: Stage,
    out_len: usize,
    _hops: PhantomData<(In, Out)>,
}

impl<In: Hop, Out: Hop> HashTransform<In, Out> {
    /// The transform of `stage`, writing `out_len` elements per frame.
    pub fn new(stage: Stage, out_len: usize) -> Self {
        Self {
            stage,
            out_len,
            _hops: PhantomData,
        }
    }
}

impl<In: Hop, Out: Hop> StageCompute for HashTransform<In, Out>
where
    Out::Elem: FromHash,
{
    type In = In;
    type Out = Out;

    fn input_model_id(&self) -> Option<[u8; flowssc_wire::MODEL_ID_LEN]> {
        (self.stage != Stage::Coarse).then_some(TEST_MODEL_ID)
    }

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.out_len)
    }

    fn compute(
        &mut self,
        _in_header: &FrameHeader,
        input: &[In::Elem],
        out_header: &mut FrameHeader,
        output: &mut [Out::Elem],
    ) -> Result<(), ComputeError> {
        // The runtime's admission (`shared/stage/src/admit.rs`) checked the header's shape,
        // payload length and checksum before this call.
        transform_into(self.stage, bytemuck::cast_slice(input), output);
        out_header.set_shape(&[output.len()]);
        out_header.model_id = TEST_MODEL_ID;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_depend_on_every_input_byte_and_the_frame() {
        let a = expected_output(3, 24, [16, 8, 32]);
        assert_eq!(a, expected_output(3, 24, [16, 8, 32]));
        assert_ne!(a, expected_output(4, 24, [16, 8, 32]));
        let mut x = [0u8; 8];
        let mut y = [0u8; 8];
        transform_into(Stage::Coarse, &[1, 2, 3], &mut x);
        transform_into(Stage::Coarse, &[1, 2, 4], &mut y);
        assert_ne!(x, y);
    }

    #[test]
    fn floats_are_finite_and_in_unit_range() {
        let mut v = [0f32; 1000];
        transform_into(Stage::Refine, b"abc", &mut v);
        assert!(v.iter().all(|x| (0.0..1.0).contains(x)));
    }
}
