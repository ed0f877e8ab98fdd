//! Attention kernels against a scalar f64 full-softmax reference, on every available path.

use flowssc_kernels::Isa;
use flowssc_kernels::attention::{
    Attention, AttentionError, Element, KEY_BLOCK, KeyMask, Precision, QUERY_BLOCK, Tokens,
    TokensMut, bf16,
};
use proptest::prelude::*;

/// Tolerance tiers, as a fraction of the largest |V| entry (the output's natural scale).
#[derive(Clone, Copy, Debug)]
enum Tier {
    /// f32 products (inputs possibly rounded to bf16 beforehand, as the reference is too).
    F32,
    /// `vdpbf16ps` products: the probabilities are rounded to bf16 (2^-9 relative) as well.
    Bf16Dot,
}

impl Tier {
    fn of(isa: Isa, precision: Precision) -> Tier {
        match (isa, precision) {
            (Isa::Avx512Bf16, Precision::Bf16) => Tier::Bf16Dot,
            _ => Tier::F32,
        }
    }

    fn tolerance(self) -> f64 {
        match self {
            Tier::F32 => 5e-6,
            Tier::Bf16Dot => 4e-3,
        }
    }
}

/// The values the kernel computes with: the inputs, rounded to bf16 when asked.
fn effective<T: Element>(x: T, precision: Precision) -> f64 {
    let x = x.to_f32();
    match precision {
        Precision::F32 => x as f64,
        Precision::Bf16 => bf16::from_f32(x).to_f32() as f64,
    }
}

/// Full-softmax f64 reference for dense `[rows, width]` matrices; a query without valid keys
/// gives zeros.
fn reference<T: Element>(attn: &Attention, q: &[T], k: &[T], v: &[T], valid: &[bool]) -> Vec<f64> {
    let (dh, width) = (attn.head_dim, attn.width());
    let p = attn.precision;
    let mut out = vec![0.0f64; attn.queries * width];
    let mut scores = vec![0.0f64; attn.keys];
    for h in 0..attn.heads {
        for i in 0..attn.queries {
            let mut max = f64::NEG_INFINITY;
            for j in 0..attn.keys {
                let dot: f64 = (0..dh)
                    .map(|d| {
                        effective(q[i * width + h * dh + d], p)
                            * effective(k[j * width + h * dh + d], p)
                    })
                    .sum();
                scores[j] = dot * attn.scale as f64;
                if valid[j] {
                    max = max.max(scores[j]);
                }
            }
            if max == f64::NEG_INFINITY {
                continue;
            }
            let mut total = 0.0;
            let row = &mut out[i * width + h * dh..][..dh];
            for j in (0..attn.keys).filter(|&j| valid[j]) {
                let e = (scores[j] - max).exp();
                total += e;
                for (d, o) in row.iter_mut().enumerate() {
                    *o += e * effective(v[j * width + h * dh + d], p);
                }
            }
            row.iter_mut().for_each(|o| *o /= total);
        }
    }
    out
}

/// Runs the kernel on dense matrices, returning the dense output.
fn run_dense<T: Element>(
    attn: &Attention,
    isa: Isa,
    q: &[T],
    k: &[T],
    v: &[T],
    mask: KeyMask<'_>,
) -> Vec<f32> {
    let width = attn.width();
    let mut out = vec![f32::NAN; attn.queries * width];
    let mut workspace = vec![f32::NAN; attn.workspace_len(isa)];
    attn.run(
        isa,
        Tokens::new(q, width),
        Tokens::new(k, width),
        Tokens::new(v, width),
        mask,
        TokensMut::new(&mut out, width),
        &mut workspace,
    )
    .unwrap();
    out
}

fn random(len: usize, seed: u64, amplitude: f32) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * amplitude
        })
        .collect()
}

#[derive(Clone, Debug)]
enum MaskKind {
    All,
    NoneValid,
    Random(u64),
    Length(usize),
    /// Only the keys from this index on are valid (whole masked key blocks before them).
    From(usize),
}

/// One randomised comparison against the reference.
#[derive(Clone, Debug)]
struct Check {
    heads: usize,
    head_dim: usize,
    queries: usize,
    keys: usize,
    mask_kind: MaskKind,
    bf16_inputs: bool,
    precision: Precision,
    seed: u64,
}

