//! Integer kernels on the DSP extension's 16-bit lanes: 3×3 convolution
//! (padding 1, stride 1 or 2), fully connected, and the one requantization
//! rule of the crate.
//!
//! **Numbers.** A tensor has a scale `s` and a zero point `zp`
//! (`real = s·(q − zp)`). Activations are kept as int16 *offsets* `q − zp`,
//! two to a 32-bit word (low lane: the even channel). Padding and ReLU's
//! floor are then 0, no zero point enters a product, and SMLAD multiplies
//! two lanes at once. Weights are symmetric per output channel, int8 or
//! (where the model says so, [`WeightWidth`]) int16; biases are int32 at
//! `s_in·s_w[c]`:
//!
//! ```text
//! acc[c] = bias[c] + Σ offset·w[c]                       (int32, wrapping)
//! out[c] = clamp(requantize(acc[c], M[c]), 0, relu_max)  (the next tensor's offset)
//! ```
//!
//! with `M[c] ≈ s_in·s_w[c]/s_out`. Every layer that is requantized ends in
//! a ReLU, quantized over `[0, max]` in `relu_max` steps (255 for 8 bits,
//! at most [`MAX_RELU_OFFSET`] = 4095 for 12): its offsets are
//! `0..=relu_max`. The lanes hold 16 bits, so 12-bit activations cost the
//! kernels nothing.
//!
//! **Layout** (the model file stores it so; the parser checks the lengths):
//! activations channel-last (HWC) inside a one-pixel zero border, so every
//! 3×3 window is three contiguous runs of `3·C_in` lanes and no pixel needs
//! an edge case. Filters are `[ky][kx][c_in]`, rows of fully connected
//! layers `[in]`. Weights go by pairs of output channels, in groups of four
//! inputs: `[channel c][channel c+1]`. An int8 group is 4 bytes stored
//! `[w0 w2 w1 w3]`, so that `SXTB16 w` and `SXTB16 w, ROR #8` are the lane
//! pairs `(w0, w1)` and `(w2, w3)` matching the activation words `(x0, x1)`,
//! `(x2, x3)`; an int16 group is those two lane pairs as two words. A
//! convolution gathers the windows of two pixels into one column, word
//! pairs interleaved (`[a01 a23 b01 b23]` per four inputs), so the inner
//! loop reads one stream of activations and one of weights.
//!
//! **Two paths, one result.** With the `arm-dsp` feature on ARM the inner
//! loops are naked assembly over SXTB16, SMLAD and SMUAD (`mod dsp`: a 2×2
//! block of two pixels × two channels per group, conv0's nine taps read in
//! place, a whole fully connected layer in eight-input passes; one copy per
//! weight width); elsewhere
//! (`mod portable`) they are the same sums in Rust. Integer sums wrap, so
//! the order of the products cannot change a bit: the QEMU parity check
//! runs the DSP path against the host's, and the tests here check the
//! portable path against a plain reference.
//!
//! No function here can panic: lengths are matched by zipped chunk
//! iterators, and a tensor shorter than its shape says yields fewer outputs,
//! never an out-of-bounds access.

/// Fixed-point multiplier of a requantization: `ratio = multiplier / 2^(33 + exponent)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Requant {
    /// Multiplier; `[2^30, 2^31)` for full precision.
    pub multiplier: i32,
    /// Extra right shift, `0..=MAX_EXPONENT` (taken modulo 32 above that).
    pub exponent: u32,
}

impl Requant {
    /// From a record's little-endian multiplier and exponent words.
    #[inline(always)]
    fn of_words(multiplier: u32, exponent: u32) -> Self {
        Self {
            multiplier: u32::from_le(multiplier) as i32,
            exponent: u32::from_le(exponent),
        }
    }
}

/// Largest exponent: ratios down to about `2^−64`.
pub const MAX_EXPONENT: u32 = 31;

/// `floor(acc·M / 2^(33 + e) + 1/2)`: round half up, one rounding, exact.
///
/// As CMSIS-NN's single-rounding `arm_nn_requantize`, in 32-bit steps: the
/// high word of the 64-bit product (one `SMMUL`), an arithmetic shift, and
/// `(r + 1) >> 1`. `|acc·M| ≤ 2^62`, so the high word lies in `[−2^30, 2^30]`
/// and nothing overflows for any argument.
#[inline(always)]
pub fn requantize(acc: i32, r: Requant) -> i32 {
    let high = ((i64::from(acc) * i64::from(r.multiplier)) >> 32) as i32;
    (high.wrapping_shr(r.exponent) + 1) >> 1
}

/// The multiplier and exponent of a ratio in `(0, 1/4)` (export side).
/// `None` for a ratio that is not finite, not positive, or ≥ 1/4 (an output
/// step under four accumulator steps, which no layer of this network has).
pub fn requant_of(ratio: f64) -> Option<Requant> {
    if !(ratio.is_finite() && ratio > 0.0 && ratio < 0.25) {
        return None;
    }
    // ratio·2^(33+e) in [2^30, 2^31): e = floor(−log2(ratio)) − 3.
    let mut exponent = 0u32;
    let mut m = ratio * 8_589_934_592.0; // 2^33
    while m < 1_073_741_824.0 && exponent < MAX_EXPONENT {
        m *= 2.0;
        exponent += 1;
    }
    let multiplier = libm::round(m);
    // Rounding up to 2^31 leaves the i32 range: halve it and shift one less.
    let (multiplier, exponent) = if multiplier >= 2_147_483_648.0 {
        (multiplier / 2.0, exponent.checked_sub(1)?)
    } else {
        (multiplier, exponent)
    };
    Some(Requant {
        multiplier: multiplier as i32,
        exponent,
    })
}

/// Two int16 lanes in a word: `low` in bits 0..16.
#[inline(always)]
pub fn pack(low: i32, high: i32) -> u32 {
    (low as u16 as u32) | ((high as u16 as u32) << 16)
}

/// The low and high int16 lanes of a word.
#[inline(always)]
pub fn lanes(word: u32) -> (i32, i32) {
    (
        i32::from(word as u16 as i16),
        i32::from((word >> 16) as u16 as i16),
    )
}

/// The weight-byte permutation of one group of four: `[w0 w1 w2 w3]` is
/// stored `[w0 w2 w1 w3]` (its own inverse).
pub const INTERLEAVE: [usize; 4] = [0, 2, 1, 3];

#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
mod dsp {
    //! SXTB16 and SMLAD (ARMv7E-M: Cortex-M4/M7).
    use super::WeightWidth;

