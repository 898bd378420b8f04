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
