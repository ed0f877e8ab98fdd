//! GEMM determinism across thread counts, and rejection of bad arguments.

mod gemm_support;

use flowssc_kernels::Isa;
use flowssc_kernels::gemm::{
    Activation, Epilogue, GemmError, PackedWeights, Residual, WeightDtype, gemm,
};
use gemm_support::{DTYPES, EpiSpec, Problem, ResidualKind};

fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let spec = EpiSpec {
        bias: true,
        act: Activation::GeluTanh,
        scale: true,
        shift: false,
        residual: ResidualKind::InPlace,
    };
    // Several row blocks (MC = 144), column blocks (split by thread count) and K blocks
    // (KC = 768), and a last odd panel (800 = 25 x 32).
    let p = Problem::new(7, (300, 1100, 800), (3, 1), spec);
    for dtype in DTYPES {
        let w = p.pack(dtype);
        for (isa, bf16_a) in Isa::available()
            .into_iter()
            .flat_map(|isa| [(isa, false), (isa, true)])
        {
            let one = in_pool(1, || p.run(isa, &w, bf16_a));
            for threads in [2, 3] {
                let other = in_pool(threads, || p.run(isa, &w, bf16_a));
                let same = one
                    .iter()
                    .zip(&other)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same,
                    "{isa} {dtype:?} bf16 A {bf16_a}: 1 and {threads} threads differ"
                );
            }
        }
    }
}

#[test]
fn packing_from_either_layout_stores_the_same_weights() {
    let (k, n) = (37, 45);
    let out_in: Vec<f32> = (0..n * k).map(|i| (i as f32 * 0.37).sin()).collect();
    let in_out: Vec<f32> = (0..k * n).map(|i| out_in[(i % n) * k + i / n]).collect();
    for dtype in DTYPES {
        let a = PackedWeights::from_out_in(&out_in, n, k, dtype).unwrap();
        let b = PackedWeights::from_in_out(&in_out, k, n, dtype).unwrap();
        for kk in 0..k {
            for j in 0..n {
                assert_eq!(a.get(kk, j).to_bits(), b.get(kk, j).to_bits());
                let exact = out_in[j * k + kk];
                let stored = a.get(kk, j);
                match dtype {
                    WeightDtype::F32 => assert_eq!(stored, exact),
                    WeightDtype::Bf16 => assert_eq!(stored, half::bf16::from_f32(exact).to_f32()),
                    WeightDtype::F16 => assert_eq!(stored, half::f16::from_f32(exact).to_f32()),
                }
            }
        }
    }
}

#[test]
fn bad_arguments_are_rejected_with_what_was_expected() {
    assert_eq!(
        PackedWeights::from_out_in(&[0f32; 5], 2, 3, WeightDtype::F32).unwrap_err(),
        GemmError::WeightLength {
            what: "weight [out, in]",
            rows: 2,
            cols: 3,
            found: 5
        }
    );
    let w = PackedWeights::from_out_in(&[0f32; 6], 2, 3, WeightDtype::F32).unwrap();
    let isa = Isa::Scalar;
    let plain = Epilogue::default();
    let mut c = vec![0f32; 8];
    let err = gemm(isa, 4, &[0.0; 11], 3, &w, &mut c, 2, &plain).unwrap_err();
    assert_eq!(
        err,
        GemmError::Length {
            what: "A",
            expected: 12,
            found: 11
        }
    );
    let err = gemm(isa, 4, &[0.0; 12], 2, &w, &mut c, 2, &plain).unwrap_err();
    assert_eq!(
        err,
        GemmError::Stride {
            what: "A",
            expected: 3,
            found: 2
        }
    );
    let err = gemm(isa, 4, &[0.0; 12], 3, &w, &mut c[..7], 2, &plain).unwrap_err();
    assert_eq!(
        err,
        GemmError::Length {
            what: "C",
            expected: 8,
            found: 7
        }
    );
    let bias = [0f32; 3];
    let err = gemm(
        isa,
        4,
        &[0.0; 12],
        3,
        &w,
        &mut c,
        2,
        &plain.with_bias(&bias),
    )
    .unwrap_err();
    assert_eq!(
        err,
        GemmError::Length {
            what: "bias",
            expected: 2,
            found: 3
        }
    );
    let res = [0f32; 8];
    let bad_res = plain.with_residual(Residual::Matrix { data: &res, ld: 3 });
    let err = gemm(isa, 4, &[0.0; 12], 3, &w, &mut c, 2, &bad_res).unwrap_err();
    assert_eq!(
        err,
        GemmError::Length {
            what: "residual",
            expected: 11,
            found: 8
        }
    );
    if !Isa::Avx512Bf16.is_supported() {
        let err = gemm(Isa::Avx512Bf16, 4, &[0.0; 12], 3, &w, &mut c, 2, &plain).unwrap_err();
        assert_eq!(err, GemmError::Unsupported(Isa::Avx512Bf16));
    }
}
