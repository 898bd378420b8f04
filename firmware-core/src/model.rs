//! The `.tfdq` model file, format 6: the integer Q-network, parsed
//! zero-copy from flash.
//!
//! Once [`Model::parse`] returns `Ok`, every tensor has the length its layer
//! needs, every activation fits its buffer ([`crate::qnet::PING_WORDS`],
//! [`crate::qnet::PONG_WORDS`]), every scale
//! is finite and within [`SCALE_RANGE`], and every requantization, int16
//! weight and the ReLU range are in range (so no sum of products leaves
//! ±2^30), so [`crate::qnet::QNet::forward`] reads nothing out of bounds
//! and returns finite Q-values. The self-tests run when a
//! [`crate::controller::Controller`] is made, in its arena.
//!
//! All fields are little-endian; the header's offsets are in [`field`].
//! Two kinds of digest seal every byte that can change a decision, so that
//! one changed field is caught even where the self-test vectors round it
//! away: the layer digests ([`crate::qnet::QNet::layer_digests`]: each
//! layer's weight and record words, fc2's Q scales among them) and the
//! header digest ([`Model::header_digest`]: every other header field, the
//! inputs' scales and zero points, the target estimate and the ReLU
//! range). FNV-1a changes whenever any one word does (each step is a
//! bijection), so one changed field never matches; a substituted file with
//! every digest recomputed does, which is what a signature
//! ([`crate::model_signature`]) refuses. After the header:
//!
//! ```text
//! self-tests × N     observation (f32 × 584), digest of the forward pass's tensors (u32)
//! conv 0             weights (i16, [out][ky][kx][in], paired), out × (bias, multiplier, exponent: i32)
//! conv 1, 2          weights (i8, [out][ky][kx][in], paired), out × (bias, multiplier, exponent: i32)
//! fc1, conv part     weights (i16, [out][in], HWC order, paired), out × (bias, multiplier, exponent: i32)
//! fc1, scalar part   weights (i16, [out][scalar], paired), out × (multiplier, exponent: i32)
//! fc2                weights (i16, [action][hidden]), action × (bias: i32, Q scale: f32)
//! CRC-32 (IEEE) of every byte before it
//! signature          optional: "TFDS", Ed25519 over every byte before it (64 bytes)
//! ```
//!
//! The signature is [`crate::model_signature`]'s.
//!
//! "Paired": weights go by pairs of output channels, four inputs of one
//! then four of the other; int8 fours are [`kernels::INTERLEAVE`]d for
//! SXTB16, int16 fours are two lane pairs ([`kernels::WeightWidth`]). Only
//! conv1 and conv2 keep int8 weights: the other layers' weights rounded to
//! int8 cost the most agreement with the f32 network
//! (`reports/quantization_losses.md`), and int16 weights (within
//! ±[`kernels::MAX_WIDE_WEIGHT`]) are no slower on the M4 (no SXTB16).
//! Activations are offsets from their zero points (see
//! [`crate::qnet::kernels`]), so only the inputs' zero points are stored: every hidden activation is a ReLU output quantized over
//! `[0, max]` in the header's `RELU_MAX` steps (255: 8 bits; 4095: 12).
//!
//! The kernels read weights and records as 32-bit words, so the file must
//! start at a 4-byte boundary ([`Aligned`]; flash images and heap buffers
//! are). Older formats are refused ([`ModelError::UnsupportedVersion`]):
//! format 1's layout and rounding differ (re-export the run with
//! `sim-host export`); format 2's digests covered every accumulator (one
//! copy of the kernels per digest on the device), format 3 has no target
//! estimate field (its networks use the last sighting), format 4 has
//! int8 weights everywhere and 8-bit activations, and format 5 has no
//! header digest: all four keep their network, bit for bit, through
//! `sim-host upgrade-model`.

