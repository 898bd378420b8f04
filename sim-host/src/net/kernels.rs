//! The loops a convolution reduces to, each compiled twice: for AVX2 with
//! FMA when the CPU has them (checked at run time) and portably. Every
//! multiply-add is `f32::mul_add`, rounded once in both builds, in the same
//! order: the two give the same bits, so a run's result does not depend on
//! which one a machine takes.
//!
//!
//! A convolution reads its input through an offset table (see
//! [`crate::net::conv`]): `[position][in · 9]`, each cell the input's
//! offset within its sample or [`PADDING`]. Nothing is gathered into a
//! matrix first. Output channels `O` are a compile-time width (8 or 16),
//! one or two vector registers.

/// A tap on the zero padding.
pub const PADDING: u32 = u32::MAX;

/// Independent sums a row's multiply-adds are spread over (column `k`
/// into sum `k % LANES`), so that the adds do not wait on each other.
const LANES: usize = 4;

dispatched! {
    /// `out[sample · P + p] = bias + Σ_k input(sample, p, k) · w_t[k]`,
    /// `w_t` the weight transposed (`[in · 9][O]`); column `k` goes into
    /// partial sum `k % 4`, and the partial sums are added pairwise.
    pub fn forward<const O: usize>(
        offsets: &[u32],
        columns: usize,
        input: &[f32],
        sample_stride: usize,
        w_t: &[[f32; O]],
        bias: &[f32; O],
        out: &mut [[f32; O]],
    ) {
        let positions = offsets.len() / columns;
        for (row, acc) in out.iter_mut().enumerate() {
            let base = (row / positions) * sample_stride;
            let taps = &offsets[(row % positions) * columns..][..columns];
            let mut sums = [[0.0f32; O]; LANES];
            for (taps, w) in taps.chunks_exact(LANES).zip(w_t.chunks_exact(LANES)) {
                for lane in 0..LANES {
                    if taps[lane] != PADDING {
                        let x = input[base + taps[lane] as usize];
                        for o in 0..O {
                            sums[lane][o] = x.mul_add(w[lane][o], sums[lane][o]);
                        }
                    }
                }
            }
            let rest = taps.chunks_exact(LANES).remainder();
            let w_rest = &w_t[taps.len() - rest.len()..];
            for (&offset, w) in rest.iter().zip(w_rest) {
                if offset != PADDING {
                    let x = input[base + offset as usize];
                    for o in 0..O {
                        sums[0][o] = x.mul_add(w[o], sums[0][o]);
                    }
                }
            }
            for o in 0..O {
                acc[o] = bias[o] + ((sums[0][o] + sums[1][o]) + (sums[2][o] + sums[3][o]));
            }
        }
    }
}

dispatched! {
    /// `d_w_t[k] = Σ_rows input(row, k) · d_out[row]`: the weight's
    /// gradient, transposed (`[in · 9][O]`).
    pub fn weight_gradient<const O: usize>(
        offsets: &[u32],
        columns: usize,
        input: &[f32],
        sample_stride: usize,
        d_out: &[[f32; O]],
        d_w_t: &mut [[f32; O]],
    ) {
        let positions = offsets.len() / columns;
        d_w_t.fill([0.0; O]);
        for (row, d) in d_out.iter().enumerate() {
            let base = (row / positions) * sample_stride;
            let taps = &offsets[(row % positions) * columns..][..columns];
            for (&offset, g) in taps.iter().zip(d_w_t.iter_mut()) {
                if offset != PADDING {
                    let x = input[base + offset as usize];
                    for o in 0..O {
                        g[o] = x.mul_add(d[o], g[o]);
                    }
                }
            }
        }
    }
}