fn check_case(check: Check) {
    let Check {
        heads,
        head_dim,
        queries,
        keys,
        mask_kind,
        bf16_inputs,
        precision,
        seed,
    } = check;
    let attn = Attention::new(heads, head_dim, queries, keys).with_precision(precision);
    let width = attn.width();
    // Amplitude 2 gives logits of a few units: a peaked but not degenerate softmax.
    let q = random(queries * width, seed, 2.0);
    let k = random(keys * width, seed + 1, 2.0);
    let v = random(keys * width, seed + 2, 1.0);
    let flags: Vec<bool> = match mask_kind {
        MaskKind::All => vec![true; keys],
        MaskKind::NoneValid => vec![false; keys],
        MaskKind::Random(s) => random(keys, s, 1.0).iter().map(|x| *x > -0.3).collect(),
        MaskKind::Length(n) => (0..keys).map(|j| j < n.min(keys)).collect(),
        MaskKind::From(n) => (0..keys).map(|j| j >= n).collect(),
    };
    let mask = match mask_kind {
        MaskKind::All => KeyMask::All,
        MaskKind::Length(n) => KeyMask::Length(n.min(keys)),
        _ => KeyMask::Valid(&flags),
    };
    let vmax = v
        .iter()
        .fold(0.0f64, |m, x| m.max(x.abs() as f64))
        .max(1e-30);
    for isa in Isa::available() {
        let tol = Tier::of(isa, precision).tolerance() * vmax;
        let (got, want) = if bf16_inputs {
            let cast = |x: &[f32]| x.iter().map(|&x| bf16::from_f32(x)).collect::<Vec<_>>();
            let (q, k, v) = (cast(&q), cast(&k), cast(&v));
            (
                run_dense(&attn, isa, &q, &k, &v, mask),
                reference(&attn, &q, &k, &v, &flags),
            )
        } else {
            (
                run_dense(&attn, isa, &q, &k, &v, mask),
                reference(&attn, &q, &k, &v, &flags),
            )
        };
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let err = (*g as f64 - w).abs();
            assert!(
                err <= tol,
                "{isa} {precision:?} bf16_inputs={bf16_inputs} H={heads} Dh={head_dim} Nq={queries} \
                 Nk={keys} mask={mask_kind:?}: out[{i}] = {g}, reference {w}, error {err:e} > {tol:e}"
            );
        }
    }
}

fn around(sizes: &[usize]) -> Vec<usize> {
    sizes
        .iter()
        .flat_map(|&s| [s.saturating_sub(1), s, s + 1])
        .collect()
}

fn query_counts() -> impl Strategy<Value = usize> {
    prop_oneof![
        prop::sample::select(around(&[1, 6, QUERY_BLOCK])),
        1usize..150
    ]
}

fn key_counts() -> impl Strategy<Value = usize> {
    prop_oneof![
        prop::sample::select(around(&[0, 1, 16, 64, KEY_BLOCK])),
        0usize..600
    ]
}

fn mask_kinds() -> impl Strategy<Value = MaskKind> {
    prop_oneof![
        Just(MaskKind::All),
        Just(MaskKind::NoneValid),
        any::<u64>().prop_map(MaskKind::Random),
        (0usize..600).prop_map(MaskKind::Length),
        (0usize..600).prop_map(MaskKind::From),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]

    #[test]
    fn matches_the_f64_reference(
        heads in 1usize..=4,
        head_dim in prop::sample::select(vec![1usize, 15, 16, 17, 32, 64]),
        queries in query_counts(),
        keys in key_counts(),
        mask in mask_kinds(),
        bf16_inputs in any::<bool>(),
        bf16_precision in any::<bool>(),
        seed in any::<u64>(),
    ) {
        let precision = if bf16_precision { Precision::Bf16 } else { Precision::F32 };
        check_case(Check { heads, head_dim, queries, keys, mask_kind: mask, bf16_inputs, precision, seed });
    }
}

#[test]
fn fast_path_head_dims_match_the_reference() {
    for head_dim in [32, 64, 128] {
        for precision in [Precision::F32, Precision::Bf16] {
            check_case(Check {
                heads: 2,
                head_dim,
                queries: 97,
                keys: 257,
                mask_kind: MaskKind::Random(7),
                bf16_inputs: false,
                precision,
                seed: 11,
            });
        }
    }
}

#[test]
fn single_query_single_key_and_no_keys() {
    for precision in [Precision::F32, Precision::Bf16] {
        check_case(Check {
            heads: 1,
            head_dim: 17,
            queries: 1,
            keys: 1,
            mask_kind: MaskKind::All,
            bf16_inputs: false,
            precision,
            seed: 3,
        });
        check_case(Check {
            heads: 3,
            head_dim: 16,
            queries: 5,
            keys: 0,
            mask_kind: MaskKind::All,
            bf16_inputs: true,
            precision,
            seed: 4,
        });
    }
    // With no keys every output is exactly zero.
    let attn = Attention::new(2, 8, 3, 0);
    let q = random(3 * 16, 1, 1.0);
    for isa in Isa::available() {
        assert!(
            run_dense(&attn, isa, &q, &[], &[], KeyMask::All)
                .iter()
                .all(|&x| x == 0.0)
        );
    }
}

