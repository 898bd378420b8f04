//! Export of a trained network to the integer `.tfdq` file firmware-core runs.
//!
//! 1. Fold each batch norm into its convolution:
//!    `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`.
//! 2. Calibrate: run the folded f32 network on recorded observations and
//!    keep each tensor's range (the input grid; every layer's output; the
//!    last convolution's output together with the scalars, which share its
//!    quantization to form the first fully connected layer's input).
//! 3. Quantize TFLite style: the inputs asymmetric int8 per tensor (each of
//!    the eight scalars its own), the hidden ReLU outputs over `[0, max]` in
//!    [`RELU_STEPS`] steps (12 bits), weights symmetric per output channel
//!    (int8 ±127 in conv1 and conv2, int16 within ±`MAX_WIDE_WEIGHT`
//!    elsewhere), biases
//!    int32 at `s_in·s_w`, requantization ratios as a multiplier and an
//!    exponent. fc1 has two parts, over the last convolution and over the
//!    scalars, each with its own weight scales; the scalars' scales are
//!    folded into their weights.
//! 4. Lay the tensors out as firmware-core reads them (format 5, see
//!    `firmware_core::model`): filters channel-last, fc1's columns in the
//!    convolution's HWC order, weights paired for SXTB16 and SMLAD.
//! 5. Adaptive rounding of fc1 and fc2 on the calibration states
//!    ([`crate::learn::rounding`]): the device's decisions, not the weights'
//!    values, are what has to match.
//! 6. Pick the self-test states (greedy coverage of the units they make
//!    non-zero) and seal them with the digests firmware-core's own kernels
//!    compute (the code that runs on the target), then the CRC.

