//! `tan x` for a field of view's half-angle, in single precision only.
//!
//! libm's `tanf` (FreeBSD's `s_tanf.c` and `k_tanf.c`, Sun Microsystems,
//! freely redistributable) evaluates its kernel polynomial in `f64`, and
//! the Cortex-M4F has no double-precision unit: the soft-float routines it
//! pulls in were 2.9 KB of the controller's image, for a value computed
//! once per configuration. This evaluates the same polynomial, with the
//! same coefficients, in pairs of `f32` (`hi + lo`, about 44 bits: Dekker's
//! exact products by Veltkamp's split, Knuth's exact sums), and rounds the
//! pair once at the end.
//!
//! ## Guarantees
//!
//! - Only `f32` additions, subtractions, multiplications and divisions, in
//!   a fixed order: the same bits on every IEEE 754 machine, the host's
//!   SSE and the M4's FPU alike (no fused multiply-add is assumed).
//! - Against libm's `tanf` on the accepted half-angles (0 to 80°, every
//!   one of the 1 068 677 315 `f32` there): the same bits but for 2 inputs
//!   (0.000 759 and 0.118 rad), where libm's `f64` result lies within the
//!   pairs' error of a halfway point between two `f32`; one unit in the
//!   last place apart there. The exhaustive test counts them
//!   (`cargo test -p firmware-core --release -- --ignored tangent`, 13 s).

/// An unevaluated sum `hi + lo` with `|lo| ≤ ulp(hi) / 2`.
#[derive(Clone, Copy, Debug)]
struct Pair {
    hi: f32,
    lo: f32,
}

impl Pair {
    /// `v` to about 48 bits (evaluated at compile time: no `f64` at run
    /// time).
    const fn of(v: f64) -> Self {
        let hi = v as f32;
        Self {
            hi,
            lo: (v - hi as f64) as f32,
        }
    }

    const fn exact(v: f32) -> Self {
        Self { hi: v, lo: 0.0 }
    }

    /// `a + b` exactly, for `|a| ≥ |b|` (Dekker's fast two-sum).
    #[inline(never)]
    fn quick_sum(a: f32, b: f32) -> Self {
        let hi = a + b;
        Self {
            hi,
            lo: b - (hi - a),
        }
    }

    /// `a + b` exactly (Knuth's two-sum).
    #[inline(never)]
    fn sum(a: f32, b: f32) -> Self {
        let hi = a + b;
        let b_part = hi - a;
        Self {
            hi,
            lo: (a - (hi - b_part)) + (b - b_part),
        }
    }

    /// `a · b` exactly (Dekker's product on Veltkamp's 12-bit halves).
    #[inline(never)]
    fn product(a: f32, b: f32) -> Self {
        let hi = a * b;
        let (ah, al) = halves(a);
        let (bh, bl) = halves(b);
        Self {
            hi,
            lo: ((ah * bh - hi) + ah * bl + al * bh) + al * bl,
        }
    }

    #[inline(never)]
    fn add(self, other: Self) -> Self {
        let s = Self::sum(self.hi, other.hi);
        Self::quick_sum(s.hi, s.lo + (self.lo + other.lo))
    }

    #[inline(never)]
    fn mul(self, other: Self) -> Self {
        let p = Self::product(self.hi, other.hi);
        Self::quick_sum(p.hi, p.lo + (self.hi * other.lo + self.lo * other.hi))
    }

    /// `−1 / self`.
    #[inline(never)]
    fn negated_reciprocal(self) -> Self {
        let q = 1.0 / self.hi;
        // 1 − q·self, with q·self.hi exact.
        let p = Self::product(q, self.hi);
        let residual = ((1.0 - p.hi) - p.lo) - q * self.lo;
        let r = Self::quick_sum(q, residual / self.hi);
        Self {
            hi: -r.hi,
            lo: -r.lo,
        }
    }

    /// The nearest `f32` (`hi` is `hi + lo` rounded once the pair is
    /// normalised, which every operation above leaves it).
    fn rounded(self) -> f32 {
        self.hi + self.lo
    }
}

/// `a` as `hi + lo`, each of at most 12 significant bits (Veltkamp).
fn halves(a: f32) -> (f32, f32) {
    let c = 4097.0 * a;
    let hi = c - (c - a);
    (hi, a - hi)
}

