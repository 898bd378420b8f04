//! A 3×3 convolution with padding 1: its geometry, and the offset table
//! through which [`crate::net::kernels`] read its input in place.
//!
//! Activations between the convolutions are stored position-major
//! (`[sample][y][x][channel]`), so a block's output rows are positions and
//! its channels are contiguous; the observation's grid is channel-major
//! (`[channel][y][x]`), as firmware-core encodes it. A [`Source`] says
//! which, and the table bakes it in.

use crate::net::kernels::{self, PADDING};
use crate::net::layout::TAPS;
use crate::policy::qnet::{CONV_CHANNELS, KERNEL};

// The kernels are built for 8 and 16 output channels.
const _: () = {
    let mut i = 0;
    while i < CONV_CHANNELS.len() {
        assert!(CONV_CHANNELS[i] == 8 || CONV_CHANNELS[i] == 16);
        i += 1;
    }
};

/// Where element `(sample, channel, position)` of a convolution's input is.
#[derive(Clone, Copy, Debug)]
pub struct Source {
    /// Distance between samples.
    pub sample: usize,
    /// Distance between channels.
    pub channel: usize,
    /// Distance between positions.
    pub position: usize,
}

impl Source {
    /// `[sample][channel][position]` with `sample` apart.
    pub fn channel_major(sample: usize, positions: usize) -> Self {
        Self {
            sample,
            channel: positions,
            position: 1,
        }
    }

    /// `[sample][position][channel]`, densely.
    pub fn position_major(channels: usize, positions: usize) -> Self {
        Self {
            sample: channels * positions,
            channel: 1,
            position: channels,
        }
    }
}

/// The shape of one convolution and its offset table.
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Input channels.
    pub inputs: usize,
    /// Output channels.
    pub outputs: usize,
    /// Side of the square input.
    pub in_side: usize,
    /// Side of the square output.
    pub out_side: usize,
    source: Source,
    /// `[out position][in · 9]`: the input's offset in its sample, or
    /// [`PADDING`]; columns ordered as a weight row `[in][ky][kx]`.
    offsets: Vec<u32>,
}

impl Geometry {
    /// A 3×3 convolution with padding 1 and `stride` reading `source`.
    pub fn new(
        inputs: usize,
        outputs: usize,
        in_side: usize,
        stride: usize,
        source: Source,
    ) -> Self {
        let out_side = (in_side + 2 - KERNEL) / stride + 1;
        let mut offsets = Vec::with_capacity(out_side * out_side * inputs * TAPS);
        for oy in 0..out_side {
            for ox in 0..out_side {
                for channel in 0..inputs {
                    for ky in 0..KERNEL {
                        for kx in 0..KERNEL {
                            // Padded coordinates less the padding of 1.
                            let y = (oy * stride + ky).checked_sub(1).filter(|&y| y < in_side);
                            let x = (ox * stride + kx).checked_sub(1).filter(|&x| x < in_side);
                            offsets.push(match (y, x) {
                                (Some(y), Some(x)) => {
                                    (channel * source.channel + (y * in_side + x) * source.position)
                                        as u32
                                }
                                _ => PADDING,
                            });
                        }
                    }
                }
            }
        }
        Self {
            inputs,
            outputs,
            in_side,
            out_side,
            source,
            offsets,
        }
    }

    /// Output positions.
    pub fn positions(&self) -> usize {
        self.out_side * self.out_side
    }

    /// Inputs of one output: `in · 9`.
    pub fn columns(&self) -> usize {
        self.inputs * TAPS
    }

    /// `out` (`[row][outputs]`) = the convolution of `input` with the
    /// weight transposed (`w_t`, `[in · 9][outputs]`, see [`transpose`])
    /// plus `bias`.
    pub fn forward(&self, input: &[f32], w_t: &[f32], bias: &[f32], out: &mut [f32]) {
        let (o, k, s) = (&self.offsets, self.columns(), self.source.sample);
        match self.outputs {
            8 => kernels::forward::<8>(o, k, input, s, rows(w_t), row(bias), rows_mut(out)),
            _ => kernels::forward::<16>(o, k, input, s, rows(w_t), row(bias), rows_mut(out)),
        }
    }

    /// `d_weight` (`[outputs][in · 9]`) of `d_out` (`[row][outputs]`) over
    /// `input`; `transposed` is scratch of the weight's size.
    pub fn weight_gradient(
        &self,
        input: &[f32],
        d_out: &[f32],
        transposed: &mut [f32],
        d_weight: &mut [f32],
    ) {
        let t = &mut transposed[..d_weight.len()];
        let (o, k, s) = (&self.offsets, self.columns(), self.source.sample);
        match self.outputs {
            8 => kernels::weight_gradient::<8>(o, k, input, s, rows(d_out), rows_mut(t)),
            _ => kernels::weight_gradient::<16>(o, k, input, s, rows(d_out), rows_mut(t)),
        }
        transpose(t, self.columns(), d_weight);
    }