    /// The 2×2 block's sixteen multiply-accumulates of one group of int8
    /// weights: activation words a01 a23 b01 b23 in the four named
    /// registers (r8–r11 in some order), the channel pair's two weight words
    /// loaded from r1 into r12 and lr, accumulators a·c, a·c+1, b·c, b·c+1
    /// in r4–r7, r3 scratch. After `first`, each accumulator's first product
    /// is an SMUAD (no accumulator to clear).
    macro_rules! sixteen_macs {
        ($a01:literal, $a23:literal, $b01:literal, $b23:literal) => {
            concat!(
                "ldrd r12, lr, [r1], #8\n",
                "sxtb16 r3, r12\n",
                "smlad r4, ", $a01, ", r3, r4\n",
                "smlad r6, ", $b01, ", r3, r6\n",
                sixteen_macs!(@rest $a01, $a23, $b01, $b23),
            )
        };
        (first $a01:literal, $a23:literal, $b01:literal, $b23:literal) => {
            concat!(
                "ldrd r12, lr, [r1], #8\n",
                "sxtb16 r3, r12\n",
                "smuad r4, ", $a01, ", r3\n",
                "smuad r6, ", $b01, ", r3\n",
                "sxtb16 r12, r12, ror #8\n",
                "smlad r4, ", $a23, ", r12, r4\n",
                "smlad r6, ", $b23, ", r12, r6\n",
                "sxtb16 r3, lr\n",
                "smuad r5, ", $a01, ", r3\n",
                "smuad r7, ", $b01, ", r3\n",
                "sxtb16 lr, lr, ror #8\n",
                "smlad r5, ", $a23, ", lr, r5\n",
                "smlad r7, ", $b23, ", lr, r7\n",
            )
        };
        (@rest $a01:literal, $a23:literal, $b01:literal, $b23:literal) => {
            concat!(
                "sxtb16 r12, r12, ror #8\n",
                "smlad r4, ", $a23, ", r12, r4\n",
                "smlad r6, ", $b23, ", r12, r6\n",
                "sxtb16 r3, lr\n",
                "smlad r5, ", $a01, ", r3, r5\n",
                "smlad r7, ", $b01, ", r3, r7\n",
                "sxtb16 lr, lr, ror #8\n",
                "smlad r5, ", $a23, ", lr, r5\n",
                "smlad r7, ", $b23, ", lr, r7\n",
            )
        };
    }

    /// [`sixteen_macs`] for a group of int16 weights: each channel's two
    /// weight words are already the lane pairs, loaded together into r12
    /// and lr (ten instructions, where int8 weights take thirteen).
    #[rustfmt::skip]
    macro_rules! sixteen_wide_macs {
        ($($first:ident)? $a01:literal, $a23:literal, $b01:literal, $b23:literal) => {
            concat!(
                sixteen_wide_macs!(@channel [$($first)?] "r4", "r6", $a01, $a23, $b01, $b23),
                sixteen_wide_macs!(@channel [$($first)?] "r5", "r7", $a01, $a23, $b01, $b23),
            )
        };
        // One channel's eight products into pixel a's and pixel b's accumulators.
        (@channel [$($first:ident)?] $acc_a:literal, $acc_b:literal,
         $a01:literal, $a23:literal, $b01:literal, $b23:literal) => {
            concat!(
                "ldrd r12, lr, [r1], #8\n",
                sixteen_wide_macs!(@start $($first)? $acc_a, $a01),
                sixteen_wide_macs!(@start $($first)? $acc_b, $b01),
                "smlad ", $acc_a, ", ", $a23, ", lr, ", $acc_a, "\n",
                "smlad ", $acc_b, ", ", $b23, ", lr, ", $acc_b, "\n",
            )
        };
        (@start first $acc:literal, $x:literal) => {
            concat!("smuad ", $acc, ", ", $x, ", r12\n")
        };
        (@start $acc:literal, $x:literal) => {
            concat!("smlad ", $acc, ", ", $x, ", r12, ", $acc, "\n")
        };
    }

    /// The three taps of a window row read in place (r0 at the row's first
    /// pixel, two words a pixel): pixels 0 and 1, then 1 and 2, then 2 and
    /// 3 — the second tap's pixel a is the first tap's pixel b, still in
    /// registers, so a tap after the first loads two words.
    macro_rules! window_row {
        ($macs:ident $($first:ident)?) => {
            concat!(
                "ldm r0, {{r8, r9, r10, r11}}\n",
                $macs!($($first)? "r8", "r9", "r10", "r11"),
                "ldrd r8, r9, [r0, #16]\n",
                $macs!("r10", "r11", "r8", "r9"),
                "ldrd r10, r11, [r0, #24]\n",
                $macs!("r8", "r9", "r10", "r11"),
            )
        };
    }

    /// The convolution loops of one weight width (`$macs`: the group's
    /// sixteen multiply-accumulates, loading its own weights).
    macro_rules! conv_loops {
        ($macs:ident, $blocks:ident, $in_place:ident) => {
            /// [`super::conv_blocks`] in assembly: for each of `pairs` channel
            /// pairs, the 2×2 block of `groups` groups, accumulators from zero,
            /// stored to `out` (four per pair). Inner loop: r0 column, r1 weights,
            /// r2 groups left, r4–r7 accumulators, r8–r11 four activation words,
            /// r12/lr weight words, r3 scratch; the outer loop's counters live
            /// on the stack. The first group starts the accumulators (SMUAD).
            ///
            /// # Safety
            /// `groups` must be at least 1 if `pairs` is not 0; `column` must be
            /// valid for `4·groups` words, `weights` for `groups·pairs` groups
            /// of the width's words, `out` for `4·pairs` words.
            #[unsafe(naked)]
            unsafe extern "C" fn $blocks(
                column: *const u32,
                weights: *const u32,
                groups: usize,
                pairs: usize,
                out: *mut i32,
            ) {
                core::arch::naked_asm!(
                    "push {{r4-r11, lr}}",
                    // [sp]: column, [sp+4]: groups, [sp+8]: pairs; `out` was at [sp+36], now [sp+48].
                    "push {{r0, r2, r3}}",
                    "cmp r3, #0",
                    "beq 4f",
                    "3:",
                    "ldr r0, [sp]",
                    "ldr r2, [sp, #4]",
                    "ldm r0!, {{r8, r9, r10, r11}}",
                    $macs!(first "r8", "r9", "r10", "r11"),
                    "subs r2, r2, #1",
                    "beq 2f",
                    "1:",
                    "ldm r0!, {{r8, r9, r10, r11}}",
                    $macs!("r8", "r9", "r10", "r11"),
                    "subs r2, r2, #1",
                    "bne 1b",
                    "2:",
                    "ldr r3, [sp, #48]",
                    "stm r3!, {{r4, r5, r6, r7}}",
                    "str r3, [sp, #48]",
                    "ldr r3, [sp, #8]",
                    "subs r3, r3, #1",
                    "str r3, [sp, #8]",
                    "bne 3b",
                    "4:",
                    "add sp, sp, #12",
                    "pop {{r4-r11, pc}}",
                );
            }

            /// The blocks' loop reading the two windows in place: for four
            /// input channels (two words a pixel) and stride 1, the group of
            /// a tap is the four words at the tap's pixel in pixel a's window
            /// (pixel b's tap is the next pixel), so no column is gathered.
            /// The nine taps are written out ([`window_row`]), r2 holding
            /// `pitch`, the bytes from a row's start to the next.
            ///
            /// # Safety
            /// `window` must be valid for two row pitches plus 32 bytes;
            /// `weights` for `9·pairs` groups of the width's words, `out` for
            /// `4·pairs` words.
            #[unsafe(naked)]
            unsafe extern "C" fn $in_place(
                window: *const u32,
                weights: *const u32,
                pairs: usize,
                out: *mut i32,
                pitch: usize,
            ) {
                core::arch::naked_asm!(
                    "push {{r4-r11, lr}}",
                    // [sp]: window, [sp+4]: pairs left, [sp+8]: out; pitch at [sp+48].
                    "push {{r0, r2, r3}}",
                    "ldr r2, [sp, #48]",
                    "ldr r3, [sp, #4]",
                    "cmp r3, #0",
                    "beq 9f",
                    "3:",
                    "ldr r0, [sp]",
                    window_row!($macs first),
                    "add r0, r0, r2",
                    window_row!($macs),
                    "add r0, r0, r2",
                    window_row!($macs),
                    "ldr r3, [sp, #8]",
                    "stm r3!, {{r4, r5, r6, r7}}",
                    "str r3, [sp, #8]",
                    "ldr r3, [sp, #4]",
                    "subs r3, r3, #1",
                    "str r3, [sp, #4]",
                    "bne 3b",
                    "9:",
                    "add sp, sp, #12",
                    "pop {{r4-r11, pc}}",
                );
            }
        };
    }

