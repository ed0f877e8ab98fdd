//! The geometry of a convolution: channels, kernel size, stride and zero padding.

use super::error::ConvError;

/// Geometry of a (2-D or 3-D) convolution over channels-last activations.
///
/// Spatial arrays are ordered `[X, Y, Z]` (conv3d) or `[1, H, W]` (conv2d, see
/// [`ConvSpec::conv2d`]), the last axis fastest in memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel extent per spatial axis.
    pub kernel: [usize; 3],
    /// Stride per spatial axis.
    pub stride: [usize; 3],
    /// Zero padding on both sides, per spatial axis.
    pub padding: [usize; 3],
}

impl ConvSpec {
    /// A 3-D convolution over `[X][Y][Z][C]`.
    pub fn conv3d(
        in_channels: usize,
        out_channels: usize,
        kernel: [usize; 3],
        stride: [usize; 3],
        padding: [usize; 3],
    ) -> Self {
        ConvSpec {
            in_channels,
            out_channels,
            kernel,
            stride,
            padding,
        }
    }

    /// A 2-D convolution over `[H][W][C]`: kernel `[kH, kW]`, stride and padding per `[H, W]`.
    /// Its spatial dims are `[1, H, W]` wherever the API takes three.
    pub fn conv2d(
        in_channels: usize,
        out_channels: usize,
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> Self {
        ConvSpec {
            in_channels,
            out_channels,
            kernel: [1, kernel[0], kernel[1]],
            stride: [1, stride[0], stride[1]],
            padding: [0, padding[0], padding[1]],
        }
    }

    /// Kernel taps (the product of the kernel extents).
    pub fn taps(&self) -> usize {
        self.kernel.iter().product()
    }

    /// Output spatial dims for input dims `[X, Y, Z]`; an axis where the padded input is shorter
    /// than the kernel has extent 0.
    pub fn output_dims(&self, input: [usize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| {
            let padded = input[a] + 2 * self.padding[a];
            if padded < self.kernel[a] {
                0
            } else {
                (padded - self.kernel[a]) / self.stride[a] + 1
            }
        })
    }

    /// Checks that every parameter is usable.
    pub(crate) fn validate(&self, op: &'static str) -> Result<(), ConvError> {
        const KERNEL: [&str; 3] = ["kernel[0]", "kernel[1]", "kernel[2]"];
        const STRIDE: [&str; 3] = ["stride[0]", "stride[1]", "stride[2]"];
        const PADDING: [&str; 3] = ["padding[0]", "padding[1]", "padding[2]"];
        let bad = |what, expected, found| ConvError::Parameter {
            op,
            what,
            expected,
            found,
        };
        if self.in_channels == 0 {
            return Err(bad("in_channels", ">= 1", 0));
        }
        for a in 0..3 {
            if self.kernel[a] == 0 {
                return Err(bad(KERNEL[a], ">= 1", 0));
            }
            if self.stride[a] == 0 {
                return Err(bad(STRIDE[a], ">= 1", 0));
            }
            if self.padding[a] >= self.kernel[a] {
                return Err(bad(PADDING[a], "< kernel extent", self.padding[a]));
            }
        }
        Ok(())
    }
}
