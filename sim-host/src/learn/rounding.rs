//! Adaptive rounding of the two fully connected layers, after calibration:
//! the quantization-aware fine-tuning of the export, in integers.
//!
//! Rounding each weight to its nearest integer step is not what keeps the
//! device's decisions equal to the f32 network's: near-ties between two
//! actions are common (1 % of recorded states have the best two Q-values
//! within 0.1 % of each other), and there any rounding error picks. So the
//! export changes single weights (and fc2's biases) by one step at a time
//! and keeps a step when it lowers a hinge loss of the f32 network's choice
//! over the next allowed action, evaluated on the calibration states with
//! the device's own integer arithmetic (firmware-core's `requantize`, the
//! hidden offsets the kernels compute). Coordinate descent, as AdaRound
//! does with a continuous relaxation; here the steps are exact.

use firmware_core::action::ACTION_COUNT;
use firmware_core::qnet::kernels::{requantize, Requant};
use firmware_core::safety::{ActionMask, Command};

/// Passes over each layer's weights.
pub const PASSES: usize = 3;

/// The margin asked of the f32 choice over the next allowed action,
/// relative to the state's largest |Q|.
pub const MARGIN: f32 = 1e-3;

/// What the device must reproduce: for each calibration state, the f32
/// network's choice (`None`: nothing allowed), its mask, its Q scale.
pub struct Targets {
    choice: Vec<Option<usize>>,
    masks: Vec<ActionMask>,
    scale: Vec<f32>,
}

impl Targets {
    /// From the f32 network's Q-values and the states' masks.
    pub fn new(teacher: &[[f32; ACTION_COUNT]], masks: &[ActionMask]) -> Self {
        let choice = teacher
            .iter()
            .zip(masks)
            .map(|(q, m)| match m.best_by(|a| q[a.index()]) {
                Command::Move(a) => Some(a.index()),
                Command::Hold => None,
            })
            .collect();
        let scale = teacher
            .iter()
            .map(|q| q.iter().fold(1e-6f32, |m, v| m.max(v.abs())))
            .collect();
        Self {
            choice,
            masks: masks.to_vec(),
            scale,
        }
    }

    /// Hinge loss of state `s` and whether the device picks the f32 choice,
    /// for Q accumulators `acc` and Q scales `q_scale`.
    fn judge(&self, s: usize, acc: &[i64; ACTION_COUNT], q_scale: &[f32]) -> (f32, bool) {
        let Some(r) = self.choice[s] else {
            return (0.0, true);
        };
        // As the device: the int32 accumulator times the scale, in f32.
        let q: [f32; ACTION_COUNT] = std::array::from_fn(|c| acc[c] as i32 as f32 * q_scale[c]);
        let mask = self.masks[s];
        let other = mask
            .iter()
            .filter(|a| a.index() != r)
            .map(|a| q[a.index()])
            .fold(f32::NEG_INFINITY, f32::max);
        let loss = (MARGIN - (q[r] - other) / self.scale[s]).max(0.0);
        let picked = mask.best_by(|a| q[a.index()]);
        (loss, matches!(picked, Command::Move(a) if a.index() == r))
    }
}

/// fc2 in integers: `Q[c] = (bias[c] + Σ h·w[c])·scale[c]`.
#[derive(Clone, Debug)]
pub struct Fc2 {
    /// Weight rows, one per action, within ±`max_weight`.
    pub rows: Vec<Vec<i32>>,
    /// The largest weight magnitude the file's width holds.
    pub max_weight: i32,
    /// Biases, in accumulator units.
    pub bias: Vec<i32>,
    /// Q scales.
    pub scale: Vec<f32>,
}

/// fc1, both parts: `h[c] = relu(requantize(bias[c] + Σ x·w[c], M[c]) +
/// requantize(Σ s·v[c], N[c]))` over the last convolution's output `x` and
/// the scalars `s`.
#[derive(Clone, Debug)]
pub struct Fc1 {
    /// Weight rows of the conv part, one per hidden unit, within ±`max_weight`.
    pub rows: Vec<Vec<i32>>,
    /// Biases, in accumulator units.
    pub bias: Vec<i32>,
    /// Requantizations of the conv part.
    pub requant: Vec<Requant>,
    /// Weight rows of the scalar part, within ±`max_weight`.
    pub scalar_rows: Vec<Vec<i32>>,
    /// Requantizations of the scalar part.
    pub scalar_requant: Vec<Requant>,
    /// The largest weight magnitude the file's width holds.
    pub max_weight: i32,
    /// Highest hidden offset.
    pub relu_max: i32,
}

