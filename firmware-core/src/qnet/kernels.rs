//! Int8 kernels: 3×3 convolution with padding 1 and any stride, fully
//! connected, and the one requantization routine, TFLite style.
//!
//! Tensors are int8 with a zero point `zp` and a scale `s` (`real = s·(q − zp)`),
//! weights are symmetric per output channel (`zp = 0`), biases int32 at scale
//! `s_in·s_w[c]`. An output is
//!
//! ```text
//! acc  = bias[c] + Σ (x − zp_in)·w[c]              (int32)
//! q    = zp_out + requantize(acc, M[c], shift[c])   (M·2^−shift ≈ s_in·s_w[c]/s_out)
//! out  = clamp(q, act_min, act_max)                 (ReLU fused: act_min = zp_out)
//! ```
//!
//! Padding cells hold the real value 0, i.e. `zp_in`, so they add nothing.
//! Every index is checked by slice `get`; the model parser guarantees the
//! lengths, so the checks never fail for a parsed model, and a wrong length
//! yields zeros rather than a panic.

/// Fixed-point multiplier of a requantization: `M` in Q31 (`M/2^31` in
/// `[0.5, 1)`), and a right shift.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Requant {
    /// Q31 multiplier.
    pub multiplier: i32,
    /// Right shift after the Q31 product, 0..=62 (a negative value is a left
    /// shift, for ratios ≥ 1).
    pub shift: i32,
}

/// Shifts accepted: a ratio of at most `2^31` and at least `2^−31`.
pub const MAX_SHIFT: i32 = 31;

/// `round(acc · multiplier / 2^(31 + shift))`, rounding half toward +∞,
/// saturated to i32. The only rounding rule of the crate's integer path.
#[inline]
pub fn requantize(acc: i32, r: Requant) -> i32 {
    let total = 31 + r.shift.clamp(-MAX_SHIFT, MAX_SHIFT);
    let product = i64::from(acc) * i64::from(r.multiplier);
    let rounded = if total > 0 {
        (product + (1i64 << (total - 1))) >> total
    } else {
        product << (-total)
    };
    rounded.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// Quantization of one layer's output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputQuant {
    /// Output zero point.
    pub zero_point: i32,
    /// Lowest output (the zero point for a fused ReLU).
    pub act_min: i32,
    /// Highest output.
    pub act_max: i32,
}

/// One layer's parameters, as views into the model file.
#[derive(Clone, Copy, Debug)]
pub struct LayerParams<'a> {
    /// Weights `[out][in][3][3]` or `[out][in]`, int8 as raw bytes.
    pub weights: &'a [u8],
    /// Biases, little-endian int32.
    pub bias: &'a [u8],
    /// Multipliers, little-endian int32.
    pub multiplier: &'a [u8],
    /// Shifts, little-endian int32.
    pub shift: &'a [u8],
}

fn le_i32(bytes: &[u8], index: usize) -> i32 {
    let start = index * 4;
    match bytes.get(start..start + 4) {
        Some(&[a, b, c, d]) => i32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

impl LayerParams<'_> {
    /// Bias of output channel `c`.
    pub fn bias(&self, c: usize) -> i32 {
        le_i32(self.bias, c)
    }

    /// Requantization of output channel `c`.
    pub fn requant(&self, c: usize) -> Requant {
        Requant {
            multiplier: le_i32(self.multiplier, c),
            shift: le_i32(self.shift, c),
        }
    }
}

/// Shape of a 3×3 convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Input channels.
    pub inputs: usize,
    /// Output channels.
    pub outputs: usize,
    /// Input side (square).
    pub in_side: usize,
    /// Stride.
    pub stride: usize,
}

impl ConvShape {
    /// Output side with padding 1.
    pub fn out_side(&self) -> usize {
        (self.in_side + 2)
            .saturating_sub(3)
            .checked_div(self.stride)
            .map_or(0, |s| s + 1)
    }
}

/// Longest im2col column: every input channel's 3×3 taps.
pub const MAX_COLUMN: usize = crate::model::MAX_CONV_CHANNELS * 9;

/// `Σ x[i]·w[i]` over int8 values (weights as raw bytes), wrapping in i32.
///
/// On the Cortex-M4 (`arm-dsp` feature) four products at a time: `SXTB16`
/// splits each word into two pairs of int16 lanes and `SMLAD` adds both
/// products of a pair. The same integers are summed in another order, so the
/// result is bit for bit the portable loop's (the QEMU parity check runs
/// this path against the host's).
#[inline]
pub fn dot_i8(x: &[i8], w: &[u8]) -> i32 {
    let n = x.len().min(w.len());
    let (x, w) = (x.get(..n).unwrap_or(&[]), w.get(..n).unwrap_or(&[]));
    let split = n - n % 4;
    let (x4, x_tail) = x.split_at(split);
    let (w4, w_tail) = w.split_at(split);
    let mut acc = dot_blocks_of_four(x4, w4);
    for (a, b) in x_tail.iter().zip(w_tail) {
        acc = acc.wrapping_add(i32::from(*a) * i32::from(*b as i8));
    }
    acc
}

