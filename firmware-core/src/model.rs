//! The `.tfdq` model file: the int8 Q-network, parsed zero-copy from flash.
//!
//! Once [`Model::parse`] returns `Ok`, every tensor slice has the length its
//! layer needs and fits the compile-time capacities, so no kernel reads out
//! of bounds. All fields are little-endian.
//!
//! ```text
//! offset  size  field
//!      0     4  magic "TFDQ"
//!      4     2  format version (1)
//!      6     2  header length (140)
//!      8     8  grid channels, grid side, scalars, actions (u16 each): must equal firmware-core's
//!     16     8  conv channels ×3, hidden units (u16 each)
//!     24     4  conv strides ×3 (u8), reserved
//!     28     8  input scale (f32), input zero point (i32)
//!     36    80  per layer ×5: output zero point, act min, act max (i32), output scale (f32)
//!    116    24  Q-value scales ×6 (f32): Q[c] = acc[c]·scale[c]
//!    140  2336  self-test input: one observation (f32 ×584)
//!   2476    24  self-test expected Q-values (f32 ×6, compared bit for bit)
//!   2500     …  per layer: weights (i8, [out][in][3][3] or [out][in]), bias, multiplier, shift (i32 ×out each)
//!    end−4   4  CRC-32 (IEEE) of every byte before it
//! ```

use crate::action::ACTION_COUNT;
use crate::observe::{GRID_CHANNELS, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use crate::qnet::kernels::{ConvShape, LayerParams, OutputQuant};

/// File magic.
pub const MAGIC: [u8; 4] = *b"TFDQ";
/// The format version this crate reads.
pub const FORMAT_VERSION: u16 = 1;
/// Bytes before the self-test vector.
pub const HEADER_LEN: usize = 140;
/// Offset of the self-test input.
pub const SELF_TEST_OFFSET: usize = HEADER_LEN;
/// Offset of the first layer's tensors.
pub const TENSORS_OFFSET: usize = SELF_TEST_OFFSET + 4 * (OBSERVATION_LEN + ACTION_COUNT);
/// Layers: three convolutions and two fully connected.
pub const LAYERS: usize = 5;
/// Most output channels of a convolution.
pub const MAX_CONV_CHANNELS: usize = 32;
/// Most hidden units.
pub const MAX_HIDDEN: usize = 128;
/// Largest model file accepted, bytes (weights must fit 64 KiB).
pub const MAX_MODEL_BYTES: usize = 96 * 1024;

/// A model file defect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelError {
    /// Shorter than its header or than its layers need.
    Truncated,
    /// Longer than its layers need, or than `MAX_MODEL_BYTES`.
    TrailingBytes,
    /// Not a `.tfdq` file.
    BadMagic,
    /// A version this crate does not read.
    UnsupportedVersion(u16),
    /// The header length field is not `HEADER_LEN`.
    BadHeader,
    /// The CRC-32 does not match.
    CrcMismatch,
    /// The input or output shape differs from firmware-core's encoder.
    InputShapeMismatch,
    /// A layer is empty, has a bad stride, or exceeds a capacity.
    ShapeOverCapacity,
    /// A scale is not finite and positive, or a clamp range is empty.
    BadQuantization,
    /// The self-test vector did not reproduce its expected Q-values.
    SelfTestFailed,
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    match b.get(at..at + 2) {
        Some(&[x, y]) => Some(u16::from_le_bytes([x, y])),
        _ => None,
    }
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    match b.get(at..at + 4) {
        Some(&[a, c, d, e]) => Some(u32::from_le_bytes([a, c, d, e])),
        _ => None,
    }
}

fn i32_at(b: &[u8], at: usize) -> Option<i32> {
    u32_at(b, at).map(|v| v as i32)
}

fn f32_at(b: &[u8], at: usize) -> Option<f32> {
    u32_at(b, at).map(f32::from_bits)
}

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), bitwise: the model
/// is checked once at start-up, so a table would only cost flash.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// Shape of one layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerShape {
    /// Input channels (convolution) or input length (fully connected).
    pub inputs: usize,
    /// Output channels or units.
    pub outputs: usize,
    /// Input side, for a convolution; 0 for fully connected.
    pub in_side: usize,
    /// Stride, for a convolution; 0 for fully connected.
    pub stride: usize,
}

impl LayerShape {
    /// Weights per output.
    pub fn weights_per_output(&self) -> usize {
        if self.in_side > 0 {
            self.inputs * 9
        } else {
            self.inputs
        }
    }

    /// Bytes of the layer's tensors in the file.
    pub fn bytes(&self) -> usize {
        self.outputs * self.weights_per_output() + 3 * 4 * self.outputs
    }

