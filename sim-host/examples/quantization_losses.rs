//! What each part of the integer quantization costs in argmax agreement.
//!
//! `cargo run --release -p sim-host --example quantization_losses -- [RUN [OUT]]`
//! (default `reports/training/randomized_dr`, the shipped model's run, and
//! `reports/quantization_losses.md`).
//!
//! Records the export's states (80 calibration episodes of seed 5000, 20
//! held-out episodes of seed 6000: 10 000 states), exports the `.tfdq` file
//! as `sim-host export` does, then runs the folded f32 network with one
//! part at a time rounded as an int8 file would round it (weights
//! symmetric per output channel, ReLU outputs over `[0, max]` with the
//! export's 0.9999 quantile as `max`), then whole formats (format 4: all
//! int8; format 5: 11-bit weights but in conv1 and conv2, 12-bit
//! activations) and
//! prints the agreement of each variant's allowed argmax with the f32
//! network's on the held-out states: what each part costs, and what a
//! wider format recovers.

use anyhow::{Context, Result};
use firmware_core::model::Model;
use firmware_core::observe::{NetworkInput, GRID_CHANNELS, GRID_LEN, GRID_SIZE};
use firmware_core::qnet::kernels::MAX_WIDE_WEIGHT;
use firmware_core::qnet::{Arena, QNet};
use firmware_core::safety::{ActionMask, Command};
use sim_host::learn::export::{
    quantize, record_states, FoldedNet, WeightRounding, CALIBRATION_QUANTILE,
};
use sim_host::learn::fold::conv_relu;
use sim_host::policy::model_bytes::ModelBytes;
use sim_host::policy::qnet::CONV_STRIDES;
use sim_host::policy::LearnedPolicy;
use sim_host::world::settings::SimConfig;
use std::path::PathBuf;

/// How one variant rounds: the input grid to 8 bits over `[0, 1]` (the
/// file's grid range) or not, weight steps per layer (conv0..2, fc1, fc2;
/// `None`: f32) and activation steps per tensor (conv0..2 outputs, fc1's
/// output; `None`: f32).
#[derive(Clone, Copy)]
struct Rounding {
    grid: bool,
    weights: [Option<f32>; 5],
    activations: [Option<f32>; 4],
}

const INT8_WEIGHTS: Option<f32> = Some(127.0);
const BITS8: Option<f32> = Some(255.0);
const BITS12: Option<f32> = Some(4095.0);
/// firmware-core's int16 weights ([`MAX_WIDE_WEIGHT`]).
const WIDE_WEIGHTS: Option<f32> = Some(MAX_WIDE_WEIGHT as f32);

/// `row` rounded to `steps` steps either side of 0 (its own scale).
fn round_weights(row: &[f32], steps: Option<f32>) -> Vec<f32> {
    let Some(steps) = steps else {
        return row.to_vec();
    };
    let scale = (row.iter().fold(0f32, |m, v| m.max(v.abs())) / steps).max(1e-10);
    row.iter()
        .map(|v| (v / scale).round().clamp(-steps, steps) * scale)
        .collect()
}

/// ReLU output `v` on `steps` steps of `[0, max]`.
fn round_activation(v: f32, max: f32, steps: Option<f32>) -> f32 {
    match steps {
        Some(steps) => (v / (max / steps)).round().clamp(0.0, steps) * (max / steps),
        None => v,
    }
}

