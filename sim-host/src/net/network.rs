//! The Q-network's forward and backward passes, written out for its fixed
//! shape (see [`crate::policy::qnet`] for the picture): each convolution
//! [`crate::net::kernels`]' loops reading its input in place, batch norm
//! and ReLU in one pass, the fully connected layers matrix products; every
//! buffer is allocated once per batch size, in a [`Workspace`].
//!
//! A batch is cut into chunks of [`CHUNK_SAMPLES`] samples, each with its
//! own buffers. A pass runs in phases; within a phase the chunks are
//! independent (on a thread pool, or one after the other); between phases
//! the chunks' shares of every sum over the batch (batch norm's statistics,
//! the gradients) are added in chunk order. The cut is fixed, so the same
//! inputs give the same bits on one thread or many.
//!
//! The arithmetic is candle-nn's network's, so its files, its initial
//! weights and its results carry over (tests hold the two to a tolerance).

use crate::net::conv::{transpose, Geometry, Source};
use crate::net::gemm::{gemm, Stored};
use crate::net::layout::{Layout, FC_INPUTS};
use crate::net::norm::{self, BatchStats};
use crate::net::weights::Weights;
use crate::policy::qnet::{CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
use firmware_core::observe::{GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use rayon::prelude::*;
use rayon::ThreadPool;
use std::ops::Range;

/// Samples per chunk: the unit of work of a thread.
pub const CHUNK_SAMPLES: usize = 8;

/// The widest block.
const MAX_CHANNELS: usize = 16;

/// The network's shape: where its parameters are and how its convolutions
/// read their inputs.
#[derive(Clone, Debug)]
pub struct Network {
    layout: Layout,
    convs: [Geometry; 3],
}

/// One convolution block's buffers for one chunk.
#[derive(Clone, Debug, Default)]
struct Block {
    /// The convolution's output, `[row][out]`; a row is one sample's
    /// position (training).
    pre: Vec<f32>,
    /// Batch norm's `x̂` (training).
    x_hat: Vec<f32>,
    /// After batch norm and ReLU, `[row][out]`.
    out: Vec<f32>,
    /// ∂L/∂out, then ∂L/∂pre.
    d_out: Vec<f32>,
}

/// One chunk's buffers.
#[derive(Clone, Debug, Default)]
struct Chunk {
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
    /// One row of a block's input gradient (the widest block's).
    scratch: Vec<f32>,
    /// A weight's gradient, transposed (the widest block's).
    transposed: Vec<f32>,
    /// This chunk's share of ∂L/∂θ.
    grads: Vec<f32>,
    /// This chunk's share of the phase's per-channel sums.
    sums: [[f32; MAX_CHANNELS]; 2],
}

/// Every intermediate of one batch, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    samples: usize,
    chunks: Vec<Chunk>,
    /// Each block's weight, transposed, for the pass under way.
    w_t: [Vec<f32>; 3],
    /// Each block's batch `1/σ` per channel (training), for the backward.
    inv_std: [[f32; MAX_CHANNELS]; 3],
    /// Q-values of the batch, `[sample][6]`.
    q: Vec<f32>,
    /// ∂L/∂Q of the batch.
    d_q: Vec<f32>,
}

impl Workspace {
    /// ∂L/∂Q of the last forward, `[sample][6]`, for the loss to fill
    /// before [`Network::backward`].
    pub fn d_q_mut(&mut self) -> &mut [f32] {
        &mut self.d_q
    }
}

/// Runs `phase` on every chunk: on `pool`'s threads, or on this one.
fn each(pool: Option<&ThreadPool>, chunks: &mut [Chunk], phase: impl Fn(usize, &mut Chunk) + Sync) {
    match pool {
        Some(pool) => pool.install(|| {
            chunks
                .par_iter_mut()
                .enumerate()
                .for_each(|(i, c)| phase(i, c))
        }),
        None => chunks.iter_mut().enumerate().for_each(|(i, c)| phase(i, c)),
    }
}

/// The observations of chunk `i`.
fn chunk_of(observations: &[f32], i: usize, samples: usize) -> &[f32] {
    let start = i * CHUNK_SAMPLES * OBSERVATION_LEN;
    &observations[start..start + samples * OBSERVATION_LEN]
}

/// `x` as rows of `C`.
fn rows<const C: usize>(x: &[f32]) -> &[[f32; C]] {
    x.as_chunks::<C>().0
}

fn rows_mut<const C: usize>(x: &mut [f32]) -> &mut [[f32; C]] {
    x.as_chunks_mut::<C>().0
}

/// The first `C` values of `x`.
fn head<const C: usize>(x: &[f32]) -> [f32; C] {
    std::array::from_fn(|c| x[c])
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

    /// Sizes `ws` for `samples` (allocates only when the size changes) and
    /// transposes the convolutions' weights of `v`.
    fn prepare(&self, v: &[f32], samples: usize, ws: &mut Workspace) {
        if ws.samples != samples || ws.chunks.is_empty() {
            ws.samples = samples;
            let widest = self.convs.iter().map(Geometry::columns).max().unwrap_or(0);
            ws.chunks = (0..samples.div_ceil(CHUNK_SAMPLES))
                .map(|i| {
                    let n = CHUNK_SAMPLES.min(samples - i * CHUNK_SAMPLES);
                    let mut chunk = Chunk {
                        samples: n,
                        fc_in: vec![0.0; n * FC_INPUTS],
                        hidden: vec![0.0; n * HIDDEN],
                        q: vec![0.0; n * OUTPUTS],
                        d_q: vec![0.0; n * OUTPUTS],
                        d_hidden: vec![0.0; n * HIDDEN],
                        d_fc_in: vec![0.0; n * FC_INPUTS],
                        scratch: vec![0.0; widest],
                        transposed: vec![0.0; widest * MAX_CHANNELS],
                        grads: vec![0.0; self.layout.learned],
                        ..Chunk::default()
                    };
                    for (block, g) in chunk.blocks.iter_mut().zip(&self.convs) {
                        let cells = n * g.positions() * g.outputs;
                        *block = Block {
                            pre: vec![0.0; cells],
                            x_hat: vec![0.0; cells],
                            out: vec![0.0; cells],
                            d_out: vec![0.0; cells],
                        };
                    }
                    chunk
                })
                .collect();
            ws.q = vec![0.0; samples * OUTPUTS];
            ws.d_q = vec![0.0; samples * OUTPUTS];
        }
        for (i, g) in self.convs.iter().enumerate() {
            let weight = &v[self.layout.convs[i].weight.clone()];
            ws.w_t[i].resize(weight.len(), 0.0);
            transpose(weight, g.outputs, &mut ws.w_t[i]);
        }
    }

    /// Q-values `[sample][6]` of `observations` (`[sample][584]`) with batch
    /// norm's running statistics (acting, bootstrap targets).
    pub fn forward_eval<'w>(
        &self,
        weights: &Weights,
        observations: &[f32],
        ws: &'w mut Workspace,
        pool: Option<&ThreadPool>,
    ) -> &'w [f32] {
        let v = &weights.values;
        self.prepare(v, observations.len() / OBSERVATION_LEN, ws);
        let w_t = &ws.w_t;
        each(pool, &mut ws.chunks, |i, chunk| {
            let obs = chunk_of(observations, i, chunk.samples);
            for (b, w_t) in w_t.iter().enumerate() {
                let p = &self.layout.convs[b];
                let (before, rest) = chunk.blocks.split_at_mut(b);
                let input = before.last().map_or(obs, |x| &x.out);
                let out = &mut rest[0].out;
                self.convs[b].forward(input, w_t, &v[p.bias.clone()], out);
                let (scale, shift) = (&v[p.scale.clone()], &v[p.shift.clone()]);
                let (mean, var) = (&v[p.running_mean.clone()], &v[p.running_var.clone()]);
                match self.convs[b].outputs {
                    8 => norm::eval::<8>(
                        &head(scale),
                        &head(shift),
                        &head(mean),
                        &head(var),
                        rows_mut(out),
                    ),
                    _ => norm::eval::<16>(
                        &head(scale),
                        &head(shift),
                        &head(mean),
                        &head(var),
                        rows_mut(out),
                    ),
                }
            }
            self.dense_forward(v, obs, chunk);
        });
        self.gather_q(ws)
    }

    /// Q-values with the batch's statistics, keeping what
    /// [`Network::backward`] needs; the running statistics move (candle-nn's
    /// `forward_t(train = true)`).
    pub fn forward_train<'w>(
        &self,
        weights: &mut Weights,
        observations: &[f32],
        ws: &'w mut Workspace,
        pool: Option<&ThreadPool>,
    ) -> &'w [f32] {
        self.prepare(&weights.values, observations.len() / OBSERVATION_LEN, ws);
        for b in 0..3 {
            match self.convs[b].outputs {
                8 => self.block_train::<8>(b, weights, observations, ws, pool),
                _ => self.block_train::<16>(b, weights, observations, ws, pool),
            }
        }
        let v = &weights.values;
        each(pool, &mut ws.chunks, |i, chunk| {
            self.dense_forward(v, chunk_of(observations, i, chunk.samples), chunk)
        });
        self.gather_q(ws)
    }

    /// Block `b` of a training forward: the convolution and the batch's
    /// mean, the deviations, the normalisation.
    fn block_train<const C: usize>(
        &self,
        b: usize,
        weights: &mut Weights,
        observations: &[f32],
        ws: &mut Workspace,
        pool: Option<&ThreadPool>,
    ) {
        let p = &self.layout.convs[b];
        let count = ws.samples * self.convs[b].positions();
        {
            let v = &weights.values;
            let w_t = &ws.w_t[b];
            each(pool, &mut ws.chunks, |i, chunk| {
                let obs = chunk_of(observations, i, chunk.samples);
                let (before, rest) = chunk.blocks.split_at_mut(b);
                let input = before.last().map_or(obs, |x| &x.out);
                self.convs[b].forward(input, w_t, &v[p.bias.clone()], &mut rest[0].pre);
                chunk.sums[0][..C].copy_from_slice(&norm::sums::<C>(rows(&rest[0].pre)));
            });
        }
        let mean = self.total::<C>(ws, 0).map(|s| s / count as f32);
        each(pool, &mut ws.chunks, |_, chunk| {
            let pre = rows(&chunk.blocks[b].pre);
            chunk.sums[1][..C].copy_from_slice(&norm::squared_deviations::<C>(pre, &mean));
        });
        let squares = self.total::<C>(ws, 1);
        let (running_mean, running_var) =
            disjoint(&mut weights.values, &p.running_mean, &p.running_var);
        let stats = BatchStats::<C>::new(
            count,
            mean,
            squares,
            running_mean.try_into().expect("C channels"),
            running_var.try_into().expect("C channels"),
        );
        ws.inv_std[b][..C].copy_from_slice(&stats.inv_std);
        let v = &weights.values;
        let (scale, shift) = (
            head::<C>(&v[p.scale.clone()]),
            head::<C>(&v[p.shift.clone()]),
        );
        each(pool, &mut ws.chunks, |_, chunk| {
            let block = &mut chunk.blocks[b];
            norm::normalize::<C>(
                rows(&block.pre),
                &stats,
                &scale,
                &shift,
                rows_mut(&mut block.x_hat),
                rows_mut(&mut block.out),
            );
        });
    }

    /// The chunks' shares of sum `which`, added in chunk order.
    fn total<const C: usize>(&self, ws: &Workspace, which: usize) -> [f32; C] {
        let mut total = [0.0f32; C];
        for chunk in &ws.chunks {
            for (t, s) in total.iter_mut().zip(&chunk.sums[which]) {
                *t += s;
            }
        }
        total
    }

    /// Copies every chunk's Q-values into the batch's.
    fn gather_q<'w>(&self, ws: &'w mut Workspace) -> &'w [f32] {
        for (i, chunk) in ws.chunks.iter().enumerate() {
            let start = i * CHUNK_SAMPLES * OUTPUTS;
            ws.q[start..start + chunk.q.len()].copy_from_slice(&chunk.q);
        }
        &ws.q
    }

    /// Flattens the last block channel-major (candle's `flatten_from(1)` of
    /// `[sample][16][3][3]`), appends the scalars, runs fc1, ReLU, fc2.
    fn dense_forward(&self, v: &[f32], observations: &[f32], chunk: &mut Chunk) {
        let last = &self.convs[2];
        let positions = last.positions();
        let features = &chunk.blocks[2].out;
        for (s, row) in chunk.fc_in.chunks_exact_mut(FC_INPUTS).enumerate() {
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
            chunk.samples,
            FC_INPUTS,
            HIDDEN,
            Stored::AsIs(&chunk.fc_in),
            Stored::Transposed(&v[fc1.weight.clone()]),
            0.0,
            &mut chunk.hidden,
        );
        add_bias(&mut chunk.hidden, &v[fc1.bias.clone()]);
        chunk.hidden.iter_mut().for_each(|h| *h = h.max(0.0));
        gemm(
            chunk.samples,
            HIDDEN,
            OUTPUTS,
            Stored::AsIs(&chunk.hidden),
            Stored::Transposed(&v[fc2.weight.clone()]),
            0.0,
            &mut chunk.q,
        );
        add_bias(&mut chunk.q, &v[fc2.bias.clone()]);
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
        pool: Option<&ThreadPool>,
    ) {
        let v = &weights.values;
        let d_q = &ws.d_q;
        each(pool, &mut ws.chunks, |i, chunk| {
            let start = i * CHUNK_SAMPLES * OUTPUTS;
            let n = chunk.d_q.len();
            chunk.d_q.copy_from_slice(&d_q[start..start + n]);
            chunk.grads.fill(0.0);
            self.dense_backward(v, chunk);
        });
        for b in (0..3).rev() {
            match self.convs[b].outputs {
                8 => self.block_backward::<8>(b, v, observations, ws, pool),
                _ => self.block_backward::<16>(b, v, observations, ws, pool),
            }
        }
        // The chunks' shares, in chunk order (batch norm's totals are in
        // the first chunk's share alone).
        grads.fill(0.0);
        for chunk in &ws.chunks {
            for (g, c) in grads.iter_mut().zip(&chunk.grads) {
                *g += c;
            }
        }
    }

    /// The fully connected layers backwards, for one chunk: their share of
    /// the gradients and ∂L/∂ of the last block's output.
    fn dense_backward(&self, v: &[f32], chunk: &mut Chunk) {
        let (fc1, fc2) = (&self.layout.fc1, &self.layout.fc2);
        let samples = chunk.samples;
        gemm(
            OUTPUTS,
            samples,
            HIDDEN,
            Stored::Transposed(&chunk.d_q),
            Stored::AsIs(&chunk.hidden),
            0.0,
            &mut chunk.grads[fc2.weight.clone()],
        );
        column_sums(&chunk.d_q, &mut chunk.grads[fc2.bias.clone()]);
        gemm(
            samples,
            OUTPUTS,
            HIDDEN,
            Stored::AsIs(&chunk.d_q),
            Stored::AsIs(&v[fc2.weight.clone()]),
            0.0,
            &mut chunk.d_hidden,
        );
        for (d, &h) in chunk.d_hidden.iter_mut().zip(&chunk.hidden) {
            if h <= 0.0 {
                *d = 0.0;
            }
        }
        gemm(
            HIDDEN,
            samples,
            FC_INPUTS,
            Stored::Transposed(&chunk.d_hidden),
            Stored::AsIs(&chunk.fc_in),
            0.0,
            &mut chunk.grads[fc1.weight.clone()],
        );
        column_sums(&chunk.d_hidden, &mut chunk.grads[fc1.bias.clone()]);
        gemm(
            samples,
            HIDDEN,
            FC_INPUTS,
            Stored::AsIs(&chunk.d_hidden),
            Stored::AsIs(&v[fc1.weight.clone()]),
            0.0,
            &mut chunk.d_fc_in,
        );
        // Back to the last block's position-major layout.
        let last = &self.convs[2];
        let positions = last.positions();
        let d_features = &mut chunk.blocks[2].d_out;
        for (s, row) in chunk.d_fc_in.chunks_exact(FC_INPUTS).enumerate() {
            for c in 0..last.outputs {
                for p in 0..positions {
                    d_features[(s * positions + p) * last.outputs + c] = row[c * positions + p];
                }
            }
        }
    }

    /// Block `b` backwards: ReLU and the batch's ∂L/∂β, ∂L/∂γ (into the
    /// first chunk's share), the normalisation, then per chunk the convolution's weight
    /// and bias shares and (but for the first block) ∂L/∂ of the block
    /// before.
    fn block_backward<const C: usize>(
        &self,
        b: usize,
        v: &[f32],
        observations: &[f32],
        ws: &mut Workspace,
        pool: Option<&ThreadPool>,
    ) {
        let g = &self.convs[b];
        let p = &self.layout.convs[b];
        each(pool, &mut ws.chunks, |_, chunk| {
            let block = &mut chunk.blocks[b];
            let (d_shift, d_scale) = norm::relu_backward::<C>(
                rows_mut(&mut block.d_out),
                rows(&block.x_hat),
                rows(&block.out),
            );
            chunk.sums[0][..C].copy_from_slice(&d_shift);
            chunk.sums[1][..C].copy_from_slice(&d_scale);
        });
        let (d_shift, d_scale) = (self.total::<C>(ws, 0), self.total::<C>(ws, 1));
        if let Some(first) = ws.chunks.first_mut() {
            first.grads[p.shift.clone()].copy_from_slice(&d_shift);
            first.grads[p.scale.clone()].copy_from_slice(&d_scale);
        }
        let rows_total = ws.samples * g.positions();
        let scale = head::<C>(&v[p.scale.clone()]);
        let inv_std = head::<C>(&ws.inv_std[b]);
        each(pool, &mut ws.chunks, |i, chunk| {
            let obs = chunk_of(observations, i, chunk.samples);
            let (before, rest) = chunk.blocks.split_at_mut(b);
            let block = &mut rest[0];
            norm::normalize_backward::<C>(
                rows_mut(&mut block.d_out),
                rows(&block.x_hat),
                rows_total,
                &scale,
                &inv_std,
                &d_shift,
                &d_scale,
            );
            chunk.grads[p.bias.clone()].copy_from_slice(&norm::sums::<C>(rows(&block.d_out)));
            let input = before.last().map_or(obs, |x| &x.out);
            g.weight_gradient(
                input,
                &block.d_out,
                &mut chunk.transposed,
                &mut chunk.grads[p.weight.clone()],
            );
            if let Some(previous) = before.last_mut() {
                g.input_gradient(
                    &block.d_out,
                    &v[p.weight.clone()],
                    &mut chunk.scratch,
                    &mut previous.d_out,
                );
            }
        });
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
    use crate::learn::reference_cases::{
        assert_close, assert_training_close, evaluation_case, observations, training_case,
        varied_weights, Recording,
    };
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn evaluation_forward_matches_the_reference() {
        let (w, obs) = evaluation_case();
        let net = Network::new();
        let mut ws = Workspace::default();
        let ours = net.forward_eval(&w, &obs, &mut ws, None).to_vec();
        assert_close(&ours, Recording::committed().get("eval.q"), 1e-5, 1e-3, "Q");
    }

    #[test]
    fn training_forward_backward_and_statistics_match_the_reference() {
        let (mut w, obs, upstream) = training_case();
        let net = Network::new();
        let mut ws = Workspace::default();
        let ours = net.forward_train(&mut w, &obs, &mut ws, None).to_vec();
        ws.d_q_mut().copy_from_slice(&upstream);
        let mut grads = vec![0.0; net.layout().learned];
        net.backward(&w, &obs, &mut ws, &mut grads, None);
        let recorded = Recording::committed();
        assert_close(&ours, recorded.get("train.q"), 1e-5, 1e-3, "Q");
        assert_training_close(
            &grads,
            &w.values,
            recorded.get("train.grads"),
            recorded.get("train.after"),
        );
    }

    #[test]
    fn one_thread_or_two_give_the_same_bits() {
        let net = Network::new();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for samples in [64, 13] {
            let obs = observations(samples, &mut ChaCha8Rng::seed_from_u64(5));
            let run = |pool: Option<&ThreadPool>| {
                let mut w = varied_weights(6);
                let mut ws = Workspace::default();
                let eval = net.forward_eval(&w, &obs, &mut ws, pool).to_vec();
                net.forward_train(&mut w, &obs, &mut ws, pool);
                ws.d_q_mut().fill(0.25);
                let mut grads = vec![0.0; net.layout().learned];
                net.backward(&w, &obs, &mut ws, &mut grads, pool);
                (eval, w, grads)
            };
            let alone = run(None);
            assert_eq!(alone, run(None), "{samples} samples, twice");
            assert_eq!(alone, run(Some(&pool)), "{samples} samples, two threads");
        }
    }
}
