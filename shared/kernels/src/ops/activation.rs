//! GELU (tanh approximation) and SiLU, elementwise and in place.
//!
//! Both are written as `x * sigmoid(z)`: SiLU with `z = x`, tanh-GELU with
//! `z = 2 sqrt(2/pi) (x + 0.044715 x^3)`, because `0.5 (1 + tanh(u)) = sigmoid(2u)`. That form
//! needs one `exp` and one division and saturates cleanly: large negative inputs give `-0`, large
//! positive inputs give `x`.

use rayon::prelude::*;

use super::{ELEMS_PER_TASK, OpsError, check_isa};
use crate::Isa;

#[cfg(target_arch = "x86_64")]
use super::vmath::{exp_avx2, exp_avx512, tail_mask16};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// `sqrt(2 / pi)`, the tanh-GELU input scale.
const GELU_SQRT_2_OVER_PI: f32 = 0.797_884_6;
/// The tanh-GELU cubic coefficient.
const GELU_CUBIC: f32 = 0.044_715;

/// Which activation a kernel applies.
#[derive(Clone, Copy)]
enum Act {
    Gelu,
    Silu,
}

/// Applies tanh-approximated GELU, `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`, to every
/// element in place (PyTorch `gelu(approximate="tanh")`).
pub fn gelu_tanh_in_place(isa: Isa, xs: &mut [f32]) -> Result<(), OpsError> {
    apply(isa, xs, Act::Gelu, "gelu_tanh_in_place")
}

/// Applies SiLU, `x * sigmoid(x)`, to every element in place.
pub fn silu_in_place(isa: Isa, xs: &mut [f32]) -> Result<(), OpsError> {
    apply(isa, xs, Act::Silu, "silu_in_place")
}

fn apply(isa: Isa, xs: &mut [f32], act: Act, op: &'static str) -> Result<(), OpsError> {
    check_isa(op, isa)?;
    xs.par_chunks_mut(ELEMS_PER_TASK)
        .for_each(|chunk| apply_chunk(isa, chunk, act));
    Ok(())
}

fn apply_chunk(isa: Isa, xs: &mut [f32], act: Act) {
    match isa {
        Isa::Scalar => apply_scalar(xs, act),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `apply` checked that this CPU supports the path's features.
        Isa::Avx2 => unsafe { apply_avx2(xs, act) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { apply_avx512(xs, act) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => apply_scalar(xs, act),
    }
}

/// The sigmoid argument `z` of `x * sigmoid(z)`.
fn sigmoid_arg(x: f32, act: Act) -> f32 {
    match act {
        Act::Gelu => 2.0 * GELU_SQRT_2_OVER_PI * x * (1.0 + GELU_CUBIC * x * x),
        Act::Silu => x,
    }
}

fn apply_scalar(xs: &mut [f32], act: Act) {
    for x in xs {
        *x /= 1.0 + (-sigmoid_arg(*x, act)).exp();
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn act_avx512(x: __m512, act: Act) -> __m512 {
    let neg_z = match act {
        Act::Gelu => {
            let x2 = _mm512_mul_ps(x, x);
            let poly = _mm512_fmadd_ps(x2, _mm512_set1_ps(GELU_CUBIC), _mm512_set1_ps(1.0));
            _mm512_mul_ps(
                _mm512_mul_ps(x, _mm512_set1_ps(-2.0 * GELU_SQRT_2_OVER_PI)),
                poly,
            )
        }
        Act::Silu => _mm512_sub_ps(_mm512_setzero_ps(), x),
    };
    let denom = _mm512_add_ps(_mm512_set1_ps(1.0), exp_avx512(neg_z));
    _mm512_div_ps(x, denom)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn apply_avx512(xs: &mut [f32], act: Act) {
    let n = xs.len();
    let ptr = xs.as_mut_ptr();
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: `i + 16 <= n`, so the 16 lanes are inside `xs`.
        unsafe {
            let v = _mm512_loadu_ps(ptr.add(i));
            _mm512_storeu_ps(ptr.add(i), act_avx512(v, act));
        }
        i += 16;
    }
    if i < n {
        let mask = tail_mask16(n - i);
        // SAFETY: masked lanes beyond `n` are neither read nor written.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, ptr.add(i));
            _mm512_mask_storeu_ps(ptr.add(i), mask, act_avx512(v, act));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn act_avx2(x: __m256, act: Act) -> __m256 {
    let neg_z = match act {
        Act::Gelu => {
            let x2 = _mm256_mul_ps(x, x);
            let poly = _mm256_fmadd_ps(x2, _mm256_set1_ps(GELU_CUBIC), _mm256_set1_ps(1.0));
            _mm256_mul_ps(
                _mm256_mul_ps(x, _mm256_set1_ps(-2.0 * GELU_SQRT_2_OVER_PI)),
                poly,
            )
        }
        Act::Silu => _mm256_sub_ps(_mm256_setzero_ps(), x),
    };
    let denom = _mm256_add_ps(_mm256_set1_ps(1.0), exp_avx2(neg_z));
    _mm256_div_ps(x, denom)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn apply_avx2(xs: &mut [f32], act: Act) {
    let mut chunks = xs.chunks_exact_mut(8);
    for chunk in &mut chunks {
        // SAFETY: the chunk has exactly 8 elements.
        unsafe {
            let v = _mm256_loadu_ps(chunk.as_ptr());
            _mm256_storeu_ps(chunk.as_mut_ptr(), act_avx2(v, act));
        }
    }
    let tail = chunks.into_remainder();
    if !tail.is_empty() {
        // The tail goes through the same vector code via a stack buffer.
        let mut buf = [0.0f32; 8];
        buf[..tail.len()].copy_from_slice(tail);
        // SAFETY: `buf` has 8 elements.
        unsafe {
            let v = _mm256_loadu_ps(buf.as_ptr());
            _mm256_storeu_ps(buf.as_mut_ptr(), act_avx2(v, act));
        }
        let len = tail.len();
        tail.copy_from_slice(&buf[..len]);
    }
}
