//! Provisional attention speed check on a shared, noisy machine.
//!
//! `cargo run --release -p flowssc-kernels --example attention_speed -- [THREADS] [FILTER] [SHAPE]`
//! runs the attention benchmark cases through the kernel harness (wall time, peaks measured in
//! the same run; defaults: 1 thread, all attention cases; e.g. `2 attention/bf16 self`).
//!
//! `... -- cpu [FILTER] [SHAPE]` instead times one thread by its own on-CPU time
//! (`/proc/thread-self/schedstat`), for the kernel and for register-only FMA / `vdpbf16ps` peak
//! loops alike (best of 3 each), so the ratio survives other processes taking the CPU away.

use std::hint::black_box;

use flowssc_kernels::bench::{PeakKind, attention, harness};

fn main() {
    let mut args = std::env::args().skip(1);
    let first = args.next().unwrap_or_else(|| "1".to_string());
    let filter = args.next().unwrap_or_else(|| "attention".to_string());
    let shape = args.next().unwrap_or_default();
    let mut cases = attention::cases();
    cases.retain(|c| c.shape.contains(&shape) && c.matches(&filter));
    if first == "cpu" {
        cpu_time_run(&mut cases);
        return;
    }
    let threads = first.parse().expect("THREADS is a number or `cpu`");
    let mut config = harness::HarnessConfig::quick(vec![threads]);
    config.min_calls = 2;
    harness::run(&config, &mut cases, |r| {
        println!(
            "{:<14} {:<5} {:<40} t={} {:>8.1} {} ratio {:.2} ({} calls)",
            r.kernel,
            r.dtype,
            r.shape,
            r.threads,
            r.value,
            r.unit,
            r.ratio.unwrap_or(f64::NAN),
            r.calls
        )
    })
    .expect("harness runs");
}

/// On-CPU nanoseconds of the calling thread so far.
fn cpu_ns() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").expect("schedstat readable");
    stat.split_whitespace()
        .next()
        .and_then(|x| x.parse().ok())
        .expect("schedstat format")
}

fn cpu_time_run(cases: &mut [flowssc_kernels::bench::Case]) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        for case in cases {
            (case.run)(); // warm-up (builds the inputs)
            let peak = |kind| best_of(3, || peak_rate(kind));
            let before = peak(case.peak);
            let rate = best_of(3, || {
                let t = cpu_ns();
                (case.run)();
                case.work / (cpu_ns() - t)
            });
            let after = peak(case.peak);
            let peak = before.max(after);
            println!(
                "{} {} {}: {rate:.1} GFLOP/s per on-CPU second, peak {peak:.1}, ratio {:.2}",
                case.kernel,
                case.dtype,
                case.shape,
                rate / peak
            );
        }
    });
}

fn best_of(n: usize, mut f: impl FnMut() -> f64) -> f64 {
    (0..n).map(|_| f()).fold(0.0, f64::max)
}

/// GFLOP per on-CPU second of a register-only loop of 16 independent accumulators.
fn peak_rate(kind: PeakKind) -> f64 {
    use std::arch::x86_64::*;
    #[target_feature(enable = "avx512f")]
    fn fma(iters: u64) {
        let mut acc = [_mm512_set1_ps(1.0); 16];
        let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        black_box(acc);
    }
    #[target_feature(enable = "avx512f,avx512bf16")]
    fn dot(iters: u64) {
        let mut acc = [_mm512_setzero_ps(); 16];
        let a = _mm512_cvtne2ps_pbh(_mm512_set1_ps(1e-3), _mm512_set1_ps(1e-3));
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm512_dpbf16_ps(*x, a, a);
            }
        }
        black_box(acc);
    }
    let iters = 20_000_000u64;
    let t = cpu_ns();
    // SAFETY: this example only runs on CPUs with AVX-512 BF16 (Zen 4).
    unsafe {
        match kind {
            PeakKind::Bf16Dot => dot(iters),
            _ => fma(iters),
        }
    }
    let flops_per_instr = if kind == PeakKind::Bf16Dot {
        64.0
    } else {
        32.0
    };
    iters as f64 * 16.0 * flops_per_instr / (cpu_ns() - t)
}