/// The folded network's Q-values with `r` applied; `maxima` are the
/// calibrated activation maxima (conv0..2, fc1).
fn q_values(net: &FoldedNet, input: &NetworkInput, r: Rounding, maxima: &[f32; 4]) -> Vec<f32> {
    let mut x = input[..GRID_LEN].to_vec();
    if r.grid {
        x = x.iter().map(|v| round_activation(*v, 1.0, BITS8)).collect();
    }
    let (mut channels, mut side) = (GRID_CHANNELS, GRID_SIZE);
    for (l, (layer, &stride)) in net.layers.iter().zip(&CONV_STRIDES).enumerate() {
        let rows: Vec<Vec<f32>> = layer
            .weights
            .iter()
            .map(|w| round_weights(w, r.weights[l]))
            .collect();
        x = conv_relu(&x, channels, side, stride, &rows, &layer.bias)
            .into_iter()
            .map(|v| round_activation(v, maxima[l], r.activations[l]))
            .collect();
        channels = layer.bias.len();
        side = (side - 1) / stride + 1;
    }
    // fc1 over the last convolution and the scalars, each part rounded on
    // its own (the file's two parts), then fc2.
    let flat = x.len();
    x.extend_from_slice(&input[GRID_LEN..]);
    let fc1 = &net.layers[3];
    let hidden: Vec<f32> = fc1
        .weights
        .iter()
        .zip(&fc1.bias)
        .map(|(w, b)| {
            let (conv, scalars) = w.split_at(flat);
            let mut w = round_weights(conv, r.weights[3]);
            w.extend(round_weights(scalars, r.weights[3]));
            let v = b + w.iter().zip(&x).map(|(a, b)| a * b).sum::<f32>();
            round_activation(v.max(0.0), maxima[3], r.activations[3])
        })
        .collect();
    let fc2 = &net.layers[4];
    fc2.weights
        .iter()
        .zip(&fc2.bias)
        .map(|(w, b)| {
            let w = round_weights(w, r.weights[4]);
            b + w.iter().zip(&hidden).map(|(a, b)| a * b).sum::<f32>()
        })
        .collect()
}

fn quantile(mut values: Vec<f32>, q: f64) -> f32 {
    values.sort_by(f32::total_cmp);
    values[((values.len() - 1) as f64 * q) as usize]
}

/// Bands of the f32 network's margin: its best allowed Q-value minus the
/// next allowed one, relative to the state's largest |Q| (the scale the
/// export's adaptive rounding judges by).
const MARGIN_BANDS: [(f32, f32); 4] = [
    (0.0, 1e-4),
    (1e-4, 1e-3),
    (1e-3, 1e-2),
    (1e-2, f32::INFINITY),
];

/// Where the device's disagreements fall among the f32 network's margins,
/// and how large the device's error is in the differences that decide:
/// why the file loses what it loses.
fn margins(
    net: &FoldedNet,
    held_out: &[(NetworkInput, ActionMask)],
    device_q: &dyn Fn(&NetworkInput) -> Vec<f32>,
) -> String {
    // (margin, error in the allowed Q differences, same choice) per state
    // with at least two allowed actions.
    let mut rows = Vec::new();
    for (input, mask) in held_out {
        let allowed: Vec<usize> = mask.iter().map(|a| a.index()).collect();
        let (q, q8) = (net.q_values(input), device_q(input));
        let (Some(&first), true) = (allowed.first(), allowed.len() >= 2) else {
            continue;
        };
        let scale = q.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
        let mut best: Vec<f32> = allowed.iter().map(|&a| q[a]).collect();
        best.sort_by(|a, b| b.total_cmp(a));
        let error = allowed
            .iter()
            .map(|&a| ((q8[a] - q8[first]) - (q[a] - q[first])).abs() / scale)
            .fold(0f32, f32::max);
        let same = mask.best_by(|a| q[a.index()]) == mask.best_by(|a| q8[a.index()]);
        rows.push(((best[0] - best[1]) / scale, error, same));
    }
    if rows.is_empty() {
        return String::new();
    }
    let n = rows.len() as f64;
    let mut out = format!(
        "\nThe f32 network's margin (best allowed Q minus the next, relative to the \
         state's largest |Q|) on the {} held-out states with two or more allowed \
         actions, and where the format 5 file decides otherwise:\n\n\
         | margin | states % | the file's disagreements |\n|---|---|---|\n",
        rows.len()
    );
    for (lo, hi) in MARGIN_BANDS {
        let band: Vec<_> = rows.iter().filter(|r| r.0 >= lo && r.0 < hi).collect();
        out += &format!(
            "| [{lo:.0e}, {hi:.0e}) | {:.2} | {} |\n",
            100.0 * band.len() as f64 / n,
            band.iter().filter(|r| !r.2).count()
        );
    }
    let errors: Vec<f32> = rows.iter().map(|r| r.1).collect();
    let errors = [0.5, 0.9, 0.99].map(|q| quantile(errors.clone(), q));
    out += &format!(
        "\nThe file's error in those Q differences, relative to the same scale: \
         median {:.1e}, 90th percentile {:.1e}, 99th {:.1e}.\n",
        errors[0], errors[1], errors[2]
    );
    out
}