use crate::action::ACTION_COUNT;
use crate::model_signature::{self, TRAILER_LEN};
use crate::observe::{TargetEstimate, GRID_CHANNELS, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use crate::qnet::kernels::{
    self, ConvShape, WeightWidth, Weights, CHANNEL_RECORD, MAX_EXPONENT, MAX_RELU_OFFSET,
    MAX_WIDE_INPUTS, MAX_WIDE_WEIGHT, REQUANT_RECORD,
};
use crate::qnet::{LAYER_TESTS, PING_WORDS, PONG_WORDS};

/// Offsets of the header's fields (smoltcp's `mod field` style).
pub mod field {
    /// A byte range of the file.
    pub type Field = core::ops::Range<usize>;
    /// `"TFDQ"`.
    pub const MAGIC: Field = 0..4;
    /// Format version (u16).
    pub const VERSION: Field = 4..6;
    /// Header length (u16): [`END`].
    pub const HEADER_LEN: Field = 6..8;
    /// Grid channels, grid side, scalars, actions (u16 each): must equal firmware-core's encoder.
    pub const INPUT_SHAPE: [Field; 4] = [8..10, 10..12, 12..14, 14..16];
    /// Output channels of the three convolutions (u16 each).
    pub const CONV_CHANNELS: [Field; 3] = [16..18, 18..20, 20..22];
    /// Hidden units of fc1 (u16).
    pub const HIDDEN: Field = 22..24;
    /// Strides of the three convolutions (u8 each).
    pub const STRIDES: [usize; 3] = [24, 25, 26];
    /// Number of self-test vectors (u8).
    pub const SELF_TESTS: usize = 27;
    /// The grid's quantization: `1/scale` (f32), zero point (i32).
    pub const GRID_QUANT: Field = 28..36;
    /// Each scalar's quantization: `1/scale` (f32), zero point (i32).
    pub const SCALAR_QUANT: Field = 36..100;
    /// Digests of the six layers' words (u32 each, [`crate::qnet::QNet::layer_digests`]).
    pub const LAYER_DIGESTS: Field = 100..124;
    /// The observation's target estimate the network was trained on (u32,
    /// [`crate::observe::TargetEstimate::code`]).
    pub const TARGET_ESTIMATE: Field = 124..128;
    /// Highest offset of every hidden activation (u32,
    /// `1..=`[`crate::qnet::kernels::MAX_RELU_OFFSET`]).
    pub const RELU_MAX: Field = 128..132;
    /// Digest of every header word but the digests (u32,
    /// [`super::Model::header_digest`]).
    pub const HEADER_DIGEST: Field = 132..136;
    /// End of the header.
    pub const END: usize = 136;
}

/// Bytes at a 4-byte boundary, as [`Model::parse`] needs them:
/// `static MODEL: &Aligned<[u8]> = &Aligned(*include_bytes!("m.tfdq"));`
/// then `&MODEL.0`.
#[repr(C, align(4))]
pub struct Aligned<B: ?Sized>(pub B);

/// File magic.
pub const MAGIC: [u8; 4] = *b"TFDQ";
/// The format version this crate reads.
pub const FORMAT_VERSION: u16 = 6;
/// Bytes of the header.
pub const HEADER_LEN: usize = field::END;
/// Bytes of one self-test vector: the observation and its digest.
pub const SELF_TEST_LEN: usize = 4 * OBSERVATION_LEN + 4;
/// Fewest self-test vectors a file may carry.
pub const MIN_SELF_TESTS: usize = 8;
/// Most self-test vectors a file may carry.
pub const MAX_SELF_TESTS: usize = 32;
/// Convolutions, then the two fully connected layers.
pub const CONV_LAYERS: usize = 3;
/// How each convolution's weights are stored.
pub const CONV_WIDTHS: [WeightWidth; CONV_LAYERS] =
    [WeightWidth::Int16, WeightWidth::Int8, WeightWidth::Int8];
/// How fc1's weights (both parts) are stored.
pub const FC1_WIDTH: WeightWidth = WeightWidth::Int16;
/// How fc2's weights are stored.
pub const FC2_WIDTH: WeightWidth = WeightWidth::Int16;
/// Most output channels of a convolution.
pub const MAX_CONV_CHANNELS: usize = 32;
/// Most hidden units.
pub const MAX_HIDDEN: usize = 128;
/// Every fully connected layer's input count is a multiple of this (the
/// M4's dot-product loop reads eight inputs a pass, with no odd tail).
pub const DENSE_INPUT_MULTIPLE: usize = 8;
/// Largest model file accepted, bytes.
pub const MAX_MODEL_BYTES: usize = 128 * 1024;
/// Every scale (and `1/scale`) lies in `[2^−40, 2^40]`: Q-values of any
/// accumulator stay finite.
pub const SCALE_RANGE: core::ops::RangeInclusive<f32> = 9.094_947e-13..=1_099_511_627_776.0;

const _: () = assert!(
    SCALARS.is_multiple_of(DENSE_INPUT_MULTIPLE)
        && GRID_CHANNELS.is_multiple_of(4)
        && ACTION_COUNT.is_multiple_of(2)
);
const _: () = assert!(field::LAYER_DIGESTS.end - field::LAYER_DIGESTS.start == 4 * LAYER_TESTS);
const _: () = assert!(field::SCALAR_QUANT.end - field::SCALAR_QUANT.start == 8 * SCALARS);

/// A model file defect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelError {
    /// Shorter than its header or than its layers need.
    Truncated,
    /// Longer than its layers need, or than [`MAX_MODEL_BYTES`].
    TrailingBytes,
    /// Not a `.tfdq` file.
    BadMagic,
    /// A version this crate does not read (1: re-export with `sim-host export`).
    UnsupportedVersion(u16),
    /// The header length field is not [`HEADER_LEN`].
    BadHeader,
    /// The CRC-32 does not match.
    CrcMismatch,
    /// The input or output shape differs from firmware-core's encoder.
    InputShapeMismatch,
    /// A layer is empty, not a multiple of 4 channels, has a bad stride,
    /// gives a fully connected layer inputs not a multiple of
    /// [`DENSE_INPUT_MULTIPLE`], or exceeds a capacity (a layer of int16
    /// weights: [`MAX_WIDE_INPUTS`]).
    ShapeOverCapacity,
    /// A scale is not finite or out of [`SCALE_RANGE`], a zero point is not
    /// int8, a requantization, an int16 weight or the ReLU range is out of
    /// range.
    BadQuantization,
    /// Fewer than [`MIN_SELF_TESTS`] or more than [`MAX_SELF_TESTS`] self-tests.
    SelfTestCount,
    /// Self-test vector `n` did not reproduce its digest.
    SelfTestFailed(u8),
    /// Layer `n`'s words (conv 0–2, fc1's conv part, fc1's scalar part,
    /// fc2) did not reproduce their digest.
    LayerDigestMismatch(u8),
    /// The header's fields did not reproduce their digest.
    HeaderDigestMismatch,
    /// The file does not start at a 4-byte boundary (flash images do; see
    /// [`Aligned`]).
    Misaligned,
    /// The target estimate's code is not one this build encodes.
    UnknownTargetEstimate(u32),
    /// A build that trusts a key was given a file without a signature
    /// ([`crate::model_signature`]).
    Unsigned,
    /// The file's signature is not the trusted key's signature of its bytes.
    SignatureMismatch,
    /// The trusted public key is not a point of the curve.
    BadModelKey,
}