/// Smallest `x` whose tangent is not `x` itself in f32 (`2^−12`).
const TAN_IS_X_BELOW: u32 = 0x3980_0000;
/// Largest `x` of the first branch, about `π/4`.
const TAN_FIRST_OCTANT_END: u32 = 0x3F49_0FDA;
/// libm's kernel coefficients (`k_tanf.c`).
const T: [Pair; 6] = [
    Pair::of(0.333_331_395_030_791_4),
    Pair::of(0.133_392_002_712_976_74),
    Pair::of(0.053_381_237_844_567_04),
    Pair::of(0.024_528_318_116_654_728),
    Pair::of(0.002_974_357_433_599_673),
    Pair::of(0.009_465_647_849_436_732),
];
const HALF_PI: Pair = Pair::of(core::f64::consts::FRAC_PI_2);

/// `tan x` for `x` in `[0, 3π/4]`: libm's first two branches (`x` itself
/// below `2^−12`, the kernel to `π/4`, `−1 / kernel(x − π/2)` beyond).
#[inline(never)]
pub fn tan_first_octants(x: f32) -> f32 {
    let bits = x.to_bits();
    if bits < TAN_IS_X_BELOW {
        return x;
    }
    let (x, odd) = if bits <= TAN_FIRST_OCTANT_END {
        (Pair::exact(x), false)
    } else {
        let d = Pair::sum(x, -HALF_PI.hi);
        (Pair::quick_sum(d.hi, d.lo - HALF_PI.lo), true)
    };
    let [t0, t1, t2, t3, t4, t5] = T;
    let z = x.mul(x);
    let r = t4.add(z.mul(t5));
    let t = t2.add(z.mul(t3));
    let w = z.mul(z);
    let s = z.mul(x);
    let u = t0.add(z.mul(t1));
    let r = x.add(s.mul(u)).add(s.mul(w).mul(t.add(w.mul(r))));
    (if odd { r.negated_reciprocal() } else { r }).rounded()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The last accepted half-angle's bits.
    fn end() -> u32 {
        super::super::fov::MAX_FOV_HALF_ANGLE_DEG
            .to_radians()
            .to_bits()
    }

    /// How many inputs in `bits` have a tangent that is not libm's, bit
    /// for bit, and the first of them.
    fn differing(bits: impl Iterator<Item = u32>) -> (usize, heapless::Vec<u32, 8>) {
        let mut first = heapless::Vec::new();
        let mut count = 0;
        for b in bits {
            let x = f32::from_bits(b);
            if tan_first_octants(x).to_bits() != libm::tanf(x).to_bits() {
                count += 1;
                let _ = first.push(b);
            }
        }
        (count, first)
    }

    #[test]
    fn tenths_of_degrees_and_a_sample_of_the_range_are_libms_bit_for_bit() {
        let tenths = (1..=800).map(|t| (t as f32 / 10.0).to_radians().to_bits());
        assert_eq!(differing(tenths).0, 0);
        // Every 61st f32 from 0 to 80° (about 1.7·10⁷), and the ends.
        let sample =
            (0..=end())
                .step_by(61)
                .chain([end(), TAN_FIRST_OCTANT_END, TAN_FIRST_OCTANT_END + 1]);
        let (count, first) = differing(sample);
        assert!(count <= 2, "{count} differ, first {first:?}");
    }

    #[test]
    fn within_one_unit_in_the_last_place_everywhere_sampled() {
        for bits in (TAN_IS_X_BELOW..=end()).step_by(997) {
            let x = f32::from_bits(bits);
            let ours = tan_first_octants(x).to_bits();
            let libms = libm::tanf(x).to_bits();
            assert!(ours.abs_diff(libms) <= 1, "x = {x}");
        }
    }

    /// Every accepted input (13 s in release). Run with
    /// `cargo test -p firmware-core --release -- --ignored tangent`.
    #[test]
    #[ignore]
    fn tangent_against_libm_on_every_accepted_input() {
        extern crate std;
        let (count, first) = differing(0..=end());
        std::println!(
            "{count} of {} inputs differ from libm, first {first:?}",
            end() + 1
        );
        assert!(count <= 2, "{first:?}");
    }
}
