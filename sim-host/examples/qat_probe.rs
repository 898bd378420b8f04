//! Does quantization-aware fine-tuning reach the agreement goal? A first
//! attempt, kept so the next one starts from it.
//!
//! `cargo run --release -p sim-host --features reference --example qat_probe -- [EPOCHS [LR]]`
//!
//! Fine-tunes the shipped run's folded network (batch norm folded, as the
//! export sees it) on the export's calibration states with the export's
//! rounding simulated in the forward pass (weights symmetric int8 per
//! output channel, ReLU outputs 8-bit over the calibrated range, rounding
//! passed straight through in the backward pass). The loss distills the
//! f32 network's Q-values (squared error relative to the state's largest
//! |Q|) plus a hinge on the f32 choice's margin over the next allowed
//! action. Then it exports the fine-tuned network as `sim-host export`
//! would and prints its int8 file's argmax agreement with the original f32
//! network on the export's held-out states.
//!
//! What it showed: every setting tried made the held-out agreement worse
//! than the export without fine-tuning, while the agreement on the
//! calibration states rose. Two known differences from the file it should
//! fix first: fc1's scalar part is rounded here on the raw weights, where
//! the export folds each scalar's scale into them (and quantizes the
//! scalars), and the export recalibrates the activation ranges of the
//! fine-tuned network, which the training held fixed. A held-out
//! validation per epoch belongs in the loop.

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use firmware_core::observe::{GRID_CHANNELS, GRID_LEN, GRID_SIZE, OBSERVATION_LEN};
use sim_host::learn::export::{
    agreement, quantize, record_states, FoldedLayer, FoldedNet, WeightRounding,
    CALIBRATION_QUANTILE,
};
use sim_host::policy::qnet::CONV_STRIDES;
use sim_host::policy::LearnedPolicy;
use sim_host::world::settings::SimConfig;
use std::path::Path;

/// `x` rounded to multiples of `scale` in `[lo, hi]` steps, gradient passed straight through.
fn fake_quant(x: &Tensor, scale: &Tensor, lo: f64, hi: f64) -> Result<Tensor> {
    let q = x
        .broadcast_div(scale)?
        .round()?
        .clamp(lo, hi)?
        .broadcast_mul(scale)?;
    Ok((x + (q - x)?.detach())?)
}

/// Rows of `w` (one per output) on symmetric int8 grids of their own scale.
fn int8_rows(w: &Tensor) -> Result<Tensor> {
    let scale = (w.abs()?.max_keepdim(D::Minus1)? / 127.0)?
        .clamp(1e-10, f64::MAX)?
        .detach();
    fake_quant(w, &scale, -127.0, 127.0)
}

struct Conv {
    weight: Var,
    bias: Var,
    gather: Tensor,
    in_side: usize,
    out_side: usize,
}

impl Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (batch, channels, _, _) = x.dims4()?;
        let padded = self.in_side + 2;
        let positions = self.out_side * self.out_side;
        let columns = x
            .pad_with_zeros(2, 1, 1)?
            .pad_with_zeros(3, 1, 1)?
            .reshape((batch, channels, padded * padded))?
            .index_select(&self.gather, 2)?
            .reshape((batch, channels, positions, 9))?
            .permute((0, 2, 1, 3))?
            .reshape((batch * positions, channels * 9))?;
        let w = int8_rows(self.weight.as_tensor())?;
        let outputs = w.dim(0)?;
        Ok(columns
            .matmul(&w.t()?)?
            .broadcast_add(self.bias.as_tensor())?
            .reshape((batch, positions, outputs))?
            .permute((0, 2, 1))?
            .reshape((batch, outputs, self.out_side, self.out_side))?)
    }
}

