//! Direct (implicit-GEMM) conv2d / conv3d over channels-last activations.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::epilogue::{Activation, Residual};
use super::error::{ConvError, check_isa, check_len};
use super::micro::{ACC_COLS, MAX_MR, bf16_kernel, f32_kernel};
use super::pack::{PANEL, PanelData, Panels, WeightDtype, bias_or_zeros};
use super::padded::padded_dims;
use super::spec::ConvSpec;
use super::tile::{Tables, TileGemm, with_tables};
use crate::Isa;

/// Rayon tasks a call aims for; chunk sizes depend on this and the problem only, never on the
/// thread count, which keeps results bit-identical across thread counts.
pub(crate) const TARGET_TASKS: usize = 64;

/// Tiles computed together tap by tap, so each tap's weights are reused from L1 by all of them.
const BLOCK_TILES: usize = 4;

/// Up to this many bytes of weights per tile (all taps, one panel group), a tile runs all its
/// taps in one microkernel call: the accumulators stay in registers and the weights stream from
/// L2 (half of Zen 4's 1 MiB), at a few bytes per `vdpbf16ps` / FMA, which L2 sustains easily.
/// Measured on the coarse predictors' convs (provisional): 16 KiB -> 512 KiB took the edge
/// 3x3x3 32 -> 32 convs from 0.66 to 0.87 of the bf16 peak and the paper's 128 -> 128 from
/// 0.86 to 0.97; beyond it, blocks of tiles go tap by tap with the taps' weights in L1.
const ONE_PASS_WEIGHT_BYTES: usize = 512 << 10;

/// A convolution with packed weights, folded bias and a fused epilogue.
#[derive(Clone, Debug)]
pub struct Conv {
    spec: ConvSpec,
    panels: Panels,
    bias: Vec<f32>,
    act: Activation,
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
        check_isa(OP, isa)?;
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
        let pad = self.spec.padding;
        let job = Job {
            spec: &self.spec,
            in_dims: padded_dims(input_dims, pad),
            out_dims,
            residual,
        };
        match &self.panels.data {
            _ if self.panels.runs_widened(isa) => {
                let gemm = TileGemm::widened(isa, &self.panels, &self.bias, self.act);
                let rounded = workspace.padded_f32_rounded_to_bf16(input, input_dims, pad, cin);
                job.run(&gemm, rounded, cin, output);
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
                let padded = workspace.padded_f32(input, input_dims, pad, cin);
                job.run(&gemm, padded, cin, output);
            }
            PanelData::Bf16(b) => {
                let pairs = workspace.padded_pairs(isa, input, input_dims, pad, cin);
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
                job.run(&gemm, pairs, k, output);
            }
        }
        Ok(())
    }
}

/// One forward call's shapes.
struct Job<'a> {
    spec: &'a ConvSpec,
    /// Dims of the zero-padded input.
    in_dims: [usize; 3],
    out_dims: [usize; 3],
    residual: Option<Residual<'a>>,
}