use crate::learn::rounding::{self, Activations, Fc1, Fc2, Targets};
use crate::policy::qnet::{CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
use anyhow::{anyhow, bail, Context, Result};
use firmware_core::model::{
    crc32, field, Model, CONV_WIDTHS, FC1_WIDTH, FC2_WIDTH, FORMAT_VERSION, HEADER_LEN, MAGIC,
    MIN_SELF_TESTS, SELF_TEST_LEN,
};
use firmware_core::observe::{
    NetworkInput, TargetEstimate, GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS,
};
use firmware_core::qnet::kernels::{
    requant_of, ConvShape, Requant, WeightWidth, CHANNEL_RECORD, INTERLEAVE, MAX_RELU_OFFSET,
    REQUANT_RECORD,
};
use firmware_core::qnet::{Arena, QNet, LAYER_TESTS};
use firmware_core::safety::ActionMask;

pub use crate::learn::agreement::{agreement, record_states, Agreement};
pub use crate::learn::fold::{FoldedLayer, FoldedNet};

/// Quantile of each activation's calibration values taken as its maximum.
pub const CALIBRATION_QUANTILE: f64 = 0.9999;

/// Candidate states examined for the self-test vectors.
const SELF_TEST_CANDIDATES: usize = 400;

/// Steps of every hidden ReLU output: 12 bits (8 bits lost 0.2–0.6 points
/// of agreement per tensor, `reports/quantization_losses.md`).
pub const RELU_STEPS: i32 = MAX_RELU_OFFSET;

/// Asymmetric int8 parameters covering `[lo, hi]` (always including 0); a
/// value that never moves gets the unit range.
fn asymmetric(lo: f32, hi: f32) -> (f32, i32) {
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    let scale = if hi - lo > 1e-6 {
        (hi - lo) / 255.0
    } else {
        1.0 / 255.0
    };
    let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
    (scale, zp)
}

fn push_i32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn push_f32(out: &mut Vec<u8>, v: f32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Symmetric weights of one output row (±`max`) and their scale.
fn symmetric(row: &[f32], max: i32) -> (Vec<i32>, f32) {
    let largest = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let steps = max as f32;
    let scale = (largest / steps).max(1e-10);
    let q = row
        .iter()
        .map(|v| (v / scale).round().clamp(-steps, steps) as i32)
        .collect();
    (q, scale)
}

/// A layer's weight rows in file order: rows by pairs, groups of four
/// inputs alternating between the two rows; an int8 group permuted for
/// SXTB16, an int16 group as its four values (two lane pairs).
fn paired(rows: &[Vec<i32>], width: WeightWidth) -> Vec<u8> {
    let mut out = Vec::new();
    for pair in rows.chunks(2) {
        let (r0, r1) = (&pair[0], pair.get(1).unwrap_or(&pair[0]));
        for (g0, g1) in r0.chunks(4).zip(r1.chunks(4)) {
            for g in [g0, g1] {
                let at = |i: usize| g.get(i).copied().unwrap_or(0);
                match width {
                    WeightWidth::Int8 => out.extend(INTERLEAVE.iter().map(|&i| at(i) as i8 as u8)),
                    WeightWidth::Int16 => {
                        for i in 0..4 {
                            out.extend((at(i) as i16).to_le_bytes());
                        }
                    }
                }
            }
        }
    }
    out
}

fn requant(layer: &str, ratio: f64) -> Result<Requant> {
    requant_of(ratio).ok_or_else(|| {
        anyhow!("{layer}: requantization ratio {ratio:e} is outside (0, 1/4): the layer cannot be exported")
    })
}

/// The int8 file's tensors, before the self-tests.
struct Quantized {
    header: Vec<u8>,
    /// The three convolutions' tensors.
    convs: Vec<u8>,
    fc1: Fc1,
    fc2: Fc2,
    /// The f32 network's Q-values of each calibration state.
    teacher: Vec<[f32; OUTPUTS]>,
}

/// The file's fc1 sections: the conv part's weights and (bias, multiplier,
/// exponent) per unit, then the scalar part's weights and (multiplier,
/// exponent) per unit.
fn fc1_bytes(fc1: &Fc1) -> Vec<u8> {
    let mut out = paired(&fc1.rows, FC1_WIDTH);
    for (b, r) in fc1.bias.iter().zip(&fc1.requant) {
        push_i32(&mut out, *b);
        push_i32(&mut out, r.multiplier);
        push_i32(&mut out, r.exponent as i32);
    }
    out.extend(paired(&fc1.scalar_rows, FC1_WIDTH));
    for r in &fc1.scalar_requant {
        push_i32(&mut out, r.multiplier);
        push_i32(&mut out, r.exponent as i32);
    }
    out
}

/// The file's fc2 section: weights, then (bias, scale) per action.
fn fc2_bytes(fc2: &Fc2) -> Vec<u8> {
    let mut out = paired(&fc2.rows, FC2_WIDTH);
    for (b, s) in fc2.bias.iter().zip(&fc2.scale) {
        push_i32(&mut out, *b);
        push_f32(&mut out, *s);
    }
    out
}

/// A calibrated value range, lowest and highest.
type Range = (f32, f32);

/// Per-tensor ranges over the calibration states: input grid, conv0..2 and
/// fc1 outputs (clipped at [`CALIBRATION_QUANTILE`]), and each scalar.
/// Also returns each state's f32 Q-values (the pass's last tensor), which
/// the adaptive rounding needs: one f32 pass per state, not two.
fn ranges(
    net: &FoldedNet,
    calibration: &[NetworkInput],
) -> ([Range; 5], [Range; SCALARS], Vec<[f32; OUTPUTS]>) {
    let mut values: [Vec<f32>; 5] = Default::default();
    let mut scalars = [(f32::MAX, f32::MIN); SCALARS];
    let mut teacher = Vec::with_capacity(calibration.len());
    for obs in calibration {
        let tensors = net.forward(obs);
        let q = tensors.last().map_or(&[][..], Vec::as_slice);
        teacher.push(std::array::from_fn(|c| {
            q.get(c).copied().unwrap_or(f32::NAN)
        }));
        for (v, t) in values.iter_mut().zip(tensors) {
            v.extend(t);
        }
        for (r, &v) in scalars.iter_mut().zip(&obs[GRID_LEN..]) {
            *r = (r.0.min(v), r.1.max(v));
        }
    }
    let mut ranges = [(0.0f32, 0.0f32); 5];
    for (i, (r, v)) in ranges.iter_mut().zip(values.iter_mut()).enumerate() {
        v.sort_by(f32::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q) as usize];
        *r = if i == 0 {
            (at(0.0), at(1.0))
        } else {
            (at(0.0), at(CALIBRATION_QUANTILE))
        };
    }
    (ranges, scalars, teacher)
}

fn quantize_layers(
    net: &FoldedNet,
    calibration: &[NetworkInput],
    self_tests: usize,
    estimate: TargetEstimate,
) -> Result<Quantized> {
    let (ranges, scalar_ranges, teacher) = ranges(net, calibration);
    let (grid_scale, grid_zp) = asymmetric(ranges[0].0, ranges[0].1);
    // Outputs of conv0..2 and fc1 (all ReLU): offsets 0..=RELU_STEPS over [0, max].
    if let Some(i) = ranges[1..].iter().position(|r| r.0 < 0.0) {
        bail!("layer {i}'s output range does not start at 0: a ReLU output was expected");
    }
    let out_scale: Vec<f32> = ranges[1..]
        .iter()
        .map(|r| r.1.max(1e-6) / RELU_STEPS as f32)
        .collect();
    let scalar_q: Vec<(f32, i32)> = scalar_ranges.iter().map(|r| asymmetric(r.0, r.1)).collect();

    let mut h = Vec::new();
    h.extend_from_slice(&MAGIC);
    h.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    h.extend_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    for v in [
        GRID_CHANNELS,
        GRID_SIZE,
        SCALARS,
        OUTPUTS,
        CONV_CHANNELS[0],
        CONV_CHANNELS[1],
        CONV_CHANNELS[2],
        HIDDEN,
    ] {
        h.extend_from_slice(&(v as u16).to_le_bytes());
    }
    h.extend(CONV_STRIDES.iter().map(|s| *s as u8));
    h.push(self_tests as u8);
    push_f32(&mut h, 1.0 / grid_scale);
    push_i32(&mut h, grid_zp);
    for &(scale, zp) in &scalar_q {
        push_f32(&mut h, 1.0 / scale);
        push_i32(&mut h, zp);
    }
    h.extend_from_slice(&[0u8; 4 * LAYER_TESTS]); // the layer digests, once sealed
    h.extend_from_slice(&estimate.code().to_le_bytes());
    h.extend_from_slice(&(RELU_STEPS as u32).to_le_bytes());
    h.extend_from_slice(&[0u8; 4]); // the header digest, once sealed
    if h.len() != HEADER_LEN {
        bail!("header is {} bytes, expected {HEADER_LEN}", h.len());
    }

    let mut t = Vec::new();
    let record = |t: &mut Vec<u8>, bias: i32, r: Requant| {
        push_i32(t, bias);
        push_i32(t, r.multiplier);
        push_i32(t, r.exponent as i32);
    };
    // Convolutions: rows [in][ky][kx] → [ky][kx][in].
    let mut s_in = grid_scale;
    let mut inputs = GRID_CHANNELS;
    for (i, (layer, width)) in net.layers[..3].iter().zip(CONV_WIDTHS).enumerate() {
        let s_out = out_scale[i];
        let mut records = Vec::new();
        let mut rows = Vec::new();
        for (w, b) in layer.weights.iter().zip(&layer.bias) {
            let hwc: Vec<f32> = (0..9 * inputs)
                .map(|k| w[(k % inputs) * 9 + k / inputs])
                .collect();
            let (q, s_w) = symmetric(&hwc, width.max_weight());
            rows.push(q);
            let ratio = f64::from(s_in) * f64::from(s_w) / f64::from(s_out);
            record(
                &mut records,
                (f64::from(*b) / (f64::from(s_in) * f64::from(s_w))).round() as i32,
                requant(&format!("conv{i}"), ratio)?,
            );
        }
        t.extend(paired(&rows, width));
        t.extend(records);
        s_in = s_out;
        inputs = layer.bias.len();
    }
    // fc1: the conv part (columns CHW → HWC), then the scalar part with each
    // scalar's scale folded into its weights.
    let side = crate::policy::qnet::conv_output_side();
    let pixels = side * side;
    let flat = inputs * pixels;
    let s_hidden = out_scale[3];
    let layer = &net.layers[3];
    let mut fc1 = Fc1 {
        rows: Vec::new(),
        bias: Vec::new(),
        requant: Vec::new(),
        scalar_rows: Vec::new(),
        scalar_requant: Vec::new(),
        max_weight: FC1_WIDTH.max_weight(),
        relu_max: RELU_STEPS,
    };
    let mut scalar_rows = Vec::new();
    for (w, b) in layer.weights.iter().zip(&layer.bias) {
        let hwc: Vec<f32> = (0..flat)
            .map(|k| w[(k % inputs) * pixels + k / inputs])
            .collect();
        let (q, s_w) = symmetric(&hwc, fc1.max_weight);
        fc1.rows.push(q);
        let ratio = f64::from(s_in) * f64::from(s_w) / f64::from(s_hidden);
        fc1.bias
            .push((f64::from(*b) / (f64::from(s_in) * f64::from(s_w))).round() as i32);
        fc1.requant.push(requant("fc1", ratio)?);
        let folded: Vec<f32> = w[flat..]
            .iter()
            .zip(&scalar_q)
            .map(|(w, (s, _))| w * s)
            .collect();
        scalar_rows.push(symmetric(&folded, fc1.max_weight));
    }
    for (q, s_w) in scalar_rows {
        fc1.scalar_rows.push(q);
        fc1.scalar_requant.push(requant(
            "fc1 (scalars)",
            f64::from(s_w) / f64::from(s_hidden),
        )?);
    }
    // fc2: Q = acc·(s_hidden·s_w).
    let layer = &net.layers[4];
    let mut fc2 = Fc2 {
        rows: Vec::new(),
        max_weight: FC2_WIDTH.max_weight(),
        bias: Vec::new(),
        scale: Vec::new(),
    };
    for (w, b) in layer.weights.iter().zip(&layer.bias) {
        let (q, s_w) = symmetric(w, fc2.max_weight);
        fc2.rows.push(q);
        fc2.bias
            .push((f64::from(*b) / (f64::from(s_hidden) * f64::from(s_w))).round() as i32);
        fc2.scale.push(s_hidden * s_w);
    }
    Ok(Quantized {
        header: h,
        convs: t,
        fc1,
        fc2,
        teacher,
    })
}

/// Picks `n` self-test states greedily, each adding the most units (input
/// cells, activations) not yet non-zero in the states picked before, so that
/// together they exercise as many weights as possible.
fn pick_self_tests(net: &FoldedNet, calibration: &[NetworkInput], n: usize) -> Vec<NetworkInput> {
    let stride = (calibration.len() / SELF_TEST_CANDIDATES).max(1);
    let candidates: Vec<(&NetworkInput, Vec<bool>)> = calibration
        .iter()
        .step_by(stride)
        .map(|obs| {
            let mut active: Vec<bool> = obs.iter().map(|v| *v != 0.0).collect();
            for tensor in net.forward(obs) {
                active.extend(tensor.iter().map(|v| *v > 0.0));
            }
            (obs, active)
        })
        .collect();
    let mut covered = vec![false; candidates.first().map_or(0, |c| c.1.len())];
    let mut picked: Vec<usize> = Vec::new();
    while picked.len() < n.min(candidates.len()) {
        let gain = |a: &[bool]| a.iter().zip(&covered).filter(|(a, c)| **a && !**c).count();
        let best = (0..candidates.len())
            .filter(|i| !picked.contains(i))
            .max_by_key(|&i| (gain(&candidates[i].1), std::cmp::Reverse(i)))
            .unwrap_or(0);
        for (c, a) in covered.iter_mut().zip(&candidates[best].1) {
            *c |= *a;
        }
        picked.push(best);
    }
    picked.into_iter().map(|i| *candidates[i].0).collect()
}

/// The integer activations the device computes for each state, as
/// [`rounding`](crate::learn::rounding) needs them: fc1's two inputs.
fn activations(model_bytes: &[u8], states: &[(NetworkInput, ActionMask)]) -> Result<Activations> {
    use firmware_core::qnet::kernels::lanes;
    use firmware_core::qnet::{Probe, Stage};
    /// Collects the words of conv2's output and of the scalars.
    #[derive(Default)]
    struct Capture {
        conv2: Vec<u32>,
        scalars: Vec<u32>,
    }
    impl Probe for Capture {
        fn stage(&mut self, stage: Stage, words: &[u32]) {
            match stage {
                Stage::Conv(2) => self.conv2 = words.to_vec(),
                Stage::Scalars => self.scalars = words.to_vec(),
                _ => {}
            }
        }
    }
    let aligned = crate::policy::model_bytes::ModelBytes::new(model_bytes);
    let model =
        Model::parse(aligned.as_bytes()).map_err(|e| anyhow!("model does not parse: {e}"))?;
    let net = QNet::new(model);
    let mut arena = Arena::new();
    let lanes_of = |words: &[u32]| -> Vec<i32> {
        words
            .iter()
            .flat_map(|w| <[i32; 2]>::from(lanes(*w)))
            .collect()
    };
    let mut out = Activations {
        x: Vec::new(),
        s: Vec::new(),
    };
    for (obs, _) in states {
        let mut c = Capture::default();
        net.forward_probed(obs, &mut arena, &mut c);
        out.x.push(lanes_of(&c.conv2));
        out.s.push(lanes_of(&c.scalars));
    }
    Ok(out)
}

/// How the export rounds fc1's and fc2's weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightRounding {
    /// Each to its nearest step.
    Nearest,
    /// Nearest, then adaptively on the calibration states
    /// ([`crate::learn::rounding`]): what `sim-host export` writes.
    Adaptive,
}

