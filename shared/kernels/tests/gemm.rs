//! GEMM against an f64 reference: every path, every weight dtype, every epilogue, odd shapes
//! and strides, sizes around the SIMD width (16 / 8), the tiles (6 / 4 rows, 32 / 64 columns)
//! and the blocks (MC = 144, NC up to 1536, KC = 768, AVX2 KC = 256) +-1.

mod gemm_support;

use flowssc_kernels::gemm::Activation;
use gemm_support::{EpiSpec, Problem, ResidualKind, check_all_paths, epi_strategy};
use proptest::prelude::*;

/// Sizes of M around tile heights and the MC block.
const EDGE_M: [usize; 12] = [0, 1, 3, 4, 5, 6, 7, 11, 12, 13, 143, 145];
/// Sizes of N around the SIMD widths, the panel width and the NC block.
const EDGE_N: [usize; 20] = [
    0, 1, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65, 95, 97, 383, 385, 1535, 1537,
];
/// Sizes of K around pairs and the KC block.
const EDGE_K: [usize; 14] = [0, 1, 2, 3, 16, 17, 255, 256, 257, 513, 767, 768, 769, 1537];

#[test]
fn single_element() {
    check_all_paths(&Problem::new(1, (1, 1, 1), (0, 0), EpiSpec::PLAIN));
}

#[test]
fn empty_dims_write_nothing_or_only_the_epilogue() {
    for (i, dims) in [(0, 5, 7), (5, 0, 7), (5, 7, 0), (0, 0, 0)]
        .into_iter()
        .enumerate()
    {
        let spec = EpiSpec {
            bias: true,
            act: Activation::Silu,
            scale: true,
            shift: true,
            residual: ResidualKind::InPlace,
        };
        check_all_paths(&Problem::new(10 + i as u64, dims, (2, 3), spec));
    }
}

#[test]
fn edge_sizes_of_each_dimension() {
    let mut seed = 100;
    let mut run = |dims| {
        seed += 1;
        check_all_paths(&Problem::new(seed, dims, (1, 2), EpiSpec::PLAIN));
    };
    for m in EDGE_M {
        run((m, 40, 45));
    }
    for n in EDGE_N {
        run((13, 37, n));
    }
    for k in EDGE_K {
        run((14, k, 33));
    }
    // Several MC x NC blocks and K blocks at once.
    run((145, 257, 385));
    run((145, 769, 97));
}

#[test]
fn every_epilogue_at_a_multi_block_shape() {
    let acts = [
        Activation::None,
        Activation::GeluTanh,
        Activation::Silu,
        Activation::Relu,
    ];
    let residuals = [
        ResidualKind::None,
        ResidualKind::Matrix,
        ResidualKind::InPlace,
    ];
    let mut seed = 500;
    for act in acts {
        for residual in residuals {
            seed += 1;
            let spec = EpiSpec {
                bias: true,
                act,
                scale: true,
                shift: true,
                residual,
            };
            check_all_paths(&Problem::new(seed, (25, 300, 70), (3, 5), spec));
        }
    }
}

fn dim(edges: &'static [usize], max: usize) -> impl Strategy<Value = usize> {
    prop_oneof![prop::sample::select(edges), 0..=max]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn random_shapes_strides_and_epilogues(
        seed in any::<u64>(),
        m in dim(&EDGE_M, 40),
        k in dim(&EDGE_K, 300),
        n in dim(&EDGE_N, 100),
        pad_a in 0usize..5,
        pad_c in 0usize..5,
        spec in epi_strategy(),
    ) {
        check_all_paths(&Problem::new(seed, (m, k, n), (pad_a, pad_c), spec));
    }
}
