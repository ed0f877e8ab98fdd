//! This CPU's own peaks, measured on `t` threads at once inside a rayon pool: the f32 FMA rate
//! and the `vdpbf16ps` rate of register-only loops, and stream-copy memory bandwidth.
//!
//! The loops use the kernels' path ([`Isa::active`], so `FLOWSSC_ISA` too): a path forced to
//! AVX2 on an AVX-512 CPU is measured against the AVX2 FMA peak (half the zmm one), and has no
//! `vdpbf16ps` peak, so every ratio compares a path with what that path's instructions can do.
//!
//! - FMA: 16 independent zmm accumulators (`acc = acc * a + b`; 12 ymm on AVX2-only CPUs), enough
//!   to cover the FMA latency on two pipes. FLOPs = 2 per lane per FMA.
//! - dpbf16: 16 independent `vdpbf16ps` accumulators; FLOPs = 2 multiply-adds per lane per
//!   instruction, i.e. 64 per zmm instruction.
//! - Bandwidth: STREAM "copy" (`dst[i] = src[i]` with ordinary vector loads and stores) over
//!   `bytes`-sized source and destination buffers split evenly between the threads; reported as
//!   (bytes read + bytes written) / second, the same accounting the memory-bound cases use.
//!
//! Every thread runs the same loop at the same time ([`rayon::ThreadPool::broadcast`]); the rate
//! is the total work over the wall time, so it is the sum over threads. Each figure is the best of
//! a few repetitions (the host is shared and the clock drifts).

use std::hint::black_box;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rayon::ThreadPool;

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::PeakKind;
use crate::Isa;

/// Peaks measured for one thread count (GFLOP/s and GB/s, i.e. 1e9 per second).
#[derive(Clone, Copy, Debug)]
pub struct Peaks {
    /// Threads the peaks were measured on.
    pub threads: usize,
    /// f32 FMA peak, GFLOP/s.
    pub f32_fma: f64,
    /// `vdpbf16ps` peak, GFLOP/s; `None` when the CPU lacks avx512_bf16.
    pub bf16_dot: Option<f64>,
    /// Stream-copy bandwidth, GB/s.
    pub bandwidth: f64,
}

impl Peaks {
    /// The peak of `kind`, if this CPU has one.
    pub fn get(&self, kind: PeakKind) -> Option<f64> {
        match kind {
            PeakKind::F32Fma => Some(self.f32_fma),
            PeakKind::Bf16Dot => self.bf16_dot,
            PeakKind::Bandwidth => Some(self.bandwidth),
        }
    }
}

/// How long and how large the peak measurements are.
#[derive(Clone, Copy, Debug)]
pub struct PeakConfig {
    /// Target wall time of one repetition of a compute loop.
    pub compute_time: Duration,
    /// Repetitions of each measurement (the best is kept).
    pub repetitions: usize,
    /// Size of each of the two stream-copy buffers, bytes.
    pub bandwidth_bytes: usize,
}

impl Default for PeakConfig {
    fn default() -> Self {
        PeakConfig {
            compute_time: Duration::from_millis(200),
            repetitions: 5,
            bandwidth_bytes: 256 << 20,
        }
    }
}

/// Measures all peaks on every thread of `pool` at once.
pub fn measure(pool: &ThreadPool, config: &PeakConfig) -> Peaks {
    let threads = pool.current_num_threads();
    let f32_fma = compute_peak(pool, config, fma_loop);
    let bf16_dot = bf16_supported().then(|| compute_peak(pool, config, dpbf16_loop));
    Peaks {
        threads,
        f32_fma,
        bf16_dot,
        bandwidth: bandwidth_peak(pool, config),
    }
}

/// A register-only loop: runs `iters` iterations and returns the FLOPs it did.
pub(crate) type ComputeLoop = fn(u64) -> f64;

/// The register-only loop of `kind` on this CPU (`None` for bandwidth, or `vdpbf16ps` where
/// the CPU lacks it).
pub(crate) fn compute_loop(kind: PeakKind) -> Option<ComputeLoop> {
    match kind {
        PeakKind::F32Fma => Some(fma_loop),
        PeakKind::Bf16Dot => bf16_supported().then_some(dpbf16_loop as ComputeLoop),
        PeakKind::Bandwidth => None,
    }
}

/// Best GFLOP/s of `body` over the repetitions, with iterations calibrated to `compute_time`.
fn compute_peak(pool: &ThreadPool, config: &PeakConfig, body: ComputeLoop) -> f64 {
    let time = |iters: u64| {
        let start = Instant::now();
        let flops: f64 = pool.broadcast(|_| body(iters)).iter().sum();
        (flops, start.elapsed().as_secs_f64())
    };
    // Calibrate: grow the iteration count until one run takes a measurable time.
    let mut iters = 1 << 16;
    let (mut flops, mut secs) = time(iters);
    while secs < 0.02 {
        iters *= 4;
        (flops, secs) = time(iters);
    }
    let target = config.compute_time.as_secs_f64();
    iters = ((iters as f64) * target / secs).max(1.0) as u64;
    let mut best = flops / secs;
    for _ in 0..config.repetitions {
        let (flops, secs) = time(iters);
        best = best.max(flops / secs);
    }
    best / 1e9
}