/// The integer state of the calibration set as the device computes it.
pub struct Activations {
    /// fc1's conv-part inputs: the last convolution's output offsets, per state.
    pub x: Vec<Vec<i32>>,
    /// fc1's scalar-part inputs: the scalars' offsets, per state.
    pub s: Vec<Vec<i32>>,
}

fn dot(w: &[i32], x: &[i32]) -> i32 {
    w.iter().zip(x).map(|(w, v)| w * v).sum()
}

impl Fc1 {
    /// The two accumulators of unit `c` for inputs `x`, `s`.
    fn accs(&self, c: usize, x: &[i32], s: &[i32]) -> (i32, i32) {
        (
            self.bias[c] + dot(&self.rows[c], x),
            dot(&self.scalar_rows[c], s),
        )
    }

    /// Unit `c`'s offset from its two accumulators.
    fn unit(&self, c: usize, (grid, scalar): (i32, i32)) -> i32 {
        (requantize(grid, self.requant[c]) + requantize(scalar, self.scalar_requant[c]))
            .clamp(0, self.relu_max)
    }
}

/// A weight changed by ±1 within `±max`, or `None`.
fn stepped(w: i32, delta: i32, max: i32) -> Option<i32> {
    Some(w + delta).filter(|w| w.abs() <= max)
}

/// fc1's hidden offsets of every state.
fn hidden(fc1: &Fc1, a: &Activations) -> Vec<Vec<i32>> {
    a.x.iter()
        .zip(&a.s)
        .map(|(x, s)| {
            (0..fc1.rows.len())
                .map(|c| fc1.unit(c, fc1.accs(c, x, s)))
                .collect()
        })
        .collect()
}

fn q_acc(fc2: &Fc2, h: &[i32]) -> [i64; ACTION_COUNT] {
    std::array::from_fn(|c| {
        i64::from(fc2.bias[c])
            + fc2.rows[c]
                .iter()
                .zip(h)
                .map(|(w, x)| i64::from(*w) * i64::from(*x))
                .sum::<i64>()
    })
}

/// Percentage of states where the device picks the f32 choice.
pub fn agreement(fc1: &Fc1, fc2: &Fc2, a: &Activations, t: &Targets) -> f64 {
    let h = hidden(fc1, a);
    let same = h
        .iter()
        .enumerate()
        .filter(|(s, h)| t.judge(*s, &q_acc(fc2, h), &fc2.scale).1)
        .count();
    100.0 * same as f64 / h.len().max(1) as f64
}

/// Adaptive rounding of fc2's weights and biases on the hidden offsets.
pub fn refine_fc2(fc2: &mut Fc2, fc1: &Fc1, a: &Activations, t: &Targets) {
    let h = hidden(fc1, a);
    let mut accs: Vec<[i64; ACTION_COUNT]> = h.iter().map(|h| q_acc(fc2, h)).collect();
    let total = |fc2: &Fc2, accs: &[[i64; ACTION_COUNT]]| -> f32 {
        accs.iter()
            .enumerate()
            .map(|(s, acc)| t.judge(s, acc, &fc2.scale).0)
            .sum()
    };
    let mut loss = total(fc2, &accs);
    // Tries adding `delta` times `input(s)` to output c's accumulators.
    let mut attempt = |fc2: &mut Fc2,
                       accs: &mut [[i64; ACTION_COUNT]],
                       c: usize,
                       delta: i64,
                       input: &dyn Fn(usize) -> i64|
     -> bool {
        for (s, acc) in accs.iter_mut().enumerate() {
            acc[c] += delta * input(s);
        }
        let l = total(fc2, accs);
        if l < loss {
            loss = l;
            return true;
        }
        for (s, acc) in accs.iter_mut().enumerate() {
            acc[c] -= delta * input(s);
        }
        false
    };
    let inputs = fc2.rows.first().map_or(0, Vec::len);
    for _ in 0..PASSES {
        for c in 0..fc2.rows.len() {
            #[allow(clippy::needless_range_loop)] // j indexes both the row and every state's h
            for j in 0..inputs {
                for delta in [1, -1] {
                    let Some(w) = stepped(fc2.rows[c][j], delta, fc2.max_weight) else {
                        continue;
                    };
                    if attempt(fc2, &mut accs, c, i64::from(delta), &|s| i64::from(h[s][j])) {
                        fc2.rows[c][j] = w;
                        break;
                    }
                }
            }
            for step in [256i32, 64, 16, 4, 1] {
                for delta in [step, -step] {
                    if attempt(fc2, &mut accs, c, i64::from(delta), &|_| 1) {
                        fc2.bias[c] += delta;
                    }
                }
            }
        }
    }
}