/// The margin asked of the f32 choice over the next allowed action,
/// relative to the state's largest |Q|, and the weight of the Q distillation.
const MARGIN: f64 = 0.01;
const MSE_WEIGHT: f64 = 10.0;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let epochs: usize = args.next().map_or(Ok(8), |a| a.parse())?;
    let lr: f64 = args.next().map_or(Ok(1e-4), |a| a.parse())?;
    let run = Path::new("reports/training/randomized_dr");
    let settings = SimConfig::load(&run.join("config.toml"))?;
    let weights = run.join("best.safetensors");
    let net = FoldedNet::load(&weights)?;
    let mut policy = LearnedPolicy::load(&weights, &settings)?;
    let calibration = record_states(&settings, &mut policy, 5000, 80)?;
    let held_out = record_states(&settings, &mut policy, 6000, 20)?;
    let dev = Device::Cpu;

    // Activation maxima as the export calibrates them.
    let mut tensors: [Vec<f32>; 4] = Default::default();
    let mut teacher = Vec::new();
    for (input, _) in &calibration {
        let t = net.forward(input);
        teacher.extend(t[5].iter().copied());
        for (all, v) in tensors.iter_mut().zip(t.into_iter().skip(1)) {
            all.extend(v);
        }
    }
    let maxima: Vec<f32> = tensors
        .into_iter()
        .map(|mut v| {
            v.sort_by(f32::total_cmp);
            v[((v.len() - 1) as f64 * CALIBRATION_QUANTILE) as usize]
        })
        .collect();
    let act_scale: Vec<Tensor> = maxima
        .iter()
        .map(|m| Tensor::new(&[m / 255.0], &dev))
        .collect::<candle_core::Result<_>>()?;

    // The student, from the folded network.
    let var = |layer: &FoldedLayer| -> Result<(Var, Var)> {
        let rows = layer.weights.len();
        let flat: Vec<f32> = layer.weights.concat();
        let cols = flat.len() / rows;
        Ok((
            Var::from_tensor(&Tensor::from_vec(flat, (rows, cols), &dev)?)?,
            Var::from_tensor(&Tensor::new(layer.bias.as_slice(), &dev)?)?,
        ))
    };
    let mut convs = Vec::new();
    let mut side = GRID_SIZE;
    for (layer, &stride) in net.layers.iter().zip(&CONV_STRIDES) {
        let out_side = (side - 1) / stride + 1;
        let padded = side + 2;
        let mut index = Vec::new();
        for oy in 0..out_side {
            for ox in 0..out_side {
                for ky in 0..3 {
                    for kx in 0..3 {
                        index.push(((oy * stride + ky) * padded + ox * stride + kx) as u32);
                    }
                }
            }
        }
        let n = index.len();
        let (weight, bias) = var(layer)?;
        convs.push(Conv {
            weight,
            bias,
            gather: Tensor::from_vec(index, n, &dev)?,
            in_side: side,
            out_side,
        });
        side = out_side;
    }
    let (fc1_w, fc1_b) = var(&net.layers[3])?;
    let (fc2_w, fc2_b) = var(&net.layers[4])?;
    let flat = net.layers[3].weights[0].len() - (OBSERVATION_LEN - GRID_LEN);

    let forward = |x: &Tensor| -> Result<Tensor> {
        let batch = x.dim(0)?;
        let mut h =
            x.narrow(1, 0, GRID_LEN)?
                .reshape((batch, GRID_CHANNELS, GRID_SIZE, GRID_SIZE))?;
        for (conv, s) in convs.iter().zip(&act_scale) {
            h = fake_quant(&conv.forward(&h)?.relu()?, s, 0.0, 255.0)?;
        }
        let scalars = x.narrow(1, GRID_LEN, OBSERVATION_LEN - GRID_LEN)?;
        let input = Tensor::cat(&[&h.flatten_from(1)?, &scalars], D::Minus1)?;
        let w1 = fc1_w.as_tensor();
        let w1 = Tensor::cat(
            &[
                &int8_rows(&w1.narrow(1, 0, flat)?)?,
                &int8_rows(&w1.narrow(1, flat, OBSERVATION_LEN - GRID_LEN)?)?,
            ],
            1,
        )?;
        let hidden = input
            .matmul(&w1.t()?)?
            .broadcast_add(fc1_b.as_tensor())?
            .relu()?;
        let hidden = fake_quant(&hidden, &act_scale[3], 0.0, 255.0)?;
        Ok(hidden
            .matmul(&int8_rows(fc2_w.as_tensor())?.t()?)?
            .broadcast_add(fc2_b.as_tensor())?)
    };

    let inputs: Vec<f32> = calibration
        .iter()
        .flat_map(|(o, _)| o.iter().copied())
        .collect();
    let n = calibration.len();
    let inputs = Tensor::from_vec(inputs, (n, OBSERVATION_LEN), &dev)?;
    let teacher_rows: Vec<[f32; 6]> = teacher
        .chunks(6)
        .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5]])
        .collect();
    let teacher = Tensor::from_vec(teacher, (n, 6), &dev)?;
    let q_scale = teacher.abs()?.max_keepdim(1)?.clamp(1e-6, f64::MAX)?;
    // The f32 choice among the allowed actions (one-hot; a zero row where
    // nothing is allowed) and the other allowed actions, for a hinge on
    // the choice's margin.
    let (mut chosen, mut others) = (Vec::new(), Vec::new());
    for (s, (_, mask)) in calibration.iter().enumerate() {
        let q = &teacher_rows[s];
        let choice = match mask.best_by(|a| q[a.index()]) {
            firmware_core::safety::Command::Move(a) => Some(a.index()),
            firmware_core::safety::Command::Hold => None,
        };
        for a in 0..6 {
            let allowed = mask.iter().any(|m| m.index() == a);
            chosen.push(if Some(a) == choice { 1f32 } else { 0.0 });
            others.push(if allowed && Some(a) != choice && choice.is_some() {
                0f32
            } else {
                1e9
            });
        }
    }
    let chosen = Tensor::from_vec(chosen, (n, 6), &dev)?;
    let others = Tensor::from_vec(others, (n, 6), &dev)?;
    let mut vars = vec![fc1_w.clone(), fc1_b.clone(), fc2_w.clone(), fc2_b.clone()];
    for c in &convs {
        vars.push(c.weight.clone());
        vars.push(c.bias.clone());
    }
    let mut opt = AdamW::new(
        vars,
        ParamsAdamW {
            lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let batch = 256;
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    for epoch in 0..epochs {
        let mut total = 0.0;
        rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
        for start in (0..n).step_by(batch) {
            let len = batch.min(n - start);
            let pick = Tensor::new(&order[start..start + len], &dev)?;
            let q = forward(&inputs.index_select(&pick, 0)?)?;
            let scale = q_scale.index_select(&pick, 0)?;
            let err = ((&q - teacher.index_select(&pick, 0)?)?.broadcast_div(&scale))?;
            let c = chosen.index_select(&pick, 0)?;
            let q_choice = (&q * &c)?.sum_keepdim(1)?;
            let other = (&q - others.index_select(&pick, 0)?)?.max_keepdim(1)?;
            let has = c.sum_keepdim(1)?;
            let margin = ((q_choice - other)?.broadcast_div(&scale))?;
            let hinge = ((margin.affine(-1.0, MARGIN)?.relu()? * has)?).mean_all()?;
            let loss = (err.sqr()?.mean_all()? * MSE_WEIGHT)?.add(&hinge)?;
            opt.backward_step(&loss)?;
            total += f64::from(loss.to_dtype(DType::F32)?.to_scalar::<f32>()?) * len as f64;
        }
        println!("epoch {epoch}: distillation loss {:.3e}", total / n as f64);
    }

    // The fine-tuned network, exported as `sim-host export` does.
    let rows = |t: &Tensor| -> Result<Vec<Vec<f32>>> { Ok(t.to_vec2::<f32>()?) };
    let mut layers = Vec::new();
    for c in &convs {
        layers.push(FoldedLayer {
            weights: rows(c.weight.as_tensor())?,
            bias: c.bias.as_tensor().to_vec1()?,
        });
    }
    for (w, b) in [(&fc1_w, &fc1_b), (&fc2_w, &fc2_b)] {
        layers.push(FoldedLayer {
            weights: rows(w.as_tensor())?,
            bias: b.as_tensor().to_vec1()?,
        });
    }
    let student = FoldedNet { layers };
    let (file, rounding) = quantize(
        &student,
        &calibration,
        policy.target_estimate,
        WeightRounding::Adaptive,
    )?;
    let measured = agreement(&mut policy, &student, &file, &held_out)?;
    println!(
        "fine-tuned {epochs} epochs at lr {lr}: int8 file vs the original f32 network {:.2} % of {} held-out states (the fine-tuned f32 network: {:.2} %; adaptive rounding on calibration {:.2} → {:.2} %)",
        measured.int8_pct, measured.states, measured.folded_pct, rounding.0, rounding.1
    );
    Ok(())
}