impl core::fmt::Display for ModelError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Truncated => f.write_str("the model file is truncated"),
            Self::TrailingBytes => f.write_str("the model file has bytes after its end"),
            Self::BadMagic => f.write_str("not a .tfdq model file"),
            Self::UnsupportedVersion(v @ 2..=5) => write!(
                f,
                "model format {v} is not read by this build (it reads {FORMAT_VERSION}): \
                 `sim-host upgrade-model --model FILE --out NEW` rewrites it with the same weights"
            ),
            Self::UnsupportedVersion(v) => write!(
                f,
                "model format {v} is not read by this build (it reads {FORMAT_VERSION}): \
                 re-export the training run with `sim-host export --run RUN --out FILE`"
            ),
            Self::BadHeader => f.write_str("the model header length is wrong"),
            Self::CrcMismatch => f.write_str("the model file's CRC does not match"),
            Self::InputShapeMismatch => {
                f.write_str("the model's input or output shape is not this encoder's")
            }
            Self::ShapeOverCapacity => {
                f.write_str(
                    "a layer of the model is empty, exceeds a capacity, or gives a fully \
                     connected layer inputs not a multiple of 8",
                )
            }
            Self::BadQuantization => f.write_str("a quantization parameter is out of range"),
            Self::SelfTestCount => write!(
                f,
                "the model carries too few or too many self-tests ({MIN_SELF_TESTS}..={MAX_SELF_TESTS})"
            ),
            Self::SelfTestFailed(n) => write!(
                f,
                "self-test vector {n} does not reproduce its digest: this build's kernels or the weights differ from the exporter's"
            ),
            Self::Misaligned => f.write_str("the model bytes do not start at a 4-byte boundary"),
            Self::LayerDigestMismatch(n) => write!(
                f,
                "layer {n}'s weights do not reproduce their digest: they are not the exported ones"
            ),
            Self::HeaderDigestMismatch => f.write_str(
                "the model header's fields do not reproduce their digest: they are not the exported ones",
            ),
            Self::UnknownTargetEstimate(code) => write!(
                f,
                "the model's target estimate (code {code}) is not one this build encodes"
            ),
            Self::Unsigned => f.write_str(
                "the model file is not signed, and this controller loads only signed models \
                 (`sim-host sign-model` signs one)",
            ),
            Self::SignatureMismatch => f.write_str(
                "the model file's signature is not the trusted key's: the file was changed \
                 after signing, or signed with another key",
            ),
            Self::BadModelKey => f.write_str("the model public key is not an Ed25519 key"),
        }
    }
}

