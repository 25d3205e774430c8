//! Σ accumulation: Σ φφᵀ over a stream of φ batches in float64, summed
//! across shards, then factored with the ridge λI ([`Accumulator::finish`]).
//!
//! Summation order, which fixes the last bits of Σ: the rows seen by one
//! accumulator are cut into consecutive chunks of [`CHUNK_ROWS`] rows,
//! counted from its first row whatever the batch boundaries. Each chunk's
//! Gram matrix is one sequential faer GEMM (`Par::Seq`; only the lower
//! triangle is computed, Σ being symmetric), and the chunk matrices are
//! added to the running sum in chunk order. Chunks within a batch run in
//! parallel on rayon's pool, but neither the thread count nor the batch
//! sizes change any chunk or the order of the additions, so Σ is
//! bit-for-bit the same for any batching and any pool.
//!
//! faer's own parallel GEMM (`Par::rayon`) is not used: faer is built
//! without its `rayon` feature here (Cargo.toml enables `std` only), and
//! parallelism over independent chunks keeps the order fixed whatever
//! faer's split would do. Each chunk is first copied into a buffer of one
//! fixed layout, so a batch's layout (row- or column-major) cannot change
//! its bits either.
//!
//! [`Accumulator::merge`] adds another accumulator's sum after this one's
//! (each one's unfinished chunk closed first). The result is a fixed
//! function of the shard split, but differs from one pass over the same
//! rows in the last bits (floating-point addition is not associative): by
//! at most a few ulps of the largest entry times the number of chunks.

use faer::linalg::matmul::triangular::{BlockStructure, matmul};
use faer::{Accum, Mat, MatRef, Par, unzip, zip};
use rayon::prelude::*;

use super::factor::Factor;
use super::{Error, Result, check_finite};

/// Rows per chunk of the summation order (see the module doc). Changing it
/// changes Σ in the last bits only.
pub const CHUNK_ROWS: usize = 2048;

/// Σ φφᵀ over the rows added so far (m × m, float64).
#[derive(Debug, Clone)]
pub struct Accumulator {
    m: usize,
    /// The lower triangle of the sum over closed chunks (upper part zero).
    lower: Mat<f64>,
    /// The open chunk: its rows so far, in the first `open_len` rows of a
    /// CHUNK_ROWS × m buffer.
    open: Option<Mat<f64>>,
    open_len: usize,
    count: u64,
}

impl Accumulator {
    /// An empty sum for m features.
    pub fn new(m: usize) -> Self {
        Accumulator {
            m,
            lower: Mat::zeros(m, m),
            open: None,
            open_len: 0,
            count: 0,
        }
    }

    /// m, the feature dimension.
    pub fn dim(&self) -> usize {
        self.m
    }

    /// The number of rows added (over all batches and merged shards).
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Adds the rows of a φ batch (n × m). The whole batch is checked
    /// first: a NaN or infinity is an error naming its row (counted over
    /// all rows this accumulator has seen) and nothing is added.
    pub fn add(&mut self, phi: MatRef<'_, f64>) -> Result<()> {
        if phi.ncols() != self.m {
            return Err(Error::Shape(format!(
                "a φ batch has {} columns but Σ is {m} × {m}",
                phi.ncols(),
                m = self.m
            )));
        }
        check_finite("φ", phi, self.count)?;
        let n = phi.nrows();
        let mut r = 0;
        if self.open_len > 0 {
            let take = (CHUNK_ROWS - self.open_len).min(n);
            self.push_open(phi.subrows(0, take));
            r = take;
        }
        // Whole chunks straight from the batch, computed in parallel a group
        // at a time (to bound memory) and added in chunk order.
        let whole = (n - r) / CHUNK_ROWS;
        let group = rayon::current_num_threads().max(1) * 2;
        for first in (0..whole).step_by(group) {
            let last = (first + group).min(whole);
            let grams: Vec<Mat<f64>> = (first..last)
                .into_par_iter()
                .map(|k| {
                    let mut buf = chunk_buffer(self.m);
                    fill_rows(&mut buf, 0, phi.subrows(r + k * CHUNK_ROWS, CHUNK_ROWS));
                    gram_lower(buf.as_ref())
                })
                .collect();
            for g in &grams {
                add_into(&mut self.lower, g);
            }
        }
        r += whole * CHUNK_ROWS;
        self.push_open(phi.subrows(r, n - r));
        self.count += n as u64;
        Ok(())
    }