    conv_loops!(sixteen_macs, conv_blocks_loop, conv_blocks_in_place_loop);
    conv_loops!(
        sixteen_wide_macs,
        conv_blocks_wide_loop,
        conv_blocks_wide_in_place_loop
    );

    /// One eight-input pass of the dot-product loop over int8 rows: the
    /// activation words in r6–r9, four weight words (the pair's two rows ×
    /// two groups) loaded into r10–r12/lr, r3 scratch.
    macro_rules! int8_pass {
        () => {
            concat!(
                "ldm r1!, {{r10, r11, r12, lr}}\n",
                "sxtb16 r3, r10\n",
                "smlad r4, r6, r3, r4\n",
                "sxtb16 r10, r10, ror #8\n",
                "smlad r4, r7, r10, r4\n",
                "sxtb16 r3, r11\n",
                "smlad r5, r6, r3, r5\n",
                "sxtb16 r11, r11, ror #8\n",
                "smlad r5, r7, r11, r5\n",
                "sxtb16 r3, r12\n",
                "smlad r4, r8, r3, r4\n",
                "sxtb16 r12, r12, ror #8\n",
                "smlad r4, r9, r12, r4\n",
                "sxtb16 r3, lr\n",
                "smlad r5, r8, r3, r5\n",
                "sxtb16 lr, lr, ror #8\n",
                "smlad r5, r9, lr, r5\n",
            )
        };
    }

    /// [`int8_pass`] over int16 rows: the pass's eight weight words
    /// (`[c: w01 w23][c+1: w01 w23]` per four inputs) are the lane pairs
    /// themselves, two LDMs and eight SMLADs, no SXTB16.
    macro_rules! wide_pass {
        () => {
            concat!(
                "ldm r1!, {{r10, r11, r12, lr}}\n",
                "smlad r4, r6, r10, r4\n",
                "smlad r4, r7, r11, r4\n",
                "smlad r5, r6, r12, r5\n",
                "smlad r5, r7, lr, r5\n",
                "ldm r1!, {{r10, r11, r12, lr}}\n",
                "smlad r4, r8, r10, r4\n",
                "smlad r4, r9, r11, r4\n",
                "smlad r5, r8, r12, r5\n",
                "smlad r5, r9, lr, r5\n",
            )
        };
    }

    /// The dot-product loop of one weight width (`$pass`).
    macro_rules! dot_pairs_loop {
        ($pass:ident, $name:ident) => {
            /// `acc[p] += Σ x·w` for one input vector against each of `pairs`
            /// pairs of rows, eight inputs per pass: r0 inputs, r1 weights, r2
            /// passes left, r4/r5 the pair's accumulators, r6–r9 four
            /// activation words, r10–r12/lr weight words, r3 scratch. After a
            /// pair's `octets` passes the weights skip `skip` bytes (the rows'
            /// odd group, left to the caller); the outer loop's counters live
            /// on the stack.
            ///
            /// # Safety
            /// `x` must be valid for `4·octets` words, `weights` for `pairs`
            /// pairs of `octets` passes' words plus `skip` bytes, `acc` for
            /// `pairs` pairs.
            #[unsafe(naked)]
            unsafe extern "C" fn $name(
                x: *const u32,
                weights: *const u32,
                octets: usize,
                pairs: usize,
                acc: *mut [i32; 2],
                skip: usize,
            ) {
                core::arch::naked_asm!(
                    "push {{r4-r11, lr}}",
                    // [sp]: x, [sp+4]: octets, [sp+8]: pairs left; acc, skip at [sp+48], [sp+52].
                    "push {{r0, r2, r3}}",
                    "cbz r3, 9f",
                    "3:",
                    "ldr r0, [sp]",
                    "ldr r2, [sp, #4]",
                    "ldr r3, [sp, #48]",
                    "ldrd r4, r5, [r3]",
                    "cbz r2, 2f",
                    "1:",
                    "ldm r0!, {{r6, r7, r8, r9}}",
                    $pass!(),
                    "subs r2, r2, #1",
                    "bne 1b",
                    "2:",
                    "ldr r3, [sp, #48]",
                    "strd r4, r5, [r3], #8",
                    "str r3, [sp, #48]",
                    "ldr r3, [sp, #52]",
                    "add r1, r1, r3",
                    "ldr r3, [sp, #8]",
                    "subs r3, r3, #1",
                    "str r3, [sp, #8]",
                    "bne 3b",
                    "9:",
                    "add sp, sp, #12",
                    "pop {{r4-r11, pc}}",
                );
            }
        };
    }

    dot_pairs_loop!(int8_pass, dot_pairs_int8_loop);
    dot_pairs_loop!(wide_pass, dot_pairs_wide_loop);