#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
#[inline]
fn dot_blocks_of_four(x: &[i8], w: &[u8]) -> i32 {
    let mut acc = 0i32;
    for (xs, ws) in x.chunks_exact(4).zip(w.chunks_exact(4)) {
        let (&[a, b, c, d], &[e, f, g, h]) = (xs, ws) else {
            continue;
        };
        let xv = u32::from_le_bytes([a as u8, b as u8, c as u8, d as u8]);
        let wv = u32::from_le_bytes([e, f, g, h]);
        // SAFETY: register-only DSP arithmetic (ARMv7E-M), no memory access.
        unsafe {
            core::arch::asm!(
                "sxtb16 {x02}, {x}",
                "sxtb16 {x13}, {x}, ror #8",
                "sxtb16 {w02}, {w}",
                "sxtb16 {w13}, {w}, ror #8",
                "smlad {acc}, {x02}, {w02}, {acc}",
                "smlad {acc}, {x13}, {w13}, {acc}",
                x = in(reg) xv,
                w = in(reg) wv,
                x02 = out(reg) _,
                x13 = out(reg) _,
                w02 = out(reg) _,
                w13 = out(reg) _,
                acc = inout(reg) acc,
                options(pure, nomem, nostack),
            );
        }
    }
    acc
}

#[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
#[inline]
fn dot_blocks_of_four(x: &[i8], w: &[u8]) -> i32 {
    x.iter().zip(w).fold(0i32, |acc, (a, b)| {
        acc.wrapping_add(i32::from(*a) * i32::from(*b as i8))
    })
}

/// 3×3 convolution, padding 1: `input` `[in][side][side]` → `output`
/// `[out][out_side][out_side]`.
///
/// Loop order (output-stationary, im2col): for each output pixel its input
/// column (every channel's 3×3 taps, padding cells holding `zp_in`) is
/// gathered once and dotted with each output channel's filter, which is
/// contiguous in the model file. `Σ (x − zp)·w = Σ x·w − zp·Σ w`, so the zero
/// point costs one dot product per channel and layer (`zp_in` dotted with the
/// filter), not one subtraction per product. Shapes over [`MAX_COLUMN`]
/// leave `output` unwritten, and the zero point must be an int8 value (the
/// model parser guarantees both).
pub fn conv3x3(
    shape: ConvShape,
    params: &LayerParams<'_>,
    input: &[i8],
    input_zero_point: i32,
    quant: OutputQuant,
    output: &mut [i8],
) {
    let side = shape.in_side;
    let out_side = shape.out_side();
    let taps = shape.inputs * 9;
    if taps > MAX_COLUMN || shape.outputs > crate::model::MAX_CONV_CHANNELS {
        return;
    }
    let zp = input_zero_point.clamp(-128, 127) as i8;
    let mut column = [zp; MAX_COLUMN];
    let column = column.get_mut(..taps).unwrap_or(&mut []);
    // Per output channel, read once per layer rather than per pixel:
    // bias − zp·Σw, and the requantization.
    let mut offset = [0i32; crate::model::MAX_CONV_CHANNELS];
    let mut requants = [Requant {
        multiplier: 0,
        shift: 0,
    }; crate::model::MAX_CONV_CHANNELS];
    for (c, (o, r)) in offset
        .iter_mut()
        .zip(requants.iter_mut())
        .enumerate()
        .take(shape.outputs)
    {
        let filter = params.weights.get(c * taps..(c + 1) * taps).unwrap_or(&[]);
        *o = params.bias(c).wrapping_sub(dot_i8(column, filter));
        *r = params.requant(c);
    }
    let plane_len = out_side * out_side;
    for oy in 0..out_side {
        for ox in 0..out_side {
            gather_column(
                input,
                side,
                oy * shape.stride,
                ox * shape.stride,
                zp,
                column,
            );
            for (c, (o, r)) in offset.iter().zip(&requants).enumerate().take(shape.outputs) {
                let filter = params.weights.get(c * taps..(c + 1) * taps).unwrap_or(&[]);
                let acc = o.wrapping_add(dot_i8(column, filter));
                let q = quant.zero_point.saturating_add(requantize(acc, *r));
                if let Some(out) = output.get_mut(c * plane_len + oy * out_side + ox) {
                    *out = q.clamp(quant.act_min, quant.act_max) as i8;
                }
            }
        }
    }
}

