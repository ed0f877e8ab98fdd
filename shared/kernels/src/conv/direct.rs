//! Direct (implicit-GEMM) conv2d / conv3d over channels-last activations.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::epilogue::{Activation, Residual};
use super::error::{ConvError, check_len};
use super::micro::{MAX_MR, Micro, bf16_kernel, f32_kernel};
use super::pack::{PanelData, Panels, WeightDtype, bias_or_zeros};
use super::spec::ConvSpec;
use super::tile::{TileGemm, with_tables};
use crate::Isa;

/// Rayon tasks a call aims for; chunk sizes depend on this and the problem only, never on the
/// thread count, which keeps results bit-identical across thread counts.
pub(crate) const TARGET_TASKS: usize = 64;

/// A convolution with packed weights, folded bias and a fused epilogue.
#[derive(Clone, Debug)]
pub struct Conv {
    spec: ConvSpec,
    panels: Panels,
    bias: Vec<f32>,
    act: Activation,
    /// A row of zeros standing in for padded input (f32 zeros and zero bf16 pairs alike).
    zero_row: Vec<u32>,
}

impl Conv {
    /// Packs PyTorch-layout weights (`[Cout][Cin][kX][kY][kZ]`; for conv2d `[Cout][Cin][kH][kW]`,
    /// which is the same array with `kX = 1`) with an optional bias (zeros when `None`) and the
    /// activation of the epilogue.
    pub fn new(
        spec: ConvSpec,
        weights: &[f32],
        bias: Option<&[f32]>,
        act: Activation,
        dtype: WeightDtype,
    ) -> Result<Self, ConvError> {
        const OP: &str = "conv pack";
        spec.validate(OP)?;
        let taps = spec.taps();
        let (cout, cin) = (spec.out_channels, spec.in_channels);
        check_len(OP, "weights", cout * cin * taps, weights.len())?;
        let bias = bias_or_zeros(OP, bias, cout)?;
        let panels = Panels::pack(dtype, cout, cin, taps, |co, ci, tap| {
            weights[(co * cin + ci) * taps + tap]
        });
        Ok(Conv {
            spec,
            panels,
            bias,
            act,
            zero_row: vec![0; cin],
        })
    }

    /// The geometry.
    pub fn spec(&self) -> &ConvSpec {
        &self.spec
    }

    /// How the weights are stored.
    pub fn weight_dtype(&self) -> WeightDtype {
        self.panels.dtype()
    }

    /// Output spatial dims for input dims `[X, Y, Z]` (`[1, H, W]` for conv2d).
    pub fn output_dims(&self, input_dims: [usize; 3]) -> [usize; 3] {
        self.spec.output_dims(input_dims)
    }

    /// Runs the convolution: `input` is `[X][Y][Z][Cin]` with `input_dims = [X, Y, Z]`,
    /// `output` is `[X'][Y'][Z'][Cout]` with [`Conv::output_dims`]. The epilogue computes
    /// `act(conv + bias)` with the residual (same layout as the output) added before or after
    /// the activation. `workspace` is used by the bf16 path only.
    pub fn forward(
        &self,
        isa: Isa,
        input: &[f32],
        input_dims: [usize; 3],
        residual: Option<Residual<'_>>,
        output: &mut [f32],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ConvError> {
        const OP: &str = "conv forward";
        let (cin, cout) = (self.spec.in_channels, self.spec.out_channels);
        let out_dims = self.output_dims(input_dims);
        let in_len = input_dims.iter().product::<usize>() * cin;
        let out_len = out_dims.iter().product::<usize>() * cout;
        check_len(OP, "input", in_len, input.len())?;
        check_len(OP, "output", out_len, output.len())?;
        if let Some(residual) = residual {
            check_len(OP, "residual", out_len, residual.data.len())?;
        }
        if out_len == 0 {
            return Ok(());
        }
        let job = Job {
            spec: &self.spec,
            in_dims: input_dims,
            out_dims,
            residual,
        };
        match &self.panels.data {
            PanelData::F32(b) => {
                let gemm = TileGemm::new(
                    isa,
                    f32_kernel(isa),
                    b,
                    cin,
                    &self.panels,
                    &self.bias,
                    self.act,
                );
                job.run(&gemm, input, cin, self.zero_row.as_ptr().cast(), output);
            }
            PanelData::Bf16(b) => {
                let pairs = workspace.convert(isa, input, cin);
                let k = cin.div_ceil(2);
                let gemm = TileGemm::new(
                    isa,
                    bf16_kernel(isa),
                    b,
                    k,
                    &self.panels,
                    &self.bias,
                    self.act,
                );
                job.run(&gemm, pairs, k, self.zero_row.as_ptr(), output);
            }
        }
        Ok(())
    }
}

/// One forward call's shapes.
struct Job<'a> {
    spec: &'a ConvSpec,
    in_dims: [usize; 3],
    out_dims: [usize; 3],
    residual: Option<Residual<'a>>,
}