    /// `acc[p] += Σ x·w` over the rows of pair `p` (`width.pair_words(x.len())`
    /// words) for every pair `weights` holds whole, the inputs' first
    /// `4·⌊len/4⌋` words only.
    #[inline(always)]
    pub fn dot_pairs_octets(x: &[u32], weights: &[u32], width: WeightWidth, acc: &mut [[i32; 2]]) {
        let octets = x.len() / 4;
        let pair = width.pair_words(x.len());
        let pairs = weights.len().checked_div(pair).unwrap_or(0).min(acc.len());
        let skip = 4 * (pair - width.pair_words(4 * octets));
        let run = match width {
            WeightWidth::Int8 => dot_pairs_int8_loop,
            WeightWidth::Int16 => dot_pairs_wide_loop,
        };
        // SAFETY: `x` holds `4·octets` words; `weights` `pairs` pairs of
        // `pair` words, of which the passes read the first `pair − skip/4`;
        // `acc` at least `pairs` pairs.
        unsafe {
            run(
                x.as_ptr(),
                weights.as_ptr(),
                octets,
                pairs,
                acc.as_mut_ptr(),
                skip,
            )
        };
    }

    /// The 2×2 blocks of a pixel pair read in place (four input channels,
    /// stride 1, pixel b right of pixel a): `window` starts at pixel a's
    /// window's top-left pixel, rows `pitch` words apart. Returns `false`,
    /// writing nothing, if `window` is too short.
    #[inline(always)]
    pub fn conv_blocks_in_place(
        window: &[u32],
        pitch: usize,
        weights: &[u32],
        width: WeightWidth,
        out: &mut [[i32; 4]],
    ) -> bool {
        // Two words a pixel; the last row reads four pixels (pixel b's last tap).
        let needed = (2 * pitch).saturating_add(8);
        let pairs = (weights.len() / (9 * width.group_words())).min(out.len());
        if window.len() < needed || pitch < 8 {
            return false;
        }
        let run = match width {
            WeightWidth::Int8 => conv_blocks_in_place_loop,
            WeightWidth::Int16 => conv_blocks_wide_in_place_loop,
        };
        // SAFETY: `window` holds the `needed` words the rows read, `weights`
        // `pairs` pairs of nine groups, `out` at least `pairs` blocks.
        unsafe {
            run(
                window.as_ptr(),
                weights.as_ptr(),
                pairs,
                out.as_mut_ptr().cast(),
                4 * pitch,
            );
        }
        true
    }

    /// The 2×2 blocks of every channel pair whose filters `weights` holds
    /// whole, into `out` (four accumulators per pair, from zero).
    #[inline(always)]
    pub fn conv_blocks(
        column: &[[u32; 4]],
        weights: &[u32],
        width: WeightWidth,
        out: &mut [[i32; 4]],
    ) {
        let groups = column.len();
        let pairs = weights
            .len()
            .checked_div(width.group_words() * groups)
            .unwrap_or(0)
            .min(out.len());
        let run = match width {
            WeightWidth::Int8 => conv_blocks_loop,
            WeightWidth::Int16 => conv_blocks_wide_loop,
        };
        // SAFETY: `pairs` is 0 unless `groups` ≥ 1; `weights` holds `pairs`
        // pairs of `groups` groups, `column` `groups` groups, `out` at
        // least `pairs` blocks.
        unsafe {
            run(
                column.as_ptr().cast(),
                weights.as_ptr(),
                groups,
                pairs,
                out.as_mut_ptr().cast(),
            );
        }
    }
}

#[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
mod portable {
    //! The assembly loops' sums in Rust, with SXTB16 and SMLAD written as
    //! integer arithmetic: the reference the QEMU parity check holds the
    //! M4's loops to.
    use super::{lanes, pack, WeightWidth};

    /// Bytes 0 and 2 sign-extended into the two lanes.
    #[inline(always)]
    pub fn sxtb16(w: u32) -> u32 {
        pack(i32::from(w as u8 as i8), i32::from((w >> 16) as u8 as i8))
    }

    /// Bytes 1 and 3 sign-extended into the two lanes.
    #[inline(always)]
    pub fn sxtb16_ror8(w: u32) -> u32 {
        sxtb16(w.rotate_right(8))
    }

    /// `acc + x.lo·y.lo + x.hi·y.hi`, wrapping.
    #[inline(always)]
    pub fn smlad(x: u32, y: u32, acc: i32) -> i32 {
        let ((a, b), (c, d)) = (lanes(x), lanes(y));
        acc.wrapping_add(a * c).wrapping_add(b * d)
    }

    /// One channel's four weights (`channel` 0 or 1 of the pair) as the two
    /// lane-pair words `(w0, w1)`, `(w2, w3)`, from a pair's group of
    /// `GROUP` words: 2 for int8 (one word a channel), 4 for int16.
    #[inline(always)]
    fn lane_pairs<const GROUP: usize>(w: &[u32; GROUP], channel: usize) -> (u32, u32) {
        let word = |i: usize| w.get(i).copied().map_or(0, u32::from_le);
        if GROUP == 2 {
            (sxtb16(word(channel)), sxtb16_ror8(word(channel)))
        } else {
            (word(2 * channel), word(2 * channel + 1))
        }
    }

    /// The 2×2 blocks of every channel pair whose filters `weights` holds
    /// whole, into `out` (four accumulators per pair, from zero).
    pub fn conv_blocks(
        column: &[[u32; 4]],
        weights: &[u32],
        width: WeightWidth,
        out: &mut [[i32; 4]],
    ) {
        match width {
            WeightWidth::Int8 => blocks::<2>(column, weights.as_chunks().0, out),
            WeightWidth::Int16 => blocks::<4>(column, weights.as_chunks().0, out),
        }
    }

    /// [`conv_blocks`] for groups of `GROUP` words.
    fn blocks<const GROUP: usize>(
        column: &[[u32; 4]],
        groups: &[[u32; GROUP]],
        out: &mut [[i32; 4]],
    ) {
        for (filters, out) in groups.chunks_exact(column.len().max(1)).zip(out) {
            *out = block_2x2(column, filters);
        }
    }

