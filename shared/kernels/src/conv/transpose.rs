//! Transposed convolution with kernel = stride (x2 upsampling: kernel 2, stride 2): every input
//! voxel is a GEMM row whose `children x Cout` outputs scatter to its `2 x 2 x 2` children.
//!
//! Chosen over nearest-upsample + conv because it needs no intermediate tensor and does 8x less
//! work than a 3x3x3 conv on the upsampled grid.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::direct::{SharedPtr, TARGET_TASKS};
use super::epilogue::{Activation, Residual, ResidualAt};
use super::error::{ConvError, check_isa, check_len};
use super::micro::{MAX_MR, bf16_kernel, f32_kernel};
use super::pack::{PanelData, Panels, WeightDtype, bias_or_zeros};
use super::tile::{TileGemm, with_tables};
use crate::Isa;

/// One rayon task of [`ConvTranspose::run`].
struct Task {
    /// Output slab `x'`.
    slab: usize,
    /// First input `y` row.
    y0: usize,
    /// Input `y` rows.
    rows: usize,
    /// Offset of the task's first output element.
    offset: usize,
}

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
        check_isa(OP, isa)?;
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
            _ if self.panels.runs_widened(isa) => {
                let gemm = TileGemm::widened(isa, &self.panels, &self.bias, self.act);
                let rounded = workspace.padded_f32_rounded_to_bf16(input, input_dims, [0; 3], cin);
                self.run(
                    &gemm,
                    rounded,
                    cin,
                    self.zero_row.as_ptr().cast(),
                    input_dims,
                    residual,
                    output,
                );
            }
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

    /// Splits the output into slabs `x'` and each slab into chunks of whole input `y` rows
    /// (chunk sizes depend on the shape only), and computes each chunk.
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
        let out_z = in_dims[2] * f2;
        let slab_len = in_dims[1] * f1 * out_z * cout;
        let slabs = in_dims[0] * f0;
        let groups = TARGET_TASKS.div_ceil(slabs);
        let rows_per_task = in_dims[1].div_ceil(groups);
        let chunk_len = rows_per_task * f1 * out_z * cout;
        let zero = SharedPtr(zero);
        output
            .par_chunks_mut(slab_len)
            .enumerate()
            .for_each(|(slab, slab_out)| {
                slab_out
                    .par_chunks_mut(chunk_len)
                    .enumerate()
                    .for_each(|(group, chunk)| {
                        let task = Task {
                            slab,
                            y0: group * rows_per_task,
                            rows: chunk.len() / (f1 * out_z * cout),
                            offset: slab * slab_len + group * chunk_len,
                        };
                        let residual = residual.map(|r| (&r.data[task.offset..], r.at));
                        self.run_task(
                            gemm,
                            input,
                            row_len,
                            zero.get(),
                            in_dims,
                            &task,
                            residual,
                            chunk,
                        );
                    });
            });
    }

    /// One task: input rows `y0 .. y0 + rows` of input slab `slab / fX`, children of slab
    /// offset `slab % fX`, written to `chunk` (and read from `residual`, both starting at the
    /// chunk's first element).
    #[allow(clippy::too_many_arguments)]
    fn run_task<E>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        zero: *const E,
        in_dims: [usize; 3],
        task: &Task,
        residual: Option<(&[f32], ResidualAt)>,
        chunk: &mut [f32],
    ) {
        let cout = self.out_channels;
        let [f0, f1, f2] = self.factor;
        let mr = gemm.kernel.mr;
        let (x, a) = (task.slab / f0, task.slab % f0);
        let z_len = in_dims[2];
        let out_z = z_len * f2;
        let first = (x * in_dims[1] + task.y0) * z_len;
        let positions = task.rows * z_len;
        let out_base = chunk.as_mut_ptr();
        with_tables(1, mr, |tables| {
            for t0 in (0..positions).step_by(mr) {
                let m_valid = mr.min(positions - t0);
                for (m, slot) in tables.rows.iter_mut().take(mr).enumerate() {
                    *slot = if m < m_valid {
                        input[(first + t0 + m) * row_len..].as_ptr() as usize
                    } else {
                        zero as usize
                    };
                }
                for b in 0..f1 {
                    for c in 0..f2 {
                        tables.taps[0] = ((a * f1 + b) * f2 + c) as u32;
                        let mut rows = [std::ptr::null_mut(); MAX_MR];
                        let mut res_rows = [std::ptr::null(); MAX_MR];
                        for m in 0..m_valid {
                            let (y, z) = ((t0 + m) / z_len, (t0 + m) % z_len);
                            let offset = ((y * f1 + b) * out_z + z * f2 + c) * cout;
                            // SAFETY: output `(y f1 + b, z f2 + c)` lies inside this chunk.
                            rows[m] = unsafe { out_base.add(offset) };
                            if let Some((res, _)) = residual {
                                res_rows[m] = res[offset..].as_ptr();
                            }
                        }
                        let res = residual.map(|(_, at)| (res_rows, at));
                        // SAFETY: one tap entry of `mr` input rows (or the zero row) of
                        // `row_len` elements; output rows are distinct voxels of this chunk.
                        unsafe { gemm.tile(tables, rows, res, m_valid) };
                    }
                }
            }
        });
    }
}