#[test]
fn fully_masked_queries_give_zeros_and_masked_garbage_never_leaks() {
    let attn = Attention::new(2, 16, 7, 130);
    let width = attn.width();
    let q = random(7 * width, 5, 1.0);
    let k = random(130 * width, 6, 1.0);
    let v = random(130 * width, 7, 1.0);
    let flags: Vec<bool> = (0..130).map(|j| j % 3 == 0).collect();
    for isa in Isa::available() {
        for p in [Precision::F32, Precision::Bf16] {
            let attn = attn.with_precision(p);
            let none = vec![false; 130];
            let zeros = run_dense(&attn, isa, &q, &k, &v, KeyMask::Valid(&none));
            assert!(zeros.iter().all(|&x| x == 0.0), "{isa} {p:?}");
            let clean = run_dense(&attn, isa, &q, &k, &v, KeyMask::Valid(&flags));
            let (mut k2, mut v2) = (k.clone(), v.clone());
            for j in (0..130).filter(|&j| !flags[j]) {
                k2[j * width..][..width].fill(f32::NAN);
                v2[j * width..][..width].fill(f32::INFINITY);
            }
            let dirty = run_dense(&attn, isa, &q, &k2, &v2, KeyMask::Valid(&flags));
            assert_eq!(bits(&clean), bits(&dirty), "{isa} {p:?}");
        }
    }
}

#[test]
fn key_length_equals_the_matching_validity_mask_bit_for_bit() {
    let attn = Attention::new(3, 64, 40, 300);
    let width = attn.width();
    let (q, k, v) = (
        random(40 * width, 8, 2.0),
        random(300 * width, 9, 2.0),
        random(300 * width, 10, 1.0),
    );
    for isa in Isa::available() {
        for n in [0, 1, 63, 64, 65, 200] {
            let prefix: Vec<bool> = (0..300).map(|j| j < n).collect();
            let a = run_dense(&attn, isa, &q, &k, &v, KeyMask::Length(n));
            let b = run_dense(&attn, isa, &q, &k, &v, KeyMask::Valid(&prefix));
            assert_eq!(bits(&a), bits(&b), "{isa} n={n}");
        }
    }
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn fused_qkv_in_place_matches_separate_matrices_and_leaves_other_columns() {
    let (heads, head_dim, n) = (3, 17, 101);
    let width = heads * head_dim;
    let attn = Attention::new(heads, head_dim, n, n);
    let qkv = random(n * 3 * width, 12, 2.0);
    let split = |part: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|i| qkv[i * 3 * width + part * width..][..width].to_vec())
            .collect()
    };
    for isa in Isa::available() {
        let dense = run_dense(&attn, isa, &split(0), &split(1), &split(2), KeyMask::All);
        let out_stride = width + 5;
        let mut out = vec![-7.0f32; n * out_stride];
        let mut workspace = vec![0.0f32; attn.workspace_len(isa)];
        let s = 3 * width;
        attn.run(
            isa,
            Tokens::new(&qkv, s),
            Tokens::new(&qkv[width..], s),
            Tokens::new(&qkv[2 * width..], s),
            KeyMask::All,
            TokensMut::new(&mut out, out_stride),
            &mut workspace,
        )
        .unwrap();
        for i in 0..n {
            assert_eq!(
                bits(&out[i * out_stride..][..width]),
                bits(&dense[i * width..][..width])
            );
            assert!(
                out[i * out_stride + width..][..5]
                    .iter()
                    .all(|&x| x == -7.0)
            );
        }
    }
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let attn = Attention::new(3, 64, 2 * QUERY_BLOCK + 13, 2 * KEY_BLOCK + 70);
    let width = attn.width();
    let q = random(attn.queries * width, 13, 2.0);
    let k = random(attn.keys * width, 14, 2.0);
    let v = random(attn.keys * width, 15, 1.0);
    let flags: Vec<bool> = random(attn.keys, 16, 1.0)
        .iter()
        .map(|x| *x > -0.5)
        .collect();
    let pool = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    };
    let (one, two) = (pool(1), pool(2));
    for isa in Isa::available() {
        for p in [Precision::F32, Precision::Bf16] {
            let attn = attn.with_precision(p);
            let run = || run_dense(&attn, isa, &q, &k, &v, KeyMask::Valid(&flags));
            let a = one.install(run);
            let b = two.install(run);
            assert_eq!(bits(&a), bits(&b), "{isa} {p:?}");
        }
    }
}