/// A read-only pointer that may cross into rayon tasks.
pub(crate) struct SharedPtr<E>(pub *const E);
// SAFETY: the pointee (a zero row owned by the `Conv`) is only read while the call runs.
unsafe impl<E> Send for SharedPtr<E> {}
// SAFETY: as above.
unsafe impl<E> Sync for SharedPtr<E> {}

impl<E> SharedPtr<E> {
    /// The pointer.
    pub fn get(&self) -> *const E {
        self.0
    }
}

impl Job<'_> {
    /// Computes every output tile: `input` rows of `row_len` elements, `zero` a row of as many
    /// zeros.
    fn run<E: Sync>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        zero: *const E,
        output: &mut [f32],
    ) {
        let cout = self.spec.out_channels;
        let kernel: Micro<E> = gemm.kernel;
        let mr = kernel.mr;
        let positions = output.len() / cout;
        let tiles = positions.div_ceil(mr);
        let chunk = tiles.div_ceil(TARGET_TASKS) * mr;
        let zero = SharedPtr(zero);
        output
            .par_chunks_mut(chunk * cout)
            .enumerate()
            .for_each(|(task, out_chunk)| {
                let first = task * chunk;
                self.run_chunk(gemm, input, row_len, zero.get(), first, out_chunk);
            });
    }

    /// The tiles of output positions `first ..` covered by `out_chunk`.
    fn run_chunk<E>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        zero: *const E,
        first: usize,
        out_chunk: &mut [f32],
    ) {
        let spec = self.spec;
        let cout = spec.out_channels;
        let mr = gemm.kernel.mr;
        let taps = spec.taps();
        let [k0, k1, k2] = spec.kernel;
        let [o1, o2] = [self.out_dims[1], self.out_dims[2]];
        let end = first + out_chunk.len() / cout;
        let out_base = out_chunk.as_mut_ptr();
        with_tables(taps, mr, |tables| {
            for tile_start in (first..end).step_by(mr) {
                let m_valid = mr.min(end - tile_start);
                let mut origin = [[0_isize; 3]; MAX_MR];
                for (m, origin) in origin.iter_mut().enumerate().take(m_valid) {
                    let p = tile_start + m;
                    let o = [p / (o1 * o2), (p / o2) % o1, p % o2];
                    *origin = std::array::from_fn(|a| {
                        (o[a] * spec.stride[a]) as isize - spec.padding[a] as isize
                    });
                }
                let mut ntaps = 0;
                for tap in 0..taps {
                    let kk = [tap / (k1 * k2), (tap / k2) % k1, tap % k2];
                    debug_assert!(kk[0] < k0);
                    let mut any = false;
                    let entry = &mut tables.rows[ntaps * mr..(ntaps + 1) * mr];
                    for (m, (slot, origin)) in entry.iter_mut().zip(&origin).enumerate() {
                        let mut row = zero;
                        if m < m_valid {
                            let i: [isize; 3] = std::array::from_fn(|a| origin[a] + kk[a] as isize);
                            let inside =
                                (0..3).all(|a| i[a] >= 0 && (i[a] as usize) < self.in_dims[a]);
                            if inside {
                                let index = ((i[0] as usize * self.in_dims[1] + i[1] as usize)
                                    * self.in_dims[2])
                                    + i[2] as usize;
                                row = input[index * row_len..].as_ptr();
                                any = true;
                            }
                        }
                        *slot = row as usize;
                    }
                    if any {
                        tables.taps[ntaps] = tap as u32;
                        ntaps += 1;
                    }
                }
                let local = tile_start - first;
                let mut out_rows = [std::ptr::null_mut(); MAX_MR];
                for (m, row) in out_rows.iter_mut().enumerate().take(m_valid) {
                    // SAFETY: position `local + m` lies inside this chunk.
                    *row = unsafe { out_base.add((local + m) * cout) };
                }
                let residual = self.residual.map(|residual| {
                    let mut rows = [std::ptr::null(); MAX_MR];
                    for (m, row) in rows.iter_mut().enumerate().take(m_valid) {
                        *row = residual.data[(tile_start + m) * cout..].as_ptr();
                    }
                    (rows, residual.at)
                });
                // SAFETY: the table holds `ntaps` entries of `mr` rows, each a row of
                // `row_len` = k elements of `input` or the zero row; the output rows are
                // disjoint rows of this task's chunk, the residual rows rows of the residual.
                unsafe { gemm.tile(tables, ntaps, out_rows, residual, m_valid) };
            }
        });
    }
}