    /// `Σ x·w` for 2 pixels × 2 output channels: `column` holds the two
    /// pixels' inputs interleaved (`[a01 a23 b01 b23]` per four inputs),
    /// `weights` the channel pair's groups (`[c][c+1]` per four inputs).
    /// Returns `[a·w_c, a·w_c+1, b·w_c, b·w_c+1]`.
    ///
    /// Sixteen multiply-accumulates per group: eight SMLAD, after two loads
    /// and four SXTB16 (int8) or four loads (int16). On the M4 the loop is
    /// `dsp::conv_blocks`, written out because its fourteen live values need
    /// every register (LLVM, keeping r7 as frame pointer, spills).
    fn block_2x2<const GROUP: usize>(column: &[[u32; 4]], weights: &[[u32; GROUP]]) -> [i32; 4] {
        let [mut a0, mut a1, mut b0, mut b1] = [0; 4];
        for (x, w) in column.iter().zip(weights) {
            let [x0, x1, x2, x3] = *x;
            // One channel's four weights against both pixels.
            let macs = |(lo, hi): (u32, u32), a: i32, b: i32| {
                (
                    smlad(x1, hi, smlad(x0, lo, a)),
                    smlad(x3, hi, smlad(x2, lo, b)),
                )
            };
            (a0, b0) = macs(lane_pairs(w, 0), a0, b0);
            (a1, b1) = macs(lane_pairs(w, 1), a1, b1);
        }
        [a0, a1, b0, b1]
    }

    /// `acc[p] += Σ x·w` over the rows of pair `p` for every pair `weights`
    /// holds whole, the inputs' first `4·⌊len/4⌋` words only, as
    /// `dsp::dot_pairs_octets`.
    pub fn dot_pairs_octets(x: &[u32], weights: &[u32], width: WeightWidth, acc: &mut [[i32; 2]]) {
        let pair = width.pair_words(x.len()).max(1);
        match width {
            WeightWidth::Int8 => dot_pairs::<2>(x, weights, pair, acc),
            WeightWidth::Int16 => dot_pairs::<4>(x, weights, pair, acc),
        }
    }

    /// [`dot_pairs_octets`] for groups of `GROUP` words, pairs of `pair` words.
    fn dot_pairs<const GROUP: usize>(
        x: &[u32],
        weights: &[u32],
        pair: usize,
        acc: &mut [[i32; 2]],
    ) {
        let (x8, _) = x.as_chunks::<4>();
        for (acc, rows) in acc.iter_mut().zip(weights.chunks_exact(pair)) {
            let [mut a0, mut a1] = *acc;
            let inputs = x8.iter().flat_map(|x| x.as_chunks::<2>().0);
            for (x, w) in inputs.zip(rows.as_chunks::<GROUP>().0) {
                let ((l0, h0), (l1, h1)) = (lane_pairs(w, 0), lane_pairs(w, 1));
                a0 = smlad(x[1], h0, smlad(x[0], l0, a0));
                a1 = smlad(x[1], h1, smlad(x[0], l1, a1));
            }
            *acc = [a0, a1];
        }
    }
}

#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
use dsp::{conv_blocks, dot_pairs_octets};
#[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
use portable::{conv_blocks, dot_pairs_octets};

/// Words of a record of a requantized output channel: bias, multiplier,
/// exponent (little-endian int32 each).
pub const CHANNEL_RECORD: usize = 3;

/// Highest offset a model may give a ReLU output: 12 bits. With it the
/// products of no layer can sum past ±2^30 (half of int32, the rest left
/// to the bias): a convolution's 288 taps (32 channels) × 4095 × 127, an
/// int8 layer's 1600 inputs × 4095 × 127, an int16 layer's
/// [`MAX_WIDE_INPUTS`] × 4095 × [`MAX_WIDE_WEIGHT`].
pub const MAX_RELU_OFFSET: i32 = 4095;

/// Largest magnitude of an int16 weight ([`WeightWidth::Int16`]): 11 bits,
/// eight times finer than int8.
pub const MAX_WIDE_WEIGHT: i32 = 1023;

/// Most inputs (taps) of a layer of int16 weights.
pub const MAX_WIDE_INPUTS: usize = 256;

const _: () =
    assert!(MAX_WIDE_INPUTS as i64 * MAX_RELU_OFFSET as i64 * MAX_WIDE_WEIGHT as i64 <= 1 << 30);

/// A requantized ReLU output: the offset `0..=max` (`max` ≥ 0).
#[inline(always)]
fn relu(v: i32, max: i32) -> i32 {
    v.max(0).min(max)
}

/// How a layer's weights are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightWidth {
    /// int8, four to a word, each group of four [`INTERLEAVE`]d for SXTB16.
    Int8,
    /// int16 within ±[`MAX_WIDE_WEIGHT`], two to a word: each word is the
    /// lane pair SMLAD multiplies.
    Int16,
}

impl WeightWidth {
    /// Words of a channel pair's group of four inputs.
    pub const fn group_words(self) -> usize {
        match self {
            Self::Int8 => 2,
            Self::Int16 => 4,
        }
    }

    /// Words of a pair of rows over `x_words` activation words.
    pub const fn pair_words(self, x_words: usize) -> usize {
        x_words.saturating_mul(self.group_words()) / 2
    }

    /// Largest weight magnitude the width holds (int8 keeps −128 unused,
    /// so that every weight is symmetric).
    pub const fn max_weight(self) -> i32 {
        match self {
            Self::Int8 => 127,
            Self::Int16 => MAX_WIDE_WEIGHT,
        }
    }

    /// Words of `weights` weights.
    pub const fn words(self, weights: usize) -> usize {
        match self {
            Self::Int8 => weights / 4,
            Self::Int16 => weights / 2,
        }
    }
}

/// Shape of a 3×3 convolution with padding 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Input channels (a multiple of 4).
    pub inputs: usize,
    /// Output channels (a multiple of 4).
    pub outputs: usize,
    /// Input side (square, without the border).
    pub in_side: usize,
    /// Stride.
    pub stride: usize,
}

impl ConvShape {
    /// Output side: `(in_side − 1) / stride + 1`.
    pub fn out_side(&self) -> usize {
        self.in_side
            .checked_sub(1)
            .and_then(|s| s.checked_div(self.stride))
            .map_or(0, |s| s.saturating_add(1))
    }

    /// Weights of one filter.
    pub fn filter_len(&self) -> usize {
        self.inputs.saturating_mul(9)
    }
}

/// Words of a channel-last tensor of `side`² pixels with `channels` lanes,
/// with a one-pixel border (`padded`) or without.
pub fn tensor_words(side: usize, channels: usize, padded: bool) -> usize {
    let side = if padded { side.saturating_add(2) } else { side };
    side.saturating_mul(side).saturating_mul(channels / 2)
}

/// Words of the column of a pixel pair: two windows of up to
/// [`crate::model::MAX_CONV_CHANNELS`] inputs.
pub const COLUMN_WORDS: usize = 9 * crate::model::MAX_CONV_CHANNELS;