/// The `.tfdq` bytes of `net`, calibrated on `calibration` states (their
/// observations and safety masks, encoded with `estimate`, which the file
/// records), with [`MIN_SELF_TESTS`] self-test vectors drawn from them,
/// fc1 and fc2 rounded by `rounding`. Also returns the agreement with the
/// f32 network on the calibration states before and after the adaptive
/// rounding (equal for [`WeightRounding::Nearest`]).
pub fn quantize(
    net: &FoldedNet,
    calibration: &[(NetworkInput, ActionMask)],
    estimate: TargetEstimate,
    rounding: WeightRounding,
) -> Result<(Vec<u8>, (f64, f64))> {
    if calibration.len() < MIN_SELF_TESTS {
        bail!(
            "{} calibration observations: at least {MIN_SELF_TESTS} are needed",
            calibration.len()
        );
    }
    let observations: Vec<NetworkInput> = calibration.iter().map(|(o, _)| *o).collect();
    let self_tests = pick_self_tests(net, &observations, MIN_SELF_TESTS);
    let Quantized {
        header,
        convs,
        mut fc1,
        mut fc2,
        teacher,
    } = quantize_layers(net, &observations, self_tests.len(), estimate)?;
    let tensors = |fc1: &Fc1, fc2: &Fc2| {
        let mut t = convs.clone();
        t.extend(fc1_bytes(fc1));
        t.extend(fc2_bytes(fc2));
        t
    };
    // Adaptive rounding on the device's own activations of the calibration
    // states (self-test digests still zero: parsing does not run them).
    let mut draft = header.clone();
    draft.extend(std::iter::repeat_n(0u8, self_tests.len() * SELF_TEST_LEN));
    draft.extend(tensors(&fc1, &fc2));
    draft.extend(crc32(&draft).to_le_bytes());
    let acts = activations(&draft, calibration)?;
    let masks: Vec<ActionMask> = calibration.iter().map(|(_, m)| *m).collect();
    let targets = Targets::new(&teacher, &masks);
    let before = rounding::agreement(&fc1, &fc2, &acts, &targets);
    if rounding == WeightRounding::Adaptive {
        rounding::refine_fc2(&mut fc2, &fc1, &acts, &targets);
        rounding::refine_fc1(&mut fc1, &fc2, &acts, &targets);
        rounding::refine_fc2(&mut fc2, &fc1, &acts, &targets);
    }
    let agreement = (before, rounding::agreement(&fc1, &fc2, &acts, &targets));
    let mut bytes = header;
    for state in &self_tests {
        for v in state {
            push_f32(&mut bytes, *v);
        }
        push_i32(&mut bytes, 0); // the digest, below
    }
    bytes.extend(tensors(&fc1, &fc2));
    bytes.extend_from_slice(&[0u8; 4]);
    seal(&mut bytes)?;
    Ok((bytes, agreement))
}

