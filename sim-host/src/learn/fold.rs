//! Step 1 of the export: batch norm folded into each convolution,
//! `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`, and the folded network
//! run in plain f32 (the reference the quantization calibrates against).

use crate::net::tensor_file::{self, Tensor};
use crate::policy::qnet::{BN_EPS, CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
use anyhow::{anyhow, bail, Result};
use firmware_core::observe::{NetworkInput, GRID_CHANNELS, GRID_LEN, GRID_SIZE};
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
        .map(|t| t.values.clone())
        .ok_or_else(|| anyhow!("checkpoint has no tensor {name}"))
}

impl FoldedNet {
    /// Reads a checkpoint and folds its batch norms.
    pub fn load(path: &Path) -> Result<Self> {
        let map = tensor_file::load(path)?;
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
            let y = conv_relu(&x, channels, side, stride, &layer.weights, &layer.bias);
            tensors.push(y.clone());
            x = y;
            channels = layer.bias.len();
            side = (side - 1) / stride + 1;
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

/// A 3×3 convolution with padding 1 and ReLU of the CHW tensor `x`
/// (`channels` planes of `side`²): weights a row `[c][ky][kx]` per output
/// channel. The output side is `(side − 1)/stride + 1`.
pub fn conv_relu(
    x: &[f32],
    channels: usize,
    side: usize,
    stride: usize,
    weights: &[Vec<f32>],
    bias: &[f32],
) -> Vec<f32> {
    let out_side = (side - 1) / stride + 1;
    let mut y = vec![0.0f32; bias.len() * out_side * out_side];
    for (o, (w, b)) in weights.iter().zip(bias).enumerate() {
        for oy in 0..out_side {
            for ox in 0..out_side {
                let mut acc = *b;
                for c in 0..channels {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            // In the padded frame: row and column 0 are the border.
                            let (iy, ix) = (oy * stride + ky, ox * stride + kx);
                            if iy == 0 || ix == 0 || iy > side || ix > side {
                                continue;
                            }
                            let v = x[(c * side + iy - 1) * side + ix - 1];
                            acc += v * w[c * 9 + ky * 3 + kx];
                        }
                    }
                }
                y[(o * out_side + oy) * out_side + ox] = acc.max(0.0);
            }
        }
    }
    y
}