/// The model of a file's bytes.
fn parsed(bytes: &[u8]) -> Result<Model<'_>> {
    Model::parse(bytes).map_err(|e| anyhow::anyhow!("{e}"))
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let run = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "reports/training/randomized_dr".into()),
    );
    let out = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "reports/quantization_losses.md".into()),
    );
    let settings = SimConfig::load(&run.join("config.toml"))?;
    let text = std::fs::read_to_string(run.join("checkpoint.json"))
        .with_context(|| format!("{} is not a training run", run.display()))?;
    let weights =
        serde_json::from_str::<sim_host::learn::train::Checkpoint>(&text)?.shipped_weights(&run);
    let net = FoldedNet::load(&weights)?;
    let mut policy = LearnedPolicy::load(&weights, &settings)?;
    println!("recording the export's states ({})", weights.display());
    let calibration = record_states(&settings, &mut policy, 5000, 80)?;
    let held_out = record_states(&settings, &mut policy, 6000, 20)?;
    // The file as exported, and with fc1 and fc2 rounded to nearest.
    let (file, _) = quantize(
        &net,
        &calibration,
        policy.target_estimate,
        WeightRounding::Adaptive,
    )?;
    let (nearest_file, _) = quantize(
        &net,
        &calibration,
        policy.target_estimate,
        WeightRounding::Nearest,
    )?;
    let (aligned, nearest_aligned) = (ModelBytes::new(&file), ModelBytes::new(&nearest_file));
    let device = QNet::new(parsed(aligned.as_bytes())?);
    let nearest_device = QNet::new(parsed(nearest_aligned.as_bytes())?);

    let mut tensors: [Vec<f32>; 4] = Default::default();
    for (input, _) in &calibration {
        for (all, t) in tensors
            .iter_mut()
            .zip(net.forward(input).into_iter().skip(1))
        {
            all.extend(t);
        }
    }
    let maxima = tensors.map(|t| quantile(t, CALIBRATION_QUANTILE));

    let f32_only = Rounding {
        grid: false,
        weights: [None; 5],
        activations: [None; 4],
    };
    let weights_only = |layer: usize| {
        let mut r = f32_only;
        r.weights[layer] = INT8_WEIGHTS;
        r
    };
    let activation_only = |tensor: usize, steps| {
        let mut r = f32_only;
        r.activations[tensor] = steps;
        r
    };
    let file_rounding = Rounding {
        grid: true,
        weights: [INT8_WEIGHTS; 5],
        activations: [BITS8; 4],
    };
    let variants: Vec<(&str, Rounding)> = vec![
        (
            "input grid 8-bit",
            Rounding {
                grid: true,
                ..f32_only
            },
        ),
        ("conv0 weights int8", weights_only(0)),
        ("conv1 weights int8", weights_only(1)),
        ("conv2 weights int8", weights_only(2)),
        ("fc1 weights int8 (nearest)", weights_only(3)),
        ("fc2 weights int8 (nearest)", weights_only(4)),
        ("conv0 output 8-bit", activation_only(0, BITS8)),
        ("conv1 output 8-bit", activation_only(1, BITS8)),
        ("conv2 output 8-bit", activation_only(2, BITS8)),
        ("fc1 output 8-bit", activation_only(3, BITS8)),
        ("fc1 output 12-bit", activation_only(3, BITS12)),
        (
            "convolutions in int8 (int8 weights, 8-bit outputs)",
            Rounding {
                grid: true,
                weights: [INT8_WEIGHTS, INT8_WEIGHTS, INT8_WEIGHTS, None, None],
                activations: [BITS8, BITS8, BITS8, None],
            },
        ),
        ("all weights int8, 8-bit activations (format 4), nearest rounding", file_rounding),
        (
            "conv0 weights f32, conv1-2 int8, 12-bit activations, fc f32",
            Rounding {
                grid: true,
                weights: [None, INT8_WEIGHTS, INT8_WEIGHTS, None, None],
                activations: [BITS12; 4],
            },
        ),
        (
            "conv0 and fc2 weights 11-bit, the rest int8, 12-bit activations, nearest rounding",
            Rounding {
                grid: true,
                weights: [WIDE_WEIGHTS, INT8_WEIGHTS, INT8_WEIGHTS, INT8_WEIGHTS, WIDE_WEIGHTS],
                activations: [BITS12; 4],
            },
        ),
        (
            "conv0, fc1 and fc2 weights 11-bit, conv1-2 int8, 12-bit activations (format 5), nearest rounding",
            Rounding {
                grid: true,
                weights: [WIDE_WEIGHTS, INT8_WEIGHTS, INT8_WEIGHTS, WIDE_WEIGHTS, WIDE_WEIGHTS],
                activations: [BITS12; 4],
            },
        ),
    ];
    let mut arena = Arena::new();
    // The f32 network's choices, once.
    let reference: Vec<Command> = held_out
        .iter()
        .map(|(input, mask)| {
            let q = q_values(&net, input, f32_only, &maxima);
            mask.best_by(|a| q[a.index()])
        })
        .collect();
    let agree = |q: &dyn Fn(&NetworkInput) -> Vec<f32>| -> f64 {
        let same = held_out
            .iter()
            .zip(&reference)
            .filter(
                |((input, mask), choice): &(&(NetworkInput, ActionMask), &Command)| {
                    let q = q(input);
                    mask.best_by(|a| q[a.index()]) == **choice
                },
            )
            .count();
        100.0 * same as f64 / held_out.len() as f64
    };
    let mut table = format!(
        "`cargo run --release -p sim-host --example quantization_losses -- {}`: argmax \
         agreement with the f32 network on {} held-out states (20 episodes of seed 6000; \
         calibration: 80 episodes of seed 5000, as `sim-host export`), one part of the \
         network rounded at a time unless stated.\n\n| rounded | agreement % |\n|---|---|\n",
        run.display(),
        held_out.len()
    );
    for (name, r) in &variants {
        println!("{name}");
        let pct = agree(&|input| q_values(&net, input, *r, &maxima));
        table += &format!("| {name} | {pct:.2} |\n");
    }
    let arena = std::cell::RefCell::new(&mut arena);
    let nearest_pct = agree(&|input: &NetworkInput| {
        nearest_device
            .forward(input, &mut arena.borrow_mut())
            .to_vec()
    });
    table += &format!(
        "| the format 5 file on firmware-core, fc1 and fc2 rounded to nearest | {nearest_pct:.2} |\n"
    );
    let device_q = |input: &NetworkInput| device.forward(input, &mut arena.borrow_mut()).to_vec();
    let file_pct = agree(&device_q);
    table += &format!(
        "| the format 5 file on firmware-core, as exported (adaptive rounding of fc1 and fc2) | {file_pct:.2} |\n"
    );
    table += &margins(&net, &held_out, &device_q);
    sim_host::output::write_text(&out, &table)?;
    print!("{table}");
    println!("wrote {}", out.display());
    Ok(())
}
