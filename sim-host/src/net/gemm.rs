//! Row-major matrix products, the one arithmetic kernel of the network.
//!
//! matrixmultiply's `sgemm` picks its AVX2/FMA micro-kernel at run time and
//! runs on the calling thread in a fixed order: the same operands give the
//! same bits on the same machine, which keeps training reproducible.

/// A row-major matrix operand, stored as itself or as its transpose.
#[derive(Clone, Copy, Debug)]
pub enum Stored<'a> {
    /// `rows × cols`, row-major.
    AsIs(&'a [f32]),
    /// The transpose is stored: `cols × rows`, row-major.
    Transposed(&'a [f32]),
}

impl<'a> Stored<'a> {
    /// Row and column strides of the `rows × cols` operand.
    fn strides(self, rows: usize, cols: usize) -> (&'a [f32], isize, isize) {
        match self {
            Self::AsIs(data) => (data, cols as isize, 1),
            Self::Transposed(data) => (data, 1, rows as isize),
        }
    }
}

/// `c ← a·b + beta·c` for `a` `m × k`, `b` `k × n` and `c` `m × n`,
/// row-major.
///
/// # Panics
/// When a slice is shorter than its shape: the shapes are the network's
/// own, so that is a bug here, not bad input.
pub fn gemm(m: usize, k: usize, n: usize, a: Stored, b: Stored, beta: f32, c: &mut [f32]) {
    let (a, rsa, csa) = a.strides(m, k);
    let (b, rsb, csb) = b.strides(k, n);
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "gemm {m}×{k}·{k}×{n}: operands of {}, {} and {}",
        a.len(),
        b.len(),
        c.len()
    );
    // SAFETY: the assertion above keeps every element that the strides
    // reach, (m−1)·rs + (n−1)·cs < m·n for the row-major shapes, inside the
    // slices; `c` is borrowed mutably, so it aliases neither `a` nor `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The product by definition.
    fn naive(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(rows: usize, cols: usize, x: &[f32]) -> Vec<f32> {
        let mut t = vec![0.0; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                t[c * rows + r] = x[r * cols + c];
            }
        }
        t
    }

    #[test]
    fn every_storage_gives_the_product() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let want = naive(m, k, n, &a, &b);
        let (at, bt) = (transpose(m, k, &a), transpose(k, n, &b));
        for (sa, sb) in [
            (Stored::AsIs(&a), Stored::AsIs(&b)),
            (Stored::Transposed(&at), Stored::AsIs(&b)),
            (Stored::AsIs(&a), Stored::Transposed(&bt)),
            (Stored::Transposed(&at), Stored::Transposed(&bt)),
        ] {
            let mut c = vec![1.0; m * n];
            gemm(m, k, n, sa, sb, 1.0, &mut c);
            for (got, want) in c.iter().zip(&want) {
                assert!((got - (want + 1.0)).abs() < 1e-5, "{got} vs {want} + 1");
            }
        }
    }
}
