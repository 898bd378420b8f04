//! candle's version of the Q-network ([`crate::policy::qnet`]'s shape):
//! candle-nn's layers, with batch norm's running statistics in the
//! `VarMap` (it shares the map's variables, so one safetensors file holds
//! the whole network). The reference the hand-written passes of
//! [`crate::net`] are held to; built with the `reference` feature only, so
//! the command line's build does not compile candle.

use crate::net::tensor_file::Tensor as FileTensor;
use crate::net::Weights;
use crate::policy::qnet::{
    fc_inputs, BN_EPS, BN_MOMENTUM, CONV_CHANNELS, CONV_STRIDES, HIDDEN, KERNEL, OUTPUTS,
};
use candle_core::{DType, Device, Module, ModuleT, Result, Tensor, D};
use candle_nn::{
    batch_norm, conv2d, linear, BatchNorm, BatchNormConfig, Conv2dConfig, Linear, VarBuilder,
    VarMap,
};
use firmware_core::observe::{GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN, SCALARS};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Draws every random variable of `varmap` from `rng`, in name order, with
/// candle-nn's distributions (PyTorch's): weights of rank ≥ 2 (convolutions,
/// linear layers) Kaiming-normal, `N(0, 2/fan_in)`; their biases uniform in
/// `±1/√inputs`, `inputs` being the weight's second dimension (candle-nn
/// uses the input channels, not the fan-in, for a convolution's bias).
/// Batch-norm scales, shifts and running statistics keep their constants.
pub fn initialize(varmap: &VarMap, rng: &mut ChaCha8Rng) -> Result<()> {
    let vars = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned var map".into()))?;
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let weight_dims = |layer: &str| {
        vars.get(&format!("{layer}.weight"))
            .map(|w| w.dims().to_vec())
            .filter(|dims| dims.len() >= 2)
    };
    for name in names {
        let Some((layer, field)) = name.rsplit_once('.') else {
            continue;
        };
        let (Some(dims), Some(var)) = (weight_dims(layer), vars.get(name)) else {
            continue;
        };
        let count = var.elem_count();
        let values: Vec<f32> = match field {
            "weight" => {
                let fan_in: usize = dims.iter().skip(1).product();
                let normal = Normal::new(0.0, (2.0 / fan_in as f64).sqrt())
                    .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                (0..count).map(|_| normal.sample(rng) as f32).collect()
            }
            "bias" => {
                let bound = 1.0 / (dims[1] as f64).sqrt();
                (0..count)
                    .map(|_| rng.random_range(-bound..bound) as f32)
                    .collect()
            }
            _ => continue,
        };
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// A 3×3 convolution with padding 1, computed as an index gather (im2col)
/// and one matrix product, so that candle's autodiff runs through
/// `index_select` and `matmul`. Its weights have the layout of candle-nn's
/// `Conv2d` (`[out][in][ky][kx]`) and give the same outputs (a test checks
/// it); candle's own `conv2d` backward took twice as long.
#[derive(Clone, Debug)]
pub struct Conv3x3 {
    weight: Tensor,
    bias: Tensor,
    /// Gather indices into the padded input, `[out position][ky·3 + kx]`.
    gather: Tensor,
    in_side: usize,
    out_side: usize,
}

impl Conv3x3 {
    fn new(
        inputs: usize,
        outputs: usize,
        in_side: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let reference = conv2d(
            inputs,
            outputs,
            KERNEL,
            Conv2dConfig {
                padding: 1,
                stride,
                ..Default::default()
            },
            vb,
        )?;
        let out_side = (in_side + 2 - KERNEL) / stride + 1;
        let padded = in_side + 2;
        let mut index = Vec::with_capacity(out_side * out_side * KERNEL * KERNEL);
        for oy in 0..out_side {
            for ox in 0..out_side {
                for ky in 0..KERNEL {
                    for kx in 0..KERNEL {
                        index.push(((oy * stride + ky) * padded + ox * stride + kx) as u32);
                    }
                }
            }
        }
        let gather = Tensor::from_vec(
            index,
            out_side * out_side * KERNEL * KERNEL,
            reference.weight().device(),
        )?;
        Ok(Self {
            weight: reference.weight().clone(),
            bias: reference
                .bias()
                .cloned()
                .ok_or_else(|| candle_core::Error::Msg("convolution without bias".into()))?,
            gather,
            in_side,
            out_side,
        })
    }
}

impl Module for Conv3x3 {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (batch, channels, _, _) = x.dims4()?;
        let positions = self.out_side * self.out_side;
        let taps = KERNEL * KERNEL;
        let padded = self.in_side + 2;
        let columns = x
            .pad_with_zeros(2, 1, 1)?
            .pad_with_zeros(3, 1, 1)?
            .reshape((batch, channels, padded * padded))?
            .index_select(&self.gather, 2)?
            .reshape((batch, channels, positions, taps))?
            .permute((0, 2, 1, 3))?
            .reshape((batch * positions, channels * taps))?;
        let outputs = self.weight.dim(0)?;
        let w = self.weight.reshape((outputs, channels * taps))?;
        columns
            .matmul(&w.t()?)?
            .broadcast_add(&self.bias)?
            .reshape((batch, positions, outputs))?
            .permute((0, 2, 1))?
            .reshape((batch, outputs, self.out_side, self.out_side))
    }
}

/// The Q-network.
#[derive(Clone, Debug)]
pub struct QNet {
    convs: [Conv3x3; 3],
    norms: [BatchNorm; 3],
    fc1: Linear,
    fc2: Linear,
}

impl QNet {
    /// A network whose variables live in `varmap`. Fresh ones get
    /// candle-nn's values from candle's unseeded generator: a training run
    /// then calls [`initialize`] to draw them from its own seed.
    pub fn new(varmap: &VarMap, device: &Device) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, device);
        let mut inputs = GRID_CHANNELS;
        let mut side = GRID_SIZE;
        let mut convs = Vec::new();
        let mut norms = Vec::new();
        for (i, (&out, &stride)) in CONV_CHANNELS.iter().zip(&CONV_STRIDES).enumerate() {
            let conv = Conv3x3::new(inputs, out, side, stride, vb.pp(format!("conv{i}")))?;
            side = conv.out_side;
            convs.push(conv);
            let bn = BatchNormConfig {
                eps: BN_EPS,
                momentum: BN_MOMENTUM,
                ..Default::default()
            };
            norms.push(batch_norm(out, bn, vb.pp(format!("bn{i}")))?);
            inputs = out;
        }
        let convs: [Conv3x3; 3] = convs
            .try_into()
            .map_err(|_| candle_core::Error::Msg("three convolutions".into()))?;
        let norms: [BatchNorm; 3] = norms
            .try_into()
            .map_err(|_| candle_core::Error::Msg("three batch norms".into()))?;
        Ok(Self {
            convs,
            norms,
            fc1: linear(fc_inputs(), HIDDEN, vb.pp("fc1"))?,
            fc2: linear(HIDDEN, OUTPUTS, vb.pp("fc2"))?,
        })
    }

    /// Q-values `(B, 6)` of observations `(B, OBSERVATION_LEN)`.
    pub fn forward_t(&self, observations: &Tensor, train: bool) -> Result<Tensor> {
        let batch = observations.dim(0)?;
        let grid = observations.narrow(1, 0, GRID_LEN)?.reshape((
            batch,
            GRID_CHANNELS,
            GRID_SIZE,
            GRID_SIZE,
        ))?;
        let scalars = observations.narrow(1, GRID_LEN, SCALARS)?;
        let mut x = grid;
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = norm.forward_t(&conv.forward(&x)?, train)?.relu()?;
        }
        let x = Tensor::cat(&[&x.flatten_from(1)?, &scalars], D::Minus1)?;
        self.fc2.forward(&self.fc1.forward(&x)?.relu()?)
    }

    /// Q-values of one observation.
    pub fn q_values(
        &self,
        observation: &[f32; OBSERVATION_LEN],
        device: &Device,
    ) -> Result<[f32; OUTPUTS]> {
        let input = Tensor::from_slice(observation, (1, OBSERVATION_LEN), device)?;
        let q: Vec<f32> = self.forward_t(&input, false)?.flatten_all()?.to_vec1()?;
        let mut out = [0.0f32; OUTPUTS];
        for (o, v) in out.iter_mut().zip(q) {
            *o = v;
        }
        Ok(out)
    }
}