/// The blocks of the pixel pair at `a` (and its right neighbour), the
/// windows read in place; `false` where that path does not exist.
#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
#[inline(always)]
fn read_in_place(
    (oy, ox): (usize, usize),
    input: &[u32],
    in_pitch: usize,
    weights: Weights<'_>,
    blocks: &mut [[i32; 4]],
) -> bool {
    let pitch = in_pitch.wrapping_mul(2);
    let start = oy.wrapping_mul(pitch).wrapping_add(ox.wrapping_mul(2));
    input.get(start..).is_some_and(|window| {
        dsp::conv_blocks_in_place(window, pitch, weights.words, weights.width, blocks)
    })
}

/// Elsewhere the windows are always gathered.
#[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
#[inline(always)]
fn read_in_place(_: (usize, usize), _: &[u32], _: usize, _: Weights, _: &mut [[i32; 4]]) -> bool {
    false
}

/// A layer's weight words and how they are stored.
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a> {
    /// The words, in the layout of the module note.
    pub words: &'a [u32],
    /// int8 or int16.
    pub width: WeightWidth,
}

/// Accumulators of one pixel pair: four per channel pair.
pub const BLOCK_WORDS: usize = 2 * crate::model::MAX_CONV_CHANNELS;

/// 3×3 convolution with ReLU to `0..=relu_max`: `input` a bordered
/// channel-last tensor of `shape.in_side`, `output` channel-last of the
/// output side, bordered when `padded_output` (its border must already be
/// zero); `column` and `blocks` are scratch for [`COLUMN_WORDS`] and
/// [`BLOCK_WORDS`].
///
/// Output-stationary, 2 pixels × 2 output channels per block: the windows
/// of two pixels are gathered once into `column`, then every channel pair's
/// filters are dotted with it, so an activation word loaded serves two
/// filters and a weight word two pixels. An odd last pixel is computed as
/// its own pair and stored once.
#[allow(clippy::too_many_arguments)]
pub fn conv3x3(
    shape: ConvShape,
    weights: Weights<'_>,
    records: &[u32],
    relu_max: i32,
    input: &[u32],
    padded_output: bool,
    column: &mut [u32],
    blocks: &mut [i32],
    output: &mut [u32],
) {
    let out_side = shape.out_side();
    let filter = shape.filter_len();
    if out_side == 0 || filter == 0 {
        return;
    }
    let in_pitch = shape.in_side.wrapping_add(2);
    let in_pixel_words = shape.inputs / 2;
    let run = in_pixel_words.wrapping_mul(3); // words of one window row
    let (out_pitch, out_origin) = if padded_output {
        (out_side.wrapping_add(2), out_side.wrapping_add(3))
    } else {
        (out_side, 0)
    };
    let out_pixel_words = shape.outputs / 2;
    // Index arithmetic wraps rather than panics: a shape that does not fit
    // its tensors only makes `get` miss.
    let window_row = |(oy, ox): (usize, usize), ky: usize| -> &[[u32; 2]] {
        let start = oy
            .wrapping_mul(shape.stride)
            .wrapping_add(ky)
            .wrapping_mul(in_pitch)
            .wrapping_add(ox.wrapping_mul(shape.stride))
            .wrapping_mul(in_pixel_words);
        let row = input.get(start..start.wrapping_add(run)).unwrap_or(&[]);
        row.as_chunks::<2>().0
    };
    let out_at = |(oy, ox): (usize, usize)| {
        out_origin
            .wrapping_add(oy.wrapping_mul(out_pitch))
            .wrapping_add(ox)
            .wrapping_mul(out_pixel_words)
    };
    let next = |(oy, ox): (usize, usize)| {
        if ox + 1 < out_side {
            (oy, ox + 1)
        } else {
            (oy + 1, 0)
        }
    };
    let (column, _) = column.as_chunks_mut::<4>();
    let column = column.get_mut(..filter / 4).unwrap_or(&mut []);
    let (blocks, _) = blocks.as_chunks_mut::<4>();
    let blocks = blocks.get_mut(..out_pixel_words).unwrap_or(&mut []);
    let width = weights.width;
    let filters = width.words(shape.outputs.saturating_mul(filter));
    let weights = Weights {
        words: weights.words.get(..filters).unwrap_or(&[]),
        width,
    };
    let pixels = out_side.saturating_mul(out_side);
    // Four input channels at stride 1 with pairs inside rows: on the M4 the
    // windows are read in place (`dsp::conv_blocks_in_place`).
    let in_place = cfg!(all(feature = "arm-dsp", target_arch = "arm"))
        && shape.inputs == 4
        && shape.stride == 1
        && out_side.is_multiple_of(2);
    let mut spare = [0; crate::model::MAX_CONV_CHANNELS / 2];
    let mut a = (0, 0);
    for p in (0..pixels).step_by(2) {
        let single = p + 1 == pixels;
        let b = if single { a } else { next(a) };
        if !(in_place && read_in_place(a, input, in_pitch, weights, blocks)) {
            // The two windows, row by row, word pairs interleaved.
            let rows = column.chunks_exact_mut((column.len() / 3).max(1));
            for (ky, slots) in rows.enumerate() {
                let pairs = window_row(a, ky).iter().zip(window_row(b, ky));
                for (slot, (x, y)) in slots.iter_mut().zip(pairs) {
                    *slot = [x[0], x[1], y[0], y[1]];
                }
            }
            conv_blocks(column, weights.words, width, blocks);
        }
        // Pixel b's words lie after pixel a's. An odd last pixel is its own
        // pair (b = a, both halves of a block alike): written through b,
        // pixel a's copy goes to `spare`.
        let (head, tail) = output.split_at_mut_checked(out_at(b)).unwrap_or_default();
        let out_b = tail.get_mut(..blocks.len()).unwrap_or_default();
        let out_a = match head.get_mut(out_at(a)..) {
            Some(words) if !single => words,
            _ => &mut spare,
        };
        let pairs = records.as_chunks::<{ 2 * CHANNEL_RECORD }>().0;
        let outputs = out_a.iter_mut().zip(out_b.iter_mut());
        for ((block, records), (wa, wb)) in blocks.iter().zip(pairs).zip(outputs) {
            let [b0, m0, e0, b1, m1, e1] = *records;
            let (r0, r1) = (Requant::of_words(m0, e0), Requant::of_words(m1, e1));
            let (b0, b1) = (u32::from_le(b0) as i32, u32::from_le(b1) as i32);
            let out =
                |acc: i32, bias: i32, r| relu(requantize(acc.wrapping_add(bias), r), relu_max);
            let [x0, x1, y0, y1] = *block;
            *wa = pack(out(x0, b0, r0), out(x1, b1, r1));
            *wb = pack(out(y0, b0, r0), out(y1, b1, r1));
        }
        a = next(b);
    }
}