    /// `d_input` of `d_out` through `weight`; `scratch` holds `in · 9`.
    pub fn input_gradient(
        &self,
        d_out: &[f32],
        weight: &[f32],
        scratch: &mut [f32],
        d_input: &mut [f32],
    ) {
        let (o, k, s) = (&self.offsets, self.columns(), self.source.sample);
        match self.outputs {
            8 => kernels::input_gradient::<8>(o, k, rows(d_out), weight, s, scratch, d_input),
            _ => kernels::input_gradient::<16>(o, k, rows(d_out), weight, s, scratch, d_input),
        }
    }
}

/// `to` = `from` (`rows × (from.len() / rows)`) transposed.
pub fn transpose(from: &[f32], rows: usize, to: &mut [f32]) {
    let cols = from.len() / rows;
    for (r, row) in from.chunks_exact(cols).enumerate() {
        for (c, &x) in row.iter().enumerate() {
            to[c * rows + r] = x;
        }
    }
}

fn rows<const N: usize>(x: &[f32]) -> &[[f32; N]] {
    x.as_chunks::<N>().0
}

fn rows_mut<const N: usize>(x: &mut [f32]) -> &mut [[f32; N]] {
    x.as_chunks_mut::<N>().0
}

/// `x` (a bias: the layout gives it the block's width) as an array.
fn row<const N: usize>(x: &[f32]) -> &[f32; N] {
    x.try_into().expect("a bias as wide as its block")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// The convolution by its definition, on a channel-major input.
    fn naive(g: &Geometry, stride: usize, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let (side, k) = (g.in_side as isize, g.columns());
        let mut out = vec![0.0; g.positions() * g.outputs];
        for oy in 0..g.out_side {
            for ox in 0..g.out_side {
                for o in 0..g.outputs {
                    let mut sum = b[o];
                    for c in 0..g.inputs {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let y = (oy * stride + ky) as isize - 1;
                                let xx = (ox * stride + kx) as isize - 1;
                                if (0..side).contains(&y) && (0..side).contains(&xx) {
                                    let v = x[c * g.in_side * g.in_side + (y * side + xx) as usize];
                                    sum += v * w[o * k + c * 9 + ky * 3 + kx];
                                }
                            }
                        }
                    }
                    out[(oy * g.out_side + ox) * g.outputs + o] = sum;
                }
            }
        }
        out
    }

    #[test]
    fn forward_is_the_convolution() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (outputs, side, stride) in [(8, 12, 1), (16, 6, 2), (16, 5, 2)] {
            let source = Source::channel_major(3 * side * side, side * side);
            let g = Geometry::new(3, outputs, side, stride, source);
            let (x, w, b) = (
                random(3 * side * side, &mut rng),
                random(outputs * g.columns(), &mut rng),
                random(outputs, &mut rng),
            );
            let mut out = vec![0.0; g.positions() * outputs];
            let mut w_t = vec![0.0; w.len()];
            transpose(&w, outputs, &mut w_t);
            g.forward(&x, &w_t, &b, &mut out);
            for (a, n) in out.iter().zip(naive(&g, stride, &x, &w, &b)) {
                assert!((a - n).abs() < 1e-5, "{a} vs {n}");
            }
        }
    }

    #[test]
    fn the_gradients_are_the_forwards_transposes() {
        // For the linear map F(x, w) = conv(x, w): <F(x, w), y> equals
        // <x, ∂input(y; w)> and <w, ∂weight(y; x)>.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (samples, inputs, side) = (2, 8, 6);
        let source = Source::position_major(inputs, side * side);
        let g = Geometry::new(inputs, 16, side, 2, source);
        let x = random(samples * inputs * side * side, &mut rng);
        let w = random(16 * g.columns(), &mut rng);
        let y = random(samples * g.positions() * 16, &mut rng);
        let mut out = vec![0.0; y.len()];
        let mut scratch = vec![0.0; w.len()];
        transpose(&w, 16, &mut scratch);
        g.forward(&x, &scratch, &[0.0; 16], &mut out);
        let mut d_x = vec![0.0; x.len()];
        g.input_gradient(&y, &w, &mut scratch, &mut d_x);
        let mut d_w = vec![0.0; w.len()];
        g.weight_gradient(&x, &y, &mut scratch, &mut d_w);
        let dot =
            |a: &[f32], b: &[f32]| -> f64 { a.iter().zip(b).map(|(a, b)| f64::from(a * b)).sum() };
        let forward = dot(&out, &y);
        assert!((forward - dot(&x, &d_x)).abs() < 1e-3, "input");
        assert!((forward - dot(&w, &d_w)).abs() < 1e-3, "weight");
    }
}