/// The 3×3 taps around input `(y0 + 1, x0 + 1)` of every channel, in filter
/// order `[channel][ky][kx]`; cells outside the input hold `zp`.
fn gather_column(input: &[i8], side: usize, y0: usize, x0: usize, zp: i8, column: &mut [i8]) {
    let plane = side * side;
    let interior_columns = x0 >= 1 && x0 + 1 < side;
    for (i, taps) in column.chunks_exact_mut(9).enumerate() {
        for (ky, row) in taps.chunks_exact_mut(3).enumerate() {
            // Input row y0 + ky − 1, columns x0 − 1 ..= x0 + 1.
            let y = (y0 + ky).checked_sub(1).filter(|y| *y < side);
            if let (Some(y), true) = (y, interior_columns) {
                // All three cells inside: one copy.
                let start = i * plane + y * side + x0 - 1;
                if let Some(cells) = input.get(start..start + 3) {
                    row.copy_from_slice(cells);
                    continue;
                }
            }
            for (kx, cell) in row.iter_mut().enumerate() {
                let x = (x0 + kx).checked_sub(1).filter(|x| *x < side);
                *cell = match (y, x) {
                    (Some(y), Some(x)) => {
                        input.get(i * plane + y * side + x).copied().unwrap_or(zp)
                    }
                    _ => zp,
                };
            }
        }
    }
}

/// The int32 accumulators of a fully connected layer: `acc[c] = bias[c] +
/// Σ (x − zp)·w[c]`.
pub fn fully_connected_acc(
    params: &LayerParams<'_>,
    input: &[i8],
    input_zero_point: i32,
    acc: &mut [i32],
) {
    let inputs = input.len();
    for (c, out) in acc.iter_mut().enumerate() {
        let row = params
            .weights
            .get(c * inputs..(c + 1) * inputs)
            .unwrap_or(&[]);
        let weight_sum = row
            .iter()
            .fold(0i32, |s, w| s.wrapping_add(i32::from(*w as i8)));
        *out = params
            .bias(c)
            .wrapping_add(dot_i8(input, row))
            .wrapping_sub(input_zero_point.wrapping_mul(weight_sum));
    }
}

/// A fully connected layer with requantized int8 outputs.
pub fn fully_connected(
    params: &LayerParams<'_>,
    input: &[i8],
    input_zero_point: i32,
    quant: OutputQuant,
    acc: &mut [i32],
    output: &mut [i8],
) {
    fully_connected_acc(params, input, input_zero_point, acc);
    for (c, (a, out)) in acc.iter().zip(output.iter_mut()).enumerate() {
        let q = quant
            .zero_point
            .saturating_add(requantize(*a, params.requant(c)));
        *out = q.clamp(quant.act_min, quant.act_max) as i8;
    }
}

