//! Export of a trained network to the int8 `.tfdq` file firmware-core runs.
//!
//! 1. Fold each batch norm into its convolution:
//!    `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`.
//! 2. Calibrate: run the folded f32 network on recorded observations and
//!    keep each tensor's range (the input grid; every layer's output; the
//!    last convolution's output together with the scalars, which share its
//!    quantization to form the first fully connected layer's input).
//! 3. Quantize TFLite style: activations asymmetric per tensor, weights
//!    symmetric per output channel (±127), biases int32 at `s_in·s_w`,
//!    requantization multipliers in Q31 with a shift.
//! 4. Write the file with a self-test vector whose expected Q-values come
//!    from firmware-core's own kernels (the code that runs on the target),
//!    then the CRC.

use crate::qnet::{BN_EPS, CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
use anyhow::{anyhow, bail, Context, Result};
use candle_core::{Device, Tensor};
use firmware_core::model::{crc32, Model, FORMAT_VERSION, HEADER_LEN, MAGIC, SELF_TEST_OFFSET};
use firmware_core::observe::{
    NetworkInput, GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS,
};
use firmware_core::qnet::kernels::requant_of;
use firmware_core::qnet::{Arena, QNet};
use std::collections::HashMap;
use std::path::Path;

/// One layer in f32 with batch norm folded: weights `[out][in·k]`, biases.
#[derive(Clone, Debug)]
pub struct FoldedLayer {
    /// Weights, row per output.
    pub weights: Vec<Vec<f32>>,
    /// Biases.
    pub bias: Vec<f32>,
}

/// The folded f32 network: three convolutions then two fully connected.
#[derive(Clone, Debug)]
pub struct FoldedNet {
    /// Layers in order.
    pub layers: Vec<FoldedLayer>,
}

fn tensor(map: &HashMap<String, Tensor>, name: &str) -> Result<Vec<f32>> {
    map.get(name)
        .ok_or_else(|| anyhow!("checkpoint has no tensor {name}"))?
        .flatten_all()?
        .to_vec1::<f32>()
        .with_context(|| format!("tensor {name}"))
}

impl FoldedNet {
    /// Reads a checkpoint and folds its batch norms.
    pub fn load(path: &Path) -> Result<Self> {
        let map = candle_core::safetensors::load(path, &Device::Cpu)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut layers = Vec::new();
        let mut inputs = GRID_CHANNELS;
        for (i, &out) in CONV_CHANNELS.iter().enumerate() {
            let w = tensor(&map, &format!("conv{i}.weight"))?;
            let b = tensor(&map, &format!("conv{i}.bias"))?;
            let g = tensor(&map, &format!("bn{i}.weight"))?;
            let beta = tensor(&map, &format!("bn{i}.bias"))?;
            let mean = tensor(&map, &format!("bn{i}.running_mean"))?;
            let var = tensor(&map, &format!("bn{i}.running_var"))?;
            let k = inputs * 9;
            if w.len() != out * k || [&b, &g, &beta, &mean, &var].iter().any(|t| t.len() != out) {
                bail!("layer conv{i} has the wrong shape for this network");
            }
            let mut weights = Vec::new();
            let mut bias = Vec::new();
            for o in 0..out {
                let factor = g[o] / (var[o] + BN_EPS as f32).sqrt();
                weights.push(w[o * k..(o + 1) * k].iter().map(|v| v * factor).collect());
                bias.push((b[o] - mean[o]) * factor + beta[o]);
            }
            layers.push(FoldedLayer { weights, bias });
            inputs = out;
        }
        for (name, outs) in [("fc1", HIDDEN), ("fc2", OUTPUTS)] {
            let w = tensor(&map, &format!("{name}.weight"))?;
            let bias = tensor(&map, &format!("{name}.bias"))?;
            if bias.len() != outs || w.len() % outs != 0 {
                bail!("layer {name} has the wrong shape for this network");
            }
            let k = w.len() / outs;
            layers.push(FoldedLayer {
                weights: (0..outs).map(|o| w[o * k..(o + 1) * k].to_vec()).collect(),
                bias,
            });
        }
        Ok(Self { layers })
    }

    /// Every tensor of a forward pass: input grid, the three convolution
    /// outputs (after ReLU), fc1's output (after ReLU), and the Q-values.
    pub fn forward(&self, input: &NetworkInput) -> Vec<Vec<f32>> {
        let mut tensors = vec![input[..GRID_LEN].to_vec()];
        let mut x = input[..GRID_LEN].to_vec();
        let mut channels = GRID_CHANNELS;
        let mut side = GRID_SIZE;
        for (layer, &stride) in self.layers.iter().zip(&CONV_STRIDES) {
            let out_side = (side + 2 - 3) / stride + 1;
            let mut y = vec![0.0f32; layer.bias.len() * out_side * out_side];
            for (o, (w, b)) in layer.weights.iter().zip(&layer.bias).enumerate() {
                for oy in 0..out_side {
                    for ox in 0..out_side {
                        let mut acc = *b;
                        for c in 0..channels {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let iy = (oy * stride + ky) as isize - 1;
                                    let ix = (ox * stride + kx) as isize - 1;
                                    if iy < 0
                                        || ix < 0
                                        || iy >= side as isize
                                        || ix >= side as isize
                                    {
                                        continue;
                                    }
                                    let v = x[(c * side + iy as usize) * side + ix as usize];
                                    acc += v * w[c * 9 + ky * 3 + kx];
                                }
                            }
                        }
                        y[(o * out_side + oy) * out_side + ox] = acc.max(0.0);
                    }
                }
            }
            tensors.push(y.clone());
            x = y;
            channels = layer.bias.len();
            side = out_side;
        }
        x.extend_from_slice(&input[GRID_LEN..]);
        for (i, layer) in self.layers[3..].iter().enumerate() {
            let y: Vec<f32> = layer
                .weights
                .iter()
                .zip(&layer.bias)
                .map(|(w, b)| {
                    let v = b + w.iter().zip(&x).map(|(a, b)| a * b).sum::<f32>();
                    if i == 0 {
                        v.max(0.0)
                    } else {
                        v
                    }
                })
                .collect();
            tensors.push(y.clone());
            x = y;
        }
        tensors
    }

    /// Q-values.
    pub fn q_values(&self, input: &NetworkInput) -> Vec<f32> {
        self.forward(input).pop().unwrap_or_default()
    }
}

