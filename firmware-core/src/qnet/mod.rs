//! Int8 inference of the TF-DDQN Q-network, in a fixed activation arena.
//!
//! ```text
//! observation ─quantize─ grid 4×12×12 ─conv─conv─conv─ flatten ┐
//!             ─quantize (at conv3's output scale)─ scalars 8 ──┴─ fc1 (ReLU) ─ fc2 ─ ×scale ─ Q[6]
//! ```
//!
//! Once [`crate::model::Model::parse`] returned `Ok`, [`QNet::forward`]
//! reads no slice out of bounds: every length was checked against the
//! capacities that size [`Arena`].

pub mod kernels;

use crate::action::ACTION_COUNT;
use crate::model::{Model, MAX_CONV_CHANNELS, MAX_HIDDEN};
use crate::observe::{NetworkInput, GRID_LEN, GRID_SIZE};
use kernels::{conv3x3, fully_connected, fully_connected_acc};

/// Bytes of each of the two ping-pong activation buffers: the largest
/// convolution output the capacities allow.
pub const ACTIVATION_LEN: usize = MAX_CONV_CHANNELS * GRID_SIZE * GRID_SIZE;

/// The activation memory of one forward pass, fixed at compile time.
#[derive(Clone, Debug)]
pub struct Arena {
    a: [i8; ACTIVATION_LEN],
    b: [i8; ACTIVATION_LEN],
    acc: [i32; MAX_HIDDEN],
}

impl Arena {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            a: [0; ACTIVATION_LEN],
            b: [0; ACTIVATION_LEN],
            acc: [0; MAX_HIDDEN],
        }
    }
}

impl Default for Arena {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes of the arena.
pub const ARENA_BYTES: usize = core::mem::size_of::<Arena>();

/// `clamp(round(x/scale) + zero_point)` into int8 (NaN maps to the zero
/// point); `round` is half away from zero (`libm::roundf`).
pub fn quantize(x: f32, scale: f32, zero_point: i32) -> i8 {
    let q = libm::roundf(x / scale);
    let q = if q.is_nan() {
        0.0
    } else {
        q.clamp(-256.0, 256.0)
    };
    (q as i32 + zero_point).clamp(-128, 127) as i8
}

/// The network of a parsed model.
#[derive(Clone, Copy, Debug)]
pub struct QNet<'a> {
    model: Model<'a>,
}

impl<'a> QNet<'a> {
    /// The network of `model`.
    pub fn new(model: Model<'a>) -> Self {
        Self { model }
    }

    /// The model.
    pub fn model(&self) -> &Model<'a> {
        &self.model
    }

    /// Q-values of `input`.
    pub fn forward(&self, input: &NetworkInput, arena: &mut Arena) -> [f32; ACTION_COUNT] {
        let m = &self.model;
        let (scale, zp) = m.input_quant();
        let Arena { a, b, acc } = arena;
        for (q, x) in a.iter_mut().zip(input.iter().take(GRID_LEN)) {
            *q = quantize(*x, scale, zp);
        }
        let shapes = m.shapes();
        let params = m.params();
        let quants = m.quants();
        // conv0: a → b, conv1: b → a, conv2: a → b.
        let mut zero_point = zp;
        let mut flat = 0;
        for layer in 0..3 {
            let (Some(shape), Some(p), Some(q)) =
                (shapes.get(layer), params.get(layer), quants.get(layer))
            else {
                return [f32::NAN; ACTION_COUNT];
            };
            let conv = shape.conv();
            let len_in = shape.inputs * shape.in_side * shape.in_side;
            let len_out = shape.outputs * shape.out_side() * shape.out_side();
            let (src, dst) = if layer % 2 == 0 {
                (&*a, &mut *b)
            } else {
                (&*b, &mut *a)
            };
            conv3x3(
                conv,
                p,
                src.get(..len_in).unwrap_or(&[]),
                zero_point,
                *q,
                dst.get_mut(..len_out).unwrap_or(&mut []),
            );
            zero_point = q.zero_point;
            flat = len_out;
        }
        // The scalars join conv2's output in b, at its scale and zero point.
        let conv_out_scale = m.conv_output_scale();
        for (q, x) in b.iter_mut().skip(flat).zip(input.iter().skip(GRID_LEN)) {
            *q = quantize(*x, conv_out_scale, zero_point);
        }
        let (Some(fc1), Some(fc2)) = (shapes.get(3), shapes.get(4)) else {
            return [f32::NAN; ACTION_COUNT];
        };
        let (Some(p1), Some(q1), Some(p2)) = (params.get(3), quants.get(3), params.get(4)) else {
            return [f32::NAN; ACTION_COUNT];
        };
        fully_connected(
            p1,
            b.get(..fc1.inputs).unwrap_or(&[]),
            zero_point,
            *q1,
            acc.get_mut(..fc1.outputs).unwrap_or(&mut []),
            a.get_mut(..fc1.outputs).unwrap_or(&mut []),
        );
        let mut q_acc = [0i32; ACTION_COUNT];
        fully_connected_acc(
            p2,
            a.get(..fc2.inputs).unwrap_or(&[]),
            q1.zero_point,
            &mut q_acc,
        );
        let mut q = [0.0f32; ACTION_COUNT];
        for ((out, a), s) in q.iter_mut().zip(q_acc).zip(m.q_scales()) {
            *out = a as f32 * s;
        }
        q
    }
}