dispatched! {
    /// `d_input(row, k) += Σ_o d_out[row][o] · w[o][k]`, scattered through
    /// the offsets; `d_input` is zeroed first. `scratch` holds one row
    /// (`in · 9`).
    pub fn input_gradient<const O: usize>(
        offsets: &[u32],
        columns: usize,
        d_out: &[[f32; O]],
        w: &[f32],
        sample_stride: usize,
        scratch: &mut [f32],
        d_input: &mut [f32],
    ) {
        let positions = offsets.len() / columns;
        d_input.fill(0.0);
        let scratch = &mut scratch[..columns];
        for (row, d) in d_out.iter().enumerate() {
            scratch.fill(0.0);
            for (o, w_row) in w.chunks_exact(columns).take(O).enumerate() {
                let g = d[o];
                for (s, &w) in scratch.iter_mut().zip(w_row) {
                    *s = g.mul_add(w, *s);
                }
            }
            let base = (row / positions) * sample_stride;
            let taps = &offsets[(row % positions) * columns..][..columns];
            for (&offset, &s) in taps.iter().zip(scratch.iter()) {
                if offset != PADDING {
                    d_input[base + offset as usize] += s;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random convolution-like problem: `samples` samples of `stride`
    /// inputs, `positions` rows each reading `columns` taps, about one in
    /// six on the padding.
    struct Problem {
        offsets: Vec<u32>,
        columns: usize,
        input: Vec<f32>,
        stride: usize,
    }

    fn problem(samples: usize, positions: usize, columns: usize, rng: &mut ChaCha8Rng) -> Problem {
        let stride = 50;
        let offsets = (0..positions * columns)
            .map(|_| {
                if rng.random_range(0..6) == 0 {
                    PADDING
                } else {
                    rng.random_range(0..stride as u32)
                }
            })
            .collect();
        let input = (0..samples * stride)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        Problem {
            offsets,
            columns,
            input,
            stride,
        }
    }

    fn random_rows<const O: usize>(n: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; O]> {
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect()
    }

    /// The forward one row and one channel at a time, in the order its doc
    /// states.
    fn forward_by_its_order<const O: usize>(
        p: &Problem,
        w_t: &[[f32; O]],
        bias: &[f32; O],
        rows: usize,
    ) -> Vec<[f32; O]> {
        let positions = p.offsets.len() / p.columns;
        (0..rows)
            .map(|row| {
                std::array::from_fn(|o| {
                    let mut sums = [0.0f32; LANES];
                    for k in 0..p.columns {
                        let tap = p.offsets[(row % positions) * p.columns + k];
                        if tap != PADDING {
                            let x = p.input[(row / positions) * p.stride + tap as usize];
                            sums[k % LANES] = x.mul_add(w_t[k][o], sums[k % LANES]);
                        }
                    }
                    bias[o] + ((sums[0] + sums[1]) + (sums[2] + sums[3]))
                })
            })
            .collect()
    }

    fn check_forward<const O: usize>(positions: usize, columns: usize, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let samples = 3;
        let p = problem(samples, positions, columns, &mut rng);
        let w_t = random_rows::<O>(columns, &mut rng);
        let bias = random_rows::<O>(1, &mut rng)[0];
        let mut out = vec![[0.0f32; O]; samples * positions];
        forward::<O>(
            &p.offsets, columns, &p.input, p.stride, &w_t, &bias, &mut out,
        );
        let expected = forward_by_its_order(&p, &w_t, &bias, out.len());
        for (row, (a, b)) in out.iter().zip(&expected).enumerate() {
            for o in 0..O {
                assert_eq!(a[o].to_bits(), b[o].to_bits(), "row {row}, channel {o}");
            }
        }
    }

    #[test]
    fn the_forward_adds_in_its_stated_order_bit_for_bit() {
        // Even and odd positions (a pair's remainder), whole and partial
        // lane blocks.
        for (seed, (positions, columns)) in [(144, 36), (9, 144), (7, 37), (1, 5)]
            .into_iter()
            .enumerate()
        {
            check_forward::<8>(positions, columns, seed as u64);
            check_forward::<16>(positions, columns, seed as u64 + 10);
        }
    }

    fn check_weight_gradient<const O: usize>(positions: usize, columns: usize, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let samples = 3;
        let p = problem(samples, positions, columns, &mut rng);
        let d_out = random_rows::<O>(samples * positions, &mut rng);
        let mut d_w_t = random_rows::<O>(columns, &mut rng);
        weight_gradient::<O>(&p.offsets, columns, &p.input, p.stride, &d_out, &mut d_w_t);
        for (k, column) in d_w_t.iter().enumerate() {
            for o in 0..O {
                // Every row in order, from zero.
                let mut sum = 0.0f32;
                for (row, d) in d_out.iter().enumerate() {
                    let tap = p.offsets[(row % positions) * columns + k];
                    if tap != PADDING {
                        let x = p.input[(row / positions) * p.stride + tap as usize];
                        sum = x.mul_add(d[o], sum);
                    }
                }
                assert_eq!(
                    column[o].to_bits(),
                    sum.to_bits(),
                    "column {k}, channel {o}"
                );
            }
        }
    }

    #[test]
    fn the_weight_gradient_adds_rows_in_order_bit_for_bit() {
        for (seed, (positions, columns)) in [(144, 36), (9, 144), (7, 37)].into_iter().enumerate() {
            check_weight_gradient::<8>(positions, columns, seed as u64);
            check_weight_gradient::<16>(positions, columns, seed as u64 + 10);
        }
    }
}
