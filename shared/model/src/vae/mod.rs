//! The VecSet VAE (spec sections 2-3): a cross-attention encoder from a label grid to a
//! normalised triplane latent, and a triplane decoder back to labels.

mod decoder;
mod encoder;
mod local;
mod simd;
mod tokens;
mod upsample_head;

pub use decoder::Decoder;
pub use encoder::Encoder;

/// Normalised cell centre `2 (i + 0.5) / n - 1`, computed in f64 and rounded once (as the
/// reference's `centres`).
pub(crate) fn centre(i: usize, n: usize) -> f32 {
    (2.0 * (i as f64 + 0.5) / n as f64 - 1.0) as f32
}