fn bytes_at<const N: usize>(b: &[u8], at: usize) -> Result<[u8; N], ModelError> {
    b.get(at..)
        .and_then(|b| b.first_chunk::<N>())
        .copied()
        .ok_or(ModelError::Truncated)
}

fn u16_at(b: &[u8], at: usize) -> Result<u16, ModelError> {
    bytes_at(b, at).map(u16::from_le_bytes)
}

fn i32_at(b: &[u8], at: usize) -> Result<i32, ModelError> {
    bytes_at(b, at).map(i32::from_le_bytes)
}

/// The word at `at` of a parsed file's header (0 past its end, which
/// [`Model::parse`] rules out).
fn u32_at(b: &[u8], at: usize) -> u32 {
    bytes_at(b, at).map_or(0, u32::from_le_bytes)
}

fn f32_at(b: &[u8], at: usize) -> Result<f32, ModelError> {
    bytes_at(b, at).map(f32::from_le_bytes)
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

/// The quantization of one input value:
/// `offset = clamp(floor(x/scale + 1/2) + zp, −128, 127) − zp`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputQuant {
    /// `1/scale`: inputs are quantized by multiplication.
    pub inv_scale: f32,
    /// `zp + 1/2 + BIAS_SHIFT`: the rounding and the zero point in one
    /// addition, shifted so that every value that matters is positive when
    /// truncated.
    pub bias: f32,
    /// The zero point.
    pub zero_point: i32,
}

/// How far [`InputQuant::offset`] shifts values before truncating them.
const BIAS_SHIFT: i32 = 256;

impl InputQuant {
    /// From `1/scale` and the zero point, validated.
    fn parse(inv_scale: f32, zero_point: i32) -> Result<Self, ModelError> {
        if !(SCALE_RANGE.contains(&inv_scale) && (-128..=127).contains(&zero_point)) {
            return Err(ModelError::BadQuantization);
        }
        Ok(Self {
            inv_scale,
            bias: (zero_point + BIAS_SHIFT) as f32 + 0.5,
            zero_point,
        })
    }

    /// The offset of `x`: rounded half up after one f32 multiplication and
    /// one addition (the same bits on every IEEE machine), saturated to
    /// int8 (SSAT); NaN gives the lowest value. Truncating a value shifted
    /// positive is flooring it; `as` saturates, as the M4's VCVT does.
    #[inline(always)]
    pub fn offset(&self, x: f32) -> i32 {
        let q = ((x * self.inv_scale + self.bias) as i32).wrapping_sub(BIAS_SHIFT);
        q.clamp(-128, 127) - self.zero_point
    }
}

/// A convolution: shape, tensors.
#[derive(Clone, Copy, Debug)]
pub struct ConvLayer<'a> {
    /// Shape.
    pub shape: ConvShape,
    /// Weights, `[out][ky][kx][in]`, paired, and their width.
    pub weights: Weights<'a>,
    /// [`CHANNEL_RECORD`]s, one per output channel.
    pub records: &'a [u32],
}

/// A fully connected layer (or one input's part of it).
#[derive(Clone, Copy, Debug)]
pub struct DenseLayer<'a> {
    /// Inputs (a multiple of 4).
    pub inputs: usize,
    /// Outputs (even).
    pub outputs: usize,
    /// Weights, `[out][in]`, paired, and their width.
    pub weights: Weights<'a>,
    /// One record per output.
    pub records: &'a [u32],
}

