//! Matrix products on the host, for the fused operations ([`crate::fused`]).
//!
//! faer's blocked SIMD kernels (AVX-512 where the CPU has it, chosen at run time) through its
//! safe API, one thread per product: the callers split their work into tasks of a fixed size
//! (an attention head, a block of rows) and run the tasks in parallel with rayon. Each output
//! element is the sum of one task, in the kernel's order, so every result is the same on any
//! number of threads (the test `host_products_match_the_naive_sum_on_any_number_of_threads`).
//!
//! Why not burn's matrix product: flex allocates every product's output as a zero-filled byte
//! vector and then copies it into a 16-byte-aligned buffer, on the calling thread while the
//! other core waits. In a profile of a training step that was 138 of the main thread's 391
//! samples (docs/BENCHMARKS.md). Here the callers own the buffers.

use faer::{Accum, MatMut, MatRef, Par};

/// A matrix read from row-major values: a view that can be transposed and cut to a block of
/// rows without a copy.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mat<'a>(MatRef<'a, f32>);

impl<'a> Mat<'a> {
    /// The `rows × cols` matrix whose rows follow each other in `values`.
    pub(crate) fn new(values: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(values.len(), rows * cols, "a {rows}x{cols} matrix needs {} values", rows * cols);
        Self(MatRef::from_row_major_slice(values, rows, cols))
    }

    /// The transpose.
    pub(crate) fn t(self) -> Self {
        Self(self.0.transpose())
    }

    /// Rows `start..start + n`.
    pub(crate) fn rows(self, start: usize, n: usize) -> Self {
        Self(self.0.subrows(start, n))
    }

    /// Columns `start..start + n`.
    pub(crate) fn cols(self, start: usize, n: usize) -> Self {
        Self(self.0.subcols(start, n))
    }

    /// Rows and columns.
    pub(crate) fn shape(&self) -> (usize, usize) {
        (self.0.nrows(), self.0.ncols())
    }
}

/// `c = alpha · a b`, or `c += alpha · a b` with `accumulate`, on the calling thread; `c` is
/// row-major, `a`'s rows by `b`'s columns.
pub(crate) fn matmul(alpha: f32, a: Mat, b: Mat, c: &mut [f32], accumulate: bool) {
    let (m, n) = (a.shape().0, b.shape().1);
    assert_eq!(c.len(), m * n, "the {m}x{n} product needs {} values", m * n);
    matmul_strided(alpha, a, b, c, n, accumulate);
}

/// [`matmul`] into the leading columns of a wider row-major matrix: row `i` of the product
/// goes to `c[i * row_stride..]`, and the values between the rows are left as they are.
pub(crate) fn matmul_strided(alpha: f32, a: Mat, b: Mat, c: &mut [f32], row_stride: usize, accumulate: bool) {
    let ((m, k), (k_b, n)) = (a.shape(), b.shape());
    assert_eq!(k, k_b, "a {m}x{k} matrix times a {k_b}x{n} one");
    if m == 0 || n == 0 {
        return;
    }
    assert!(n <= row_stride && c.len() >= (m - 1) * row_stride + n, "a {m}x{n} product does not fit rows {row_stride} apart in {} values", c.len());
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    // The transpose of a column-major view: faer 0.24.4's `from_row_major_slice_with_stride_mut`
    // builds a column-major view (unit row stride), and checks its bounds as if it did not
    // (faer-rs pull request 267, open).
    let c = MatMut::from_column_major_slice_with_stride_mut(&mut c[..(m - 1) * row_stride + n], n, m, row_stride).transpose_mut();
    faer::linalg::matmul::matmul(c, accum, a.0, b.0, alpha, Par::Seq);
}

/// [`matmul`]'s naive reference: each element summed in `f64`, in index order.
#[cfg(test)]
fn matmul_reference(alpha: f32, a: Mat, b: Mat) -> Vec<f32> {
    let ((m, k), (_, n)) = (a.shape(), b.shape());
    let at = |x: &Mat, i: usize, j: usize| x.0[(i, j)];
    let mut c = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            let sum: f64 = (0..k).map(|l| at(&a, i, l) as f64 * at(&b, l, j) as f64).sum();
            c[i * n + j] = (alpha as f64 * sum) as f32;
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn host_products_match_the_naive_sum_on_any_number_of_threads() {
        let mut rng = ql_mesh::Rng::seed_from_u64(41);
        let mut random = |n: usize| (0..n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect::<Vec<f32>>();
        // Odd sizes, a long shared axis, each operand transposed or not, and an empty product.
        for (m, k, n) in [(7, 5, 3), (33, 130, 17), (1, 300, 64), (64, 1, 9), (5, 0, 4)] {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let (a_values, b_values) = (random(m * k), random(k * n));
                let a = if ta { Mat::new(&a_values, k, m).t() } else { Mat::new(&a_values, m, k) };
                let b = if tb { Mat::new(&b_values, n, k).t() } else { Mat::new(&b_values, k, n) };
                let expected = matmul_reference(0.5, a, b);
                let mut c = vec![f32::NAN; m * n];
                matmul(0.5, a, b, &mut c, false);
                let diff = c.iter().zip(&expected).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
                assert!(diff < 1e-5 * (k as f32).max(1.0), "{m}x{k}x{n} ({ta}, {tb}): off by {diff}");
                // Accumulating adds the product to what `c` holds.
                let mut twice = c.clone();
                matmul(0.5, a, b, &mut twice, true);
                let diff = twice.iter().zip(&c).map(|(x, y)| (x - 2.0 * y).abs()).fold(0.0, f32::max);
                assert!(diff < 1e-5 * (k as f32).max(1.0), "{m}x{k}x{n}: accumulating is off by {diff}");
            }
        }
        // A block of columns into a wider matrix leaves the other columns alone.
        let (a_values, b_values) = (random(6 * 20), random(20 * 9));
        let (a, b) = (Mat::new(&a_values, 6, 20).cols(2, 15), Mat::new(&b_values, 20, 9).rows(2, 15).cols(0, 5));
        let expected = matmul_reference(2.0, a, b);
        let mut wide = vec![f32::NAN; 6 * 8];
        matmul_strided(2.0, a, b, &mut wide, 8, false);
        for (row, expected) in wide.chunks(8).zip(expected.chunks(5)) {
            let diff = row[..5].iter().zip(expected).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(diff < 1e-4, "a strided product is off by {diff}");
            assert!(row[5..].iter().all(|x| x.is_nan()), "a strided product wrote outside its columns");
        }
        // Products run as parallel tasks give the same bits on one thread and on three.
        let (a_values, b_values) = (random(16 * 96 * 40), random(40 * 24));
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
            pool.install(|| {
                let mut c = vec![0.0; 16 * 96 * 24];
                c.par_chunks_mut(96 * 24).zip(a_values.par_chunks(96 * 40)).for_each(|(c, a)| {
                    matmul(1.0, Mat::new(a, 96, 40), Mat::new(&b_values, 40, 24), c, false);
                });
                c
            })
        };
        assert_eq!(run(1), run(3));
    }
}
