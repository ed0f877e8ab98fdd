//! Provisional GEMM speed probe for a shared, noisy machine.
//!
//! `cargo run --release -p flowssc-kernels --example kernels -- gemm [THREADS] [ROUNDS] [SHAPES]`
//! (defaults: `1,2`, 5 rounds, the model shapes below; `SHAPES` like `1296x768x3072,5184x768x768`
//! as `MxKxN`). Per thread count and shape it runs ROUNDS rounds of, interleaved: the f32 FMA
//! peak, our f32 GEMM, faer's f32 matmul, our f16-weight GEMM, the `vdpbf16ps` peak and our bf16
//! GEMM, all in one rayon pool of that size, and prints the best rate of each and its ratio to the
//! best peak of the same run. Rates are per wall second (best of ROUNDS) and per on-CPU second
//! (1 thread: the calling thread's `CLOCK_THREAD_CPUTIME_ID`; more: the process's CPU time over
//! the thread count, rayon's idle spinning included), which survives other processes taking the
//! CPU away.
//!
//! `... --example kernels -- tiles` instead runs register tiles of R broadcast rows x V zmm
//! columns (12 x 2, 6 x 4, 4 x 6, 8 x 3) over L1-resident operands against the FMA peak: the
//! ceiling of a microkernel before memory gets involved.

use std::hint::black_box;

use flowssc_kernels::Isa;
use flowssc_kernels::bench::PeakKind;
use flowssc_kernels::bench::probe::{Rates, cpu_ns, pool_peak, values};
use flowssc_kernels::gemm::{Epilogue, PackedWeights, WeightDtype, gemm};

/// (M, K, N) of the model's linear layers: the shape, the paper DiT (5184 tokens,
/// width 768: qkv, proj, fc1, fc2), the edge DiT (1296 tokens, width 256: qkv, fc1, fc2) and the
/// paper VecSet encoder (20,480 queries, width 256, GEGLU 256 -> 2048, 1024 -> 256).
const SHAPES: [(usize, usize, usize); 10] = [
    (1296, 768, 3072),
    (5184, 768, 2304),
    (5184, 768, 768),
    (5184, 3072, 768),
    (1296, 256, 768),
    (1296, 256, 1024),
    (1296, 1024, 256),
    (20480, 256, 256),
    (20480, 256, 2048),
    (20480, 1024, 256),
];

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "gemm".to_string());
    if what == "tiles" {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
        pool.expect("pool").install(tiles);
        return;
    }
    assert_eq!(what, "gemm", "`gemm` or `tiles`");
    let threads: Vec<usize> = args
        .next()
        .unwrap_or_else(|| "1,2".to_string())
        .split(',')
        .map(|t| t.parse().expect("THREADS like 1,2"))
        .collect();
    let rounds: usize = args.next().map_or(5, |r| r.parse().expect("ROUNDS"));
    let shapes: Vec<(usize, usize, usize)> = match args.next() {
        None => SHAPES.to_vec(),
        Some(list) => list.split(',').map(parse_shape).collect(),
    };
    println!("isa {}", Isa::active().name());
    for &t in &threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .expect("pool");
        pool.install(|| {
            for &(m, k, n) in &shapes {
                probe(t, rounds, m, k, n);
            }
        });
    }
}

/// Prints the L1-resident rate of a few register tiles next to the FMA peak (on-CPU time).
fn tiles() {
    let a = values(64 * 12, 4);
    let b = values(64 * 6 * 16, 5);
    for _ in 0..3 {
        let p = peak(false).cpu;
        let mut line = format!("peak {p:.1}:");
        for (name, f) in [
            (
                "12x2",
                tile_loop::<12, 2> as unsafe fn(usize, &[f32], &[f32]) -> f64,
            ),
            ("6x4", tile_loop::<6, 4>),
            ("4x6", tile_loop::<4, 6>),
            ("8x3", tile_loop::<8, 3>),
        ] {
            let t = cpu_ns();
            // SAFETY: this probe only runs on CPUs with AVX-512.
            let flops = unsafe { f(20_000, &a, &b) };
            line += &format!(" {name} {:.3}", flops / (cpu_ns() - t) / p);
        }
        println!("{line}");
    }
}

fn parse_shape(s: &str) -> (usize, usize, usize) {
    let v: Vec<usize> = s.split('x').map(|x| x.parse().expect("MxKxN")).collect();
    assert_eq!(v.len(), 3, "shape {s} is not MxKxN");
    (v[0], v[1], v[2])
}