/// Best stream-copy GB/s over the repetitions.
fn bandwidth_peak(pool: &ThreadPool, config: &PeakConfig) -> f64 {
    let len = (config.bandwidth_bytes / 4).max(1);
    // Filling both buffers faults their pages in before anything is timed.
    let src = vec![1.0f32; len];
    let mut dst = vec![0.0f32; len];
    let part = len.div_ceil(pool.current_num_threads());
    let mut best = 0.0f64;
    // One warm-up pass, then the timed repetitions.
    for rep in 0..=config.repetitions {
        // Thread `i` copies part `i`; each part has its own (uncontended) lock.
        let parts: Vec<Mutex<&mut [f32]>> = dst.chunks_mut(part).map(Mutex::new).collect();
        let start = Instant::now();
        pool.broadcast(|ctx| {
            if let Some(Ok(mut d)) = parts.get(ctx.index()).map(Mutex::lock) {
                let offset = ctx.index() * part;
                stream_copy(&src[offset..offset + d.len()], &mut d);
            }
        });
        let secs = start.elapsed().as_secs_f64();
        if rep > 0 {
            best = best.max(2.0 * (len * 4) as f64 / secs);
        }
    }
    black_box(&dst);
    best / 1e9
}

/// Copies `src` into `dst` with plain vector loads and stores (no non-temporal hints), zmm
/// wide on the AVX-512 paths.
fn stream_copy(src: &[f32], dst: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if matches!(Isa::active(), Isa::Avx512 | Isa::Avx512Bf16) {
            // SAFETY: the active path is supported by the CPU, and it is an AVX-512 one.
            unsafe { copy_avx512(src, dst) };
            return;
        }
    }
    dst.copy_from_slice(src);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn copy_avx512(src: &[f32], dst: &mut [f32]) {
    let n = src.len().min(dst.len());
    let full = n - n % 64;
    let (s, d) = (src.as_ptr(), dst.as_mut_ptr());
    for i in (0..full).step_by(64) {
        // SAFETY: `i + 64 <= full <= n`, inside both slices.
        unsafe {
            let a = _mm512_loadu_ps(s.add(i));
            let b = _mm512_loadu_ps(s.add(i + 16));
            let c = _mm512_loadu_ps(s.add(i + 32));
            let e = _mm512_loadu_ps(s.add(i + 48));
            _mm512_storeu_ps(d.add(i), a);
            _mm512_storeu_ps(d.add(i + 16), b);
            _mm512_storeu_ps(d.add(i + 32), c);
            _mm512_storeu_ps(d.add(i + 48), e);
        }
    }
    dst[full..n].copy_from_slice(&src[full..n]);
}

/// Whether the active path has `vdpbf16ps`.
fn bf16_supported() -> bool {
    Isa::active() == Isa::Avx512Bf16
}

/// The f32 FMA loop of the active path.
fn fma_loop(iters: u64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        match Isa::active() {
            Isa::Avx512 | Isa::Avx512Bf16 => {
                // SAFETY: the active path is supported by the CPU (AVX-512F).
                return unsafe { fma_avx512(iters) };
            }
            Isa::Avx2 => {
                // SAFETY: the active path is supported by the CPU (AVX2 and FMA).
                return unsafe { fma_avx2(iters) };
            }
            Isa::Scalar => {}
        }
    }
    fma_scalar(iters)
}

/// `vdpbf16ps` loop; only called when [`bf16_supported`].
fn dpbf16_loop(iters: u64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if bf16_supported() {
            // SAFETY: the active path, which the CPU supports, has AVX-512F and AVX512_BF16.
            return unsafe { dpbf16_avx512(iters) };
        }
    }
    let _ = iters;
    0.0
}

/// Accumulators of the zmm loops.
const ZMM_ACCS: usize = 16;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_avx512(iters: u64) -> f64 {
    let a = _mm512_set1_ps(black_box(0.999_999));
    let b = _mm512_set1_ps(black_box(1e-6));
    let mut acc = [_mm512_set1_ps(black_box(1.0)); ZMM_ACCS];
    for _ in 0..iters {
        for v in &mut acc {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    black_box(acc);
    iters as f64 * (ZMM_ACCS * 16 * 2) as f64
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_avx2(iters: u64) -> f64 {
    const ACCS: usize = 12;
    let a = _mm256_set1_ps(black_box(0.999_999));
    let b = _mm256_set1_ps(black_box(1e-6));
    let mut acc = [_mm256_set1_ps(black_box(1.0)); ACCS];
    for _ in 0..iters {
        for v in &mut acc {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    black_box(acc);
    iters as f64 * (ACCS * 8 * 2) as f64
}

fn fma_scalar(iters: u64) -> f64 {
    const ACCS: usize = 8;
    let (a, b) = (black_box(0.999_999f32), black_box(1e-6f32));
    let mut acc = [black_box(1.0f32); ACCS];
    for _ in 0..iters {
        for v in &mut acc {
            *v = v.mul_add(a, b);
        }
    }
    black_box(acc);
    iters as f64 * (ACCS * 2) as f64
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
fn dpbf16_avx512(iters: u64) -> f64 {
    let a = _mm512_cvtne2ps_pbh(_mm512_set1_ps(black_box(0.5)), _mm512_set1_ps(0.5));
    let b = _mm512_cvtne2ps_pbh(_mm512_set1_ps(black_box(1e-6)), _mm512_set1_ps(1e-6));
    let mut acc = [_mm512_set1_ps(black_box(1.0)); ZMM_ACCS];
    for _ in 0..iters {
        for v in &mut acc {
            *v = _mm512_dpbf16_ps(*v, a, b);
        }
    }
    black_box(acc);
    iters as f64 * (ZMM_ACCS * 16 * 2 * 2) as f64
}