#[test]
fn bad_inputs_are_rejected_with_the_offending_field() {
    let isa = Isa::Scalar;
    let attn = Attention::new(2, 4, 3, 5);
    let (q, k, v) = (vec![0.0f32; 24], vec![0.0f32; 40], vec![0.0f32; 40]);
    let mut out = vec![0.0f32; 24];
    let mut ws = vec![0.0f32; attn.workspace_len(isa)];
    let mut call =
        |attn: &Attention, q: &[f32], stride: usize, mask: KeyMask<'_>, ws: &mut [f32]| {
            attn.run(
                isa,
                Tokens::new(q, stride),
                Tokens::new(&k, 8),
                Tokens::new(&v, 8),
                mask,
                TokensMut::new(&mut out, 8),
                ws,
            )
        };
    assert_eq!(call(&attn, &q, 8, KeyMask::All, &mut ws), Ok(()));
    assert_eq!(
        call(&attn, &q[..23], 8, KeyMask::All, &mut ws),
        Err(AttentionError::TooShort {
            matrix: "q",
            rows: 3,
            expected: 24,
            found: 23
        })
    );
    assert_eq!(
        call(&attn, &q, 7, KeyMask::All, &mut ws),
        Err(AttentionError::RowStride {
            matrix: "q",
            expected: 8,
            found: 7
        })
    );
    assert_eq!(
        call(&attn, &q, 8, KeyMask::Valid(&[true; 4]), &mut ws),
        Err(AttentionError::MaskLength {
            expected: 5,
            found: 4
        })
    );
    assert_eq!(
        call(&attn, &q, 8, KeyMask::Length(6), &mut ws),
        Err(AttentionError::KeyLength { keys: 5, found: 6 })
    );
    let need = attn.workspace_len(isa);
    assert_eq!(
        call(&attn, &q, 8, KeyMask::All, &mut ws[..need - 1]),
        Err(AttentionError::Workspace {
            expected: need,
            found: need - 1
        })
    );
    assert_eq!(
        call(&Attention::new(0, 4, 3, 5), &q, 8, KeyMask::All, &mut ws),
        Err(AttentionError::EmptyHeads {
            heads: 0,
            head_dim: 4
        })
    );
    assert_eq!(
        call(&attn.with_scale(f32::NAN), &q, 8, KeyMask::All, &mut ws).map_err(|e| e.to_string()),
        Err("attention: scale must be finite, found NaN".to_string())
    );
}

#[test]
fn leading_fully_masked_key_blocks_are_skipped_correctly() {
    for precision in [Precision::F32, Precision::Bf16] {
        check_case(Check {
            heads: 2,
            head_dim: 64,
            queries: 13,
            keys: 3 * KEY_BLOCK + 40,
            mask_kind: MaskKind::From(2 * KEY_BLOCK + 3),
            bf16_inputs: false,
            precision,
            seed: 21,
        });
    }
}

#[test]
fn scores_jumping_far_above_the_first_blocks_maximum_are_handled() {
    // Keys of the second block score far higher (up to ~150 in base 2: without the two-pass redo they would overflow f32) than those of the first,
    // and the third block lower again: rows whose jump exceeds the fused pass's lag take the
    // two-pass path and move their reference maximum, the others stay fused.
    let (heads, head_dim, queries, keys) = (2, 16, 2 * QUERY_BLOCK + 5, 3 * KEY_BLOCK + 17);
    let width = heads * head_dim;
    let noise = random(keys * width, 31, 0.3);
    let q: Vec<f32> = (0..queries * width)
        .map(|i| 0.1 + 1.2 * (i / width) as f32 / queries as f32)
        .collect();
    let k: Vec<f32> = (0..keys * width)
        .map(|i| {
            let j = i / width;
            let level = if (KEY_BLOCK..2 * KEY_BLOCK).contains(&j) {
                20.0
            } else {
                0.3
            };
            level * (1.0 + noise[i])
        })
        .collect();
    let v = random(keys * width, 32, 1.0);
    let flags = vec![true; keys];
    for precision in [Precision::F32, Precision::Bf16] {
        let attn = Attention::new(heads, head_dim, queries, keys).with_precision(precision);
        let want = reference(&attn, &q, &k, &v, &flags);
        for isa in Isa::available() {
            // Logits near 100 carry f32 rounding of ~1e-5 in the exponent whatever the kernel:
            // a looser bound, still far below what an overflow (NaN, inf) would give.
            let tol = Tier::of(isa, precision).tolerance().max(1e-4);
            let got = run_dense(&attn, isa, &q, &k, &v, KeyMask::All);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                let err = (*g as f64 - w).abs();
                assert!(
                    err <= tol,
                    "{isa} {precision:?}: out[{i}] = {g}, reference {w}"
                );
            }
        }
    }
}
