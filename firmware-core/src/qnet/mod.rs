//! Integer inference of the TF-DDQN Q-network (int8 weights in conv1 and
//! conv2, int16 elsewhere, as the model format says), in a fixed
//! activation arena.
//!
//! ```text
//! grid 4×12×12 ─quantize─ conv0 ─ conv1 ─ conv2 ─ fc1 (conv part) ─┐
//! scalars 8 ────quantize (each its own scale) ──── fc1 (scalar part) ┴─ ReLU ─ fc2 ─ ×scale ─ Q[6]
//! ```
//!
//! The two inputs of fc1 have their own scales, each part its own weight
//! scales; the scalar part is requantized into fc1's output units and added
//! there (as a quantized `Add` does).
//!
//! Once [`crate::model::Model::parse`] returned `Ok`, every tensor fits its
//! buffer in [`Arena`] and [`QNet::forward`] returns finite Q-values.

pub mod kernels;

use crate::action::ACTION_COUNT;
use crate::model::{Model, MAX_HIDDEN};
use crate::observe::{NetworkInput, GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use kernels::{
    conv3x3, fully_connected, fully_connected_partial, fully_connected_requantized, pack,
    tensor_words, BLOCK_WORDS, COLUMN_WORDS,
};

/// Words (two int16 lanes each) of the "ping" activation buffer: the
/// bordered grid and conv1's output (this network: 392 and 512).
pub const PING_WORDS: usize = 512;
/// Words of the "pong" buffer: the f32 input until it is quantized, then
/// conv0's and conv2's outputs (this network: 584, 784 and 72). The parser
/// checks every tensor against its buffer.
pub const PONG_WORDS: usize = 800;

const _: () = assert!(
    OBSERVATION_LEN <= PONG_WORDS,
    "the input is written into the pong buffer"
);

/// The activation memory of one forward pass, fixed at compile time. The
/// input is written into it too ([`Arena::input_mut`]): conv0 is the first
/// to write where it lies, after both of its parts were quantized, so a
/// decision needs no second copy of it on the stack.
#[derive(Clone, Debug)]
pub struct Arena {
    a: [u32; PING_WORDS],
    b: [u32; PONG_WORDS],
    column: [u32; COLUMN_WORDS],
    blocks: [i32; BLOCK_WORDS],
    scalars: [u32; SCALARS / 2],
    partial: [i32; MAX_HIDDEN],
    hidden: [u32; MAX_HIDDEN / 2],
    q: [i32; ACTION_COUNT],
}

impl Arena {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            a: [0; PING_WORDS],
            b: [0; PONG_WORDS],
            column: [0; COLUMN_WORDS],
            blocks: [0; BLOCK_WORDS],
            scalars: [0; SCALARS / 2],
            partial: [0; MAX_HIDDEN],
            hidden: [0; MAX_HIDDEN / 2],
            q: [0; ACTION_COUNT],
        }
    }

    /// The input of the next [`QNet::run`] (all [`OBSERVATION_LEN`]
    /// values, in [`NetworkInput`]'s order).
    pub fn input_mut(&mut self) -> &mut [f32] {
        input_words(&mut self.b)
    }

    /// Writes `input` as the input of the next [`QNet::run`].
    pub fn set_input(&mut self, input: &NetworkInput) {
        for (slot, value) in self.input_mut().iter_mut().zip(input) {
            *slot = *value;
        }
    }
}

/// The input's place in the pong buffer, as f32.
fn input_words(pong: &mut [u32]) -> &mut [f32] {
    bytemuck::try_cast_slice_mut(pong)
        .ok()
        .and_then(|words: &mut [f32]| words.get_mut(..OBSERVATION_LEN))
        .unwrap_or(&mut [])
}

impl Default for Arena {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes of the arena.
pub const ARENA_BYTES: usize = core::mem::size_of::<Arena>();

/// FNV-1a over words: the self-test digest of a forward pass.
pub fn digest(hash: u32, words: &[u32]) -> u32 {
    words
        .iter()
        .fold(hash, |h, w| (h ^ w).wrapping_mul(0x0100_0193))
}

/// The FNV-1a offset basis: the digest of nothing.
pub const DIGEST_BASIS: u32 = 0x811C_9DC5;

/// Layers with their own digest: three convolutions, fc1's two parts, fc2.
pub const LAYER_TESTS: usize = 6;

/// The network of a parsed model.
#[derive(Clone, Copy, Debug)]
pub struct QNet<'a> {
    model: Model<'a>,
}

const _: () = assert!(
    GRID_CHANNELS == 4,
    "the grid is quantized as two words per pixel"
);

