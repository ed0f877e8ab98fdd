//! Transposed convolution with kernel = stride (x2 upsampling: kernel 2, stride 2): every input
//! voxel is a GEMM row whose `children x Cout` outputs scatter to its `2 x 2 x 2` children.
//!
//! Chosen over nearest-upsample + conv because it needs no intermediate tensor and does 8x less
//! work than a 3x3x3 conv on the upsampled grid.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::direct::{SharedPtr, TARGET_TASKS};
use super::epilogue::{Activation, Residual};
use super::error::{ConvError, check_len};
use super::micro::{MAX_MR, bf16_kernel, f32_kernel};
use super::pack::{PanelData, Panels, WeightDtype, bias_or_zeros};
use super::tile::{TileGemm, with_tables};
use crate::Isa;

/// A transposed convolution whose kernel equals its stride (no overlap, no padding), with
/// packed weights and a fused epilogue. Output dims are `input dims * factor`.
#[derive(Clone, Debug)]
pub struct ConvTranspose {
    in_channels: usize,
    out_channels: usize,
    factor: [usize; 3],
    panels: Panels,
    bias: Vec<f32>,
    act: Activation,
    zero_row: Vec<u32>,
}

impl ConvTranspose {
    /// Packs PyTorch `ConvTranspose3d` weights `[Cin][Cout][kX][kY][kZ]` with
    /// `kernel = stride = factor` (`[2, 2, 2]` for x2 upsampling; `[1, 2, 2]` is a 2-D
    /// `ConvTranspose2d` on `[1, H, W]`).
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        factor: [usize; 3],
        weights: &[f32],
        bias: Option<&[f32]>,
        act: Activation,
        dtype: WeightDtype,
    ) -> Result<Self, ConvError> {
        const OP: &str = "conv transpose pack";
        if in_channels == 0 {
            return Err(ConvError::Parameter {
                op: OP,
                what: "in_channels",
                expected: ">= 1",
                found: 0,
            });
        }
        if let Some(&bad) = factor.iter().find(|&&f| f == 0) {
            return Err(ConvError::Parameter {
                op: OP,
                what: "factor",
                expected: ">= 1 per axis",
                found: bad,
            });
        }
        let children: usize = factor.iter().product();
        check_len(
            OP,
            "weights",
            in_channels * out_channels * children,
            weights.len(),
        )?;
        let bias = bias_or_zeros(OP, bias, out_channels)?;
        let panels = Panels::pack(
            dtype,
            out_channels,
            in_channels,
            children,
            |co, ci, child| weights[(ci * out_channels + co) * children + child],
        );
        Ok(ConvTranspose {
            in_channels,
            out_channels,
            factor,
            panels,
            bias,
            act,
            zero_row: vec![0; in_channels],
        })
    }

    /// Output spatial dims: `input_dims * factor`.
    pub fn output_dims(&self, input_dims: [usize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| input_dims[a] * self.factor[a])
    }

    /// Runs it: `input` `[X][Y][Z][Cin]`, `output` `[fX X][fY Y][fZ Z][Cout]`, epilogue and
    /// workspace as for [`super::Conv::forward`].
    pub fn forward(
        &self,
        isa: Isa,
        input: &[f32],
        input_dims: [usize; 3],
        residual: Option<Residual<'_>>,
        output: &mut [f32],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ConvError> {
        const OP: &str = "conv transpose forward";
        let (cin, cout) = (self.in_channels, self.out_channels);
        let out_dims = self.output_dims(input_dims);
        let out_len = out_dims.iter().product::<usize>() * cout;
        check_len(
            OP,
            "input",
            input_dims.iter().product::<usize>() * cin,
            input.len(),
        )?;
        check_len(OP, "output", out_len, output.len())?;
        if let Some(residual) = residual {
            check_len(OP, "residual", out_len, residual.data.len())?;
        }
        if out_len == 0 {
            return Ok(());
        }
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
                self.run(
                    &gemm,
                    input,
                    cin,
                    self.zero_row.as_ptr().cast(),
                    input_dims,
                    residual,
                    output,
                );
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
                self.run(
                    &gemm,
                    pairs,
                    k,
                    self.zero_row.as_ptr(),
                    input_dims,
                    residual,
                    output,
                );
            }
        }
        Ok(())
    }

    /// Splits the output into chunks of whole output `(x, y)` rows and computes each.
    #[allow(clippy::too_many_arguments)]
    fn run<E: Sync>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        zero: *const E,
        in_dims: [usize; 3],
        residual: Option<Residual<'_>>,
        output: &mut [f32],
    ) {
        let cout = self.out_channels;
        let [f0, f1, f2] = self.factor;
        let out_row_len = in_dims[2] * f2 * cout;
        let out_rows = output.len() / out_row_len;
        let rows_per_task = out_rows.div_ceil(TARGET_TASKS);
        let mr = gemm.kernel.mr;
        let zero = SharedPtr(zero);
        output
            .par_chunks_mut(rows_per_task * out_row_len)
            .enumerate()
            .for_each(|(task, chunk)| {
                let zero = zero.get();
                with_tables(1, mr, |tables| {
                    for (r, out_row) in chunk.chunks_exact_mut(out_row_len).enumerate() {
                        let row = task * rows_per_task + r;
                        let (xo, yo) = (row / (in_dims[1] * f1), row % (in_dims[1] * f1));
                        let (x, a, y, b) = (xo / f0, xo % f0, yo / f1, yo % f1);
                        let in_row = (x * in_dims[1] + y) * in_dims[2];
                        let out_base = out_row.as_mut_ptr();
                        let res_base =
                            residual.map(|res| (res.data[row * out_row_len..].as_ptr(), res.at));
                        for z0 in (0..in_dims[2]).step_by(mr) {
                            let m_valid = mr.min(in_dims[2] - z0);
                            for m in 0..mr {
                                tables.rows[m] = if m < m_valid {
                                    input[(in_row + z0 + m) * row_len..].as_ptr() as usize
                                } else {
                                    zero as usize
                                };
                            }
                            for c in 0..f2 {
                                tables.taps[0] = ((a * f1 + b) * f2 + c) as u32;
                                let mut rows = [std::ptr::null_mut(); MAX_MR];
                                let mut res_rows = [std::ptr::null(); MAX_MR];
                                for m in 0..m_valid {
                                    let offset = ((z0 + m) * f2 + c) * cout;
                                    // SAFETY: output z `(z0 + m) * f2 + c` is inside this row.
                                    rows[m] = unsafe { out_base.add(offset) };
                                    if let Some((res, _)) = res_base {
                                        // SAFETY: the residual has the output's layout.
                                        res_rows[m] = unsafe { res.add(offset) };
                                    }
                                }
                                let res = res_base.map(|(_, at)| (res_rows, at));
                                // SAFETY: one tap entry of `mr` input rows (or the zero row) of
                                // `row_len` elements; output rows are distinct voxels of this
                                // task's chunk.
                                unsafe { gemm.tile(tables, 1, rows, res, m_valid) };
                            }
                        }
                    }
                });
            });
    }
}