/// A read-only pointer that may cross into rayon tasks.
pub(crate) struct SharedPtr<E>(pub *const E);
// SAFETY: the pointee (a zero row owned by the operator) is only read while the call runs.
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
    /// Computes every output tile from the zero-padded `input` (rows of `row_len` elements).
    fn run<E: Sync>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        output: &mut [f32],
    ) {
        let cout = self.spec.out_channels;
        let mr = gemm.kernel.mr;
        let positions = output.len() / cout;
        let tiles = positions.div_ceil(mr);
        let chunk = tiles.div_ceil(TARGET_TASKS) * mr;
        output
            .par_chunks_mut(chunk * cout)
            .enumerate()
            .for_each(|(task, out_chunk)| {
                self.run_chunk(gemm, input, row_len, task * chunk, out_chunk);
            });
    }

    /// The tiles of output positions `first ..` covered by `out_chunk`, in blocks of
    /// [`BLOCK_TILES`] tiles. Small weights: each tile runs all taps in one microkernel call
    /// (accumulators stay in registers). Large weights: for each panel group, tap by tap, every
    /// tile of the block accumulates that tap, so the tap's weights stay in L1 across the block.
    fn run_chunk<E>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        first: usize,
        out_chunk: &mut [f32],
    ) {
        let cout = self.spec.out_channels;
        let mr = gemm.kernel.mr;
        let taps = self.spec.taps();
        let end = first + out_chunk.len() / cout;
        let out_base = out_chunk.as_mut_ptr();
        let tile_acc = mr * ACC_COLS;
        let mut acc = [0.0_f32; BLOCK_TILES * MAX_MR * ACC_COLS];
        let mut bases = [[0_usize; MAX_MR]; BLOCK_TILES];
        let tile_weight_bytes =
            taps * gemm.k * gemm.kernel.max_panels * PANEL * std::mem::size_of::<E>();
        let one_pass = tile_weight_bytes <= ONE_PASS_WEIGHT_BYTES;
        with_tables(taps, 1, |tables| {
            self.tap_offsets(row_len, tables);
            let (offsets, tap_index) = (tables.rows.as_ptr(), tables.taps.as_ptr());
            for block in (first..end).step_by(mr * BLOCK_TILES) {
                let block_end = end.min(block + mr * BLOCK_TILES);
                let tiles = (block_end - block).div_ceil(mr);
                for (b, bases) in bases.iter_mut().enumerate().take(tiles) {
                    let start = block + b * mr;
                    let m_valid = mr.min(block_end - start);
                    self.tile_bases(input, row_len, start, m_valid, &mut bases[..mr]);
                }
                for group in gemm.panel_groups() {
                    if one_pass {
                        for (b, bases) in bases.iter().enumerate().take(tiles) {
                            // SAFETY: every base plus every tap offset is a row of `row_len`
                            // elements of the padded input (`tile_bases`, `tap_offsets`);
                            // tile `b`'s accumulator slice holds `mr` rows of ACC_COLS.
                            unsafe {
                                let acc = acc.as_mut_ptr().add(b * tile_acc);
                                let rows = bases.as_ptr();
                                gemm.accumulate(rows, offsets, tap_index, taps, group, acc, false);
                            }
                        }
                    } else {
                        for tap in 0..taps {
                            for (b, bases) in bases.iter().enumerate().take(tiles) {
                                // SAFETY: as above, for the single tap entry `tap`.
                                unsafe {
                                    let acc = acc.as_mut_ptr().add(b * tile_acc);
                                    let (offset, index) = (offsets.add(tap), tap_index.add(tap));
                                    let rows = bases.as_ptr();
                                    gemm.accumulate(rows, offset, index, 1, group, acc, tap > 0);
                                }
                            }
                        }
                    }
                    for b in 0..tiles {
                        let tile = &acc[b * tile_acc..(b + 1) * tile_acc];
                        let start = block + b * mr;
                        let m_valid = mr.min(block_end - start);
                        let mut out_rows = [std::ptr::null_mut(); MAX_MR];
                        for (m, row) in out_rows.iter_mut().enumerate().take(m_valid) {
                            // SAFETY: position `start + m` lies inside this chunk.
                            *row = unsafe { out_base.add((start - first + m) * cout) };
                        }
                        let residual = self.residual.map(|residual| {
                            let mut rows = [std::ptr::null(); MAX_MR];
                            for (m, row) in rows.iter_mut().enumerate().take(m_valid) {
                                *row = residual.data[(start + m) * cout..].as_ptr();
                            }
                            (rows, residual.at)
                        });
                        // SAFETY: the output rows are disjoint rows of this task's chunk, the
                        // residual rows rows of the residual, `tile` has `m_valid` rows.
                        unsafe { gemm.store(tile.as_ptr(), group, out_rows, residual, m_valid) };
                    }
                }
            }
        });
    }

    /// Element offsets of every kernel tap `(kx, ky, kz)` from a position's base row in the
    /// padded input, into `tables.rows`, with the tap indices `0 ..` in `tables.taps`.
    fn tap_offsets(&self, row_len: usize, tables: &mut Tables) {
        let [_, d1, d2] = self.in_dims;
        let [k0, k1, k2] = self.spec.kernel;
        let mut tap = 0;
        for kx in 0..k0 {
            for ky in 0..k1 {
                for kz in 0..k2 {
                    tables.rows[tap] = ((kx * d1 + ky) * d2 + kz) * row_len;
                    tables.taps[tap] = tap as u32;
                    tap += 1;
                }
            }
        }
    }

    /// Base row addresses (tap `(0, 0, 0)` in the padded input) of output positions
    /// `start .. start + m_valid`; rows beyond `m_valid` repeat the last valid one, so every
    /// row the microkernel reads is real input (their results are never stored).
    fn tile_bases<E>(
        &self,
        input: &[E],
        row_len: usize,
        start: usize,
        m_valid: usize,
        bases: &mut [usize],
    ) {
        let [o1, o2] = [self.out_dims[1], self.out_dims[2]];
        let [s0, s1, s2] = self.spec.stride;
        let [_, d1, d2] = self.in_dims;
        let mut o = [start / (o1 * o2), (start / o2) % o1, start % o2];
        for base in bases.iter_mut().take(m_valid) {
            let index = ((o[0] * s0) * d1 + o[1] * s1) * d2 + o[2] * s2;
            *base = input[index * row_len..].as_ptr() as usize;
            o[2] += 1;
            if o[2] == o2 {
                o[2] = 0;
                o[1] += 1;
                if o[1] == o1 {
                    o[1] = 0;
                    o[0] += 1;
                }
            }
        }
        let last = bases[m_valid - 1];
        for base in bases.iter_mut().skip(m_valid) {
            *base = last;
        }
    }
}
