//! Provisional attention speed check: the attention benchmark cases on one thread count against
//! the peaks measured in the same run.
//!
//! `cargo run --release -p flowssc-kernels --example attention_speed -- [THREADS] [FILTER] [SHAPE]`
//! (defaults: 1 thread, all attention cases; e.g. `2 attention/bf16 self`).

use flowssc_kernels::bench::{attention, harness};

fn main() {
    let mut args = std::env::args().skip(1);
    let threads = args
        .next()
        .map_or(1, |t| t.parse().expect("THREADS is a number"));
    let mut config = harness::HarnessConfig::quick(vec![threads]);
    config.filter = Some(args.next().unwrap_or_else(|| "attention".to_string()));
    config.min_calls = 2;
    let shape = args.next().unwrap_or_default();
    let mut cases = attention::cases();
    cases.retain(|c| c.shape.contains(&shape));
    harness::run(&config, &mut cases, |r| {
        println!(
            "{:<10} {:<5} {:<40} t={} {:>8.1} {} ratio {:.2} ({} calls)",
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
