//! Criterion benches of every kernel case at model shapes (`flowssc_kernels::bench::all_cases`).
//!
//! Each case is one benchmark `kernel/dtype/shape` with its work as throughput (bytes for the
//! memory-bound cases, FLOPs reported as elements for the compute ones). They run in rayon's
//! global pool; `flowssc bench kernels` measures 1 and 2 threads against this CPU's peaks.
//! Filter as usual: `cargo bench --bench kernels -- layernorm`.

use std::time::Duration;

use criterion::{Criterion, Throughput};
use flowssc_kernels::bench::{PeakKind, all_cases};

fn main() {
    let mut criterion = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    for mut case in all_cases() {
        let mut group = criterion.benchmark_group(case.kernel);
        group.throughput(match case.peak {
            PeakKind::Bandwidth => Throughput::Bytes(case.work as u64),
            PeakKind::F32Fma | PeakKind::Bf16Dot => Throughput::Elements(case.work as u64),
        });
        let id = format!("{}/{}", case.dtype, case.shape);
        group.bench_function(id, |b| b.iter(|| (case.run)()));
        group.finish();
    }
    criterion.final_summary();
}