/// The weights a variable map built by [`QNet::new`] holds.
pub fn read_weights(vars: &VarMap) -> anyhow::Result<Weights> {
    let data = vars
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
    let tensors = data
        .iter()
        .map(|(name, var)| {
            let t = var.as_tensor();
            let values = t.flatten_all()?.to_vec1::<f32>()?;
            let shape = t.dims().to_vec();
            Ok((name.clone(), FileTensor { shape, values }))
        })
        .collect::<Result<_>>()?;
    Weights::from_tensors(tensors, "the variable map")
}

/// Writes `weights` into a variable map built by [`QNet::new`].
pub fn write_weights(weights: &Weights, vars: &VarMap) -> anyhow::Result<()> {
    let data = vars
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
    for (name, t) in weights.tensors() {
        let var = data
            .get(&name)
            .ok_or_else(|| anyhow::anyhow!("the variable map has no {name}"))?;
        var.set(&Tensor::from_vec(t.values, t.shape, &Device::Cpu)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::Conv2d;

    use crate::policy::qnet::parameter_count;

    /// candle-nn's network has our shapes and parameter count (its
    /// initial weights and files are ours: `net::weights`' tests, against
    /// the recording `the_recording_is_candles` checks).
    #[test]
    fn candles_network_has_the_shapes_and_parameter_count() {
        let varmap = VarMap::new();
        let net = QNet::new(&varmap, &Device::Cpu).unwrap();
        let batch = Tensor::zeros((5, OBSERVATION_LEN), DType::F32, &Device::Cpu).unwrap();
        assert_eq!(net.forward_t(&batch, true).unwrap().dims(), &[5, OUTPUTS]);
        let learnable: usize = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .filter(|(name, _)| !name.contains("running"))
            .map(|(_, v)| v.elem_count())
            .sum();
        assert_eq!(learnable, parameter_count());
    }

    #[test]
    fn gathered_convolution_equals_candles() {
        for (side, stride) in [(12, 1), (12, 2), (6, 2)] {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
            let ours = Conv3x3::new(3, 5, side, stride, vb.pp("c")).unwrap();
            let cfg = Conv2dConfig {
                padding: 1,
                stride,
                ..Default::default()
            };
            let candles = Conv2d::new(ours.weight.clone(), Some(ours.bias.clone()), cfg);
            let x = Tensor::randn(0f32, 1.0, (2, 3, side, side), &Device::Cpu).unwrap();
            let a = ours.forward(&x).unwrap();
            let b = candles.forward(&x).unwrap();
            assert_eq!(a.dims(), b.dims());
            let diff = (a - b)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(diff < 1e-4, "{diff}");
        }
    }

    #[test]
    fn batch_norm_statistics_live_in_the_var_map() {
        let varmap = VarMap::new();
        let net = QNet::new(&varmap, &Device::Cpu).unwrap();
        let batch = Tensor::rand(0f32, 1.0, (16, OBSERVATION_LEN), &Device::Cpu).unwrap();
        let before: Vec<f32> = varmap.data().lock().unwrap()["bn0.running_mean"]
            .as_tensor()
            .to_vec1()
            .unwrap();
        net.forward_t(&batch, true).unwrap();
        let after: Vec<f32> = varmap.data().lock().unwrap()["bn0.running_mean"]
            .as_tensor()
            .to_vec1()
            .unwrap();
        assert_ne!(before, after);
    }
}
