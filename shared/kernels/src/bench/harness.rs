//! Runs benchmark cases on 1, 2, ... threads against the peaks measured in the same run.
//!
//! For each thread count: build a rayon pool of that size, measure the peaks inside it
//! ([`peaks::measure`]), then run every selected [`Case`] inside the same pool: one untimed
//! warm-up call, then timed calls until the case's time budget is spent (at least
//! `min_calls`). The value is `work / fastest call time`, the same best-of statistic the peaks
//! use (on a shared host the fastest call is the least disturbed one); the median call time is
//! recorded alongside. The ratio is value / the case's peak.

use std::time::{Duration, Instant};

use super::peaks::{self, PeakConfig, Peaks};
use super::{Case, PeakKind};
use crate::Isa;

/// What the harness runs and for how long.
#[derive(Clone, Debug)]
pub struct HarnessConfig {
    /// Thread counts to measure, in order.
    pub threads: Vec<usize>,
    /// Only cases whose `kernel/dtype` contains this text (all when `None`).
    pub filter: Option<String>,
    /// Timed wall time per case and thread count (after the warm-up call).
    pub case_budget: Duration,
    /// Fewest timed calls per case, even past the budget.
    pub min_calls: usize,
    /// How the peaks are measured.
    pub peaks: PeakConfig,
}

impl HarnessConfig {
    /// The default run: 2 s per case, 5 repetitions of 200 ms per compute peak, 256 MiB copies.
    pub fn full(threads: Vec<usize>) -> Self {
        HarnessConfig {
            threads,
            filter: None,
            case_budget: Duration::from_secs(2),
            min_calls: 3,
            peaks: PeakConfig::default(),
        }
    }

    /// A quick run for smoke tests: 0.3 s per case, short peaks, 64 MiB copies.
    pub fn quick(threads: Vec<usize>) -> Self {
        HarnessConfig {
            threads,
            filter: None,
            case_budget: Duration::from_millis(300),
            min_calls: 1,
            peaks: PeakConfig {
                compute_time: Duration::from_millis(50),
                repetitions: 2,
                bandwidth_bytes: 64 << 20,
            },
        }
    }
}

/// One measured line: a case (or a peak) at one thread count.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// Kernel family, or `peak-f32-fma` / `peak-bf16-dot` / `peak-bandwidth` for the peaks.
    pub kernel: String,
    /// Data type label.
    pub dtype: String,
    /// Shape description.
    pub shape: String,
    /// Threads of the pool the case ran in.
    pub threads: usize,
    /// Achieved rate (`unit`).
    pub value: f64,
    /// `"GFLOP/s"` or `"GB/s"`.
    pub unit: &'static str,
    /// The peak of the same unit measured in this run (`None`: this CPU has no such peak).
    pub peak: Option<f64>,
    /// `value / peak`.
    pub ratio: Option<f64>,
    /// Median seconds per call (0 for peaks).
    pub seconds: f64,
    /// Timed calls.
    pub calls: usize,
    /// The dispatch path the kernels ran on.
    pub isa: &'static str,
}

/// Why the harness could not run.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    /// A thread count of 0 was asked for.
    #[error("thread count must be at least 1, found 0")]
    ZeroThreads,
    /// rayon could not build a pool.
    #[error("cannot build a rayon pool of {threads} threads: {source}")]
    Pool {
        /// Threads asked for.
        threads: usize,
        /// rayon's error.
        source: rayon::ThreadPoolBuildError,
    },
}

/// Runs the peaks and every selected case for each thread count, calling `emit` on each record
/// as soon as it is measured, and returns them all.
pub fn run(
    config: &HarnessConfig,
    cases: &mut [Case],
    mut emit: impl FnMut(&Record),
) -> Result<Vec<Record>, HarnessError> {
    let isa = Isa::active().name();
    let mut records = Vec::new();
    for &threads in &config.threads {
        if threads == 0 {
            return Err(HarnessError::ZeroThreads);
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|source| HarnessError::Pool { threads, source })?;
        let peaks = peaks::measure(&pool, &config.peaks);
        for record in peak_records(&peaks, isa) {
            emit(&record);
            records.push(record);
        }
        let selected = cases
            .iter_mut()
            .filter(|c| config.filter.as_deref().is_none_or(|f| c.matches(f)));
        for case in selected {
            let (best, seconds, calls) = pool.install(|| time_case(case, config));
            let value = case.work / best / 1e9;
            // bf16 work on a path without `vdpbf16ps` runs on the f32 FMA units: that peak.
            let peak = peaks
                .get(case.peak)
                .or_else(|| (case.peak == PeakKind::Bf16Dot).then_some(peaks.f32_fma));
            let record = Record {
                kernel: case.kernel.to_string(),
                dtype: case.dtype.to_string(),
                shape: case.shape.clone(),
                threads,
                value,
                unit: case.peak.unit(),
                peak,
                ratio: peak.map(|p| value / p),
                seconds,
                calls,
                isa,
            };
            emit(&record);
            records.push(record);
        }
    }
    Ok(records)
}

