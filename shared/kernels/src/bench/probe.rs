//! Helpers of the kernel probes in `shared/kernels/examples/` (GEMM tiles, coarse-predictor
//! layers, attention by on-CPU time): on-CPU clocks, the peak loops of [`super::peaks`] timed on
//! the current rayon pool, and deterministic test values. One copy, so every probe divides by
//! the same peak on every ISA path (the loops pick AVX-512, AVX2 + FMA or scalar themselves).

use std::time::Instant;

use super::PeakKind;
use super::peaks::compute_loop;

/// On-CPU nanoseconds so far, per thread of the current rayon pool: the calling thread's own
/// clock on a 1-thread pool, else the whole process's divided by the pool's threads (so rates
/// stay per busy thread, idle spinning included).
pub fn cpu_ns() -> f64 {
    let threads = rayon::current_num_threads().max(1);
    let clock = if threads == 1 {
        libc::CLOCK_THREAD_CPUTIME_ID
    } else {
        libc::CLOCK_PROCESS_CPUTIME_ID
    };
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; the clock id is a constant Linux knows.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime failed");
    (ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64) / threads as f64
}

/// Best wall and on-CPU rates (GFLOP/s, i.e. FLOP per ns) of one measured thing.
#[derive(Debug, Default, Clone, Copy)]
pub struct Rates {
    /// Work over wall time.
    pub wall: f64,
    /// Work over [`cpu_ns`] time.
    pub cpu: f64,
}

impl Rates {
    /// Runs `f` (doing `work` FLOPs) once and keeps the better of each rate.
    pub fn time(&mut self, work: f64, f: impl FnOnce()) {
        let (c, w) = (cpu_ns(), Instant::now());
        f();
        let wall = w.elapsed().as_secs_f64() * 1e9;
        let cpu = cpu_ns() - c;
        self.wall = self.wall.max(work / wall);
        self.cpu = self.cpu.max(work / cpu);
    }

    /// The better of each rate of `self` and `other`.
    pub fn max(self, other: Rates) -> Rates {
        Rates {
            wall: self.wall.max(other.wall),
            cpu: self.cpu.max(other.cpu),
        }
    }
}

/// Best of `repetitions` runs of the register-only `kind` loop (`iters` iterations) on every
/// thread of the current rayon pool at once. Zero rates for a kind this CPU lacks
/// (`vdpbf16ps` without AVX-512 BF16) or for [`PeakKind::Bandwidth`].
pub fn pool_peak(kind: PeakKind, iters: u64, repetitions: usize) -> Rates {
    let Some(body) = compute_loop(kind) else {
        return Rates::default();
    };
    let mut best = Rates::default();
    for _ in 0..repetitions {
        let (c, w) = (cpu_ns(), Instant::now());
        let flops: f64 = rayon::broadcast(|_| body(iters)).iter().sum();
        let wall = w.elapsed().as_secs_f64() * 1e9;
        let cpu = cpu_ns() - c;
        best = best.max(Rates {
            wall: flops / wall,
            cpu: flops / cpu,
        });
    }
    best
}

/// Deterministic pseudo-random values in [-1, 1) (xorshift of `seed`).
pub fn values(len: usize, seed: u32) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9) | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 8) as f32 / (1u32 << 23) as f32 - 1.0
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fma_peak_is_positive_and_values_are_deterministic_and_bounded() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let rates = pool.install(|| pool_peak(PeakKind::F32Fma, 10_000, 2));
        assert!(rates.wall > 0.0 && rates.cpu > 0.0, "{rates:?}");
        assert_eq!(pool_peak(PeakKind::Bandwidth, 10, 1).cpu, 0.0);
        let v = values(1000, 7);
        assert_eq!(v, values(1000, 7));
        assert_ne!(v, values(1000, 8));
        assert!(v.iter().all(|x| (-1.0..1.0).contains(x)));
    }
}