/// A state's new accumulators, hidden offset, Q accumulators and loss
/// under a trial step.
type Change = (usize, (i32, i32), i32, [i64; ACTION_COUNT], f32);

/// Adaptive rounding of fc1's weights, both parts: a step on a weight of
/// unit c moves unit c in the states where that weight's input is non-zero,
/// and through fc2 their Q-values.
pub fn refine_fc1(fc1: &mut Fc1, fc2: &Fc2, a: &Activations, t: &Targets) {
    let states = a.x.len();
    let units = fc1.rows.len();
    let (grid_inputs, scalar_inputs) = (
        fc1.rows.first().map_or(0, Vec::len),
        fc1.scalar_rows.first().map_or(0, Vec::len),
    );
    // Input k < grid_inputs is x[k], else s[k − grid_inputs].
    let input = |s: usize, k: usize| {
        if k < grid_inputs {
            a.x[s][k]
        } else {
            a.s[s][k - grid_inputs]
        }
    };
    let inputs = grid_inputs + scalar_inputs;
    let active: Vec<Vec<usize>> = (0..inputs)
        .map(|k| (0..states).filter(|&s| input(s, k) != 0).collect())
        .collect();
    let mut acc: Vec<Vec<(i32, i32)>> = (0..states)
        .map(|s| (0..units).map(|c| fc1.accs(c, &a.x[s], &a.s[s])).collect())
        .collect();
    let mut h = hidden(fc1, a);
    let mut q: Vec<[i64; ACTION_COUNT]> = h.iter().map(|h| q_acc(fc2, h)).collect();
    let mut losses: Vec<f32> = (0..states)
        .map(|s| t.judge(s, &q[s], &fc2.scale).0)
        .collect();
    let mut changes: Vec<Change> = Vec::new();
    for _ in 0..PASSES {
        for c in 0..units {
            for (k, states_k) in active.iter().enumerate() {
                for delta in [1, -1] {
                    let weight = if k < grid_inputs {
                        fc1.rows[c][k]
                    } else {
                        fc1.scalar_rows[c][k - grid_inputs]
                    };
                    let Some(w) = stepped(weight, delta, fc1.max_weight) else {
                        continue;
                    };
                    changes.clear();
                    let mut gain = 0.0f32;
                    for &s in states_k {
                        let step = delta * input(s, k);
                        let (grid, scalar) = acc[s][c];
                        let new_acc = if k < grid_inputs {
                            (grid + step, scalar)
                        } else {
                            (grid, scalar + step)
                        };
                        let new_h = fc1.unit(c, new_acc);
                        let mut new_q = q[s];
                        if new_h != h[s][c] {
                            let dh = i64::from(new_h - h[s][c]);
                            for (v, row) in new_q.iter_mut().zip(&fc2.rows) {
                                *v += dh * i64::from(row[c]);
                            }
                        }
                        let l = t.judge(s, &new_q, &fc2.scale).0;
                        gain += losses[s] - l;
                        changes.push((s, new_acc, new_h, new_q, l));
                    }
                    if gain > 0.0 {
                        if k < grid_inputs {
                            fc1.rows[c][k] = w;
                        } else {
                            fc1.scalar_rows[c][k - grid_inputs] = w;
                        }
                        for &(s, new_acc, new_h, new_q, l) in &changes {
                            acc[s][c] = new_acc;
                            h[s][c] = new_h;
                            q[s] = new_q;
                            losses[s] = l;
                        }
                        break;
                    }
                }
            }
        }
    }
}