/// Pixels of the grid, and the bordered grid's row pitch.
const GRID_PIXELS: usize = GRID_SIZE * GRID_SIZE;
const GRID_PITCH: usize = GRID_SIZE + 2;

impl<'a> QNet<'a> {
    /// The network of `model`.
    pub fn new(model: Model<'a>) -> Self {
        Self { model }
    }

    /// The model.
    pub fn model(&self) -> &Model<'a> {
        &self.model
    }

    /// Q-values of `input` (copied into `arena`, then [`QNet::run`]).
    pub fn forward(&self, input: &NetworkInput, arena: &mut Arena) -> [f32; ACTION_COUNT] {
        arena.set_input(input);
        self.run(arena)
    }

    /// Q-values of the input `arena` holds ([`Arena::input_mut`]).
    pub fn run(&self, arena: &mut Arena) -> [f32; ACTION_COUNT] {
        self.run_probed(arena, &mut Silent)
    }

    /// Q-values of `input` and the digest of every tensor the pass wrote,
    /// stage by stage, ending with fc2's int32 accumulators: what a
    /// self-test vector compares (the kernels on this device against the
    /// exporter's run of the same code).
    pub fn forward_digest(
        &self,
        input: &NetworkInput,
        arena: &mut Arena,
    ) -> ([f32; ACTION_COUNT], u32) {
        arena.set_input(input);
        self.run_digest(arena)
    }

    /// [`QNet::forward_digest`] of the input `arena` holds.
    pub fn run_digest(&self, arena: &mut Arena) -> ([f32; ACTION_COUNT], u32) {
        let mut d = Digest(DIGEST_BASIS);
        let q = self.run_probed(arena, &mut d);
        (q, d.0)
    }

    /// [`QNet::run_probed`] of `input`.
    pub fn forward_probed(
        &self,
        input: &NetworkInput,
        arena: &mut Arena,
        probe: &mut dyn Probe,
    ) -> [f32; ACTION_COUNT] {
        arena.set_input(input);
        self.run_probed(arena, probe)
    }

    /// Each layer's weight and record words digested, in file order: the
    /// three convolutions, fc1's two parts, fc2. A weight changed by any
    /// amount changes its layer's digest, even where the self-test vectors'
    /// int8 outputs round it away and the file's CRC was recomputed.
    pub fn layer_digests(&self) -> [u32; LAYER_TESTS] {
        let m = &self.model;
        let [c0, c1, c2] = &m.convs;
        let layers = [
            (c0.weights.words, c0.records),
            (c1.weights.words, c1.records),
            (c2.weights.words, c2.records),
            (m.fc1_grid.weights.words, m.fc1_grid.records),
            (m.fc1_scalars.weights.words, m.fc1_scalars.records),
            (m.fc2.weights.words, m.fc2.records),
        ];
        layers.map(|(weights, records)| digest(digest(DIGEST_BASIS, weights), records))
    }

    /// The forward pass of the input `arena` holds, showing `probe` each
    /// [`Stage`]'s tensor once written (the self-tests digest them; the
    /// Cortex-M4 report times the stages). One compiled copy serves every
    /// probe: it is called six times a pass, so its dynamic dispatch costs
    /// nothing measurable, while a generic probe gave one copy of the
    /// kernels per probe (5 KB of flash on the M4).
    #[inline(never)]
    pub fn run_probed(&self, arena: &mut Arena, probe: &mut dyn Probe) -> [f32; ACTION_COUNT] {
        let m = &self.model;
        let Arena {
            a,
            b,
            column,
            blocks,
            scalars,
            partial,
            hidden,
            q,
        } = arena;

        // The input lies in `b`, which conv0 overwrites: both of its parts
        // are quantized first (the scalars' stage is still reported after
        // conv2, where fc1 reads them: the digests keep their order).
        let input: &[f32] = input_words(b);
        let values = input.get(GRID_LEN..).unwrap_or(&[]);
        for ((word, pair), quant) in scalars
            .iter_mut()
            .zip(values.as_chunks::<2>().0)
            .zip(m.scalar_quant.as_chunks::<2>().0)
        {
            *word = pack(quant[0].offset(pair[0]), quant[1].offset(pair[1]));
        }

        // The grid, CHW f32 → bordered HWC offsets in `a`.
        let grid_words = tensor_words(GRID_SIZE, GRID_CHANNELS, true);
        let grid = a.get_mut(..grid_words).unwrap_or(&mut []);
        grid.fill(0);
        let (planes, _) = input.as_chunks::<GRID_PIXELS>();
        if let [p0, p1, p2, p3, ..] = planes {
            let g = m.grid_quant;
            // Row y of the grid lands in bordered row y + 1, from column 1.
            let (rows, _) = grid.as_chunks_mut::<{ 2 * GRID_PITCH }>();
            let inside = rows.iter_mut().skip(1).zip(
                p0.as_chunks::<GRID_SIZE>()
                    .0
                    .iter()
                    .zip(p1.as_chunks::<GRID_SIZE>().0)
                    .zip(
                        p2.as_chunks::<GRID_SIZE>()
                            .0
                            .iter()
                            .zip(p3.as_chunks::<GRID_SIZE>().0),
                    ),
            );
            for (row, ((r0, r1), (r2, r3))) in inside {
                let (pixels, _) = row.as_chunks_mut::<2>();
                let cells = r0.iter().zip(r1).zip(r2.iter().zip(r3));
                for (pixel, ((v0, v1), (v2, v3))) in pixels.iter_mut().skip(1).zip(cells) {
                    *pixel = [
                        pack(g.offset(*v0), g.offset(*v1)),
                        pack(g.offset(*v2), g.offset(*v3)),
                    ];
                }
            }
        }
        probe.stage(Stage::InputGrid, grid);

        // conv0: a → b, conv1: b → a (both bordered), conv2: a → b.
        let mut flat_words = 0;
        for (i, layer) in m.convs.iter().enumerate() {
            let s = layer.shape;
            let padded = i + 1 < m.convs.len();
            let in_words = tensor_words(s.in_side, s.inputs, true);
            let out_words = tensor_words(s.out_side(), s.outputs, padded);
            let (src, dst): (&[u32], &mut [u32]) = if i % 2 == 0 {
                (&a[..], &mut b[..])
            } else {
                (&b[..], &mut a[..])
            };
            let dst = dst.get_mut(..out_words).unwrap_or(&mut []);
            if padded {
                dst.fill(0);
            }
            conv3x3(
                s,
                layer.weights,
                layer.records,
                m.relu_max,
                src.get(..in_words).unwrap_or(&[]),
                padded,
                column,
                blocks,
                dst,
            );
            probe.stage(Stage::Conv(i as u8), dst);
            flat_words = out_words;
        }
        let flat = b.get(..flat_words).unwrap_or(&[]);

        // The scalars, each with its own scale (quantized above).
        probe.stage(Stage::Scalars, scalars);

        // fc1: the scalar part in fc1's output units, then the conv part
        // with it added, ReLU.
        let units = m.fc1_grid.outputs;
        let partial = partial.get_mut(..units).unwrap_or(&mut []);
        fully_connected_partial(
            m.fc1_scalars.weights,
            m.fc1_scalars.records,
            scalars,
            partial,
        );
        let hidden = hidden.get_mut(..units / 2).unwrap_or(&mut []);
        fully_connected_requantized(
            m.fc1_grid.weights,
            m.fc1_grid.records,
            m.relu_max,
            flat,
            partial,
            hidden,
        );
        probe.stage(Stage::Fc1, hidden);

        // fc2: int32 accumulators, then Q = acc·scale.
        let records = m.fc2.records.as_chunks::<2>().0;
        for (acc, r) in q.iter_mut().zip(records) {
            *acc = u32::from_le(r[0]) as i32;
        }
        fully_connected(m.fc2.weights, hidden, q);
        probe.stage(Stage::Fc2, bytemuck::cast_slice(q));
        let mut out = q.map(|acc| acc as f32);
        for (value, r) in out.iter_mut().zip(records) {
            *value *= f32::from_bits(u32::from_le(r[1]));
        }
        out
    }
}

/// A stage of the forward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The grid quantized into the bordered input tensor.
    InputGrid,
    /// Convolution 0, 1 or 2.
    Conv(u8),
    /// The scalars quantized.
    Scalars,
    /// fc1, both parts, ReLU.
    Fc1,
    /// fc2 and the Q-values.
    Fc2,
}

/// What a forward pass reports as it runs.
pub trait Probe {
    /// `stage` finished and wrote `words` (for [`Stage::Fc2`], the six
    /// int32 accumulators before scaling).
    fn stage(&mut self, stage: Stage, words: &[u32]);
}

/// The probe of the plain forward pass.
struct Silent;

impl Probe for Silent {
    fn stage(&mut self, _: Stage, _: &[u32]) {}
}

/// FNV-1a of everything a pass reports.
struct Digest(u32);

impl Probe for Digest {
    fn stage(&mut self, _: Stage, words: &[u32]) {
        self.0 = digest(self.0, words);
    }
}
