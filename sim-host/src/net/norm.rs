//! Batch normalisation (Ioffe & Szegedy 2015) followed by ReLU, over the
//! rows of a `[rows][channels]` matrix, as candle-nn's `BatchNorm` computes
//! it: training normalises by the batch's mean and biased variance and
//! moves the running statistics by `momentum` (the variance unbiased);
//! evaluation normalises by the running statistics. Sums run over rows in
//! order, one f32 accumulator per channel.

use crate::policy::qnet::BN_EPS;

/// Momentum of the running statistics (candle-nn's `BatchNormConfig`).
pub const MOMENTUM: f32 = 0.01;

/// One block's parameters.
pub struct Norm<'a> {
    /// γ.
    pub scale: &'a [f32],
    /// β.
    pub shift: &'a [f32],
}

/// What training keeps for the backward pass: the normalised values and
/// each channel's `1/√(σ² + ε)`.
pub struct Normalised<'a> {
    /// `x̂`, `[rows][channels]`.
    pub x_hat: &'a mut [f32],
    /// `[channels]`.
    pub inv_std: &'a mut [f32],
}

/// The gradients of one training forward.
pub struct NormGradients<'a> {
    /// ∂L/∂γ.
    pub scale: &'a mut [f32],
    /// ∂L/∂β.
    pub shift: &'a mut [f32],
}

/// Runs `$kernel::<C>` for the block's channel count (8 or 16, the
/// convolutions' widths), viewing each slice argument as rows of `C`.
macro_rules! by_channels {
    ($channels:expr, $kernel:ident($($arg:expr),* $(,)?)) => {
        match $channels {
            8 => $kernel::<8>($(as_rows($arg)),*),
            _ => $kernel::<16>($(as_rows($arg)),*),
        }
    };
}

/// Views a slice as rows of `C`, or as one row of `C`.
trait AsRows<'a, const C: usize> {
    type Rows;
    fn rows(self) -> Self::Rows;
}

fn as_rows<'a, T: AsRows<'a, C>, const C: usize>(x: T) -> T::Rows {
    x.rows()
}

impl<'a, const C: usize> AsRows<'a, C> for &'a [f32] {
    type Rows = &'a [[f32; C]];
    fn rows(self) -> Self::Rows {
        self.as_chunks::<C>().0
    }
}

impl<'a, const C: usize> AsRows<'a, C> for &'a mut [f32] {
    type Rows = &'a mut [[f32; C]];
    fn rows(self) -> Self::Rows {
        self.as_chunks_mut::<C>().0
    }
}

/// Training: `x` `[rows][channels]` → `x̂` and `out = ReLU(γ·x̂ + β)`;
/// the running statistics move towards the batch's.
pub fn train_forward(
    norm: &Norm,
    running_mean: &mut [f32],
    running_var: &mut [f32],
    x: &[f32],
    kept: Normalised,
    out: &mut [f32],
) {
    by_channels!(
        norm.scale.len(),
        train_kernel(
            norm.scale,
            norm.shift,
            running_mean,
            running_var,
            x,
            kept.x_hat,
            kept.inv_std,
            out,
        )
    )
}

dispatched! {
    /// [`train_forward`] for `C` channels (each `[f32; C]` argument a
    /// one-row slice).
    pub fn train_kernel<const C: usize>(
        scale: &[[f32; C]],
        shift: &[[f32; C]],
        running_mean: &mut [[f32; C]],
        running_var: &mut [[f32; C]],
        x: &[[f32; C]],
        x_hat: &mut [[f32; C]],
        inv_std: &mut [[f32; C]],
        out: &mut [[f32; C]],
    ) {
        let (Some(scale), Some(shift), Some(mean_run), Some(var_run), Some(inv_std)) = (
            scale.first(),
            shift.first(),
            running_mean.first_mut(),
            running_var.first_mut(),
            inv_std.first_mut(),
        ) else {
            return;
        };
        let rows = x.len() as f32;
        let mut mean = [0.0f32; C];
        for row in x {
            for c in 0..C {
                mean[c] += row[c];
            }
        }
        mean = mean.map(|s| s / rows);
        let mut var = [0.0f32; C];
        for row in x {
            for c in 0..C {
                let d = row[c] - mean[c];
                var[c] = d.mul_add(d, var[c]);
            }
        }
        let unbias = rows / (rows - 1.0).max(1.0);
        for c in 0..C {
            let v = var[c] / rows;
            inv_std[c] = 1.0 / (v + BN_EPS as f32).sqrt();
            mean_run[c] = mean_run[c] * (1.0 - MOMENTUM) + mean[c] * MOMENTUM;
            var_run[c] = var_run[c] * (1.0 - MOMENTUM) + v * MOMENTUM * unbias;
        }
        for ((row, h), o) in x.iter().zip(x_hat.iter_mut()).zip(out.iter_mut()) {
            for c in 0..C {
                h[c] = (row[c] - mean[c]) * inv_std[c];
                o[c] = scale[c].mul_add(h[c], shift[c]).max(0.0);
            }
        }
    }
}