/// Writes the header and layer digests, the self-test vectors' digests and
/// the CRC of a laid-out file: what firmware-core's code computes on it
/// (the code that runs on the target).
fn seal(bytes: &mut [u8]) -> Result<()> {
    write_crc(bytes)?;
    let (header_digest, layer_digests, vectors): (_, _, Vec<u32>) = {
        let aligned = crate::policy::model_bytes::ModelBytes::new(bytes);
        let model = Model::parse(aligned.as_bytes())
            .map_err(|e| anyhow!("the laid-out model does not parse: {e}"))?;
        let net = QNet::new(model);
        let mut arena = Arena::new();
        let mut input = [0.0f32; OBSERVATION_LEN];
        let mut vectors = Vec::new();
        for n in 0..model.self_test_count() {
            if model.self_test(n, &mut input).is_some() {
                vectors.push(net.forward_digest(&input, &mut arena).1);
            }
        }
        (model.header_digest(), net.layer_digests(), vectors)
    };
    bytes[field::HEADER_DIGEST].copy_from_slice(&header_digest.to_le_bytes());
    for (i, d) in layer_digests.iter().enumerate() {
        let at = field::LAYER_DIGESTS.start + 4 * i;
        bytes[at..at + 4].copy_from_slice(&d.to_le_bytes());
    }
    for (i, d) in vectors.iter().enumerate() {
        let at = HEADER_LEN + i * SELF_TEST_LEN + 4 * OBSERVATION_LEN;
        bytes[at..at + 4].copy_from_slice(&d.to_le_bytes());
    }
    write_crc(bytes)
}

