//! Kernel benchmark cases and the harness that runs them against this CPU's measured peaks.
//!
//! Each kernel family contributes a `cases()` function returning [`Case`]s at model shapes
//! (`gemm.rs`, `attention.rs`, `conv.rs`, `ops.rs`). The harness (owned with the peaks in this
//! module's other files) runs every case on 1 and 2 threads inside a rayon pool of that size and
//! reports the achieved rate as a ratio to the peak measured in the same run.

pub mod attention;
pub mod conv;
pub mod gemm;
pub mod harness;
pub mod ops;
pub mod peaks;
pub mod probe;
pub mod report;

/// Which measured peak a case is compared against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PeakKind {
    /// Register-only f32 FMA loop (GFLOP/s).
    F32Fma,
    /// Register-only `vdpbf16ps` loop (GFLOP/s).
    Bf16Dot,
    /// Stream-copy memory bandwidth (GB/s).
    Bandwidth,
}

impl PeakKind {
    /// The unit values and peaks of this kind are reported in.
    pub fn unit(self) -> &'static str {
        match self {
            PeakKind::F32Fma | PeakKind::Bf16Dot => "GFLOP/s",
            PeakKind::Bandwidth => "GB/s",
        }
    }
}

/// One benchmark case: a kernel at one shape, with its inputs prepared up front.
pub struct Case {
    /// Kernel family, e.g. `"gemm"`, `"attention"`, `"conv3d"`, `"layernorm"`.
    pub kernel: &'static str,
    /// Data type label, e.g. `"f32"`, `"bf16"`, `"f16w"`.
    pub dtype: &'static str,
    /// Human-readable shape, e.g. `"M=1296 K=768 N=3072"`.
    pub shape: String,
    /// Work done by one call of `run`: FLOPs for compute kernels, bytes moved for memory-bound
    /// ones (read + write, counting each byte once).
    pub work: f64,
    /// The peak this case is compared against (also fixes the unit).
    pub peak: PeakKind,
    /// One call of the kernel. The harness calls it inside a rayon pool of the thread count
    /// being measured; it must not allocate on each call beyond what the kernel itself does.
    pub run: Box<dyn FnMut() + Send>,
}

impl Case {
    /// Builds a case.
    pub fn new(
        kernel: &'static str,
        dtype: &'static str,
        shape: impl Into<String>,
        work: f64,
        peak: PeakKind,
        run: impl FnMut() + Send + 'static,
    ) -> Self {
        Case {
            kernel,
            dtype,
            shape: shape.into(),
            work,
            peak,
            run: Box::new(run),
        }
    }
}

impl Case {
    /// Builds a case whose inputs are made by `init` on the first call (the harness's untimed
    /// warm-up), so cases that are filtered out never allocate their (often large) buffers.
    pub fn lazy<S: Send + 'static>(
        kernel: &'static str,
        dtype: &'static str,
        shape: impl Into<String>,
        work: f64,
        peak: PeakKind,
        init: impl FnOnce() -> S + Send + 'static,
        mut run: impl FnMut(&mut S) + Send + 'static,
    ) -> Self {
        let mut init = Some(init);
        let mut state: Option<S> = None;
        Case::new(kernel, dtype, shape, work, peak, move || {
            if state.is_none() {
                state = init.take().map(|make| make());
            }
            if let Some(s) = state.as_mut() {
                run(s);
            }
        })
    }

    /// Whether the case matches a `--filter` text: a substring of its kernel name, or of
    /// `kernel/dtype`.
    pub fn matches(&self, filter: &str) -> bool {
        format!("{}/{}", self.kernel, self.dtype).contains(filter)
    }
}

/// Every benchmark case of every kernel family, at model shapes.
pub fn all_cases() -> Vec<Case> {
    let mut cases = gemm::cases();
    cases.extend(attention::cases());
    cases.extend(conv::cases());
    cases.extend(ops::cases());
    cases
}