/// Q31 multiplier and shift of a positive real ratio (export side; also
/// used by the tests). `None` when the ratio is not finite and positive or
/// out of the shift range.
pub fn requant_of(ratio: f64) -> Option<Requant> {
    if !(ratio.is_finite() && ratio > 0.0) {
        return None;
    }
    // ratio = m · 2^exp with m in [0.5, 1).
    let mut exp = 0i32;
    let mut m = ratio;
    while m >= 1.0 && exp < 64 {
        m /= 2.0;
        exp += 1;
    }
    while m < 0.5 && exp > -64 {
        m *= 2.0;
        exp -= 1;
    }
    let mut q = libm::round(m * (1u64 << 31) as f64) as i64;
    if q == 1i64 << 31 {
        q /= 2;
        exp += 1;
    }
    let shift = -exp;
    (-MAX_SHIFT..=MAX_SHIFT)
        .contains(&shift)
        .then_some(Requant {
            multiplier: q as i32,
            shift,
        })
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    fn le(values: &[i32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// A straightforward reference: `floor(acc·M/2^t + 1/2)` in exact
    /// 128-bit rational arithmetic.
    fn reference_requant(acc: i32, r: Requant) -> i32 {
        let t = 31 + r.shift;
        let num = 2 * acc as i128 * r.multiplier as i128 + (1i128 << t);
        let q = num.div_euclid(1i128 << (t + 1));
        q.clamp(i32::MIN as i128, i32::MAX as i128) as i32
    }

    #[test]
    fn requantize_rounds_half_up() {
        let half = Requant {
            multiplier: 1 << 30,
            shift: 0,
        }; // × 0.5
        assert_eq!(requantize(3, half), 2); // 1.5 → 2
        assert_eq!(requantize(-3, half), -1); // −1.5 → −1
        assert_eq!(requantize(4, half), 2);
        let r = requant_of(0.25).unwrap();
        assert_eq!((r.multiplier, r.shift), (1 << 30, 1));
        assert!(requant_of(0.0).is_none() && requant_of(f64::NAN).is_none());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        #[test]
        fn requantize_matches_real_arithmetic(acc in any::<i32>(), ratio in 1e-6f64..4.0) {
            let r = requant_of(ratio).unwrap();
            prop_assert!((r.multiplier as f64 / 2f64.powi(31 + r.shift) - ratio).abs() <= ratio * 1e-9);
            prop_assert_eq!(requantize(acc, r), reference_requant(acc, r));
        }

        #[test]
        fn dot_matches_a_widened_sum(pairs in proptest::collection::vec((any::<i8>(), any::<u8>()), 0..300)) {
            let (x, w): (Vec<i8>, Vec<u8>) = pairs.into_iter().unzip();
            let exact: i64 = x.iter().zip(&w).map(|(a, b)| i64::from(*a) * i64::from(*b as i8)).sum();
            prop_assert_eq!(i64::from(dot_i8(&x, &w)), exact);
        }

        #[test]
        fn conv_matches_a_reference(
            inputs in 1usize..4, outputs in 1usize..4, side in 1usize..7, stride in 1usize..3,
            seed in any::<u64>(), zp in -20i32..20, out_zp in -128i32..0,
        ) {
            let shape = ConvShape { inputs, outputs, in_side: side, stride };
            let mut s = seed;
            let mut next = || { s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); (s >> 33) as i32 };
            let input: Vec<i8> = (0..inputs * side * side).map(|_| (next() % 256 - 128) as i8).collect();
            let weights: Vec<u8> = (0..outputs * inputs * 9).map(|_| (next() % 255 - 127) as i8 as u8).collect();
            let bias: Vec<i32> = (0..outputs).map(|_| next() % 2000 - 1000).collect();
            let reqs: Vec<Requant> = (0..outputs).map(|_| requant_of(0.001 + (next() % 1000) as f64 / 20000.0).unwrap()).collect();
            let (bias_b, mult_b, shift_b) = (
                le(&bias),
                le(&reqs.iter().map(|r| r.multiplier).collect::<Vec<_>>()),
                le(&reqs.iter().map(|r| r.shift).collect::<Vec<_>>()),
            );
            let params = LayerParams { weights: &weights, bias: &bias_b, multiplier: &mult_b, shift: &shift_b };
            let quant = OutputQuant { zero_point: out_zp, act_min: out_zp, act_max: 127 };
            let out_side = shape.out_side();
            let mut out = std::vec![0i8; outputs * out_side * out_side];
            conv3x3(shape, &params, &input, zp, quant, &mut out);
            for c in 0..outputs {
                for oy in 0..out_side {
                    for ox in 0..out_side {
                        let mut acc = bias[c] as i64;
                        for i in 0..inputs {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let y = (oy * stride + ky) as i64 - 1;
                                    let x = (ox * stride + kx) as i64 - 1;
                                    let v = if y < 0 || x < 0 || y >= side as i64 || x >= side as i64 {
                                        zp as i64
                                    } else {
                                        input[(i * side + y as usize) * side + x as usize] as i64
                                    };
                                    acc += (v - zp as i64) * weights[((c * inputs + i) * 3 + ky) * 3 + kx] as i8 as i64;
                                }
                            }
                        }
                        let q = (out_zp + reference_requant(acc as i32, reqs[c])).clamp(out_zp, 127);
                        prop_assert_eq!(out[(c * out_side + oy) * out_side + ox] as i32, q);
                    }
                }
            }
        }

        #[test]
        fn fully_connected_matches_a_reference(
            inputs in 1usize..40, outputs in 1usize..8, seed in any::<u64>(), zp in -128i32..127,
        ) {
            let mut s = seed;
            let mut next = || { s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); (s >> 33) as i32 };
            let input: Vec<i8> = (0..inputs).map(|_| (next() % 256 - 128) as i8).collect();
            let weights: Vec<u8> = (0..outputs * inputs).map(|_| (next() % 255 - 127) as i8 as u8).collect();
            let bias: Vec<i32> = (0..outputs).map(|_| next() % 2000 - 1000).collect();
            let r = requant_of(0.003).unwrap();
            let (b, m, sh) = (le(&bias), le(&std::vec![r.multiplier; outputs]), le(&std::vec![r.shift; outputs]));
            let params = LayerParams { weights: &weights, bias: &b, multiplier: &m, shift: &sh };
            let quant = OutputQuant { zero_point: 3, act_min: -128, act_max: 127 };
            let mut acc = std::vec![0i32; outputs];
            let mut out = std::vec![0i8; outputs];
            fully_connected(&params, &input, zp, quant, &mut acc, &mut out);
            for c in 0..outputs {
                let expect: i64 = bias[c] as i64 + (0..inputs).map(|i| (input[i] as i64 - zp as i64) * weights[c * inputs + i] as i8 as i64).sum::<i64>();
                prop_assert_eq!(acc[c] as i64, expect);
                prop_assert_eq!(out[c] as i32, (3 + reference_requant(expect as i32, r)).clamp(-128, 127));
            }
        }
    }
}