    /// Adds `other`'s rows after this one's (the shards of one dataset).
    /// Both open chunks are closed first, so the result depends on the
    /// shard split in the last bits only (see the module doc).
    pub fn merge(&mut self, mut other: Accumulator) -> Result<()> {
        if other.m != self.m {
            return Err(Error::Shape(format!(
                "cannot merge Σ of {} features into Σ of {}",
                other.m, self.m
            )));
        }
        self.close_open();
        other.close_open();
        add_into(&mut self.lower, &other.lower);
        self.count += other.count;
        Ok(())
    }

    /// Σ φφᵀ over every row so far, without λ (m × m, symmetric).
    pub fn gram(&self) -> Mat<f64> {
        let lower = self.lower_with_open();
        Mat::from_fn(self.m, self.m, |i, j| {
            if i >= j { lower[(i, j)] } else { lower[(j, i)] }
        })
    }

    /// Factors Σ = Σ φφᵀ + λI. Fails, naming λ, when λ is negative or not
    /// finite, when Σ has a non-finite entry, or when Σ is singular or too
    /// ill-conditioned to factor safely (see [`Factor`]).
    pub fn finish(&self, lambda: f64) -> Result<Factor> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::Config(format!(
                "lambda is {lambda} (must be finite and ≥ 0)"
            )));
        }
        if self.m == 0 {
            return Err(Error::Shape("Σ has no features (m = 0)".into()));
        }
        let mut sigma = self.lower_with_open();
        for i in 0..self.m {
            sigma[(i, i)] += lambda;
        }
        Factor::cholesky(sigma, lambda, self.count)
    }

    /// Appends rows (fewer than fit in the open chunk, or exactly enough to
    /// close it) to the open chunk, closing it when full.
    fn push_open(&mut self, rows: MatRef<'_, f64>) {
        if rows.nrows() == 0 {
            return;
        }
        let m = self.m;
        let open = self.open.get_or_insert_with(|| chunk_buffer(m));
        fill_rows(open, self.open_len, rows);
        self.open_len += rows.nrows();
        if self.open_len == CHUNK_ROWS {
            self.close_open();
        }
    }

    /// Adds the open chunk, full or not, to the sum.
    fn close_open(&mut self) {
        if let Some(open) = &self.open
            && self.open_len > 0
        {
            let g = gram_lower(open.as_ref().subrows(0, self.open_len));
            add_into(&mut self.lower, &g);
        }
        self.open_len = 0;
    }

    /// The lower triangle of the sum with the open chunk added.
    fn lower_with_open(&self) -> Mat<f64> {
        let mut lower = self.lower.clone();
        if let Some(open) = &self.open
            && self.open_len > 0
        {
            add_into(
                &mut lower,
                &gram_lower(open.as_ref().subrows(0, self.open_len)),
            );
        }
        lower
    }
}

/// A chunk buffer: always allocated the same way (CHUNK_ROWS × m,
/// column-major), so a chunk's Gram matrix is the same whether it was
/// filled across batches or from one, whatever the batch's layout.
fn chunk_buffer(m: usize) -> Mat<f64> {
    Mat::zeros(CHUNK_ROWS, m)
}

/// Writes `rows` (k × m) into rows `at..at + k` of `buf`.
fn fill_rows(buf: &mut Mat<f64>, at: usize, rows: MatRef<'_, f64>) {
    buf.as_mut().subrows_mut(at, rows.nrows()).copy_from(rows);
}

