//! Direct (implicit-GEMM) conv2d / conv3d over channels-last activations.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::epilogue::{Activation, Residual};
use super::error::{ConvError, check_isa, check_len};
use super::micro::{ACC_COLS, MAX_MR, Micro, bf16_kernel, f32_kernel};
use super::pack::{PANEL, PanelData, Panels, WeightDtype, bias_or_zeros};
use super::spec::ConvSpec;
use super::tile::{Tables, TileGemm, with_tables};
use crate::Isa;

/// Rayon tasks a call aims for; chunk sizes depend on this and the problem only, never on the
/// thread count, which keeps results bit-identical across thread counts.
pub(crate) const TARGET_TASKS: usize = 64;

/// Tiles computed together tap by tap, so each tap's weights are reused from L1 by all of them.
const BLOCK_TILES: usize = 4;

/// Up to this many bytes of weights per tile (all taps, one panel group), a tile runs all its
/// taps in one microkernel call instead: the weights stay in L1 anyway, and the accumulators
/// stay in registers (what small `Cin`, e.g. an RGB stem conv, needs).
const ONE_PASS_WEIGHT_BYTES: usize = 16 << 10;

/// Where a tile's input rows come from.
struct TileRows<'a, E> {
    input: &'a [E],
    row_len: usize,
    zero: *const E,
}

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

    /// The tiles of output positions `first ..` covered by `out_chunk`, in blocks of
    /// [`BLOCK_TILES`] tiles: for each panel group, tap by tap, every tile of the block
    /// accumulates that tap, so the tap's weights stay in L1 across the block.
    fn run_chunk<E>(
        &self,
        gemm: &TileGemm<'_, E>,
        input: &[E],
        row_len: usize,
        zero: *const E,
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
        let tile_weight_bytes =
            taps * gemm.k * gemm.kernel.max_panels * PANEL * std::mem::size_of::<E>();
        let one_pass = tile_weight_bytes <= ONE_PASS_WEIGHT_BYTES;
        with_tables(taps * BLOCK_TILES, mr, |tables| {
            for block in (first..end).step_by(mr * BLOCK_TILES) {
                let block_end = end.min(block + mr * BLOCK_TILES);
                let tiles = (block_end - block).div_ceil(mr);
                let mut counts = [0; BLOCK_TILES];
                for (b, count) in counts.iter_mut().enumerate().take(tiles) {
                    let start = block + b * mr;
                    let m_valid = mr.min(block_end - start);
                    let rows = TileRows {
                        input,
                        row_len,
                        zero,
                    };
                    *count = self.fill_tile(tables, b * taps, mr, start, m_valid, rows, one_pass);
                }
                for group in gemm.panel_groups() {
                    let mut started = [false; BLOCK_TILES];
                    if one_pass {
                        for b in 0..tiles {
                            started[b] = counts[b] > 0;
                            if !started[b] {
                                continue;
                            }
                            // SAFETY: tile `b`'s `counts[b]` compact entries hold `mr` row
                            // pointers of `row_len` elements and their tap indices; its
                            // accumulator slice holds `mr` rows of ACC_COLS.
                            unsafe {
                                let rows = tables.rows.as_ptr().add(b * taps * mr);
                                let tap_list = tables.taps.as_ptr().add(b * taps);
                                let acc = acc.as_mut_ptr().add(b * tile_acc);
                                gemm.accumulate(rows, tap_list, counts[b], group, acc, false);
                            }
                        }
                    }
                    for tap in (0..taps).filter(|_| !one_pass) {
                        let tap_index = tap as u32;
                        for (b, started) in started.iter_mut().enumerate().take(tiles) {
                            let entry = b * taps + tap;
                            if tables.taps[entry] == 0 {
                                continue;
                            }
                            // SAFETY: entry `entry` holds `mr` row pointers of `row_len`
                            // elements (input rows or the zero row); tile `b`'s accumulator
                            // slice holds `mr` rows of ACC_COLS.
                            unsafe {
                                let rows = tables.rows.as_ptr().add(entry * mr);
                                let acc = acc.as_mut_ptr().add(b * tile_acc);
                                gemm.accumulate(rows, &tap_index, 1, group, acc, *started);
                            }
                            *started = true;
                        }
                    }
                    for (b, &started) in started.iter().enumerate().take(tiles) {
                        let tile = &mut acc[b * tile_acc..(b + 1) * tile_acc];
                        if !started {
                            tile.fill(0.0);
                        }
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

    /// Fills table entries from `entry0` on with the input rows of output positions
    /// `start .. start + m_valid` for every tap (the zero row for padding and unused rows).
    /// Unless `compact`, entry `entry0 + tap` belongs to `tap` and `tables.taps` flags whether
    /// it has any real row; when `compact`, only taps with a real row get an entry, with their
    /// index in `tables.taps`. Returns the number of entries with a real row.
    #[allow(clippy::too_many_arguments)]
    fn fill_tile<E>(
        &self,
        tables: &mut Tables,
        entry0: usize,
        mr: usize,
        start: usize,
        m_valid: usize,
        TileRows {
            input,
            row_len,
            zero,
        }: TileRows<'_, E>,
        compact: bool,
    ) -> usize {
        let spec = self.spec;
        let [o1, o2] = [self.out_dims[1], self.out_dims[2]];
        let mut origin = [[0_isize; 3]; MAX_MR];
        let mut o = [start / (o1 * o2), (start / o2) % o1, start % o2];
        for origin in origin.iter_mut().take(m_valid) {
            *origin = std::array::from_fn(|a| {
                (o[a] * spec.stride[a]) as isize - spec.padding[a] as isize
            });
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
        let [d0, d1, d2] = self.in_dims.map(|d| d as isize);
        let [k0, k1, k2] = spec.kernel;
        let mut entry = entry0;
        let mut tap = 0;
        let mut real = 0;
        for kx in 0..k0 as isize {
            for ky in 0..k1 as isize {
                for kz in 0..k2 as isize {
                    let rows = &mut tables.rows[entry * mr..(entry + 1) * mr];
                    let mut any = false;
                    for (m, slot) in rows.iter_mut().enumerate() {
                        let mut row = zero;
                        if m < m_valid {
                            let [x, y, z] =
                                [origin[m][0] + kx, origin[m][1] + ky, origin[m][2] + kz];
                            if (0..d0).contains(&x) && (0..d1).contains(&y) && (0..d2).contains(&z)
                            {
                                let index = ((x * d1 + y) * d2 + z) as usize;
                                row = input[index * row_len..].as_ptr();
                                any = true;
                            }
                        }
                        *slot = row as usize;
                    }
                    real += usize::from(any);
                    if compact {
                        tables.taps[entry] = tap;
                        entry += usize::from(any);
                    } else {
                        tables.taps[entry] = u32::from(any);
                        entry += 1;
                    }
                    tap += 1;
                }
            }
        }
        real
    }
}