/// The int32 accumulators `acc[c] += Σ x·w[c]` of a fully connected layer
/// (`acc` has an even length; each pair of rows is
/// `weights.width.pair_words(x.len())` words).
pub fn fully_connected(weights: Weights<'_>, x: &[u32], acc: &mut [i32]) {
    if x.is_empty() {
        return;
    }
    dot_pairs_octets(x, weights.words, weights.width, acc.as_chunks_mut::<2>().0);
}

/// Pairs of rows whose accumulators [`fully_connected_requantized`] keeps
/// on the stack at a time: one dot-product loop per batch.
const PAIRS_PER_BATCH: usize = 8;

/// A requantized fully connected layer with ReLU into offset words:
/// `out[c] = relu(requantize(bias[c] + Σ x·w[c], M[c]) + extra[c])` to
/// `0..=relu_max`, where `extra` is a second input's contribution already
/// in the output's units.
pub fn fully_connected_requantized(
    weights: Weights<'_>,
    records: &[u32],
    relu_max: i32,
    x: &[u32],
    extra: &[i32],
    output: &mut [u32],
) {
    if x.is_empty() {
        return;
    }
    let pairs = records.as_chunks::<{ 2 * CHANNEL_RECORD }>().0;
    let (extra, _) = extra.as_chunks::<2>();
    // At least one word: `chunks` of 0 would panic.
    let batch = PAIRS_PER_BATCH
        .saturating_mul(weights.width.pair_words(x.len()))
        .max(1);
    let batches = weights
        .words
        .chunks(batch)
        .zip(pairs.chunks(PAIRS_PER_BATCH))
        .zip(
            extra
                .chunks(PAIRS_PER_BATCH)
                .zip(output.chunks_mut(PAIRS_PER_BATCH)),
        );
    for ((rows, records), (extra, out)) in batches {
        // Accumulators from the biases.
        let mut acc = [[0; 2]; PAIRS_PER_BATCH];
        for (acc, r) in acc.iter_mut().zip(records) {
            *acc = [u32::from_le(r[0]) as i32, u32::from_le(r[3]) as i32];
        }
        dot_pairs_octets(x, rows, weights.width, &mut acc);
        for (((acc, records), extra), out) in acc.iter().zip(records).zip(extra).zip(out) {
            let [_, m0, e0, _, m1, e1] = *records;
            let out_of =
                |acc, r, extra: i32| relu(requantize(acc, r).wrapping_add(extra), relu_max);
            *out = pack(
                out_of(acc[0], Requant::of_words(m0, e0), extra[0]),
                out_of(acc[1], Requant::of_words(m1, e1), extra[1]),
            );
        }
    }
}

/// Words of a record of a requantization without bias: multiplier, exponent.
pub const REQUANT_RECORD: usize = 2;