/// The lower triangle of `xᵀx` for x = k × m (one sequential GEMM).
fn gram_lower(x: MatRef<'_, f64>) -> Mat<f64> {
    let m = x.ncols();
    let mut out = Mat::zeros(m, m);
    matmul(
        out.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        x.transpose(),
        BlockStructure::Rectangular,
        x,
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    out
}

fn add_into(acc: &mut Mat<f64>, x: &Mat<f64>) {
    zip!(acc.as_mut(), x.as_ref()).for_each(|unzip!(a, b)| *a += *b);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    pub(crate) fn random_phi(n: usize, m: usize, seed: u64) -> Mat<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f64> = (0..n * m)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        Mat::from_fn(n, m, |i, j| v[i * m + j])
    }

    fn bits(m: &Mat<f64>) -> Vec<u64> {
        (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| m[(i, j)].to_bits())
            .collect()
    }

    /// Plain triple loop, for reference.
    fn naive_gram(phi: MatRef<'_, f64>) -> Mat<f64> {
        Mat::from_fn(phi.ncols(), phi.ncols(), |i, j| {
            (0..phi.nrows()).map(|r| phi[(r, i)] * phi[(r, j)]).sum()
        })
    }

    fn max_abs_diff(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        let mut d: f64 = 0.0;
        zip!(a.as_ref(), b.as_ref()).for_each(|unzip!(x, y)| d = d.max((*x - *y).abs()));
        d
    }

    fn in_batches(phi: &Mat<f64>, sizes: &[usize]) -> Accumulator {
        let mut acc = Accumulator::new(phi.ncols());
        let mut at = 0;
        for &s in sizes {
            acc.add(phi.as_ref().subrows(at, s)).unwrap();
            at += s;
        }
        assert_eq!(at, phi.nrows());
        acc
    }

    /// Uneven batches (across chunk boundaries, empty, larger than a chunk)
    /// give exactly the bits of one pass: the chunking is by row index.
    #[test]
    fn batching_does_not_change_sigma_at_all() {
        let (n, m) = (3 * CHUNK_ROWS + 517, 24);
        let phi = random_phi(n, m, 1);
        let one = in_batches(&phi, &[n]);
        assert_eq!(one.count(), n as u64);
        let mut sizes = vec![1, 0, 700, CHUNK_ROWS + 3, 2 * CHUNK_ROWS - 1000, 290];
        sizes.push(n - sizes.iter().sum::<usize>());
        let uneven = in_batches(&phi, &sizes);
        assert_eq!(bits(&one.gram()), bits(&uneven.gram()));
        let rows = in_batches(&phi, &vec![1; n]);
        assert_eq!(bits(&one.gram()), bits(&rows.gram()));
        // A row-major batch (as a deep-learning tensor is laid out) too.
        let row_major: Vec<f64> = (0..n * m).map(|k| phi[(k / m, k % m)]).collect();
        let mut acc = Accumulator::new(m);
        acc.add(MatRef::from_row_major_slice(&row_major, n, m))
            .unwrap();
        assert_eq!(bits(&one.gram()), bits(&acc.gram()));
        // And it is Σ φφᵀ: against a plain loop, within float64 rounding
        // (n · ε · max|φ|² ≈ 1e-10 bounds the reordering error).
        let d = max_abs_diff(&one.gram(), &naive_gram(phi.as_ref()));
        assert!(d < 1e-9, "{d}");
        let f1 = one.finish(0.5).unwrap();
        let f2 = uneven.finish(0.5).unwrap();
        assert_eq!(bits(&f1.l().to_owned()), bits(&f2.l().to_owned()));
    }

    /// Two shards merged equal one pass up to the reordering of a sum of
    /// few chunk matrices: a relative tolerance of 1e-12 of the largest
    /// entry (the error is a few ulps, ≈ 1e-15 relative, per addition).
    #[test]
    fn merged_shards_equal_one_pass() {
        let (n, m) = (2 * CHUNK_ROWS + 999, 16);
        let phi = random_phi(n, m, 2);
        let one = in_batches(&phi, &[n]);
        let split = CHUNK_ROWS + 77;
        let mut a = in_batches(&phi.as_ref().subrows(0, split).to_owned(), &[split]);
        let b = in_batches(
            &phi.as_ref().subrows(split, n - split).to_owned(),
            &[500, n - split - 500],
        );
        a.merge(b).unwrap();
        assert_eq!(a.count(), n as u64);
        let g = one.gram();
        let scale = g.as_ref().norm_max();
        let d = max_abs_diff(&a.gram(), &g);
        assert!(d <= 1e-12 * scale, "{d} vs {scale}");
        // Merge adds the other shard after this one: with a split on a
        // chunk boundary and one chunk in the second shard, the additions
        // are those of one pass, so the bits are too.
        let split = 2 * CHUNK_ROWS;
        let mut a = in_batches(&phi.as_ref().subrows(0, split).to_owned(), &[split]);
        a.merge(in_batches(
            &phi.as_ref().subrows(split, n - split).to_owned(),
            &[n - split],
        ))
        .unwrap();
        assert_eq!(bits(&a.gram()), bits(&g));
        assert!(matches!(
            a.merge(Accumulator::new(m + 1)),
            Err(Error::Shape(_))
        ));
    }

    #[test]
    fn sigma_does_not_depend_on_the_thread_count() {
        let phi = random_phi(5 * CHUNK_ROWS + 3, 32, 3);
        let run = |k: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
                .install(|| {
                    let acc = in_batches(&phi, &[phi.nrows()]);
                    (
                        bits(&acc.gram()),
                        bits(&acc.finish(1.0).unwrap().l().to_owned()),
                    )
                })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn singular_sigma_without_ridge_is_an_error_naming_lambda() {
        let m = 12;
        let mut acc = Accumulator::new(m);
        acc.add(random_phi(m - 3, m, 4).as_ref()).unwrap();
        let e = acc.finish(0.0).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("lambda = 0") && msg.contains("raise `lambda`"),
            "{msg}"
        );
        assert!(e.is_bad_input());
        // Exactly rank-deficient too (a repeated row), and no rows at all.
        let mut acc = Accumulator::new(2);
        acc.add(faer::mat![[1.0, 2.0], [2.0, 4.0]].as_ref())
            .unwrap();
        assert!(matches!(acc.finish(0.0), Err(Error::Factor { .. })));
        assert!(matches!(
            Accumulator::new(3).finish(0.0),
            Err(Error::Factor { .. })
        ));
        // A ridge makes each of them factor.
        acc.finish(1e-3).unwrap();
        Accumulator::new(3).finish(1.0).unwrap();
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let e = acc.finish(bad).unwrap_err();
            assert!(e.to_string().contains("lambda"), "{e}");
        }
    }

    /// A Σ that factors but spans more than 1/MIN_PIVOT_RATIO is refused:
    /// diag(1, 1e-14) has squared pivots 1 and 1e-14.
    #[test]
    fn ill_conditioned_sigma_is_an_error_naming_lambda() {
        let mut acc = Accumulator::new(2);
        acc.add(faer::mat![[1.0, 0.0], [0.0, 1e-7]].as_ref())
            .unwrap();
        let e = acc.finish(0.0).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("lambda = 0") && msg.contains("ratio below 1e-12"),
            "{msg}"
        );
        let f = acc.finish(1e-6).unwrap();
        assert!((f.l()[(1, 1)].powi(2) - (1e-6 + 1e-14)).abs() < 1e-20);
    }

    #[test]
    fn non_finite_phi_is_refused_naming_the_row() {
        let mut acc = Accumulator::new(3);
        acc.add(random_phi(10, 3, 5).as_ref()).unwrap();
        let mut bad = random_phi(4, 3, 6);
        bad[(2, 1)] = f64::NAN;
        let e = acc.add(bad.as_ref()).unwrap_err();
        assert!(e.to_string().contains("row 12, column 1"), "{e}");
        assert!(e.is_bad_input());
        // Nothing of the bad batch was added.
        assert_eq!(acc.count(), 10);
        let e = acc.add(random_phi(1, 4, 7).as_ref()).unwrap_err();
        assert!(matches!(e, Error::Shape(_)), "{e}");
        // Finite φ whose squares overflow: Σ is not finite, and finish says so.
        let mut acc = Accumulator::new(2);
        acc.add(faer::mat![[1e200, 0.0]].as_ref()).unwrap();
        let e = acc.finish(1.0).unwrap_err();
        assert!(e.to_string().contains("Σ[0, 0] is inf"), "{e}");
    }
}
