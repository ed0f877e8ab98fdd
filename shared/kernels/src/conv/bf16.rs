//! The caller-owned workspace of the bf16 paths: the input converted once per call to bf16
//! channel pairs.

use rayon::prelude::*;

use super::pack::bf16_bits;
use crate::Isa;

/// Positions converted per rayon task.
const CONVERT_CHUNK: usize = 1024;

/// Scratch memory of the convolution kernels, owned by the caller and reused across calls.
///
/// The bf16 paths convert the f32 input to bf16 pairs (`Cin` padded to even) before the
/// microkernels run; direct convs with padding hold a zero-padded copy of their input here; the
/// transposed head its features transposed into voxel blocks. Buffers grow to the largest input
/// seen and are never shrunk, so a workspace reused across a model's layers allocates only on
/// its first calls.
#[derive(Debug, Default)]
pub struct ConvWorkspace {
    pairs: Vec<u32>,
    /// Features transposed into blocks of voxels (the transposed argmax head).
    planar: Vec<u32>,
    /// The direct convs' zero-padded input (f32 bits or bf16 pairs), see `padded.rs`.
    pub(super) padded: Vec<u32>,
}

impl ConvWorkspace {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes currently held.
    pub fn capacity_bytes(&self) -> usize {
        let words = self.pairs.capacity() + self.planar.capacity() + self.padded.capacity();
        words * std::mem::size_of::<u32>()
    }

    /// The first `len` words of the planar buffer (grown once, contents unspecified).
    pub(crate) fn planar(&mut self, len: usize) -> &mut [u32] {
        if self.planar.len() < len {
            self.planar.resize(len, 0);
        }
        &mut self.planar[..len]
    }

    /// [`ConvWorkspace::convert`] of `input`, and the first `planar_len` words of the planar
    /// buffer beside it.
    pub(crate) fn convert_with_planar(
        &mut self,
        isa: Isa,
        input: &[f32],
        cin: usize,
        planar_len: usize,
    ) -> (&[u32], &mut [u32]) {
        self.planar(planar_len);
        let pairs_len = self.convert(isa, input, cin).len();
        (&self.pairs[..pairs_len], &mut self.planar[..planar_len])
    }

    /// `input` rounded to bf16 (nearest even, as [`ConvWorkspace::convert`] rounds it) and
    /// kept as f32, and the first `planar_len` f32 of the planar buffer beside it: the input
    /// of the transposed head's bf16 weights run through its f32 kernels.
    pub(crate) fn rounded_with_planar(
        &mut self,
        input: &[f32],
        planar_len: usize,
    ) -> (&[f32], &mut [f32]) {
        self.planar(planar_len);
        if self.padded.len() < input.len() {
            self.padded.resize(input.len(), 0);
        }
        let rounded: &mut [f32] = bytemuck::cast_slice_mut(&mut self.padded[..input.len()]);
        rounded
            .par_chunks_mut(CONVERT_CHUNK)
            .zip(input.par_chunks(CONVERT_CHUNK))
            .for_each(|(dst, src)| {
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d = half::bf16::from_f32(s).to_f32();
                }
            });
        (
            bytemuck::cast_slice(&self.padded[..input.len()]),
            bytemuck::cast_slice_mut(&mut self.planar[..planar_len]),
        )
    }

    /// Converts `positions` rows of `cin` f32 channels into `ceil(cin / 2)` pair words per row
    /// (low half = even channel, the last odd channel paired with zero) and returns them.
    pub(crate) fn convert(&mut self, isa: Isa, input: &[f32], cin: usize) -> &[u32] {
        let pairs = cin.div_ceil(2);
        let positions = input.len() / cin.max(1);
        let len = positions * pairs;
        if self.pairs.len() < len {
            self.pairs.resize(len, 0);
        }
        if len == 0 {
            return &[];
        }
        self.pairs[..len]
            .par_chunks_mut(CONVERT_CHUNK * pairs)
            .zip(input.par_chunks(CONVERT_CHUNK * cin))
            .for_each(|(dst, src)| convert_rows(isa, src, dst, cin));
        &self.pairs[..len]
    }
}

/// Converts whole rows of `cin` channels.
pub(super) fn convert_rows(isa: Isa, src: &[f32], dst: &mut [u32], cin: usize) {
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512Bf16 && cin.is_multiple_of(2) {
        // SAFETY: the ISA is supported (an `Isa` is only handed out for this CPU's paths), and
        // with an even `cin` the pair words are exactly the flat bf16 array of `src`.
        unsafe { convert_flat_avx512bf16(src, dst) };
        return;
    }
    let _ = isa;
    let pairs = cin.div_ceil(2);
    for (src, dst) in src.chunks_exact(cin).zip(dst.chunks_exact_mut(pairs)) {
        for (i, word) in dst.iter_mut().enumerate() {
            let lo = bf16_bits(src[2 * i]);
            let hi = src.get(2 * i + 1).map_or(0, |&v| bf16_bits(v));
            *word = u32::from(lo) | (u32::from(hi) << 16);
        }
    }
}

/// `dst` as a flat bf16 array (two per word) = `src` rounded to nearest even.
///
/// # Safety
/// The CPU must support AVX-512F and AVX-512 BF16; `dst.len() * 2 == src.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn convert_flat_avx512bf16(src: &[f32], dst: &mut [u32]) {
    use std::arch::x86_64::*;
    debug_assert_eq!(dst.len() * 2, src.len());
    let full = src.len() / 32;
    let out = dst.as_mut_ptr().cast::<u16>();
    for i in 0..full {
        // SAFETY: block `i` covers src[32i..32i+32] and 16 words of dst, both in bounds.
        unsafe {
            let lo = _mm512_loadu_ps(src.as_ptr().add(32 * i));
            let hi = _mm512_loadu_ps(src.as_ptr().add(32 * i + 16));
            let packed: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
            _mm512_storeu_si512(out.add(32 * i).cast(), packed);
        }
    }
    for (j, &value) in src.iter().enumerate().skip(32 * full) {
        // SAFETY: j < src.len() == 2 * dst.len() bf16 slots.
        unsafe { *out.add(j) = bf16_bits(value) };
    }
}
