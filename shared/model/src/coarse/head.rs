//! The coarse predictor's label head (spec section 4.5): `ConvTranspose3d` with kernel =
//! stride = `G / L` from the U-Net features to class logits, the argmax fused, on the
//! [`TransposedArgmaxHead`] kernel (all child offsets of a voxel in one pass).

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{self, ConvWorkspace, TransposedArgmaxHead};

use crate::config::RuntimeDtype;
use crate::nn::{ForwardError, Loader};

/// `coarse.head` with packed weights.
pub(super) struct LabelHead {
    name: String,
    head: TransposedArgmaxHead,
}

impl LabelHead {
    /// Packs `{prefix}.weight` `[C][classes][f][f][f]` and `{prefix}.bias` `[classes]`.
    pub fn new(weights: &Loader<'_>, prefix: &str, factor: usize) -> Result<Self, ForwardError> {
        let w = format!("{prefix}.weight");
        let shape = weights.shape(&w)?;
        let dtype = match weights.dtype() {
            RuntimeDtype::F32 => conv::WeightDtype::F32,
            RuntimeDtype::Bf16 => conv::WeightDtype::Bf16,
        };
        let head = TransposedArgmaxHead::new(
            shape[0],
            shape[1],
            [factor; 3],
            &weights.vec(&w)?,
            Some(&weights.vec(&format!("{prefix}.bias"))?),
            dtype,
        )
        .map_err(ForwardError::conv(prefix))?;
        Ok(LabelHead {
            name: prefix.to_string(),
            head,
        })
    }

    /// Labels (`[fX][fY][fZ]`) of the children of every voxel of `features` (`[X][Y][Z][C]`).
    pub fn forward(
        &self,
        isa: Isa,
        features: &[f32],
        dims: [usize; 3],
        labels: &mut [u8],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ForwardError> {
        self.head
            .forward(isa, features, dims, labels, workspace)
            .map_err(ForwardError::conv(&self.name))
    }
}