/// Evaluation: `x` ← `ReLU(γ·(x − μ)/√(σ² + ε) + β)` in place, with the
/// running statistics.
pub fn eval_forward(norm: &Norm, running_mean: &[f32], running_var: &[f32], x: &mut [f32]) {
    by_channels!(
        norm.scale.len(),
        eval_kernel(norm.scale, norm.shift, running_mean, running_var, x)
    )
}

dispatched! {
    /// [`eval_forward`] for `C` channels.
    pub fn eval_kernel<const C: usize>(
        scale: &[[f32; C]],
        shift: &[[f32; C]],
        running_mean: &[[f32; C]],
        running_var: &[[f32; C]],
        x: &mut [[f32; C]],
    ) {
        let (Some(scale), Some(shift), Some(mean), Some(var)) =
            (scale.first(), shift.first(), running_mean.first(), running_var.first())
        else {
            return;
        };
        let gain: [f32; C] = std::array::from_fn(|c| scale[c] / (var[c] + BN_EPS as f32).sqrt());
        let offset: [f32; C] = std::array::from_fn(|c| shift[c] - mean[c] * gain[c]);
        for row in x {
            for c in 0..C {
                row[c] = row[c].mul_add(gain[c], offset[c]).max(0.0);
            }
        }
    }
}

/// Backward of [`train_forward`]: `d_out` (∂L/∂out, `[rows][channels]`)
/// becomes ∂L/∂x in place; the scale's and shift's gradients are written.
///
/// With `N` rows, `dy = d_out · [out > 0]`:
/// `∂L/∂β = Σ dy`, `∂L/∂γ = Σ dy·x̂`,
/// `∂L/∂x = γ/(N·σ) · (N·dy − ∂L/∂β − x̂·∂L/∂γ)`.
pub fn backward(
    norm: &Norm,
    x_hat: &[f32],
    inv_std: &[f32],
    out: &[f32],
    d_out: &mut [f32],
    grads: NormGradients,
) {
    by_channels!(
        norm.scale.len(),
        backward_kernel(
            norm.scale,
            x_hat,
            inv_std,
            out,
            d_out,
            grads.scale,
            grads.shift
        )
    )
}

dispatched! {
    /// [`backward`] for `C` channels.
    pub fn backward_kernel<const C: usize>(
        scale: &[[f32; C]],
        x_hat: &[[f32; C]],
        inv_std: &[[f32; C]],
        out: &[[f32; C]],
        d_out: &mut [[f32; C]],
        d_scale: &mut [[f32; C]],
        d_shift: &mut [[f32; C]],
    ) {
        let (Some(scale), Some(inv_std), Some(d_scale), Some(d_shift)) = (
            scale.first(),
            inv_std.first(),
            d_scale.first_mut(),
            d_shift.first_mut(),
        ) else {
            return;
        };
        let rows = x_hat.len() as f32;
        *d_scale = [0.0; C];
        *d_shift = [0.0; C];
        for ((d, h), o) in d_out.iter_mut().zip(x_hat).zip(out) {
            for c in 0..C {
                d[c] = if o[c] > 0.0 { d[c] } else { 0.0 };
                d_shift[c] += d[c];
                d_scale[c] = d[c].mul_add(h[c], d_scale[c]);
            }
        }
        let gain: [f32; C] = std::array::from_fn(|c| scale[c] * inv_std[c] / rows);
        for (d, h) in d_out.iter_mut().zip(x_hat) {
            for c in 0..C {
                let centred = rows.mul_add(d[c], -d_shift[c]);
                d[c] = gain[c] * (-h[c]).mul_add(d_scale[c], centred);
            }
        }
    }
}
