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

/// 3×3 convolution, padding 1: `input` `[in][side][side]` → `output`
/// `[out][out_side][out_side]`.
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
    for c in 0..shape.outputs {
        let requant = params.requant(c);
        let bias = params.bias(c);
        let filter = params
            .weights
            .get(c * shape.inputs * 9..(c + 1) * shape.inputs * 9)
            .unwrap_or(&[]);
        for oy in 0..out_side {
            for ox in 0..out_side {
                let mut acc = bias;
                // Kernel rows and columns inside the input (the rest is padding).
                let y0 = (oy * shape.stride) as isize - 1;
                let x0 = (ox * shape.stride) as isize - 1;
                for (i, taps) in filter.chunks_exact(9).enumerate() {
                    let plane = i * side * side;
                    for ky in 0..3 {
                        let y = y0 + ky as isize;
                        if y < 0 || y >= side as isize {
                            continue;
                        }
                        let row = plane + y as usize * side;
                        for kx in 0..3 {
                            let x = x0 + kx as isize;
                            if x < 0 || x >= side as isize {
                                continue;
                            }
                            let v = input.get(row + x as usize).map_or(0, |v| i32::from(*v));
                            let w = taps.get(ky * 3 + kx).map_or(0, |w| i32::from(*w as i8));
                            acc = acc.wrapping_add((v - input_zero_point) * w);
                        }
                    }
                }
                let q = quant.zero_point.saturating_add(requantize(acc, requant));
                if let Some(out) = output.get_mut((c * out_side + oy) * out_side + ox) {
                    *out = q.clamp(quant.act_min, quant.act_max) as i8;
                }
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
        let mut sum = params.bias(c);
        for (x, w) in input.iter().zip(row) {
            sum = sum.wrapping_add((i32::from(*x) - input_zero_point) * i32::from(*w as i8));
        }
        *out = sum;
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