/// Fastest and median seconds per call, and the number of timed calls.
fn time_case(case: &mut Case, config: &HarnessConfig) -> (f64, f64, usize) {
    (case.run)();
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < config.min_calls.max(1) || start.elapsed() < config.case_budget {
        let t = Instant::now();
        (case.run)();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let n = times.len();
    let median = if n % 2 == 1 {
        times[n / 2]
    } else {
        (times[n / 2 - 1] + times[n / 2]) / 2.0
    };
    (times[0].max(1e-12), median.max(1e-12), n)
}

/// The peaks as records (value = peak, ratio = 1).
fn peak_records(peaks: &Peaks, isa: &'static str) -> Vec<Record> {
    let rows = [
        (
            "peak-f32-fma",
            "f32",
            "register-only FMA loop",
            PeakKind::F32Fma,
        ),
        (
            "peak-bf16-dot",
            "bf16",
            "register-only vdpbf16ps loop",
            PeakKind::Bf16Dot,
        ),
        ("peak-bandwidth", "f32", "stream copy", PeakKind::Bandwidth),
    ];
    rows.into_iter()
        .filter_map(|(kernel, dtype, shape, kind)| {
            let value = peaks.get(kind)?;
            Some(Record {
                kernel: kernel.to_string(),
                dtype: dtype.to_string(),
                shape: shape.to_string(),
                threads: peaks.threads,
                value,
                unit: kind.unit(),
                peak: Some(value),
                ratio: Some(1.0),
                seconds: 0.0,
                calls: 0,
                isa,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_config(threads: Vec<usize>) -> HarnessConfig {
        HarnessConfig {
            threads,
            filter: Some("copy".into()),
            case_budget: Duration::from_millis(5),
            min_calls: 2,
            peaks: PeakConfig {
                compute_time: Duration::from_millis(1),
                repetitions: 1,
                bandwidth_bytes: 1 << 20,
            },
        }
    }

    fn cases() -> Vec<Case> {
        let mut buf = vec![0.0f32; 1 << 16];
        let copy = Case::new(
            "copy",
            "f32",
            "64k",
            8.0 * 65536.0,
            PeakKind::Bandwidth,
            move || {
                buf.iter_mut().for_each(|v| *v += 1.0);
            },
        );
        let skipped = Case::new("other", "f32", "-", 1.0, PeakKind::F32Fma, || {
            panic!("filtered-out cases must not run")
        });
        vec![copy, skipped]
    }

    #[test]
    fn records_peaks_then_selected_cases_per_thread_count() {
        let mut cases = cases();
        let mut emitted = 0;
        let records = run(&tiny_config(vec![1, 2]), &mut cases, |_| emitted += 1).unwrap();
        assert_eq!(emitted, records.len());
        for threads in [1, 2] {
            let of: Vec<&Record> = records.iter().filter(|r| r.threads == threads).collect();
            let kernels: Vec<&str> = of.iter().map(|r| r.kernel.as_str()).collect();
            assert!(kernels.starts_with(&["peak-f32-fma"]), "{kernels:?}");
            assert!(kernels.contains(&"peak-bandwidth"));
            assert_eq!(*kernels.last().unwrap(), "copy");
            let copy = of.last().unwrap();
            let bandwidth = of.iter().find(|r| r.kernel == "peak-bandwidth").unwrap();
            assert_eq!(copy.peak, Some(bandwidth.value));
            assert_eq!(copy.unit, "GB/s");
            assert!(copy.calls >= 2 && copy.value > 0.0 && copy.value.is_finite());
            assert_eq!(copy.ratio, Some(copy.value / bandwidth.value));
        }
    }

    #[test]
    fn zero_threads_is_an_error() {
        let err = run(&tiny_config(vec![0]), &mut [], |_| {}).unwrap_err();
        assert!(matches!(err, HarnessError::ZeroThreads));
    }
}
