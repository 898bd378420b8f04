//! The Q-network of the paper (Appendix D, "Implementation Details"): three
//! convolutions, each followed by batch normalisation and ReLU, then two
//! fully connected layers with six outputs. Its shape lives here; the
//! hand-written passes of [`crate::net`] compute it (training and acting),
//! and candle's version of it (`learn::reference_net`, feature
//! `reference`) is what they are tested and benchmarked against.
//!
//! ```text
//! grid 4×12×12 ─conv3×3 s1 p1→ 8×12×12 ─BN─ReLU
//!              ─conv3×3 s2 p1→ 16×6×6  ─BN─ReLU
//!              ─conv3×3 s2 p1→ 16×3×3  ─BN─ReLU ─flatten 144 ┐
//! scalars 8 ─────────────────────────────────────────────────┴─ 152 ─FC→ 64 ─ReLU─FC→ 6 Q-values
//! ```
//!
//! The scalars join at the first fully connected layer, so the network sees
//! the target's offset and velocity exactly instead of through a coarse grid.

use firmware_core::observe::{GRID_CHANNELS, GRID_SIZE, SCALARS};

/// Output channels of the three convolutions.
pub const CONV_CHANNELS: [usize; 3] = [8, 16, 16];
/// Strides of the three convolutions.
pub const CONV_STRIDES: [usize; 3] = [1, 2, 2];
/// Kernel size of every convolution.
pub const KERNEL: usize = 3;
/// Hidden units of the first fully connected layer.
pub const HIDDEN: usize = 64;
/// Outputs: one Q-value per action.
pub const OUTPUTS: usize = firmware_core::action::ACTION_COUNT;
/// Momentum of the batch-norm running statistics.
pub const BN_MOMENTUM: f64 = 0.01;
/// Batch-norm epsilon.
pub const BN_EPS: f64 = 1e-5;

/// Spatial side after the convolutions.
pub fn conv_output_side() -> usize {
    CONV_STRIDES
        .iter()
        .fold(GRID_SIZE, |side, stride| (side + 2 - KERNEL) / stride + 1)
}

/// Inputs of the first fully connected layer.
pub fn fc_inputs() -> usize {
    let side = conv_output_side();
    CONV_CHANNELS[2] * side * side + SCALARS
}

/// Parameters of the network: every learnable weight and bias (batch-norm
/// running statistics excluded).
pub fn parameter_count() -> usize {
    let mut inputs = GRID_CHANNELS;
    let mut total = 0;
    for &out in &CONV_CHANNELS {
        total += out * inputs * KERNEL * KERNEL + out; // conv weight + bias
        total += 2 * out; // batch-norm scale and shift
        inputs = out;
    }
    total + fc_inputs() * HIDDEN + HIDDEN + HIDDEN * OUTPUTS + OUTPUTS
}

/// Multiply-accumulates of one forward pass.
pub fn macs_per_forward() -> usize {
    let mut inputs = GRID_CHANNELS;
    let mut side = GRID_SIZE;
    let mut total = 0;
    for (&out, &stride) in CONV_CHANNELS.iter().zip(&CONV_STRIDES) {
        side = (side + 2 - KERNEL) / stride + 1;
        total += side * side * out * inputs * KERNEL * KERNEL;
        inputs = out;
    }
    total + fc_inputs() * HIDDEN + HIDDEN * OUTPUTS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_counts_and_sizes() {
        assert_eq!(conv_output_side(), 3);
        assert_eq!(fc_inputs(), 152);
        assert!(parameter_count() <= 64 * 1024, "int8 weights fit 64 KiB");
    }
}
