//! The fused epilogue: bias, optional residual add and activation, applied to an accumulator
//! tile while it is in L1, then written to the output rows.

use super::micro::MAX_MR;
use crate::Isa;
use crate::ops::pow2_of_integer;

/// Activation applied in the epilogue.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Identity.
    None,
    /// `max(x, 0)`.
    Relu,
    /// `x * sigmoid(x)`.
    Silu,
    /// GELU, tanh approximation: `0.5 x (1 + tanh(sqrt(2 / pi) (x + 0.044715 x^3)))`.
    GeluTanh,
}

/// Where a residual is added relative to the activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResidualAt {
    /// `act(conv + bias + residual)` (ResNet: `relu(bn(conv(x)) + skip)`).
    BeforeActivation,
    /// `act(conv + bias) + residual`.
    AfterActivation,
}

/// A residual tensor added in the epilogue; same layout and length as the output.
#[derive(Clone, Copy, Debug)]
pub struct Residual<'a> {
    /// The values, laid out like the output.
    pub data: &'a [f32],
    /// Where they are added.
    pub at: ResidualAt,
}

/// `exp(x)` to about 2e-7 relative error for `x` in `[-87, 88]` (clamped outside), written
/// branch-free so it vectorises: `2^n * p(r)` with `r = x - n ln 2`, `|r| <= ln 2 / 2`, and
/// `p(r) = 1 + r + r^2 q(r)` with the degree-5 `q` of Cephes' `expf`. Fused multiply-adds
/// compile to FMA instructions in the SIMD epilogues (the scalar path is the slow reference).
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const Q: [f32; 6] = [
        1.987_569_1e-4,
        1.398_2e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ];
    let x = x.clamp(-87.0, 88.0);
    let n = x.mul_add(LOG2_E, 0.5).floor();
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, x));
    let mut q = Q[0];
    for &c in &Q[1..] {
        q = q.mul_add(r, c);
    }
    let p = q.mul_add(r * r, r) + 1.0;
    p * pow2_of_integer(n)
}

/// `x * sigmoid(x)`.
#[inline(always)]
pub(crate) fn silu(x: f32) -> f32 {
    x / (1.0 + exp_approx(-x))
}

/// GELU (tanh form), using `0.5 (1 + tanh(u)) = sigmoid(2u)`.
#[inline(always)]
pub(crate) fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    let u = SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x);
    x / (1.0 + exp_approx(-2.0 * u))
}

/// Where one accumulator tile goes.
pub(crate) struct TileOut<'a> {
    /// Start of each valid output row (column 0).
    pub rows: [*mut f32; MAX_MR],
    /// Start of each valid residual row, when a residual is given.
    pub residual: Option<([*const f32; MAX_MR], ResidualAt)>,
    /// Rows to write.
    pub m_valid: usize,
    /// First output column of the tile.
    pub col0: usize,
    /// Columns to write.
    pub ncols: usize,
    /// Bias of all columns.
    pub bias: &'a [f32],
    /// Activation.
    pub act: Activation,
}

/// Applies the epilogue to `acc` (`[m][acc_stride]`, column 0 = output column `col0`) and
/// writes the result.
///
/// # Safety
/// `acc` must hold `m_valid` rows of `ncols` floats at stride `acc_stride`; every output (and
/// residual) row pointer must be valid for columns `col0 .. col0 + ncols`, and output rows must
/// not overlap `acc` or each other.
pub(crate) unsafe fn store_tile(isa: Isa, acc: *const f32, acc_stride: usize, out: &TileOut<'_>) {
    // SAFETY: forwarded contract; each variant is only chosen when the CPU supports it.
    unsafe {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 | Isa::Avx512Bf16 => store_avx512(acc, acc_stride, out),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => store_avx2(acc, acc_stride, out),
            _ => store_body(acc, acc_stride, out),
        }
    }
}

/// # Safety
/// See [`store_tile`]; the CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn store_avx512(acc: *const f32, acc_stride: usize, out: &TileOut<'_>) {
    // SAFETY: forwarded contract.
    unsafe { store_body(acc, acc_stride, out) }
}

/// # Safety
/// See [`store_tile`]; the CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn store_avx2(acc: *const f32, acc_stride: usize, out: &TileOut<'_>) {
    // SAFETY: forwarded contract.
    unsafe { store_body(acc, acc_stride, out) }
}

/// The epilogue body, inlined into each ISA wrapper so it vectorises for that ISA.
///
/// # Safety
/// See [`store_tile`].
#[inline(always)]
unsafe fn store_body(acc: *const f32, acc_stride: usize, out: &TileOut<'_>) {
    let bias = &out.bias[out.col0..out.col0 + out.ncols];
    for m in 0..out.m_valid {
        // SAFETY: the caller guarantees these ranges are valid and disjoint.
        let (acc_row, out_row, residual) = unsafe {
            (
                std::slice::from_raw_parts(acc.add(m * acc_stride), out.ncols),
                std::slice::from_raw_parts_mut(out.rows[m].add(out.col0), out.ncols),
                out.residual.map(|(rows, at)| {
                    (
                        std::slice::from_raw_parts(rows[m].add(out.col0), out.ncols),
                        at,
                    )
                }),
            )
        };
        match out.act {
            Activation::None => row(acc_row, bias, residual, out_row, |v| v),
            Activation::Relu => row(acc_row, bias, residual, out_row, |v| v.max(0.0)),
            Activation::Silu => row(acc_row, bias, residual, out_row, silu),
            Activation::GeluTanh => row(acc_row, bias, residual, out_row, gelu_tanh),
        }
    }
}

/// One output row: `act(acc + bias [+ residual]) [+ residual]`.
#[inline(always)]
fn row(
    acc: &[f32],
    bias: &[f32],
    residual: Option<(&[f32], ResidualAt)>,
    out: &mut [f32],
    act: impl Fn(f32) -> f32,
) {
    match residual {
        None => {
            for ((o, &a), &b) in out.iter_mut().zip(acc).zip(bias) {
                *o = act(a + b);
            }
        }
        Some((res, ResidualAt::BeforeActivation)) => {
            for (((o, &a), &b), &r) in out.iter_mut().zip(acc).zip(bias).zip(res) {
                *o = act(a + b + r);
            }
        }
        Some((res, ResidualAt::AfterActivation)) => {
            for (((o, &a), &b), &r) in out.iter_mut().zip(acc).zip(bias).zip(res) {
                *o = act(a + b) + r;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activations_of_nan_stay_nan() {
        assert!(silu(f32::NAN).is_nan() && gelu_tanh(f32::NAN).is_nan());
    }

    #[test]
    fn activations_match_f64_definitions() {
        for i in -2000..=2000 {
            let x = i as f32 * 0.01;
            let xd = f64::from(x);
            let silu_ref = xd / (1.0 + (-xd).exp());
            let u = (2.0 / std::f64::consts::PI).sqrt() * (xd + 0.044715 * xd * xd * xd);
            let gelu_ref = 0.5 * xd * (1.0 + u.tanh());
            for (got, want) in [(silu(x), silu_ref), (gelu_tanh(x), gelu_ref)] {
                let err = (f64::from(got) - want).abs();
                assert!(
                    err <= 1e-6 * (1.0 + want.abs()),
                    "x={x} got={got} want={want}"
                );
            }
        }
        for x in [-1e30_f32, -200.0, 200.0, 1e30] {
            assert!(silu(x).is_finite() && gelu_tanh(x).is_finite(), "x={x}");
        }
    }
}