/// A parsed model: validated views into the file bytes.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    /// The three convolutions.
    pub convs: [ConvLayer<'a>; CONV_LAYERS],
    /// fc1 over the last convolution's output (HWC order).
    pub fc1_grid: DenseLayer<'a>,
    /// fc1 over the scalars, in fc1's output units.
    pub fc1_scalars: DenseLayer<'a>,
    /// fc2: Q-value accumulators and their scales.
    pub fc2: DenseLayer<'a>,
    /// Quantization of the grid.
    pub grid_quant: InputQuant,
    /// Quantization of each scalar.
    pub scalar_quant: [InputQuant; SCALARS],
    /// Expected digests of the layers' words.
    pub layer_digests: [u32; LAYER_TESTS],
    /// Where the observation places the target for this network.
    pub target_estimate: TargetEstimate,
    /// Highest offset of every hidden activation.
    pub relu_max: i32,
    self_tests: &'a [u8],
    bytes: &'a [u8],
}

const EMPTY_SHAPE: ConvShape = ConvShape {
    inputs: 0,
    outputs: 0,
    in_side: 0,
    stride: 0,
};

/// Takes consecutive sections off the file.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], ModelError> {
        let end = self.at.checked_add(n).ok_or(ModelError::Truncated)?;
        let slice = self.bytes.get(self.at..end).ok_or(ModelError::Truncated)?;
        self.at = end;
        Ok(slice)
    }

    /// `n` words: the file must sit at a 4-byte boundary (every section is
    /// a multiple of 4 bytes long).
    fn words(&mut self, n: usize) -> Result<&'a [u32], ModelError> {
        let bytes = self.take(n.checked_mul(4).ok_or(ModelError::Truncated)?)?;
        bytemuck::try_cast_slice(bytes).map_err(|_| ModelError::Misaligned)
    }
}

/// Checks every record's requantization (multiplier, exponent at word
/// `requant_at`).
fn check_records(records: &[u32], record: usize, requant_at: usize) -> Result<(), ModelError> {
    for r in records.chunks_exact(record) {
        let word = |i: usize| r.get(i).copied().map(u32::from_le).unwrap_or(u32::MAX);
        let (m, e) = (word(requant_at) as i32, word(requant_at + 1));
        if m < 0 || e > MAX_EXPONENT {
            return Err(ModelError::BadQuantization);
        }
    }
    Ok(())
}

/// What the header says the file holds, checked against the network this
/// firmware runs and the arena: the convolution shapes, fc1's width, the
/// flattened convolution output and the number of self-test vectors.
struct Layout {
    shapes: [ConvShape; CONV_LAYERS],
    hidden: usize,
    flat: usize,
    self_tests: usize,
}