/// Writes the CRC-32 of everything before a file's last four bytes into them.
fn write_crc(bytes: &mut [u8]) -> Result<()> {
    let crc_at = bytes.len().checked_sub(4).context("too short for a CRC")?;
    let crc = crc32(&bytes[..crc_at]);
    bytes[crc_at..].copy_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// Format 4's hidden activations: 8 bits.
const FORMAT_4_RELU_MAX: u32 = 255;

/// Format 4's header ends where the ReLU range goes.
const FORMAT_4_HEADER_LEN: usize = field::RELU_MAX.start;

/// Format 5's header ends where the header digest goes.
const FORMAT_5_HEADER_LEN: usize = field::HEADER_DIGEST.start;

/// A file body (no CRC) with its first `header` bytes copied and the
/// weights of the layers formats 5 and 6 store as int16 (all but conv1,
/// conv2) passed through `convert`; those weights take `wide_bytes` bytes
/// each in `body` (1 in format 4, 2 from format 5). The sections are found
/// from the shape fields, which formats 4 to 6 keep at the same offsets.
fn rewrite_wide_layers(
    body: &[u8],
    header: usize,
    wide_bytes: usize,
    convert: impl Fn(&[u8]) -> Vec<u8>,
) -> Result<Vec<u8>> {
    let u16_at = |f: &field::Field| -> Result<usize> {
        let b = body.get(f.clone()).context("the header is truncated")?;
        Ok(usize::from(u16::from_le_bytes([b[0], b[1]])))
    };
    let byte_at = |at: usize| body.get(at).copied().map(usize::from);
    let tests = byte_at(field::SELF_TESTS).context("the header is truncated")?;
    let mut out = body
        .get(..header + tests * SELF_TEST_LEN)
        .context("the file is shorter than its self-tests")?
        .to_vec();
    let mut at = out.len();
    let mut take = |n: usize| -> Result<&[u8]> {
        let section = body
            .get(at..at + n)
            .context("the file is shorter than its layers")?;
        at += n;
        Ok(section)
    };
    // Every layer's (weights, their width, record words), in file order:
    // fc1's parts have the convolutions' records and records without bias,
    // fc2's are (bias, Q scale).
    let mut layers = Vec::new();
    let (mut inputs, mut side) = (GRID_CHANNELS, GRID_SIZE);
    for (i, width) in CONV_WIDTHS.into_iter().enumerate() {
        let outputs = u16_at(&field::CONV_CHANNELS[i])?;
        let stride = byte_at(field::STRIDES[i]).filter(|s| *s > 0);
        let shape = ConvShape {
            inputs,
            outputs,
            in_side: side,
            stride: stride.context("a convolution's stride is 0")?,
        };
        layers.push((
            outputs * shape.filter_len(),
            width,
            outputs * CHANNEL_RECORD,
        ));
        side = shape.out_side();
        inputs = outputs;
    }
    let hidden = u16_at(&field::HIDDEN)?;
    layers.extend([
        (
            side * side * inputs * hidden,
            FC1_WIDTH,
            hidden * CHANNEL_RECORD,
        ),
        (SCALARS * hidden, FC1_WIDTH, hidden * REQUANT_RECORD),
        (hidden * OUTPUTS, FC2_WIDTH, OUTPUTS * 2),
    ]);
    for (weights, width, records) in layers {
        let bytes = match width {
            WeightWidth::Int8 => take(weights)?.to_vec(),
            WeightWidth::Int16 => convert(take(weights * wide_bytes)?),
        };
        out.extend(bytes);
        out.extend(take(4 * records)?);
    }
    if at != body.len() {
        bail!("the file has bytes after its layers: it is damaged, re-export it");
    }
    Ok(out)
}

/// int8 weights as format 4 stores them (fours [`INTERLEAVE`]d) written as
/// int16 (fours as two lane pairs): the same values.
fn widened(int8: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(2 * int8.len());
    for four in int8.chunks(4) {
        for &i in &[0, 1, 2, 3] {
            let w = four.get(INTERLEAVE[i]).copied().unwrap_or(0) as i8;
            out.extend(i16::from(w).to_le_bytes());
        }
    }
    out
}

/// The self-test digests of a body (no CRC) with `header` bytes of header.
fn self_test_digests(body: &[u8], header: usize) -> Vec<[u8; 4]> {
    let tests = body.get(field::SELF_TESTS).copied().map_or(0, usize::from);
    (0..tests)
        .filter_map(|i| {
            let at = header + i * SELF_TEST_LEN + 4 * OBSERVATION_LEN;
            body.get(at..at + 4).and_then(|d| d.try_into().ok())
        })
        .collect()
}

/// The format this build writes of a format 2 to 5 file, computing the
/// same network bit for bit: the target estimate field added to formats 2
/// and 3 (those networks use the last sighting), the ReLU range 255 to
/// formats 2 to 4 (their 8-bit activations), their int8 weights of every
/// layer but conv1 and conv2 written as int16, the header digest added,
/// every digest recomputed (format 2 digested every accumulator). For
/// formats 3 to 5 every self-test digest must come out as it was: the proof
/// that the new file computes what the old one did. A file whose CRC does
/// not match is refused, not resealed. Returns the bytes and the old
/// format.
pub fn upgrade(old: &[u8]) -> Result<(Vec<u8>, u16)> {
    let version = old
        .get(field::VERSION)
        .map(|v| u16::from_le_bytes([v[0], v[1]]))
        .filter(|_| old.get(field::MAGIC) == Some(&MAGIC[..]))
        .context("not a .tfdq model file")?;
    if !matches!(version, 2..=5) {
        bail!("model format {version}: only format 2 to 5 files upgrade (format {FORMAT_VERSION} is current; format 1 needs `sim-host export`)");
    }
    let crc_at = old.len().checked_sub(4).context("truncated")?;
    let old_header_len = match version {
        2 | 3 => field::TARGET_ESTIMATE.start,
        4 => FORMAT_4_HEADER_LEN,
        _ => FORMAT_5_HEADER_LEN,
    };
    if crc_at < old_header_len {
        bail!("the file is shorter than its header: it is damaged, re-export it");
    }
    if crc32(&old[..crc_at]).to_le_bytes() != old[crc_at..] {
        bail!("the file's CRC does not match: it is damaged, re-export it");
    }
    let format_5 = if version == 5 {
        old[..crc_at].to_vec()
    } else {
        let format_4 = if version == 4 {
            old[..crc_at].to_vec()
        } else {
            // Formats 2 and 3 end their header where the target estimate goes.
            let (header, rest) = old[..crc_at].split_at(field::TARGET_ESTIMATE.start);
            let mut bytes = header.to_vec();
            bytes.extend(TargetEstimate::LastSighting.code().to_le_bytes());
            bytes.extend_from_slice(rest);
            bytes
        };
        let mut bytes = rewrite_wide_layers(&format_4, FORMAT_4_HEADER_LEN, 1, widened)?;
        bytes.splice(
            FORMAT_4_HEADER_LEN..FORMAT_4_HEADER_LEN,
            FORMAT_4_RELU_MAX.to_le_bytes(),
        );
        bytes
    };
    let mut bytes = format_5;
    bytes.splice(FORMAT_5_HEADER_LEN..FORMAT_5_HEADER_LEN, [0u8; 4]);
    bytes[field::VERSION].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes[field::HEADER_LEN].copy_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    bytes.extend_from_slice(&[0u8; 4]);
    seal(&mut bytes)?;
    if version >= 3
        && self_test_digests(&bytes, HEADER_LEN)
            != self_test_digests(&old[..crc_at], old_header_len)
    {
        bail!("the upgraded file does not reproduce the old file's self-tests: this build computes another network");
    }
    Ok((bytes, version))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped specialist, a network of the last sighting.
    fn specialist() -> Vec<u8> {
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../models/specialist-n3.tfdq"
        ))
        .expect("the shipped specialist")
    }

    /// int16 weights within int8, written as format 4 stores them.
    fn narrowed(int16: &[u8]) -> Vec<u8> {
        let values: Vec<i8> = int16
            .chunks(2)
            .map(|b| i16::from_le_bytes([b[0], b[1]]) as i8)
            .collect();
        values
            .chunks(4)
            .flat_map(|four| INTERLEAVE.map(|i| four[i] as u8))
            .collect()
    }

    /// A current file of the last sighting with int8-valued weights as
    /// format `version` (2 to 5) wrote it: the same network and states, no
    /// header digest, for 2 to 4 int8 weights and no ReLU range (and for 2
    /// and 3 no target estimate) field, format 2 with other digests, its
    /// own CRC.
    fn as_old_format(current: &[u8], version: u16) -> Vec<u8> {
        let body = &current[..current.len() - 4];
        let mut bytes = if version == 5 {
            body.to_vec()
        } else {
            rewrite_wide_layers(body, HEADER_LEN, 2, narrowed).unwrap()
        };
        bytes.drain(field::HEADER_DIGEST);
        let mut header_len = FORMAT_5_HEADER_LEN;
        if version < 5 {
            bytes.drain(field::RELU_MAX);
            header_len = FORMAT_4_HEADER_LEN;
        }
        if version < 4 {
            bytes.drain(field::TARGET_ESTIMATE);
            header_len = field::TARGET_ESTIMATE.start;
        }
        bytes[field::VERSION].copy_from_slice(&version.to_le_bytes());
        bytes[field::HEADER_LEN].copy_from_slice(&(header_len as u16).to_le_bytes());
        if version == 2 {
            bytes[field::LAYER_DIGESTS].fill(0xAB);
        }
        bytes.extend_from_slice(&[0u8; 4]);
        write_crc(&mut bytes).unwrap();
        bytes
    }

    #[test]
    fn format_2_to_5_files_upgrade_to_the_current_file_of_the_same_network() {
        let current = specialist();
        for version in [2, 3, 4, 5] {
            let old = as_old_format(&current, version);
            assert_eq!(upgrade(&old).unwrap(), (current.clone(), version));
        }
    }

    #[test]
    fn an_upgrade_that_would_change_the_network_is_refused() {
        for (version, header_len) in [(4, FORMAT_4_HEADER_LEN), (5, FORMAT_5_HEADER_LEN)] {
            let mut old = as_old_format(&specialist(), version);
            // A self-test digest the old file's network does not give.
            let at = header_len + 4 * OBSERVATION_LEN;
            old[at] ^= 1;
            write_crc(&mut old).unwrap();
            let msg = format!("{:#}", upgrade(&old).unwrap_err());
            assert!(msg.contains("does not reproduce"), "{msg}");
        }
    }

    #[test]
    fn upgrade_refuses_current_damaged_and_foreign_files() {
        let current = specialist();
        let msg = |r: Result<(Vec<u8>, u16)>| format!("{:#}", r.unwrap_err());
        assert!(msg(upgrade(&current)).contains("only format 2 to 5"));
        let mut damaged = as_old_format(&current, 3);
        damaged[HEADER_LEN + 100] ^= 1;
        assert!(msg(upgrade(&damaged)).contains("CRC"));
        assert!(msg(upgrade(b"PK\x03\x04")).contains("not a .tfdq"));
        let mut short = MAGIC.to_vec();
        short.extend(3u16.to_le_bytes());
        short.extend([0; 8]);
        assert!(msg(upgrade(&short)).contains("shorter than its header"));
    }
}
