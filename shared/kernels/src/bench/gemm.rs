//! Benchmark cases of the gemm kernels, with faer's f32 matmul at the same shapes
//! (kernel `"gemm-faer"`) for a side-by-side comparison.

use super::probe::values;
use super::{Case, PeakKind};
use crate::Isa;
use crate::gemm::{Epilogue, PackedWeights, WeightDtype, gemm};

/// Token counts of the issue's shapes (M).
const TOKENS: [usize; 2] = [1296, 5184];
/// (K, N) of the issue's shapes: attention projections, MLP up and MLP down at width 768.
const LAYERS: [(usize, usize); 3] = [(768, 768), (768, 3072), (3072, 768)];
/// (M, K, N) of the configs' other linear layers (`config/models/*.toml`): the paper DiT's
/// fused qkv (5184 tokens, 768 -> 2304), the edge DiT's MLP (1296 tokens, 256 -> 1024 -> 256)
/// and the paper VecSet encoder's projections (20,480 queries, 256 -> 256).
const MODEL_SHAPES: [(usize, usize, usize); 4] = [
    (5184, 768, 2304),
    (1296, 256, 1024),
    (1296, 1024, 256),
    (20480, 256, 256),
];

fn shape(m: usize, k: usize, n: usize) -> String {
    format!("M={m} K={k} N={n}")
}

/// The gemm cases at model shapes: ours in f32, bf16 and f16 weights, and faer's f32.
pub fn cases() -> Vec<Case> {
    let mut cases = Vec::new();
    let issue = TOKENS
        .into_iter()
        .flat_map(|m| LAYERS.into_iter().map(move |(k, n)| (m, k, n)));
    for (m, k, n) in issue.chain(MODEL_SHAPES) {
        let flops = 2.0 * (m * k * n) as f64;
        for dtype in [WeightDtype::F32, WeightDtype::Bf16, WeightDtype::F16] {
            let peak = if dtype == WeightDtype::Bf16 {
                PeakKind::Bf16Dot
            } else {
                PeakKind::F32Fma
            };
            let run = ours(m, k, n, dtype);
            cases.push(Case::new(
                "gemm",
                dtype.label(),
                shape(m, k, n),
                flops,
                peak,
                run,
            ));
        }
        let run = faer_f32(m, k, n);
        let case = Case::new(
            "gemm-faer",
            "f32",
            shape(m, k, n),
            flops,
            PeakKind::F32Fma,
            run,
        );
        cases.push(case);
    }
    cases
}

/// One call of our gemm on the active path (bias fused, as in the model's linear layers).
fn ours(m: usize, k: usize, n: usize, dtype: WeightDtype) -> impl FnMut() + Send + 'static {
    let a = values(m * k, 1);
    let weight = values(n * k, 2);
    let bias = values(n, 3);
    let packed = PackedWeights::from_out_in(&weight, n, k, dtype).expect("dims match");
    let mut c = vec![0f32; m * n];
    let isa = Isa::active();
    move || {
        let epi = Epilogue::default().with_bias(&bias);
        gemm(isa, m, &a, k, &packed, &mut c, n, &epi).expect("dims match");
    }
}

/// One call of faer's f32 matmul, `C = A x W` with W as `[K, N]`, in the current rayon pool.
fn faer_f32(m: usize, k: usize, n: usize) -> impl FnMut() + Send + 'static {
    use faer::linalg::matmul::matmul;
    use faer::{Accum, MatMut, MatRef, Par};
    let a = values(m * k, 1);
    let w = values(k * n, 2);
    let mut c = vec![0f32; m * n];
    move || {
        let lhs = MatRef::from_row_major_slice(&a, m, k);
        let rhs = MatRef::from_row_major_slice(&w, k, n);
        let dst = MatMut::from_row_major_slice_mut(&mut c, m, n);
        matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::rayon(0));
    }
}