impl Layout {
    /// The header's layout: magic, version, shapes within capacity, every
    /// activation within its arena buffer.
    fn of(bytes: &[u8]) -> Result<Self, ModelError> {
        if bytes.len() > MAX_MODEL_BYTES {
            return Err(ModelError::TrailingBytes);
        }
        if bytes.get(field::MAGIC) != Some(&MAGIC[..]) {
            return Err(if bytes.len() < MAGIC.len() {
                ModelError::Truncated
            } else {
                ModelError::BadMagic
            });
        }
        let version = u16_at(bytes, field::VERSION.start)?;
        if version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion(version));
        }
        if bytes.len() < HEADER_LEN + 4 {
            return Err(ModelError::Truncated);
        }
        if usize::from(u16_at(bytes, field::HEADER_LEN.start)?) != HEADER_LEN {
            return Err(ModelError::BadHeader);
        }
        let u16_field = |f: &field::Field| u16_at(bytes, f.start).map(usize::from);
        let mut input_shape = [0usize; 4];
        for (v, f) in input_shape.iter_mut().zip(&field::INPUT_SHAPE) {
            *v = u16_field(f)?;
        }
        if input_shape != [GRID_CHANNELS, GRID_SIZE, SCALARS, ACTION_COUNT] {
            return Err(ModelError::InputShapeMismatch);
        }
        let mut channels = [0usize; CONV_LAYERS];
        for (c, f) in channels.iter_mut().zip(&field::CONV_CHANNELS) {
            *c = u16_field(f)?;
        }
        let hidden = u16_field(&field::HIDDEN)?;
        let strides = field::STRIDES.map(|at| bytes.get(at).copied().map_or(0, usize::from));
        let multiple_of_4 = |n: usize, max: usize| n.is_multiple_of(4) && (4..=max).contains(&n);
        if !channels
            .iter()
            .all(|c| multiple_of_4(*c, MAX_CONV_CHANNELS))
            || !multiple_of_4(hidden, MAX_HIDDEN)
            || !strides.iter().all(|s| (1..=2).contains(s))
        {
            return Err(ModelError::ShapeOverCapacity);
        }
        let self_tests = bytes.get(field::SELF_TESTS).copied().map_or(0, usize::from);
        if !(MIN_SELF_TESTS..=MAX_SELF_TESTS).contains(&self_tests) {
            return Err(ModelError::SelfTestCount);
        }

        // Shapes, and every activation against the arena.
        let mut shapes = [EMPTY_SHAPE; CONV_LAYERS];
        let (mut inputs, mut side) = (GRID_CHANNELS, GRID_SIZE);
        // The grid and conv1's output go to the ping buffer, conv0's and
        // conv2's to the pong buffer.
        let capacity = |layer: usize| {
            if layer.is_multiple_of(2) {
                PONG_WORDS
            } else {
                PING_WORDS
            }
        };
        let mut fits = kernels::tensor_words(side, inputs, true) <= PING_WORDS;
        for (i, (shape, (&outputs, &stride))) in shapes
            .iter_mut()
            .zip(channels.iter().zip(&strides))
            .enumerate()
        {
            *shape = ConvShape {
                inputs,
                outputs,
                in_side: side,
                stride,
            };
            side = shape.out_side();
            inputs = outputs;
            let padded = i + 1 < CONV_LAYERS;
            fits &= kernels::tensor_words(side, outputs, padded) <= capacity(i);
        }
        let flat = side * side * inputs;
        // The M4's dot-product loop reads eight inputs a pass.
        let dense_ok = |n: usize| n.is_multiple_of(DENSE_INPUT_MULTIPLE);
        // Layers of int16 weights have few enough inputs for int32 sums.
        let wide_ok =
            |n: usize, width: WeightWidth| width == WeightWidth::Int8 || n <= MAX_WIDE_INPUTS;
        let narrow_enough = shapes
            .iter()
            .zip(CONV_WIDTHS)
            .all(|(s, width)| wide_ok(s.filter_len(), width))
            && wide_ok(flat, FC1_WIDTH)
            && wide_ok(hidden, FC2_WIDTH);
        if !fits || !dense_ok(flat) || !dense_ok(hidden) || !narrow_enough {
            return Err(ModelError::ShapeOverCapacity);
        }
        Ok(Self {
            shapes,
            hidden,
            flat,
            self_tests,
        })
    }
}

/// Every int16 weight within ±[`MAX_WIDE_WEIGHT`] (int8 weights are in
/// range by their type).
fn check_weights(weights: Weights<'_>) -> Result<(), ModelError> {
    let in_range = |w: u32| {
        let (lo, hi) = kernels::lanes(u32::from_le(w));
        lo.abs() <= MAX_WIDE_WEIGHT && hi.abs() <= MAX_WIDE_WEIGHT
    };
    if weights.width == WeightWidth::Int16 && !weights.words.iter().all(|w| in_range(*w)) {
        return Err(ModelError::BadQuantization);
    }
    Ok(())
}

