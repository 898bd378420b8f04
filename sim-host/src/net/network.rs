//! The Q-network's forward and backward passes, written out for its fixed
//! shape (see [`crate::policy::qnet`] for the picture): each convolution
//! [`crate::net::kernels`]' loops reading its input in place, batch norm
//! and ReLU in one pass, the fully connected layers matrix products; every
//! buffer is allocated once per batch size, in a [`Workspace`].
//!
//! The arithmetic is candle-nn's network's, so its files, its initial
//! weights and its results carry over (a test holds the two to a
//! tolerance); the order of every sum is fixed, so the same inputs give the
//! same bits.

use crate::net::conv::{Geometry, Source};
use crate::net::gemm::{gemm, Stored};
use crate::net::layout::{Layout, FC_INPUTS};
use crate::net::norm::{self, Norm, NormGradients, Normalised};
use crate::net::weights::Weights;
use crate::policy::qnet::{CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
use firmware_core::observe::{GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use std::ops::Range;

/// The network's shape: where its parameters are and how its convolutions
/// read their inputs.
#[derive(Clone, Debug)]
pub struct Network {
    layout: Layout,
    convs: [Geometry; 3],
}

/// One convolution block's buffers.
#[derive(Clone, Debug, Default)]
struct Block {
    /// The convolution's output, `[row][out]`; a row is one sample's
    /// position.
    pre: Vec<f32>,
    /// Batch norm's `x̂` (training).
    x_hat: Vec<f32>,
    /// `1/σ` per channel (training).
    inv_std: Vec<f32>,
    /// After batch norm and ReLU, `[row][out]`; becomes ∂L/∂out backwards.
    out: Vec<f32>,
    /// ∂L/∂out.
    d_out: Vec<f32>,
}

/// Every intermediate of one batch, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    samples: usize,
    blocks: [Block; 3],
    /// The first fully connected layer's input, `[sample][152]`.
    fc_in: Vec<f32>,
    /// After fc1 and ReLU, `[sample][64]`.
    hidden: Vec<f32>,
    /// Q-values, `[sample][6]`.
    q: Vec<f32>,
    d_q: Vec<f32>,
    d_hidden: Vec<f32>,
    d_fc_in: Vec<f32>,
    /// A weight transposed (the widest block's).
    transposed: Vec<f32>,
    /// One row of a block's input gradient (the widest block's).
    scratch: Vec<f32>,
}

impl Workspace {
    /// ∂L/∂Q of the last forward, `[sample][6]`, for the loss to fill
    /// before [`Network::backward`].
    pub fn d_q_mut(&mut self) -> &mut [f32] {
        &mut self.d_q
    }
}

impl Network {
    /// The paper's network.
    pub fn new() -> Self {
        let mut inputs = GRID_CHANNELS;
        let mut side = GRID_SIZE;
        let convs = std::array::from_fn(|i| {
            let source = match i {
                0 => Source::channel_major(OBSERVATION_LEN, GRID_SIZE * GRID_SIZE),
                _ => Source::position_major(inputs, side * side),
            };
            let g = Geometry::new(inputs, CONV_CHANNELS[i], side, CONV_STRIDES[i], source);
            inputs = g.outputs;
            side = g.out_side;
            g
        });
        Self {
            layout: Layout::new(),
            convs,
        }
    }

    /// Where the parameters are.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Sizes `ws` for `samples` (allocates only when the size changes).
    fn prepare(&self, samples: usize, ws: &mut Workspace) {
        if ws.samples == samples && !ws.q.is_empty() {
            return;
        }
        ws.samples = samples;
        for (block, g) in ws.blocks.iter_mut().zip(&self.convs) {
            let rows = samples * g.positions();
            block.pre = vec![0.0; rows * g.outputs];
            block.x_hat = vec![0.0; rows * g.outputs];
            block.inv_std = vec![0.0; g.outputs];
            block.out = vec![0.0; rows * g.outputs];
            block.d_out = vec![0.0; rows * g.outputs];
        }
        let widest = self.convs.iter().map(Geometry::columns).max().unwrap_or(0);
        ws.transposed = vec![0.0; widest * CONV_CHANNELS.iter().max().unwrap_or(&0)];
        ws.scratch = vec![0.0; widest];
        ws.fc_in = vec![0.0; samples * FC_INPUTS];
        ws.hidden = vec![0.0; samples * HIDDEN];
        ws.q = vec![0.0; samples * OUTPUTS];
        ws.d_q = vec![0.0; samples * OUTPUTS];
        ws.d_hidden = vec![0.0; samples * HIDDEN];
        ws.d_fc_in = vec![0.0; samples * FC_INPUTS];
    }

    /// Q-values `[sample][6]` of `observations` (`[sample][584]`) with batch
    /// norm's running statistics (acting, bootstrap targets).
    pub fn forward_eval<'w>(
        &self,
        weights: &Weights,
        observations: &[f32],
        ws: &'w mut Workspace,
    ) -> &'w [f32] {
        let samples = observations.len() / OBSERVATION_LEN;
        self.prepare(samples, ws);
        let v = &weights.values;
        for i in 0..3 {
            self.convolve(i, v, observations, ws);
            let p = &self.layout.convs[i];
            let block = &mut ws.blocks[i];
            std::mem::swap(&mut block.pre, &mut block.out);
            norm::eval_forward(
                &Norm {
                    scale: &v[p.scale.clone()],
                    shift: &v[p.shift.clone()],
                },
                &v[p.running_mean.clone()],
                &v[p.running_var.clone()],
                &mut block.out,
            );
        }
        self.dense_forward(v, observations, ws);
        &ws.q
    }

    /// Q-values with the batch's statistics, keeping what
    /// [`Network::backward`] needs; the running statistics move (candle-nn's
    /// `forward_t(train = true)`).
    pub fn forward_train<'w>(
        &self,
        weights: &mut Weights,
        observations: &[f32],
        ws: &'w mut Workspace,
    ) -> &'w [f32] {
        let samples = observations.len() / OBSERVATION_LEN;
        self.prepare(samples, ws);
        for i in 0..3 {
            self.convolve(i, &weights.values, observations, ws);
            let p = &self.layout.convs[i];
            // The running statistics follow the learned part of the vector.
            let (learned, running) = weights.values.split_at_mut(self.layout.learned);
            let local =
                |r: &Range<usize>| r.start - self.layout.learned..r.end - self.layout.learned;
            let (mean, var) = disjoint(running, &local(&p.running_mean), &local(&p.running_var));
            let block = &mut ws.blocks[i];
            norm::train_forward(
                &Norm {
                    scale: &learned[p.scale.clone()],
                    shift: &learned[p.shift.clone()],
                },
                mean,
                var,
                &block.pre,
                Normalised {
                    x_hat: &mut block.x_hat,
                    inv_std: &mut block.inv_std,
                },
                &mut block.out,
            );
        }
        self.dense_forward(&weights.values, observations, ws);
        &ws.q
    }

    /// Block `i`'s convolution with its bias, into `pre`.
    fn convolve(&self, i: usize, v: &[f32], observations: &[f32], ws: &mut Workspace) {
        let p = &self.layout.convs[i];
        let (before, rest) = ws.blocks.split_at_mut(i);
        let input = before.last().map_or(observations, |b| &b.out);
        self.convs[i].forward(
            input,
            &v[p.weight.clone()],
            &v[p.bias.clone()],
            &mut ws.transposed,
            &mut rest[0].pre,
        );
    }

    /// Flattens the last block channel-major (candle's `flatten_from(1)` of
    /// `[sample][16][3][3]`), appends the scalars, runs fc1, ReLU, fc2.
    fn dense_forward(&self, v: &[f32], observations: &[f32], ws: &mut Workspace) {
        let last = &self.convs[2];
        let positions = last.positions();
        let features = &ws.blocks[2].out;
        for (s, row) in ws.fc_in.chunks_exact_mut(FC_INPUTS).enumerate() {
            for c in 0..last.outputs {
                for p in 0..positions {
                    row[c * positions + p] = features[(s * positions + p) * last.outputs + c];
                }
            }
            let scalars = &observations[s * OBSERVATION_LEN + GRID_LEN..][..SCALARS];
            row[last.outputs * positions..].copy_from_slice(scalars);
        }
        let (fc1, fc2) = (&self.layout.fc1, &self.layout.fc2);
        gemm(
            ws.samples,
            FC_INPUTS,
            HIDDEN,
            Stored::AsIs(&ws.fc_in),
            Stored::Transposed(&v[fc1.weight.clone()]),
            0.0,
            &mut ws.hidden,
        );
        add_bias(&mut ws.hidden, &v[fc1.bias.clone()]);
        ws.hidden.iter_mut().for_each(|h| *h = h.max(0.0));
        gemm(
            ws.samples,
            HIDDEN,
            OUTPUTS,
            Stored::AsIs(&ws.hidden),
            Stored::Transposed(&v[fc2.weight.clone()]),
            0.0,
            &mut ws.q,
        );
        add_bias(&mut ws.q, &v[fc2.bias.clone()]);
    }

    /// Carries `ws`'s ∂L/∂Q back through the last [`Network::forward_train`]
    /// (of `observations`) and writes ∂L/∂θ for every learned parameter
    /// into `grads` (`layout().learned` long).
    pub fn backward(
        &self,
        weights: &Weights,
        observations: &[f32],
        ws: &mut Workspace,
        grads: &mut [f32],
    ) {
        let v = &weights.values;
        let (fc1, fc2) = (&self.layout.fc1, &self.layout.fc2);
        let samples = ws.samples;
        gemm(
            OUTPUTS,
            samples,
            HIDDEN,
            Stored::Transposed(&ws.d_q),
            Stored::AsIs(&ws.hidden),
            0.0,
            &mut grads[fc2.weight.clone()],
        );
        column_sums(&ws.d_q, &mut grads[fc2.bias.clone()]);
        gemm(
            samples,
            OUTPUTS,
            HIDDEN,
            Stored::AsIs(&ws.d_q),
            Stored::AsIs(&v[fc2.weight.clone()]),
            0.0,
            &mut ws.d_hidden,
        );
        for (d, &h) in ws.d_hidden.iter_mut().zip(&ws.hidden) {
            if h <= 0.0 {
                *d = 0.0;
            }
        }
        gemm(
            HIDDEN,
            samples,
            FC_INPUTS,
            Stored::Transposed(&ws.d_hidden),
            Stored::AsIs(&ws.fc_in),
            0.0,
            &mut grads[fc1.weight.clone()],
        );
        column_sums(&ws.d_hidden, &mut grads[fc1.bias.clone()]);
        gemm(
            samples,
            HIDDEN,
            FC_INPUTS,
            Stored::AsIs(&ws.d_hidden),
            Stored::AsIs(&v[fc1.weight.clone()]),
            0.0,
            &mut ws.d_fc_in,
        );
        // Back to the last block's position-major layout.
        let last = &self.convs[2];
        let positions = last.positions();
        let d_features = &mut ws.blocks[2].d_out;
        for (s, row) in ws.d_fc_in.chunks_exact(FC_INPUTS).enumerate() {
            for c in 0..last.outputs {
                for p in 0..positions {
                    d_features[(s * positions + p) * last.outputs + c] = row[c * positions + p];
                }
            }
        }
        for i in (0..3).rev() {
            self.block_backward(i, v, observations, ws, grads);
        }
    }

    /// Block `i` backwards: batch norm and ReLU, the convolution's weight
    /// and bias, and (but for the first block) ∂L/∂ of the block before.
    fn block_backward(
        &self,
        i: usize,
        v: &[f32],
        observations: &[f32],
        ws: &mut Workspace,
        grads: &mut [f32],
    ) {
        let g = &self.convs[i];
        let p = &self.layout.convs[i];
        let (before, rest) = ws.blocks.split_at_mut(i);
        let block = &mut rest[0];
        let (scale_grad, shift_grad) = disjoint(grads, &p.scale, &p.shift);
        norm::backward(
            &Norm {
                scale: &v[p.scale.clone()],
                shift: &v[p.shift.clone()],
            },
            &block.x_hat,
            &block.inv_std,
            &block.out,
            &mut block.d_out,
            NormGradients {
                scale: scale_grad,
                shift: shift_grad,
            },
        );
        column_sums(&block.d_out, &mut grads[p.bias.clone()]);
        let input = before.last().map_or(observations, |b| &b.out);
        g.weight_gradient(
            input,
            &block.d_out,
            &mut ws.transposed,
            &mut grads[p.weight.clone()],
        );
        if let Some(previous) = before.last_mut() {
            g.input_gradient(
                &block.d_out,
                &v[p.weight.clone()],
                &mut ws.scratch,
                &mut previous.d_out,
            );
        }
    }
}

