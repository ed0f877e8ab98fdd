//! Provisional attention speed check on a shared, noisy machine.
//!
//! `cargo run --release -p flowssc-kernels --example attention_speed -- [THREADS] [FILTER] [SHAPE]`
//! runs the attention benchmark cases through the kernel harness (wall time, peaks measured in
//! the same run; defaults: 1 thread, all attention cases; e.g. `2 attention/bf16 self`).
//!
//! `... -- cpu [FILTER] [SHAPE]` instead times one thread by its own on-CPU time
//! (`CLOCK_THREAD_CPUTIME_ID`), for the kernel and for register-only FMA / `vdpbf16ps` peak
//! loops alike (best of 3 each), so the ratio survives other processes taking the CPU away.

use flowssc_kernels::bench::probe::{Rates, pool_peak};
use flowssc_kernels::bench::{attention, harness};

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

fn cpu_time_run(cases: &mut [flowssc_kernels::bench::Case]) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        for case in cases {
            (case.run)(); // warm-up (builds the inputs)
            let peak = |kind| pool_peak(kind, 20_000_000, 3).cpu;
            let before = peak(case.peak);
            let mut rate = Rates::default();
            for _ in 0..3 {
                rate.time(case.work, || (case.run)());
            }
            let rate = rate.cpu;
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