    /// As a convolution's shape.
    pub fn conv(&self) -> ConvShape {
        ConvShape {
            inputs: self.inputs,
            outputs: self.outputs,
            in_side: self.in_side,
            stride: self.stride,
        }
    }

    /// Output side of a convolution, with padding 1.
    pub fn out_side(&self) -> usize {
        self.conv().out_side()
    }
}

/// A parsed model: views into the file bytes.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    shapes: [LayerShape; LAYERS],
    params: [LayerParams<'a>; LAYERS],
    quants: [OutputQuant; LAYERS],
    input_scale: f32,
    input_zero_point: i32,
    q_scales: [f32; ACTION_COUNT],
    conv_scale: f32,
    self_test: &'a [u8],
    bytes: &'a [u8],
}

impl<'a> Model<'a> {
    /// Checks magic, version, header, CRC, every shape against the encoder
    /// and the capacities, and the quantization parameters. The self-test
    /// runs in [`crate::controller::Controller::new`], which owns the arena.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ModelError> {
        if bytes.len() > MAX_MODEL_BYTES {
            return Err(ModelError::TrailingBytes);
        }
        if bytes.len() < TENSORS_OFFSET + 4 {
            return Err(ModelError::Truncated);
        }
        if bytes.get(0..4) != Some(&MAGIC[..]) {
            return Err(ModelError::BadMagic);
        }
        let version = u16_at(bytes, 4).ok_or(ModelError::Truncated)?;
        if version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion(version));
        }
        if u16_at(bytes, 6) != Some(HEADER_LEN as u16) {
            return Err(ModelError::BadHeader);
        }
        let field = |at| {
            u16_at(bytes, at)
                .map(usize::from)
                .ok_or(ModelError::Truncated)
        };
        if [field(8)?, field(10)?, field(12)?, field(14)?]
            != [GRID_CHANNELS, GRID_SIZE, SCALARS, ACTION_COUNT]
        {
            return Err(ModelError::InputShapeMismatch);
        }
        let channels = [field(16)?, field(18)?, field(20)?];
        let hidden = field(22)?;
        let strides = [24, 25, 26].map(|at| bytes.get(at).copied().map_or(0, usize::from));
        if channels
            .iter()
            .any(|c| !(1..=MAX_CONV_CHANNELS).contains(c))
            || !(1..=MAX_HIDDEN).contains(&hidden)
            || strides.iter().any(|s| !(1..=2).contains(s))
        {
            return Err(ModelError::ShapeOverCapacity);
        }
        let mut shapes = [LayerShape {
            inputs: 0,
            outputs: 0,
            in_side: 0,
            stride: 0,
        }; LAYERS];
        let mut inputs = GRID_CHANNELS;
        let mut side = GRID_SIZE;
        for (shape, (&out, &stride)) in shapes.iter_mut().zip(channels.iter().zip(&strides)) {
            *shape = LayerShape {
                inputs,
                outputs: out,
                in_side: side,
                stride,
            };
            side = shape.out_side();
            inputs = out;
        }
        let flat = inputs * side * side + SCALARS;
        if flat > MAX_CONV_CHANNELS * GRID_SIZE * GRID_SIZE {
            return Err(ModelError::ShapeOverCapacity);
        }
        {
            let [.., fc1, fc2] = &mut shapes;
            *fc1 = LayerShape {
                inputs: flat,
                outputs: hidden,
                in_side: 0,
                stride: 0,
            };
            *fc2 = LayerShape {
                inputs: hidden,
                outputs: ACTION_COUNT,
                in_side: 0,
                stride: 0,
            };
        }
        let tensors: usize = shapes.iter().map(LayerShape::bytes).sum();
        let total = TENSORS_OFFSET + tensors + 4;
        if bytes.len() < total {
            return Err(ModelError::Truncated);
        }
        if bytes.len() > total {
            return Err(ModelError::TrailingBytes);
        }
        let (body, crc) = bytes.split_at(total - 4);
        if u32_at(crc, 0) != Some(crc32(body)) {
            return Err(ModelError::CrcMismatch);
        }

        let input_scale = f32_at(bytes, 28).ok_or(ModelError::Truncated)?;
        let input_zero_point = i32_at(bytes, 32).ok_or(ModelError::Truncated)?;
        let int8 = -128..=127;
        if !(input_scale.is_finite() && input_scale > 0.0 && int8.contains(&input_zero_point)) {
            return Err(ModelError::BadQuantization);
        }
        let mut scales = [0.0f32; LAYERS];
        let mut quants = [OutputQuant {
            zero_point: 0,
            act_min: 0,
            act_max: 0,
        }; LAYERS];
        for (i, (q, out_scale)) in quants.iter_mut().zip(scales.iter_mut()).enumerate() {
            let at = 36 + 16 * i;
            let get = |o| i32_at(bytes, at + o).ok_or(ModelError::Truncated);
            *q = OutputQuant {
                zero_point: get(0)?,
                act_min: get(4)?,
                act_max: get(8)?,
            };
            let scale = f32_at(bytes, at + 12).ok_or(ModelError::Truncated)?;
            let valid = scale.is_finite()
                && scale > 0.0
                && int8.contains(&q.zero_point)
                && int8.contains(&q.act_min)
                && int8.contains(&q.act_max)
                && q.act_min <= q.act_max;
            if !valid {
                return Err(ModelError::BadQuantization);
            }
            *out_scale = scale;
        }
        let mut q_scales = [0.0f32; ACTION_COUNT];
        for (i, s) in q_scales.iter_mut().enumerate() {
            *s = f32_at(bytes, 116 + 4 * i).ok_or(ModelError::Truncated)?;
            if !(s.is_finite() && *s > 0.0) {
                return Err(ModelError::BadQuantization);
            }
        }

        let empty = LayerParams {
            weights: &[],
            bias: &[],
            multiplier: &[],
            shift: &[],
        };
        let mut params = [empty; LAYERS];
        let mut at = TENSORS_OFFSET;
        for (p, shape) in params.iter_mut().zip(&shapes) {
            let mut take = |n: usize| -> Result<&'a [u8], ModelError> {
                let slice = bytes.get(at..at + n).ok_or(ModelError::Truncated)?;
                at += n;
                Ok(slice)
            };
            *p = LayerParams {
                weights: take(shape.outputs * shape.weights_per_output())?,
                bias: take(4 * shape.outputs)?,
                multiplier: take(4 * shape.outputs)?,
                shift: take(4 * shape.outputs)?,
            };
            for c in 0..shape.outputs {
                let r = p.requant(c);
                if !(0..=i32::MAX).contains(&r.multiplier)
                    || !(-crate::qnet::kernels::MAX_SHIFT..=crate::qnet::kernels::MAX_SHIFT)
                        .contains(&r.shift)
                {
                    return Err(ModelError::BadQuantization);
                }
            }
        }
        let self_test = bytes
            .get(SELF_TEST_OFFSET..TENSORS_OFFSET)
            .ok_or(ModelError::Truncated)?;
        Ok(Self {
            shapes,
            params,
            quants,
            input_scale,
            input_zero_point,
            q_scales,
            conv_scale: scales[2],
            self_test,
            bytes,
        })
    }

    /// Layer shapes, in order.
    pub fn shapes(&self) -> &[LayerShape; LAYERS] {
        &self.shapes
    }

    /// Layer parameters, in order.
    pub fn params(&self) -> &[LayerParams<'a>; LAYERS] {
        &self.params
    }

    /// Output quantization of each layer.
    pub fn quants(&self) -> &[OutputQuant; LAYERS] {
        &self.quants
    }

    /// Input scale and zero point.
    pub fn input_quant(&self) -> (f32, i32) {
        (self.input_scale, self.input_zero_point)
    }

    /// Output scale of the last convolution (the scalars are quantized with
    /// it to join its output).
    pub fn conv_output_scale(&self) -> f32 {
        self.conv_scale
    }

    /// Q-value scales.
    pub fn q_scales(&self) -> &[f32; ACTION_COUNT] {
        &self.q_scales
    }

    /// The self-test input and its expected Q-values.
    pub fn self_test(&self) -> ([f32; OBSERVATION_LEN], [u32; ACTION_COUNT]) {
        let mut input = [0.0f32; OBSERVATION_LEN];
        for (i, v) in input.iter_mut().enumerate() {
            *v = f32_at(self.self_test, 4 * i).unwrap_or(f32::NAN);
        }
        let mut expected = [0u32; ACTION_COUNT];
        for (i, v) in expected.iter_mut().enumerate() {
            *v = u32_at(self.self_test, 4 * (OBSERVATION_LEN + i)).unwrap_or(0);
        }
        (input, expected)
    }

    /// Weight bytes of the network.
    pub fn weight_bytes(&self) -> usize {
        self.params.iter().map(|p| p.weights.len()).sum()
    }

    /// The whole file.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_of_the_standard_check_string() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn short_and_foreign_files_are_rejected() {
        assert_eq!(Model::parse(&[]).err(), Some(ModelError::Truncated));
        let mut junk = [0u8; TENSORS_OFFSET + 8];
        assert_eq!(Model::parse(&junk).err(), Some(ModelError::BadMagic));
        junk[..4].copy_from_slice(&MAGIC);
        junk[4] = 9;
        assert_eq!(
            Model::parse(&junk).err(),
            Some(ModelError::UnsupportedVersion(9))
        );
    }
}