fn probe(threads: usize, rounds: usize, m: usize, k: usize, n: usize) {
    let flops = 2.0 * (m * k * n) as f64;
    let a = values(m * k, 1);
    let w_out_in = values(n * k, 2);
    let bias = values(n, 3);
    let pack = |d| PackedWeights::from_out_in(&w_out_in, n, k, d).expect("dims");
    let (wf, wb, wh) = (
        pack(WeightDtype::F32),
        pack(WeightDtype::Bf16),
        pack(WeightDtype::F16),
    );
    // faer gets W as [K, N] row-major, the same values.
    let mut w_in_out = vec![0f32; k * n];
    for (nn, row) in w_out_in.chunks_exact(k).enumerate() {
        for (kk, &v) in row.iter().enumerate() {
            w_in_out[kk * n + nn] = v;
        }
    }
    let mut c = vec![0f32; m * n];
    let isa = Isa::active();
    let epi = Epilogue::default().with_bias(&bias);
    let ours = |w: &PackedWeights, c: &mut [f32]| {
        gemm(isa, m, &a, k, w, c, n, &epi).expect("dims");
    };
    let faer = |c: &mut [f32]| {
        use faer::linalg::matmul::matmul;
        use faer::{Accum, MatMut, MatRef, Par};
        let lhs = MatRef::from_row_major_slice(&a, m, k);
        let rhs = MatRef::from_row_major_slice(&w_in_out, k, n);
        let dst = MatMut::from_row_major_slice_mut(c, m, n);
        matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::rayon(0));
    };
    // Warm-up: thread-local buffers, page faults, faer's own scratch.
    for w in [&wf, &wb, &wh] {
        ours(w, &mut c);
    }
    faer(&mut c);
    let [mut pf, mut pb, mut f32b, mut faerb, mut f16b, mut bf16b] = [Rates::default(); 6];
    for _ in 0..rounds {
        pf = pf.max(peak(false));
        f32b.time(flops, || ours(&wf, &mut c));
        faerb.time(flops, || faer(&mut c));
        f16b.time(flops, || ours(&wh, &mut c));
        if isa == Isa::Avx512Bf16 {
            pb = pb.max(peak(true));
        }
        bf16b.time(flops, || ours(&wb, &mut c));
    }
    black_box(&c);
    let line = |name: &str, b: Rates, p: Rates| {
        let cpu = format!("  cpu {:6.1} ({:.3})", b.cpu, b.cpu / p.cpu);
        println!(
            "t={threads} {m:>5}x{k:>4}x{n:>4} {name:<5} wall {:6.1} GFLOP/s ({:.3} of peak {:.1}){cpu}",
            b.wall,
            b.wall / p.wall,
            p.wall,
        );
    };
    line("f32", f32b, pf);
    line("faer", faerb, pf);
    line("f16w", f16b, pf);
    // Without `vdpbf16ps` the bf16 weights are widened and computed with FMAs.
    let bf16_peak = if isa == Isa::Avx512Bf16 { pb } else { pf };
    line("bf16", bf16b, bf16_peak);
}

/// One short peak measurement on every thread of the current pool (best of 3): the
/// register-only FMA (`dot == false`) or `vdpbf16ps` loop.
fn peak(dot: bool) -> Rates {
    let kind = if dot {
        PeakKind::Bf16Dot
    } else {
        PeakKind::F32Fma
    };
    pool_peak(kind, 4_000_000, 3)
}

/// Register-tile throughput probes (L1-resident operands): `R` broadcast rows x `V` vectors.
#[target_feature(enable = "avx512f,fma")]
fn tile_loop<const R: usize, const V: usize>(iters: usize, a: &[f32], b: &[f32]) -> f64 {
    use std::arch::x86_64::*;
    let mut acc = [[_mm512_setzero_ps(); V]; R];
    let steps = 64;
    for _ in 0..iters {
        for s in 0..steps {
            let mut bv = [_mm512_setzero_ps(); V];
            for (v, x) in bv.iter_mut().enumerate() {
                // SAFETY: b holds steps * V * 16 floats.
                *x = unsafe { _mm512_loadu_ps(b.as_ptr().add((s * V + v) * 16)) };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(a[s * R + r]);
                for (x, &bb) in row.iter_mut().zip(&bv) {
                    *x = _mm512_fmadd_ps(av, bb, *x);
                }
            }
        }
    }
    black_box(acc);
    (iters * steps * R * V * 32) as f64
}
