//! The layer types: thin wrappers that pair a packed kernel operand with its weight name, so
//! every error says which layer failed.

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{self, ConvWorkspace, Residual};
use flowssc_kernels::gemm::{self, Epilogue, PackedWeights};
use flowssc_kernels::ops::{self, LnAffine};

use super::ForwardError;

/// A linear layer `y = x W^T + b` with pre-packed weights.
pub struct Linear {
    name: String,
    packed: PackedWeights,
    bias: Option<Vec<f32>>,
}

impl Linear {
    pub(crate) fn new(name: &str, packed: PackedWeights, bias: Option<Vec<f32>>) -> Self {
        Linear {
            name: name.to_string(),
            packed,
            bias,
        }
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.packed.k()
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.packed.n()
    }

    /// `y[m, out] = epilogue(x[m, in] W^T)` with this layer's bias added first; `lda` / `ldy`
    /// are row strides. `epi` supplies the activation, scale/shift and residual.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        isa: Isa,
        m: usize,
        x: &[f32],
        lda: usize,
        y: &mut [f32],
        ldy: usize,
        epi: Epilogue<'_>,
    ) -> Result<(), ForwardError> {
        let epi = Epilogue {
            bias: self.bias.as_deref(),
            ..epi
        };
        gemm::gemm(isa, m, x, lda, &self.packed, y, ldy, &epi)
            .map_err(ForwardError::gemm(&self.name))
    }
}

/// LayerNorm over the channel axis, affine or not.
pub struct LayerNorm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f32,
}

impl LayerNorm {
    /// An affine LayerNorm (`nn.LayerNorm` with weights).
    pub fn affine(gamma: Vec<f32>, beta: Vec<f32>, eps: f32) -> Self {
        LayerNorm { gamma, beta, eps }
    }

    /// Normalises the `rows x dim` matrix `x` into `out`.
    pub fn forward(
        &self,
        isa: Isa,
        x: &[f32],
        out: &mut [f32],
        rows: usize,
    ) -> Result<(), ForwardError> {
        let affine = LnAffine::Affine {
            gamma: &self.gamma,
            beta: &self.beta,
        };
        ops::layer_norm(isa, x, out, rows, self.gamma.len(), self.eps, affine)
            .map_err(ForwardError::ops("layer_norm"))
    }
}

/// A 2D or 3D convolution (channels-last) with bias and fused activation.
pub struct Conv {
    name: String,
    conv: conv::Conv,
}

impl Conv {
    pub(crate) fn new(name: &str, conv: conv::Conv) -> Self {
        Conv {
            name: name.to_string(),
            conv,
        }
    }

    /// Output spatial dims for `input` spatial dims (`[1, H, W]` for 2D).
    pub fn output_dims(&self, input: [usize; 3]) -> [usize; 3] {
        self.conv.output_dims(input)
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.conv.spec().out_channels
    }

    /// Runs the convolution on `input` (`[X][Y][Z][Cin]`) into `output`.
    pub fn forward(
        &self,
        isa: Isa,
        input: &[f32],
        dims: [usize; 3],
        residual: Option<Residual<'_>>,
        output: &mut [f32],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ForwardError> {
        self.conv
            .forward(isa, input, dims, residual, output, workspace)
            .map_err(ForwardError::conv(&self.name))
    }
}

/// A transposed 3D convolution with kernel = stride (a per-voxel map to the children).
pub struct ConvTranspose {
    name: String,
    conv: conv::ConvTranspose,
    out_channels: usize,
}

impl ConvTranspose {
    pub(crate) fn new(name: &str, conv: conv::ConvTranspose, out_channels: usize) -> Self {
        ConvTranspose {
            name: name.to_string(),
            conv,
            out_channels,
        }
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    /// Output spatial dims.
    pub fn output_dims(&self, input: [usize; 3]) -> [usize; 3] {
        self.conv.output_dims(input)
    }

    /// Runs the layer on `input` (`[X][Y][Z][Cin]`) into `output`.
    pub fn forward(
        &self,
        isa: Isa,
        input: &[f32],
        dims: [usize; 3],
        residual: Option<Residual<'_>>,
        output: &mut [f32],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ForwardError> {
        self.conv
            .forward(isa, input, dims, residual, output, workspace)
            .map_err(ForwardError::conv(&self.name))
    }
}

/// A per-voxel label head with the argmax fused (logits never stored).
pub struct Head {
    name: String,
    head: conv::ArgmaxHead,
}

impl Head {
    pub(crate) fn new(name: &str, head: conv::ArgmaxHead) -> Self {
        Head {
            name: name.to_string(),
            head,
        }
    }

    /// Labels (ties to the lowest class) of every feature row into `labels`.
    pub fn forward(
        &self,
        isa: Isa,
        features: &[f32],
        labels: &mut [u8],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ForwardError> {
        self.forward_logits(isa, features, labels, None, workspace)
    }

    /// [`Head::forward`], also writing every row's logits (`[rows][classes]`) when asked.
    pub fn forward_logits(
        &self,
        isa: Isa,
        features: &[f32],
        labels: &mut [u8],
        logits: Option<&mut [f32]>,
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ForwardError> {
        self.head
            .forward(isa, features, labels, logits, workspace)
            .map_err(ForwardError::conv(&self.name))
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.head.classes()
    }
}
