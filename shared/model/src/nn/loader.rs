//! Reads named tensors of a weight file into the layers' packed forms.

use flowssc_kernels::conv::{self, Activation as ConvActivation, ConvSpec};
use flowssc_kernels::gemm::{PackedWeights, WeightDtype};

use super::ForwardError;
use super::layers::{Conv, ConvTranspose, Head, LayerNorm, Linear};
use crate::WeightFile;
use crate::config::RuntimeDtype;

/// Builds layers from the tensors of one weight file, packing them for the runtime dtype.
pub struct Loader<'a> {
    file: &'a WeightFile,
    dtype: RuntimeDtype,
}

impl<'a> Loader<'a> {
    /// A loader over `file` (already validated against the config) packing for `dtype`.
    pub fn new(file: &'a WeightFile, dtype: RuntimeDtype) -> Self {
        Loader { file, dtype }
    }

    /// The runtime dtype layers are packed for.
    pub fn dtype(&self) -> RuntimeDtype {
        self.dtype
    }

    /// A tensor widened to f32.
    pub fn vec(&self, name: &str) -> Result<Vec<f32>, ForwardError> {
        Ok(self.file.tensor(name)?.to_f32_vec())
    }

    /// A tensor's shape.
    pub fn shape(&self, name: &str) -> Result<Vec<usize>, ForwardError> {
        Ok(self.file.tensor(name)?.shape.to_vec())
    }

    fn gemm_dtype(&self) -> WeightDtype {
        match self.dtype {
            RuntimeDtype::F32 => WeightDtype::F32,
            RuntimeDtype::Bf16 => WeightDtype::Bf16,
        }
    }

    fn conv_dtype(&self) -> conv::WeightDtype {
        match self.dtype {
            RuntimeDtype::F32 => conv::WeightDtype::F32,
            RuntimeDtype::Bf16 => conv::WeightDtype::Bf16,
        }
    }

    /// `nn.Linear` `{prefix}.weight` `[out, in]` (+ `{prefix}.bias` when `bias`).
    pub fn linear(&self, prefix: &str, bias: bool) -> Result<Linear, ForwardError> {
        self.linear_stacked(prefix, &[prefix], bias)
    }

    /// Several `nn.Linear`s with the same input stacked along their outputs into one GEMM
    /// (e.g. `to_k` and `to_v`): output columns are the parts in order.
    pub fn linear_stacked(
        &self,
        name: &str,
        prefixes: &[&str],
        bias: bool,
    ) -> Result<Linear, ForwardError> {
        let mut weight = Vec::new();
        let mut biases = Vec::new();
        let (mut out, mut inp) = (0, 0);
        for prefix in prefixes {
            let w = format!("{prefix}.weight");
            let shape = self.shape(&w)?;
            out += shape[0];
            inp = shape[1];
            weight.extend(self.vec(&w)?);
            if bias {
                biases.extend(self.vec(&format!("{prefix}.bias"))?);
            }
        }
        let packed = PackedWeights::from_out_in(&weight, out, inp, self.gemm_dtype())
            .map_err(ForwardError::gemm(name))?;
        Ok(Linear::new(name, packed, bias.then_some(biases)))
    }

    /// `nn.LayerNorm` `{prefix}.weight` and `{prefix}.bias`.
    pub fn layer_norm(&self, prefix: &str, eps: f32) -> Result<LayerNorm, ForwardError> {
        Ok(LayerNorm::affine(
            self.vec(&format!("{prefix}.weight"))?,
            self.vec(&format!("{prefix}.bias"))?,
            eps,
        ))
    }

    /// `nn.Conv2d` / `nn.Conv3d` `{prefix}.weight` (PyTorch layout) and `{prefix}.bias`.
    pub fn conv(
        &self,
        prefix: &str,
        spec: ConvSpec,
        act: ConvActivation,
    ) -> Result<Conv, ForwardError> {
        let weight = self.vec(&format!("{prefix}.weight"))?;
        let bias = self.vec(&format!("{prefix}.bias"))?;
        let conv = conv::Conv::new(spec, &weight, Some(&bias), act, self.conv_dtype())
            .map_err(ForwardError::conv(prefix))?;
        Ok(Conv::new(prefix, conv))
    }

    /// `nn.ConvTranspose3d` with kernel = stride = `factor`: `{prefix}.weight` `[in, out, f, f, f]`.
    pub fn conv_transpose(
        &self,
        prefix: &str,
        factor: usize,
        act: ConvActivation,
    ) -> Result<ConvTranspose, ForwardError> {
        let w = format!("{prefix}.weight");
        let shape = self.shape(&w)?;
        let weight = self.vec(&w)?;
        let bias = self.vec(&format!("{prefix}.bias"))?;
        let conv = conv::ConvTranspose::new(
            shape[0],
            shape[1],
            [factor; 3],
            &weight,
            Some(&bias),
            act,
            self.conv_dtype(),
        )
        .map_err(ForwardError::conv(prefix))?;
        Ok(ConvTranspose::new(prefix, conv, shape[1]))
    }

    /// A 1x1x1 `nn.Conv3d` label head `[K, C, 1, 1, 1]` with the argmax fused.
    pub fn head(&self, prefix: &str) -> Result<Head, ForwardError> {
        let w = format!("{prefix}.weight");
        let shape = self.shape(&w)?;
        let head = conv::ArgmaxHead::new(
            shape[1],
            shape[0],
            &self.vec(&w)?,
            Some(&self.vec(&format!("{prefix}.bias"))?),
            self.conv_dtype(),
        )
        .map_err(ForwardError::conv(prefix))?;
        Ok(Head::new(prefix, head))
    }
}