/// `out[c] = requantize(Σ x·w[c], M[c])`: a second input of a layer brought
/// into the layer's output units (no bias, no clamp).
pub fn fully_connected_partial(weights: Weights<'_>, records: &[u32], x: &[u32], out: &mut [i32]) {
    if x.is_empty() {
        return;
    }
    let (out, _) = out.as_chunks_mut::<2>();
    out.fill([0; 2]);
    dot_pairs_octets(x, weights.words, weights.width, out);
    let pairs = records.as_chunks::<{ 2 * REQUANT_RECORD }>().0;
    for (out, records) in out.iter_mut().zip(pairs) {
        let [m0, e0, m1, e1] = *records;
        *out = [
            requantize(out[0], Requant::of_words(m0, e0)),
            requantize(out[1], Requant::of_words(m1, e1)),
        ];
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::portable::{smlad, sxtb16, sxtb16_ror8};
    use super::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    /// `floor(acc·M/2^(33+e) + 1/2)` in exact 128-bit arithmetic.
    fn reference_requant(acc: i32, r: Requant) -> i32 {
        let t = 33 + r.exponent;
        let num = 2 * acc as i128 * r.multiplier as i128 + (1i128 << t);
        num.div_euclid(1i128 << (t + 1)) as i32
    }

    /// Weights (`rows` rows) in file order: row pairs, groups of four
    /// alternating, each int8 group permuted, each int16 group two lane
    /// pairs.
    fn laid_out(w: &[i32], rows: usize, width: WeightWidth) -> Vec<u32> {
        let k = w.len() / rows;
        let mut out = Vec::new();
        for pair in w.chunks(2 * k) {
            let (r0, r1) = pair.split_at(k);
            for (g0, g1) in r0.chunks(4).zip(r1.chunks(4)) {
                for g in [g0, g1] {
                    match width {
                        WeightWidth::Int8 => {
                            out.push(u32::from_le_bytes(INTERLEAVE.map(|i| g[i] as u8)))
                        }
                        WeightWidth::Int16 => out.extend([pack(g[0], g[1]), pack(g[2], g[3])]),
                    }
                }
            }
        }
        out
    }

    /// Random weights of `width`, `n` of them.
    fn weights(g: &mut Lcg, n: usize, width: WeightWidth) -> Vec<i32> {
        let max = width.max_weight();
        (0..n).map(|_| g.next() % (2 * max + 1) - max).collect()
    }

    fn width_of(wide: bool) -> WeightWidth {
        if wide {
            WeightWidth::Int16
        } else {
            WeightWidth::Int8
        }
    }

    fn records(bias: &[i32], r: &[Requant]) -> Vec<u32> {
        bias.iter()
            .zip(r)
            .flat_map(|(b, r)| [*b as u32, r.multiplier as u32, r.exponent])
            .collect()
    }

    fn words_of(lanes: &[i32]) -> Vec<u32> {
        lanes.chunks(2).map(|p| pack(p[0], p[1])).collect()
    }

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> i32 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 33) as i32
        }
    }

    #[test]
    fn requantize_rounds_half_up() {
        let quarter = requant_of(0.125).unwrap();
        assert_eq!(requantize(12, quarter), 2); // 1.5 → 2
        assert_eq!(requantize(-12, quarter), -1); // −1.5 → −1
        assert_eq!(requantize(16, quarter), 2);
        assert!(requant_of(0.25).is_none() && requant_of(0.0).is_none());
        assert!(requant_of(f64::NAN).is_none() && requant_of(-0.1).is_none());
    }

    #[test]
    fn the_primitives_are_the_instructions() {
        // SXTB16 of bytes [0x80, 0x7F, 0x01, 0xFF]: lanes (−128, 1), (127, −1).
        let w = u32::from_le_bytes([0x80, 0x7F, 0x01, 0xFF]);
        assert_eq!(lanes(sxtb16(w)), (-128, 1));
        assert_eq!(lanes(sxtb16_ror8(w)), (127, -1));
        // 2^30 + 2^30 wraps past i32::MAX, as SMLAD's sum does.
        assert_eq!(
            smlad(pack(-32768, -32768), pack(-32768, -32768), 5),
            5i32.wrapping_add(i32::MIN)
        );
        assert_eq!(smlad(pack(3, -2), pack(-7, 5), 1), 1 - 21 - 10);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        #[test]
        fn requantize_is_exact_and_total(acc in any::<i32>(), m in any::<i32>(), e in 0u32..=MAX_EXPONENT) {
            let r = Requant { multiplier: m, exponent: e };
            prop_assert_eq!(requantize(acc, r), reference_requant(acc, r));
        }

        #[test]
        fn requant_of_matches_the_ratio(ratio in 1e-12f64..0.2499) {
            let r = requant_of(ratio).unwrap();
            let real = r.multiplier as f64 / 2f64.powi(33 + r.exponent as i32);
            prop_assert!((real - ratio).abs() <= ratio * 1e-9);
            prop_assert!(r.multiplier >= 1 << 30);
        }

        #[test]
        fn conv_matches_a_reference(
            inputs in (1usize..4).prop_map(|n| 4 * n), outputs in (1usize..3).prop_map(|n| 4 * n),
            side in 1usize..7, stride in 1usize..3, padded_output in any::<bool>(),
            wide in any::<bool>(), relu_max in prop_oneof![Just(255), Just(MAX_RELU_OFFSET)],
            seed in any::<u64>(),
        ) {
            let shape = ConvShape { inputs, outputs, in_side: side, stride };
            let width = width_of(wide);
            let mut g = Lcg(seed);
            let x: Vec<i32> = (0..side * side * inputs).map(|_| g.next() % (relu_max + 1)).collect();
            let w = weights(&mut g, outputs * 9 * inputs, width);
            let bias: Vec<i32> = (0..outputs).map(|_| g.next() % 4000 - 2000).collect();
            let req: Vec<Requant> = (0..outputs).map(|_| requant_of(0.0005 + (g.next() % 1000) as f64 / 10000.0).unwrap()).collect();
            // The bordered input.
            let pitch = side + 2;
            let mut padded = std::vec![0i32; pitch * pitch * inputs];
            for y in 0..side {
                for xx in 0..side {
                    for c in 0..inputs {
                        padded[((y + 1) * pitch + xx + 1) * inputs + c] = x[(y * side + xx) * inputs + c];
                    }
                }
            }
            let out_side = shape.out_side();
            let mut out = std::vec![0u32; tensor_words(out_side, outputs, padded_output)];
            let (mut column, mut blocks) = (std::vec![0u32; COLUMN_WORDS], std::vec![0i32; BLOCK_WORDS]);
            let filters = Weights { words: &laid_out(&w, outputs, width), width };
            conv3x3(shape, filters, &records(&bias, &req), relu_max,
                &words_of(&padded), padded_output, &mut column, &mut blocks, &mut out);
            let out_pitch = if padded_output { out_side + 2 } else { out_side };
            let origin = usize::from(padded_output);
            for oy in 0..out_side {
                for ox in 0..out_side {
                    for c in 0..outputs {
                        let mut acc = i64::from(bias[c]);
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (y, xx) = ((oy * stride + ky) as i64 - 1, (ox * stride + kx) as i64 - 1);
                                if y < 0 || xx < 0 || y >= side as i64 || xx >= side as i64 {
                                    continue;
                                }
                                for i in 0..inputs {
                                    acc += i64::from(x[(y as usize * side + xx as usize) * inputs + i])
                                        * i64::from(w[((c * 3 + ky) * 3 + kx) * inputs + i]);
                                }
                            }
                        }
                        let expect = reference_requant(acc as i32, req[c]).clamp(0, relu_max);
                        let at = ((oy + origin) * out_pitch + ox + origin) * outputs + c;
                        let (l, h) = lanes(out[at / 2]);
                        prop_assert_eq!(if at % 2 == 0 { l } else { h }, expect);
                    }
                }
            }
            if padded_output {
                // The border is left as it was (zero).
                for oy in 0..out_pitch {
                    for ox in 0..out_pitch {
                        if oy == 0 || ox == 0 || oy == out_pitch - 1 || ox == out_pitch - 1 {
                            for c in 0..outputs / 2 {
                                prop_assert_eq!(out[(oy * out_pitch + ox) * outputs / 2 + c], 0);
                            }
                        }
                    }
                }
            }
        }

        #[test]
        fn fully_connected_matches_a_reference(
            inputs in (1usize..12).prop_map(|n| 8 * n), outputs in (1usize..21).prop_map(|n| 2 * n),
            wide in any::<bool>(), relu_max in prop_oneof![Just(255), Just(MAX_RELU_OFFSET)],
            seed in any::<u64>(),
        ) {
            let mut g = Lcg(seed);
            let x: Vec<i32> = (0..inputs).map(|_| g.next() % (2 * relu_max + 1) - relu_max).collect();
            let width = width_of(wide);
            let w = weights(&mut g, outputs * inputs, width);
            let bias: Vec<i32> = (0..outputs).map(|_| g.next() % 4000 - 2000).collect();
            let extra: Vec<i32> = (0..outputs).map(|_| g.next() % 20 - 10).collect();
            let req: Vec<Requant> = (0..outputs).map(|_| requant_of(0.0001 + (g.next() % 1000) as f64 / 20000.0).unwrap()).collect();
            let dot = |w: &[i32], c: usize| (0..inputs).map(|i| i64::from(x[i]) * i64::from(w[c * inputs + i])).sum::<i64>() as i32;

            let mut acc = bias.clone();
            let rows = laid_out(&w, outputs, width);
            fully_connected(Weights { words: &rows, width }, &words_of(&x), &mut acc);
            for c in 0..outputs {
                prop_assert_eq!(acc[c], bias[c] + dot(&w, c));
            }
            let mut partial = std::vec![0i32; outputs];
            let req_records: Vec<u32> = req.iter().flat_map(|r| [r.multiplier as u32, r.exponent]).collect();
            fully_connected_partial(Weights { words: &rows, width }, &req_records, &words_of(&x), &mut partial);
            let mut out = std::vec![0u32; outputs / 2];
            fully_connected_requantized(Weights { words: &rows, width }, &records(&bias, &req), relu_max, &words_of(&x), &extra, &mut out);
            for c in 0..outputs {
                prop_assert_eq!(partial[c], reference_requant(dot(&w, c), req[c]));
                let (l, h) = lanes(out[c / 2]);
                let expect = (reference_requant(bias[c] + dot(&w, c), req[c]) + extra[c]).clamp(0, relu_max);
                prop_assert_eq!(if c % 2 == 0 { l } else { h }, expect);
            }
        }
    }
}
