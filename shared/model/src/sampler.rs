//! The Shortcut sampler (spec section 6): `N` Euler steps of size `d = 1/N` along the learned
//! velocity, the step index `log2 N` passed to the DiT.

use flowssc_kernels::Isa;

use crate::canvas;
use crate::dit::Dit;
use crate::nn::ForwardError;

/// Why a step count is not allowed.
pub fn check_steps(steps: u32, max_log2_steps: u32) -> Result<(), ForwardError> {
    if steps == 0 || !steps.is_power_of_two() || steps.trailing_zeros() > max_log2_steps {
        return Err(ForwardError::Input {
            what: "sampler steps",
            expected: format!("a power of two from 1 to {}", 1u64 << max_log2_steps),
            found: steps.to_string(),
        });
    }
    Ok(())
}

/// Integrates from the noise canvas `x` (overwritten with the result) to the refined latent
/// canvas, conditioned on the coarse canvas `cond`; `velocity` is scratch of the same size.
#[allow(clippy::too_many_arguments)]
pub fn sample(
    dit: &mut Dit,
    isa: Isa,
    triplane: [usize; 3],
    channels: usize,
    cond: &[f32],
    steps: u32,
    max_log2_steps: u32,
    x: &mut [f32],
    velocity: &mut [f32],
) -> Result<(), ForwardError> {
    check_steps(steps, max_log2_steps)?;
    let d = (1.0f64 / f64::from(steps)) as f32;
    let dt_base = steps.trailing_zeros() as f32;
    canvas::zero_corner(triplane, channels, x);
    for i in 0..steps {
        let t = (f64::from(i) / f64::from(steps)) as f32;
        dit.forward(isa, x, cond, t, dt_base, velocity)?;
        for (xv, &v) in x.iter_mut().zip(velocity.iter()) {
            *xv += d * v;
        }
        canvas::zero_corner(triplane, channels, x);
    }
    Ok(())
}
