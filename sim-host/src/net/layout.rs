//! Where each parameter of the network lives in one flat `f32` vector.
//!
//! The learned parameters come first, in one contiguous run, so the
//! optimiser and the gradients are single slices; batch norm's running
//! statistics follow. Every part keeps candle-nn's name and shape (a
//! convolution's weight is `[out][in][ky][kx]`, a linear layer's
//! `[out][in]`): the safetensors files of [`crate::policy::qnet`] load as
//! they are.

use crate::policy::qnet::{CONV_CHANNELS, HIDDEN, KERNEL, OUTPUTS};
use firmware_core::observe::GRID_CHANNELS;
use std::ops::Range;

/// Taps of a 3×3 kernel.
pub const TAPS: usize = KERNEL * KERNEL;

/// Inputs of the first fully connected layer: the last convolution's
/// 16×3×3 features and the observation's scalars.
pub const FC_INPUTS: usize = 152;

/// One convolution and the batch norm after it.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvBlock {
    /// `[out][in][3][3]`.
    pub weight: Range<usize>,
    /// `[out]`.
    pub bias: Range<usize>,
    /// Batch norm's scale γ, `[out]`.
    pub scale: Range<usize>,
    /// Batch norm's shift β, `[out]`.
    pub shift: Range<usize>,
    /// Running mean, `[out]` (not learned).
    pub running_mean: Range<usize>,
    /// Running variance, `[out]` (not learned).
    pub running_var: Range<usize>,
}

/// One fully connected layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    /// `[out][in]`.
    pub weight: Range<usize>,
    /// `[out]`.
    pub bias: Range<usize>,
}

/// The network's parameters in the flat vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// The three convolution blocks.
    pub convs: [ConvBlock; 3],
    /// 152 → 64.
    pub fc1: Dense,
    /// 64 → 6.
    pub fc2: Dense,
    /// `0..learned` holds every learned parameter.
    pub learned: usize,
    /// Length of the vector.
    pub len: usize,
}

/// A named part of the vector, as a safetensors file holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// candle-nn's variable name.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Where it lives.
    pub range: Range<usize>,
    /// Whether the optimiser changes it.
    pub learned: bool,
}

/// Hands out consecutive ranges.
struct Cursor(usize);

impl Cursor {
    fn take(&mut self, len: usize) -> Range<usize> {
        let range = self.0..self.0 + len;
        self.0 += len;
        range
    }
}

impl Layout {
    /// The layout of the paper's network.
    pub fn new() -> Self {
        let mut at = Cursor(0);
        let mut inputs = GRID_CHANNELS;
        let learned_parts: Vec<[Range<usize>; 4]> = CONV_CHANNELS
            .iter()
            .map(|&out| {
                let parts = [
                    at.take(out * inputs * TAPS),
                    at.take(out),
                    at.take(out),
                    at.take(out),
                ];
                inputs = out;
                parts
            })
            .collect();
        let fc1 = Dense {
            weight: at.take(HIDDEN * FC_INPUTS),
            bias: at.take(HIDDEN),
        };
        let fc2 = Dense {
            weight: at.take(OUTPUTS * HIDDEN),
            bias: at.take(OUTPUTS),
        };
        let learned = at.0;
        let convs = std::array::from_fn(|i| {
            let [weight, bias, scale, shift] = learned_parts[i].clone();
            ConvBlock {
                weight,
                bias,
                scale,
                shift,
                running_mean: at.take(CONV_CHANNELS[i]),
                running_var: at.take(CONV_CHANNELS[i]),
            }
        });
        Self {
            convs,
            fc1,
            fc2,
            learned,
            len: at.0,
        }
    }

    /// Every part, by candle-nn's names.
    pub fn parts(&self) -> Vec<Part> {
        let mut parts = Vec::new();
        let mut push = |name: String, shape: Vec<usize>, range: &Range<usize>, learned| {
            parts.push(Part {
                name,
                shape,
                range: range.clone(),
                learned,
            })
        };
        let mut inputs = GRID_CHANNELS;
        for (i, (block, &out)) in self.convs.iter().zip(&CONV_CHANNELS).enumerate() {
            push(
                format!("conv{i}.weight"),
                vec![out, inputs, KERNEL, KERNEL],
                &block.weight,
                true,
            );
            push(format!("conv{i}.bias"), vec![out], &block.bias, true);
            push(format!("bn{i}.weight"), vec![out], &block.scale, true);
            push(format!("bn{i}.bias"), vec![out], &block.shift, true);
            push(
                format!("bn{i}.running_mean"),
                vec![out],
                &block.running_mean,
                false,
            );
            push(
                format!("bn{i}.running_var"),
                vec![out],
                &block.running_var,
                false,
            );
            inputs = out;
        }
        push(
            "fc1.weight".into(),
            vec![HIDDEN, FC_INPUTS],
            &self.fc1.weight,
            true,
        );
        push("fc1.bias".into(), vec![HIDDEN], &self.fc1.bias, true);
        push(
            "fc2.weight".into(),
            vec![OUTPUTS, HIDDEN],
            &self.fc2.weight,
            true,
        );
        push("fc2.bias".into(), vec![OUTPUTS], &self.fc2.bias, true);
        parts
    }
}

impl Default for Layout {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_tile_the_vector_learned_first() {
        let layout = Layout::new();
        let mut parts = layout.parts();
        parts.sort_by_key(|p| p.range.start);
        let mut next = 0;
        for part in &parts {
            assert_eq!(
                part.range.start, next,
                "{} follows its neighbour",
                part.name
            );
            assert_eq!(part.range.len(), part.shape.iter().product::<usize>());
            assert_eq!(
                part.learned,
                part.range.end <= layout.learned,
                "{}",
                part.name
            );
            next = part.range.end;
        }
        assert_eq!(next, layout.len);
        assert_eq!(layout.learned, crate::policy::qnet::parameter_count());
        assert_eq!(FC_INPUTS, crate::policy::qnet::fc_inputs());
    }
}