/// Every requantization record and int16 weight in range, and fc2's
/// output scales.
fn check_quantization(
    convs: &[ConvLayer<'_>],
    fc1_grid: &DenseLayer<'_>,
    fc1_scalars: &DenseLayer<'_>,
    fc2: &DenseLayer<'_>,
) -> Result<(), ModelError> {
    for layer in convs {
        check_records(layer.records, CHANNEL_RECORD, 1)?;
        check_weights(layer.weights)?;
    }
    check_weights(fc1_grid.weights)?;
    check_weights(fc1_scalars.weights)?;
    check_weights(fc2.weights)?;
    check_records(fc1_grid.records, CHANNEL_RECORD, 1)?;
    check_records(fc1_scalars.records, REQUANT_RECORD, 0)?;
    for r in fc2.records.as_chunks::<2>().0 {
        if !SCALE_RANGE.contains(&f32::from_bits(u32::from_le(r[1]))) {
            return Err(ModelError::BadQuantization);
        }
    }
    Ok(())
}

impl<'a> Model<'a> {
    /// Checks magic, version, header, CRC, every shape against the encoder
    /// and the capacities, and every quantization parameter.
    #[inline(never)]
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ModelError> {
        let Layout {
            shapes,
            hidden,
            flat,
            self_tests,
        } = Layout::of(bytes)?;

        // Sections, then the exact length and the CRC.
        let mut cursor = Cursor {
            bytes,
            at: HEADER_LEN,
        };
        let self_test_bytes = cursor.take(self_tests * SELF_TEST_LEN)?;
        let mut convs = [ConvLayer {
            shape: EMPTY_SHAPE,
            weights: Weights {
                words: &[],
                width: WeightWidth::Int8,
            },
            records: &[],
        }; CONV_LAYERS];
        for ((layer, shape), width) in convs.iter_mut().zip(shapes).zip(CONV_WIDTHS) {
            let words = cursor.words(width.words(shape.outputs * shape.filter_len()))?;
            *layer = ConvLayer {
                shape,
                weights: Weights { words, width },
                records: cursor.words(shape.outputs * CHANNEL_RECORD)?,
            };
        }
        let mut dense = |inputs: usize, outputs: usize, width: WeightWidth, record: usize| {
            let words = cursor.words(width.words(inputs * outputs))?;
            Ok::<_, ModelError>(DenseLayer {
                inputs,
                outputs,
                weights: Weights { words, width },
                records: cursor.words(outputs * record)?,
            })
        };
        let fc1_grid = dense(flat, hidden, FC1_WIDTH, CHANNEL_RECORD)?;
        let fc1_scalars = dense(SCALARS, hidden, FC1_WIDTH, REQUANT_RECORD)?;
        let fc2 = dense(hidden, ACTION_COUNT, FC2_WIDTH, 2)?;
        let end = cursor.at;
        // A signed file's trailer is set aside (model_signature checks it).
        let bytes = if bytes.len() == end + 4 + TRAILER_LEN {
            let (model, _) =
                model_signature::split_trailer(bytes, end + 4).ok_or(ModelError::TrailingBytes)?;
            model
        } else {
            bytes
        };
        if bytes.len() < end + 4 {
            return Err(ModelError::Truncated);
        }
        if bytes.len() > end + 4 {
            return Err(ModelError::TrailingBytes);
        }
        let (body, crc) = bytes.split_at_checked(end).ok_or(ModelError::Truncated)?;
        if i32_at(crc, 0)? as u32 != crc32(body) {
            return Err(ModelError::CrcMismatch);
        }

        check_quantization(&convs, &fc1_grid, &fc1_scalars, &fc2)?;
        let quant_at = |at: usize| InputQuant::parse(f32_at(bytes, at)?, i32_at(bytes, at + 4)?);
        let grid_quant = quant_at(field::GRID_QUANT.start)?;
        let mut scalar_quant = [grid_quant; SCALARS];
        for (i, q) in scalar_quant.iter_mut().enumerate() {
            *q = quant_at(field::SCALAR_QUANT.start + 8 * i)?;
        }
        let mut layer_digests = [0u32; LAYER_TESTS];
        for (i, d) in layer_digests.iter_mut().enumerate() {
            *d = i32_at(bytes, field::LAYER_DIGESTS.start + 4 * i)? as u32;
        }
        let code = i32_at(bytes, field::TARGET_ESTIMATE.start)? as u32;
        let target_estimate =
            TargetEstimate::from_code(code).ok_or(ModelError::UnknownTargetEstimate(code))?;
        let relu_max = i32_at(bytes, field::RELU_MAX.start)?;
        if !(1..=MAX_RELU_OFFSET).contains(&relu_max) {
            return Err(ModelError::BadQuantization);
        }
        Ok(Self {
            convs,
            fc1_grid,
            fc1_scalars,
            fc2,
            grid_quant,
            scalar_quant,
            layer_digests,
            target_estimate,
            relu_max,
            self_tests: self_test_bytes,
            bytes,
        })
    }

    /// The header's digest the file records ([`field::HEADER_DIGEST`]).
    pub fn expected_header_digest(&self) -> u32 {
        u32_at(self.bytes, field::HEADER_DIGEST.start)
    }

    /// FNV-1a of the header's words but the digests' (its magic, version,
    /// shapes, strides, self-test count, the inputs' scales and zero
    /// points, the target estimate and the ReLU range): what
    /// [`field::HEADER_DIGEST`] must hold.
    pub fn header_digest(&self) -> u32 {
        let header = self.bytes.get(..field::LAYER_DIGESTS.start).unwrap_or(&[]);
        let tail = self
            .bytes
            .get(field::LAYER_DIGESTS.end..field::HEADER_DIGEST.start)
            .unwrap_or(&[]);
        let (words, _) = header.as_chunks::<4>();
        let (tail_words, _) = tail.as_chunks::<4>();
        words
            .iter()
            .chain(tail_words)
            .fold(crate::qnet::DIGEST_BASIS, |h, w| {
                crate::qnet::digest(h, &[u32::from_le_bytes(*w)])
            })
    }

    /// Number of self-test vectors.
    pub fn self_test_count(&self) -> usize {
        self.self_tests.len() / SELF_TEST_LEN
    }

    /// Self-test vector `n`: fills `input` (its first [`OBSERVATION_LEN`]
    /// values) with its observation and returns the digest its forward pass
    /// must give (`None` past the last).
    pub fn self_test(&self, n: usize, input: &mut [f32]) -> Option<u32> {
        let start = n.checked_mul(SELF_TEST_LEN)?;
        let vector = self
            .self_tests
            .get(start..start.checked_add(SELF_TEST_LEN)?)?;
        let (values, digest) = vector.split_at_checked(4 * OBSERVATION_LEN)?;
        for (v, b) in input.iter_mut().zip(values.as_chunks::<4>().0) {
            *v = f32::from_le_bytes(*b);
        }
        digest.first_chunk::<4>().map(|d| u32::from_le_bytes(*d))
    }

    /// Weight bytes of the network.
    pub fn weight_bytes(&self) -> usize {
        let words = self
            .convs
            .iter()
            .map(|c| c.weights.words.len())
            .sum::<usize>()
            + self.fc1_grid.weights.words.len()
            + self.fc1_scalars.weights.words.len()
            + self.fc2.weights.words.len();
        4 * words
    }

    /// The model file without its signature trailer: what a signature
    /// covers.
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
    fn short_old_and_foreign_files_are_rejected() {
        assert_eq!(Model::parse(&[]).err(), Some(ModelError::Truncated));
        let mut junk = [0u8; HEADER_LEN + 8];
        assert_eq!(Model::parse(&junk).err(), Some(ModelError::BadMagic));
        junk[..4].copy_from_slice(&MAGIC);
        for old in [1, 2, 3, 4, 5] {
            junk[4] = old;
            assert_eq!(
                Model::parse(&junk).err(),
                Some(ModelError::UnsupportedVersion(u16::from(old)))
            );
        }
        extern crate std;
        use std::string::ToString;
        let message = ModelError::UnsupportedVersion(1).to_string();
        assert!(message.contains("sim-host export"), "{message}");
        for upgradable in [2, 3, 4, 5] {
            let message = ModelError::UnsupportedVersion(upgradable).to_string();
            assert!(message.contains("sim-host upgrade-model"), "{message}");
        }
    }

    #[test]
    fn input_quantization_rounds_saturates_and_maps_nan_to_the_zero_point() {
        let q = InputQuant::parse(4.0, -128).unwrap(); // scale 0.25, offsets 0..=255
        assert_eq!(q.offset(0.0), 0);
        assert_eq!(q.offset(0.125), 1); // 0.5 → 1, half away from zero
        assert_eq!(q.offset(0.1), 0);
        assert_eq!(q.offset(100.0), 255);
        assert_eq!(q.offset(-1.0), 0);
        assert_eq!(q.offset(f32::NAN), 0, "the lowest value");
        let signed = InputQuant::parse(10.0, 3).unwrap(); // offsets −131..=124
        assert_eq!(signed.offset(-0.05), 0); // −0.5 → 0, half up
        assert_eq!(signed.offset(-0.06), -1);
        assert_eq!(signed.offset(-100.0), -131);
        assert_eq!(signed.offset(f32::NAN), -131);
        assert_eq!(q.offset(f32::INFINITY), 255);
        assert!(InputQuant::parse(f32::MAX, 0).is_err());
        assert!(InputQuant::parse(f32::NAN, 0).is_err());
        assert!(InputQuant::parse(1.0, 128).is_err());
    }
}
