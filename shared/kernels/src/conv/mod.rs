//! Channels-last convolutions: conv2d, conv3d, x2 transposed conv and fused argmax heads (1x1,
//! and transposed conv with kernel = stride).
//!
//! # Layouts
//! - **conv3d** activations are `[X][Y][Z][C]` (row-major, `Z` the fastest spatial axis, channels
//!   innermost and contiguous): element `(x, y, z, c)` sits at `((x * Y + y) * Z + z) * C + c`.
//!   This is PyTorch's NDHWC with `D = X`, `H = Y`, `W = Z`, batch 1.
//! - **conv2d** activations are `[H][W][C]` (NHWC, batch 1). Internally a 2-D conv is a 3-D conv
//!   with `X = 1` and a kernel depth of 1, so both share one implementation.
//! - Weights come in PyTorch's layout and are packed once ([`Conv::new`]):
//!   `Conv3d` `[Cout][Cin][kX][kY][kZ]`, `Conv2d` `[Cout][Cin][kH][kW]`,
//!   `ConvTranspose3d` `[Cin][Cout][kX][kY][kZ]`, the head `[n_classes][C]` (or `[n][C][1][1][1]`),
//!   the transposed head `[C][n_classes][fX][fY][fZ]` ([`TransposedArgmaxHead`]).
//!
//! # Packing
//! Output channels are cut into panels of [`PANEL`] (16) channels. An f32 panel stores, for each
//! kernel tap `t = (kx * kY + ky) * kZ + kz` and each input channel `ci`, the 16 weights of its
//! output channels: `[panel][tap][ci][16]`. A bf16 panel interleaves input channels in pairs for
//! `vdpbf16ps`: `[panel][tap][ci / 2][16][2]` (`Cin` padded to even with zeros). Trailing output
//! channels of the last panel are zero. Batch norm is folded into weights and bias before packing
//! ([`fold_batch_norm`]).
//!
//! # Computation (implicit GEMM, brgemm style)
//! An output tile is `MR` consecutive output positions (flattened, so tiles may span rows) times
//! one or two panels. A direct conv reads a zero-padded copy of its input (the halo written
//! while the bf16 path converts the input anyway; f32 copies only when padding is non-zero), so
//! the input row of output position `m` and kernel tap `t` is always `base[m] + offset[t]`: no
//! bounds checks and no per-tap pointer tables. The microkernel accumulates `Cin` rank-1
//! updates per tap in registers: 12 x 32 (AVX-512, f32 FMA or bf16 `vdpbf16ps`), 6 x 16
//! (AVX2 + FMA), 4 x 16 (scalar). When a tile's weights (all taps, up to 512 KiB: they stream
//! from L2) fit, the tile runs every tap in one microkernel call with the accumulators in
//! registers; otherwise direct convs work on blocks of 4 tiles tap by tap (accumulators parked
//! in an L1 tile between taps), so each tap's weight slice is reused from L1 by 48 positions. No im2col is ever materialised. The epilogue (bias, optional
//! residual, activation) runs on the tile while it is in L1.
//!
//! The bf16 path converts the f32 input once per call into a bf16 copy held by the caller's
//! [`ConvWorkspace`] (grown once, reused), with `Cin` padded to even; the result is f32. bf16
//! weights on AVX2 or AVX-512 without `avx512_bf16` are widened once to the f32 layout (exact)
//! and the input rounded to bf16 into the workspace, then the f32 microkernels run: the bf16
//! path's result to rounding, at the f32 path's speed. The scalar path keeps a portable bf16
//! kernel, the reference of the others (the fused heads below use it on every path without
//! `avx512_bf16`: slow, and only met with `--dtype bf16` forced there). The fused heads ([`ArgmaxHead`], and
//! [`TransposedArgmaxHead`] for a kernel = stride transposed conv, voxels on the vector lanes)
//! never store logits.
//!
//! # Threading and determinism
//! Work is split with rayon into chunks of output tiles whose size depends only on the problem
//! (never on the thread count), and every output element is accumulated in one fixed order by one
//! task, so results are bit-identical for any thread count. Per-thread tile tables live in a
//! thread-local buffer grown once.
//!
//! # Example
//! ```
//! use flowssc_kernels::Isa;
//! use flowssc_kernels::conv::{Activation, Conv, ConvSpec, ConvWorkspace, WeightDtype};
//!
//! // A 3x3x3 conv, 2 -> 4 channels, padding 1, on a 3 x 4 x 5 grid.
//! let spec = ConvSpec::conv3d(2, 4, [3, 3, 3], [1, 1, 1], [1, 1, 1]);
//! let weights = vec![0.01_f32; 4 * 2 * 27]; // PyTorch [Cout][Cin][kX][kY][kZ]
//! let conv = Conv::new(spec, &weights, None, Activation::Relu, WeightDtype::F32).unwrap();
//! let input = vec![1.0_f32; 3 * 4 * 5 * 2]; // [X][Y][Z][Cin]
//! let out_dims = conv.output_dims([3, 4, 5]);
//! let mut output = vec![0.0_f32; out_dims.iter().product::<usize>() * 4];
//! let mut workspace = ConvWorkspace::new();
//! conv.forward(Isa::active(), &input, [3, 4, 5], None, &mut output, &mut workspace).unwrap();
//! assert!((output[0] - 0.16).abs() < 1e-5); // corner voxel: 8 valid taps x 2 channels x 0.01
//! ```

mod bf16;
mod direct;
mod epilogue;
mod error;
mod head;
mod head_lanes;
mod micro;
mod pack;
mod padded;
mod spec;
mod tile;
mod transpose;
mod transposed_head;
mod transposed_head_micro;

pub use bf16::ConvWorkspace;
pub use direct::Conv;
pub use epilogue::{Activation, Residual, ResidualAt};
pub use error::ConvError;
pub use head::ArgmaxHead;
pub use pack::{BatchNorm, PANEL, WeightDtype, fold_batch_norm};
pub use spec::ConvSpec;
pub use transpose::ConvTranspose;
pub use transposed_head::TransposedArgmaxHead;