impl Default for Network {
    fn default() -> Self {
        Self::new()
    }
}

/// Adds `bias` to every row of `rows`.
fn add_bias(rows: &mut [f32], bias: &[f32]) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (x, b) in row.iter_mut().zip(bias) {
            *x += b;
        }
    }
}

/// `sums[c] = Σ_rows m[row][c]`.
fn column_sums(m: &[f32], sums: &mut [f32]) {
    sums.fill(0.0);
    for row in m.chunks_exact(sums.len()) {
        for (s, x) in sums.iter_mut().zip(row) {
            *s += x;
        }
    }
}

/// Two disjoint ranges of one slice, mutably (`a` before `b`).
fn disjoint<'a>(
    s: &'a mut [f32],
    a: &Range<usize>,
    b: &Range<usize>,
) -> (&'a mut [f32], &'a mut [f32]) {
    let (head, tail) = s.split_at_mut(b.start);
    (&mut head[a.clone()], &mut tail[..b.len()])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::qnet::QNet;
    use candle_core::{Device, Tensor};
    use candle_nn::VarMap;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Initial weights with batch norm's parameters and statistics moved off
    /// their constants, so every term of the passes matters.
    fn weights(seed: u64) -> Weights {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut w = Weights::initial(&mut rng).unwrap();
        for p in &Layout::new().convs {
            for i in p
                .scale
                .clone()
                .chain(p.shift.clone())
                .chain(p.running_mean.clone())
            {
                w.values[i] += rng.random_range(-0.3..0.3);
            }
            for i in p.running_var.clone() {
                w.values[i] = rng.random_range(0.5..2.0);
            }
        }
        w
    }

    fn observations(samples: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..samples * OBSERVATION_LEN)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect()
    }

    /// The reference network holding `w`.
    fn reference(w: &Weights) -> (VarMap, QNet) {
        let vars = VarMap::new();
        let net = QNet::new(&vars, &Device::Cpu).unwrap();
        w.write_to(&vars).unwrap();
        (vars, net)
    }

    fn largest(x: &[f32]) -> f32 {
        x.iter().fold(0.0f32, |m, x| m.max(x.abs()))
    }

    /// Each value within `tolerance` of the reference's, relative to the
    /// largest of the reference's values or `floor`.
    fn assert_close(ours: &[f32], theirs: &[f32], tolerance: f32, floor: f32, what: &str) {
        assert_eq!(ours.len(), theirs.len(), "{what}");
        let scale = largest(theirs).max(floor);
        for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
            assert!(
                (a - b).abs() <= tolerance * scale,
                "{what}[{i}]: {a} vs the reference's {b} (largest {scale})"
            );
        }
    }

    #[test]
    fn evaluation_forward_matches_the_reference() {
        let w = weights(1);
        let (_, reference) = reference(&w);
        let obs = observations(7, &mut ChaCha8Rng::seed_from_u64(2));
        let net = Network::new();
        let mut ws = Workspace::default();
        let ours = net.forward_eval(&w, &obs, &mut ws).to_vec();
        let input = Tensor::from_slice(&obs, (7, OBSERVATION_LEN), &Device::Cpu).unwrap();
        let theirs: Vec<f32> = reference
            .forward_t(&input, false)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_close(&ours, &theirs, 1e-5, 1e-3, "Q");
    }

    #[test]
    fn training_forward_backward_and_statistics_match_the_reference() {
        let mut w = weights(3);
        let (vars, reference) = reference(&w);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let samples = 16;
        let obs = observations(samples, &mut rng);
        let upstream: Vec<f32> = (0..samples * OUTPUTS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();

        let net = Network::new();
        let mut ws = Workspace::default();
        let ours = net.forward_train(&mut w, &obs, &mut ws).to_vec();
        ws.d_q_mut().copy_from_slice(&upstream);
        let mut grads = vec![0.0; net.layout().learned];
        net.backward(&w, &obs, &mut ws, &mut grads);

        // The reference: L = Σ Q ⊙ upstream, so ∂L/∂Q = upstream.
        let d = &Device::Cpu;
        let input = Tensor::from_slice(&obs, (samples, OBSERVATION_LEN), d).unwrap();
        let q = reference.forward_t(&input, true).unwrap();
        let up = Tensor::from_slice(&upstream, (samples, OUTPUTS), d).unwrap();
        let loss = (&q * &up).unwrap().sum_all().unwrap();
        let store = loss.backward().unwrap();
        let theirs_q: Vec<f32> = q.flatten_all().unwrap().to_vec1().unwrap();
        assert_close(&ours, &theirs_q, 1e-5, 1e-3, "Q");

        let after = Weights::from_var_map(&vars).unwrap();
        let data = vars.data().lock().unwrap();
        let mut theirs_grads = vec![0.0; grads.len()];
        for part in Layout::new().parts().iter().filter(|p| p.learned) {
            let g: Vec<f32> = store
                .get(data[&part.name].as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            theirs_grads[part.range.clone()].copy_from_slice(&g);
        }
        // A convolution's bias cancels in batch norm: its gradient is zero
        // but for rounding (both sides' within 1e-3 of the largest
        // gradient), so it is judged against that.
        let floor = largest(&theirs_grads);
        for part in Layout::new().parts() {
            if part.learned {
                let r = part.range.clone();
                let cancelled = part.name.starts_with("conv") && part.name.ends_with("bias");
                let tolerance = if cancelled { 1e-3 } else { 1e-4 };
                let floor = if cancelled { floor } else { 1e-3 * floor };
                assert_close(
                    &grads[r.clone()],
                    &theirs_grads[r],
                    tolerance,
                    floor,
                    &part.name,
                );
            } else {
                assert_close(
                    &w.values[part.range.clone()],
                    &after.values[part.range.clone()],
                    1e-6,
                    1e-3,
                    &part.name,
                );
            }
        }
    }

    #[test]
    fn the_same_batch_gives_the_same_bits() {
        let net = Network::new();
        let obs = observations(64, &mut ChaCha8Rng::seed_from_u64(5));
        let run = || {
            let mut w = weights(6);
            let mut ws = Workspace::default();
            net.forward_train(&mut w, &obs, &mut ws);
            ws.d_q_mut().fill(0.25);
            let mut grads = vec![0.0; net.layout().learned];
            net.backward(&w, &obs, &mut ws, &mut grads);
            (w, grads)
        };
        assert_eq!(run(), run());
    }
}