/// Quantile of each activation's calibration values taken as its maximum.
pub const CALIBRATION_QUANTILE: f64 = 0.9999;

/// Asymmetric int8 parameters covering `[lo, hi]` (always including 0).
fn asymmetric(lo: f32, hi: f32) -> (f32, i32) {
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    let scale = ((hi - lo) / 255.0).max(1e-8);
    let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
    (scale, zp)
}

fn push_i32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn push_f32(out: &mut Vec<u8>, v: f32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// The `.tfdq` bytes of `net`, calibrated on `calibration` observations.
pub fn quantize(net: &FoldedNet, calibration: &[NetworkInput]) -> Result<Vec<u8>> {
    if calibration.is_empty() {
        bail!("no calibration observations");
    }
    // Ranges: input grid, conv0, conv1, conv2 ∪ scalars, fc1. Activations
    // clip at the CALIBRATION_QUANTILE of their values: a rare outlier would
    // otherwise coarsen every other value's step; the scalars keep their
    // full range.
    let mut values: [Vec<f32>; 5] = Default::default();
    let mut scalars = (f32::MAX, f32::MIN);
    for obs in calibration {
        for (v, t) in values.iter_mut().zip(net.forward(obs)) {
            v.extend(t);
        }
        for &v in &obs[GRID_LEN..] {
            scalars = (scalars.0.min(v), scalars.1.max(v));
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
    ranges[3] = (ranges[3].0.min(scalars.0), ranges[3].1.max(scalars.1));
    let (input_scale, input_zp) = asymmetric(ranges[0].0, ranges[0].1);
    let out_q: Vec<(f32, i32)> = ranges[1..].iter().map(|r| asymmetric(r.0, r.1)).collect();

    let mut bytes = Vec::new();
    bytes.extend_from_slice(&MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    for v in [GRID_CHANNELS, GRID_SIZE, SCALARS, OUTPUTS] {
        bytes.extend_from_slice(&(v as u16).to_le_bytes());
    }
    for v in [CONV_CHANNELS[0], CONV_CHANNELS[1], CONV_CHANNELS[2], HIDDEN] {
        bytes.extend_from_slice(&(v as u16).to_le_bytes());
    }
    bytes.extend_from_slice(&[
        CONV_STRIDES[0] as u8,
        CONV_STRIDES[1] as u8,
        CONV_STRIDES[2] as u8,
        0,
    ]);
    push_f32(&mut bytes, input_scale);
    push_i32(&mut bytes, input_zp);
    // Per layer: zero point, act min, act max, scale. ReLU layers clamp at
    // the real zero; fc2's outputs stay int32 (its entry is unused).
    for &(scale, zp) in &out_q {
        push_i32(&mut bytes, zp);
        push_i32(&mut bytes, zp);
        push_i32(&mut bytes, 127);
        push_f32(&mut bytes, scale);
    }
    for v in [0, -128, 127] {
        push_i32(&mut bytes, v);
    }
    push_f32(&mut bytes, 1.0);

    // Input scale of each layer: the input grid, then each layer's output.
    let in_scales = [input_scale, out_q[0].0, out_q[1].0, out_q[2].0, out_q[3].0];
    let mut tensors = Vec::new();
    let mut q_scales = Vec::new();
    for (i, layer) in net.layers.iter().enumerate() {
        let s_in = in_scales[i];
        let mut weights = Vec::new();
        let (mut bias, mut mult, mut shift) = (Vec::new(), Vec::new(), Vec::new());
        for (w, b) in layer.weights.iter().zip(&layer.bias) {
            let max = w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let s_w = (max / 127.0).max(1e-10);
            weights.extend(
                w.iter()
                    .map(|v| (v / s_w).round().clamp(-127.0, 127.0) as i8 as u8),
            );
            bias.push((f64::from(*b) / (f64::from(s_in) * f64::from(s_w))).round() as i32);
            if i < 4 {
                let r = requant_of(f64::from(s_in) * f64::from(s_w) / f64::from(out_q[i].0))
                    .ok_or_else(|| anyhow!("layer {i}: requantization ratio out of range"))?;
                mult.push(r.multiplier);
                shift.push(r.shift);
            } else {
                mult.push(0);
                shift.push(0);
                q_scales.push(s_in * s_w);
            }
        }
        tensors.extend(weights);
        for v in bias.into_iter().chain(mult).chain(shift) {
            push_i32(&mut tensors, v);
        }
    }
    for s in &q_scales {
        push_f32(&mut bytes, *s);
    }
    if bytes.len() != HEADER_LEN {
        bail!("header is {} bytes, expected {HEADER_LEN}", bytes.len());
    }
    let self_test = &calibration[calibration.len() / 2];
    for v in self_test {
        push_f32(&mut bytes, *v);
    }
    let expected_at = bytes.len();
    bytes.extend_from_slice(&[0u8; 4 * OUTPUTS]);
    bytes.extend_from_slice(&tensors);
    bytes.extend_from_slice(&[0u8; 4]);

    // The expected Q-values are what firmware-core's kernels compute.
    let seal = |bytes: &mut Vec<u8>| {
        let n = bytes.len() - 4;
        let crc = crc32(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    };
    seal(&mut bytes);
    let q = {
        let model =
            Model::parse(&bytes).map_err(|e| anyhow!("exported model does not parse: {e:?}"))?;
        QNet::new(model).forward(self_test, &mut Arena::new())
    };
    for (i, v) in q.iter().enumerate() {
        bytes[expected_at + 4 * i..expected_at + 4 * i + 4]
            .copy_from_slice(&v.to_bits().to_le_bytes());
    }
    seal(&mut bytes);
    debug_assert_eq!(expected_at, SELF_TEST_OFFSET + 4 * OBSERVATION_LEN);
    Ok(bytes)
}
