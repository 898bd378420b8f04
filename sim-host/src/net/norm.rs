//! Batch normalisation (Ioffe & Szegedy 2015) followed by ReLU, over the
//! rows of `[rows][C]` matrices, as candle-nn's `BatchNorm` computes it:
//! training normalises by the batch's mean and biased variance and moves
//! the running statistics by [`MOMENTUM`] (the variance unbiased);
//! evaluation normalises by the running statistics.
//!
//! A batch arrives in chunks of samples (see [`crate::net::network`]): the
//! per-channel sums are taken per chunk, rows in order, and added chunk by
//! chunk in order by the caller, so the result does not depend on how many
//! threads took the chunks.

use crate::policy::qnet::BN_EPS;

/// Momentum of the running statistics (candle-nn's `BatchNormConfig`).
pub const MOMENTUM: f32 = 0.01;

dispatched! {
    /// `Σ_rows x[row]`.
    pub fn sums<const C: usize>(x: &[[f32; C]]) -> [f32; C] {
        let mut sum = [0.0f32; C];
        for row in x {
            for c in 0..C {
                sum[c] += row[c];
            }
        }
        sum
    }
}

dispatched! {
    /// `Σ_rows (x[row] − mean)²`.
    pub fn squared_deviations<const C: usize>(x: &[[f32; C]], mean: &[f32; C]) -> [f32; C] {
        let mut sum = [0.0f32; C];
        for row in x {
            for c in 0..C {
                let d = row[c] - mean[c];
                sum[c] = d.mul_add(d, sum[c]);
            }
        }
        sum
    }
}

/// The batch's statistics of one block.
#[derive(Clone, Copy, Debug)]
pub struct BatchStats<const C: usize> {
    /// Mean per channel.
    pub mean: [f32; C],
    /// `1/√(σ² + ε)` per channel.
    pub inv_std: [f32; C],
}

impl<const C: usize> BatchStats<C> {
    /// The statistics of `rows` rows of summed deviations `squares` about
    /// `mean`; moves the running statistics towards them.
    pub fn new(
        rows: usize,
        mean: [f32; C],
        squares: [f32; C],
        running_mean: &mut [f32; C],
        running_var: &mut [f32; C],
    ) -> Self {
        let rows = rows as f32;
        let unbias = rows / (rows - 1.0).max(1.0);
        let mut inv_std = [0.0; C];
        for c in 0..C {
            let var = squares[c] / rows;
            inv_std[c] = 1.0 / (var + BN_EPS as f32).sqrt();
            running_mean[c] = running_mean[c] * (1.0 - MOMENTUM) + mean[c] * MOMENTUM;
            running_var[c] = running_var[c] * (1.0 - MOMENTUM) + var * MOMENTUM * unbias;
        }
        Self { mean, inv_std }
    }
}

dispatched! {
    /// `x̂ = (x − μ)/σ`, `out = ReLU(γ·x̂ + β)`.
    pub fn normalize<const C: usize>(
        x: &[[f32; C]],
        stats: &BatchStats<C>,
        scale: &[f32; C],
        shift: &[f32; C],
        x_hat: &mut [[f32; C]],
        out: &mut [[f32; C]],
    ) {
        for ((row, h), o) in x.iter().zip(x_hat.iter_mut()).zip(out.iter_mut()) {
            for c in 0..C {
                h[c] = (row[c] - stats.mean[c]) * stats.inv_std[c];
                o[c] = scale[c].mul_add(h[c], shift[c]).max(0.0);
            }
        }
    }
}

dispatched! {
    /// Evaluation: `x ← ReLU(γ·(x − μ)/√(σ² + ε) + β)` in place, with the
    /// running statistics.
    pub fn eval<const C: usize>(
        scale: &[f32; C],
        shift: &[f32; C],
        running_mean: &[f32; C],
        running_var: &[f32; C],
        x: &mut [[f32; C]],
    ) {
        let gain: [f32; C] =
            std::array::from_fn(|c| scale[c] / (running_var[c] + BN_EPS as f32).sqrt());
        let offset: [f32; C] = std::array::from_fn(|c| shift[c] - running_mean[c] * gain[c]);
        for row in x {
            for c in 0..C {
                row[c] = row[c].mul_add(gain[c], offset[c]).max(0.0);
            }
        }
    }
}

dispatched! {
    /// Backwards through ReLU: `d_out ← d_out · [out > 0]` in place, and
    /// this chunk's `(Σ dy, Σ dy·x̂)`: its share of ∂L/∂β and ∂L/∂γ.
    pub fn relu_backward<const C: usize>(
        d_out: &mut [[f32; C]],
        x_hat: &[[f32; C]],
        out: &[[f32; C]],
    ) -> ([f32; C], [f32; C]) {
        let (mut d_shift, mut d_scale) = ([0.0f32; C], [0.0f32; C]);
        for ((d, h), o) in d_out.iter_mut().zip(x_hat).zip(out) {
            for c in 0..C {
                d[c] = if o[c] > 0.0 { d[c] } else { 0.0 };
                d_shift[c] += d[c];
                d_scale[c] = d[c].mul_add(h[c], d_scale[c]);
            }
        }
        (d_shift, d_scale)
    }
}

dispatched! {
    /// Backwards through the normalisation, with the whole batch's
    /// ∂L/∂β and ∂L/∂γ over `rows` rows:
    /// `∂L/∂x = γ/(N·σ) · (N·dy − ∂L/∂β − x̂·∂L/∂γ)`, in place of `dy`.
    pub fn normalize_backward<const C: usize>(
        dy: &mut [[f32; C]],
        x_hat: &[[f32; C]],
        rows: usize,
        scale: &[f32; C],
        inv_std: &[f32; C],
        d_shift: &[f32; C],
        d_scale: &[f32; C],
    ) {
        let rows = rows as f32;
        let gain: [f32; C] = std::array::from_fn(|c| scale[c] * inv_std[c] / rows);
        for (d, h) in dy.iter_mut().zip(x_hat) {
            for c in 0..C {
                let centred = rows.mul_add(d[c], -d_shift[c]);
                d[c] = gain[c] * (-h[c]).mul_add(d_scale[c], centred);
            }
        }
    }
}
