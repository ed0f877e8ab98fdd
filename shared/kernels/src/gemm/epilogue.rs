//! The fused epilogue: what happens to an output tile while it is still in registers.

/// The elementwise activation of the epilogue.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Activation {
    /// Identity.
    #[default]
    None,
    /// GELU, tanh approximation: `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`.
    GeluTanh,
    /// SiLU (swish): `x * sigmoid(x)`.
    Silu,
    /// ReLU: `max(x, 0)`.
    Relu,
}

/// What is added last, after bias, activation and scale/shift.
#[derive(Clone, Copy, Debug, Default)]
pub enum Residual<'a> {
    /// Nothing: `C = f(A x W)`.
    #[default]
    None,
    /// A separate `[M, N]` matrix with row stride `ld`: `C = R + f(A x W)`.
    Matrix {
        /// The residual values, element `(i, j)` at `data[i * ld + j]`.
        data: &'a [f32],
        /// Row stride of `data` (at least N).
        ld: usize,
    },
    /// The existing contents of C: `C += f(A x W)`.
    InPlace,
}

/// The fused epilogue, applied per output element `(i, j)` in this order:
///
/// `v = acc + bias[j]; v = act(v); v = v * scale[j] + shift[j]; C[i, j] = residual(i, j) + v`.
///
/// Every part is optional (`Epilogue::default()` writes the plain product). An AdaLN gate with a
/// skip connection is `scale = gate` with [`Residual::InPlace`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// Per-column bias (length N).
    pub bias: Option<&'a [f32]>,
    /// Activation applied after the bias.
    pub activation: Activation,
    /// Per-column scale (length N); 1 when absent.
    pub scale: Option<&'a [f32]>,
    /// Per-column shift (length N); 0 when absent.
    pub shift: Option<&'a [f32]>,
    /// What is added last.
    pub residual: Residual<'a>,
}

impl<'a> Epilogue<'a> {
    /// Sets the bias.
    pub fn with_bias(mut self, bias: &'a [f32]) -> Self {
        self.bias = Some(bias);
        self
    }

    /// Sets the activation.
    pub fn with_activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }

    /// Sets the per-column scale and shift (either may be `None`).
    pub fn with_scale_shift(mut self, scale: Option<&'a [f32]>, shift: Option<&'a [f32]>) -> Self {
        self.scale = scale;
        self.shift = shift;
        self
    }

    /// Sets the residual.
    pub fn with_residual(mut self, residual: Residual<'a>) -> Self {
        self.residual = residual;
        self
    }
}

/// GELU (tanh approximation) on f32, the scalar path's definition.
pub(crate) fn gelu_tanh(x: f32) -> f32 {
    x * sigmoid(GELU_2C * (x + GELU_A * x * x * x))
}

/// `2 * sqrt(2 / pi)`: GELU(x) = x * sigmoid(2 sqrt(2/pi) (x + 0.044715 x^3)).
pub(crate) const GELU_2C: f32 = (2.0 * 0.797_884_560_802_865_4_f64) as f32;
/// The cubic coefficient of the GELU tanh approximation.
pub(crate) const GELU_A: f32 = 0.044_715;

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The activation on f32 (scalar path).
pub(crate) fn activate(act: Activation, x: f32) -> f32 {
    match act {
        Activation::None => x,
        Activation::GeluTanh => gelu_tanh(x),
        Activation::Silu => x * sigmoid(x),
        Activation::Relu => x.max(0.0),
    }
}
