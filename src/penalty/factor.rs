//! The factored Σ and the penalty b(s,a), and the penalty file.
//!
//! [`Factor`] holds L with Σ = LLᵀ; φᵀΣ⁻¹φ = ‖L⁻¹φ‖², so b for a batch is
//! one triangular solve with the batch as columns.
//!
//! The penalty file is safetensors, readable by name from Python:
//! ```text
//! sigma_cholesky  F64 [m, m]    L, lower triangular (row-major, zeros above)
//! rff_omega       F64 [m, d_z]  ω (only with random features)
//! rff_bias        F64 [m]       b (only with random features)
//! ```
//! Its scalars (λ, α, form, m, count, the features' mode, d_z, length scale
//! and seed) are a [`PenaltyMeta`], which the stage writes as JSON beside
//! it; [`Penalty::load`] reads the tensors against it.

use std::collections::HashMap;
use std::path::Path;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::{Mat, MatRef, Par};
use rayon::prelude::*;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use super::features::{FeatureMode, RffParams};
use super::{Error, Result, check_finite, check_nonnegative};

/// The smallest ratio of the smallest to the largest squared diagonal
/// entry of L accepted: below it Σ is too ill-conditioned for b to mean
/// anything in float64, and [`Factor::cholesky`] fails asking for a larger λ.
pub const MIN_PIVOT_RATIO: f64 = 1e-12;

/// Columns of a φ batch solved at a time in [`Factor::quad_form`].
const SOLVE_COLUMNS: usize = 1024;

/// The `format_version` of [`PenaltyMeta`] this lvrep reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// L, the lower Cholesky factor of Σ = Σ φφᵀ + λI, with λ and the number
/// of rows summed.
#[derive(Debug, Clone, PartialEq)]
pub struct Factor {
    l: Mat<f64>,
    lambda: f64,
    count: u64,
}

/// b = α q (`linear`, paper eq. 6) or b = α √q (`sqrt`, as the
/// linear-MDP pessimism literature uses), with q = φᵀΣ⁻¹φ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PenaltyForm {
    /// b = α φᵀΣ⁻¹φ.
    Linear,
    /// b = α √(φᵀΣ⁻¹φ).
    Sqrt,
}

impl PenaltyForm {
    /// b for one q = φᵀΣ⁻¹φ ≥ 0.
    pub fn apply(self, alpha: f64, q: f64) -> f64 {
        match self {
            PenaltyForm::Linear => alpha * q,
            PenaltyForm::Sqrt => alpha * q.sqrt(),
        }
    }
}

impl Factor {
    /// Factors Σ (only its lower triangle is read), sequentially so the
    /// result does not depend on the thread count. Fails, naming λ, when Σ
    /// holds a NaN or infinity, when a pivot is not positive, or when the
    /// squared diagonal of L spans more than 1/[`MIN_PIVOT_RATIO`].
    pub fn cholesky(mut sigma: Mat<f64>, lambda: f64, count: u64) -> Result<Factor> {
        let m = sigma.nrows();
        if sigma.ncols() != m {
            return Err(Error::Shape(format!(
                "Σ is {m} × {}, not square",
                sigma.ncols()
            )));
        }
        let fail = |detail: String| Error::Factor {
            lambda,
            count,
            detail,
        };
        for j in 0..m {
            for i in j..m {
                if !sigma[(i, j)].is_finite() {
                    return Err(fail(format!(
                        "Σ[{i}, {j}] is {} (φ too large to sum in float64)",
                        sigma[(i, j)]
                    )));
                }
            }
        }
        let mut mem = MemBuffer::new(cholesky_in_place_scratch::<f64>(
            m,
            Par::Seq,
            Default::default(),
        ));
        match cholesky_in_place(
            sigma.as_mut(),
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        ) {
            Ok(_) => {}
            Err(LltError::NonPositivePivot { index }) => {
                return Err(fail(format!(
                    "pivot {index} of {m} is not positive (Σ is singular: too few or too alike rows)"
                )));
            }
        }
        for j in 0..m {
            for i in 0..j {
                sigma[(i, j)] = 0.0;
            }
            for i in j..m {
                if !sigma[(i, j)].is_finite() {
                    return Err(fail(format!("L[{i}, {j}] came out as {}", sigma[(i, j)])));
                }
            }
        }
        let factor = Factor {
            l: sigma,
            lambda,
            count,
        };
        factor.check_pivots().map_err(fail)?;
        Ok(factor)
    }

    /// Rebuilds a stored factor, checking that L is square, lower
    /// triangular, finite, with a positive, well-spread diagonal.
    pub fn from_parts(l: Mat<f64>, lambda: f64, count: u64) -> Result<Factor> {
        check_nonnegative("lambda", lambda)?;
        let m = l.nrows();
        if l.ncols() != m {
            return Err(Error::Shape(format!(
                "L is {m} × {}, not square",
                l.ncols()
            )));
        }
        for j in 0..m {
            for i in 0..m {
                let v = l[(i, j)];
                if !v.is_finite() || (i < j && v != 0.0) {
                    return Err(Error::Shape(format!(
                        "L[{i}, {j}] is {v} (L must be finite and lower triangular)"
                    )));
                }
            }
        }
        let factor = Factor { l, lambda, count };
        factor.check_pivots().map_err(|detail| Error::Factor {
            lambda,
            count,
            detail,
        })?;
        Ok(factor)
    }

    /// m, the feature dimension.
    pub fn dim(&self) -> usize {
        self.l.nrows()
    }

    /// L (m × m, lower triangular).
    pub fn l(&self) -> MatRef<'_, f64> {
        self.l.as_ref()
    }

    /// λ, the ridge Σ was factored with.
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// The number of φ rows summed into Σ.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// q = φᵀΣ⁻¹φ = ‖L⁻¹φ‖² for every row of a φ batch (n × m). Columns
    /// are solved in fixed groups in parallel, so the thread count does not
    /// change the result.
    pub fn quad_form(&self, phi: MatRef<'_, f64>) -> Result<Vec<f64>> {
        let m = self.dim();
        if phi.ncols() != m {
            return Err(Error::Shape(format!(
                "a φ batch has {} columns but Σ is {m} × {m}",
                phi.ncols()
            )));
        }
        check_finite("φ", phi, 0)?;
        let n = phi.nrows();
        let groups: Vec<Vec<f64>> = (0..n.div_ceil(SOLVE_COLUMNS))
            .into_par_iter()
            .map(|g| {
                let start = g * SOLVE_COLUMNS;
                let cols = SOLVE_COLUMNS.min(n - start);
                let mut x = phi.subrows(start, cols).transpose().to_owned();
                solve_lower_triangular_in_place(self.l.as_ref(), x.as_mut(), Par::Seq);
                (0..cols)
                    .map(|k| x.col(k).iter().map(|v| v * v).sum())
                    .collect()
            })
            .collect();
        Ok(groups.concat())
    }

    /// L⁻ᵀ (m × m), so that q = φᵀΣ⁻¹φ = ‖φᵀ L⁻ᵀ‖² for a row φᵀ: one GEMM
    /// for a batch where the gradient must flow through q (`train`).
    pub fn inverse_transpose(&self) -> Mat<f64> {
        let mut x = Mat::<f64>::identity(self.dim(), self.dim());
        solve_lower_triangular_in_place(self.l.as_ref(), x.as_mut(), Par::Seq);
        x.transpose().to_owned()
    }

    /// b for every row of a φ batch: `form.apply(alpha, q)`.
    pub fn penalty(&self, phi: MatRef<'_, f64>, alpha: f64, form: PenaltyForm) -> Result<Vec<f64>> {
        Ok(self
            .quad_form(phi)?
            .into_iter()
            .map(|q| form.apply(alpha, q))
            .collect())
    }

    /// The smallest over the largest squared diagonal entry of L.
    fn check_pivots(&self) -> Result<(), String> {
        let d2: Vec<f64> = (0..self.dim()).map(|i| self.l[(i, i)].powi(2)).collect();
        let min = d2.iter().copied().fold(f64::INFINITY, f64::min);
        let max = d2.iter().copied().fold(0.0, f64::max);
        // An empty Σ has nothing to check.
        if d2.is_empty() {
            return Ok(());
        }
        if !(min > 0.0 && min >= MIN_PIVOT_RATIO * max) {
            return Err(format!(
                "the squared diagonal of its Cholesky factor spans {min:.3e} to {max:.3e}, \
                 a ratio below {MIN_PIVOT_RATIO:e} (Σ is singular or nearly so)"
            ));
        }
        Ok(())
    }
}

/// The random features' scalars in [`PenaltyMeta`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RffMeta {
    /// How φ is taken from p(z|s,a).
    pub mode: FeatureMode,
    /// d_z, the latent dimension (ω is m × d_z).
    pub latent_dim: usize,
    /// ℓ, the kernel's length scale ω was drawn with.
    pub length_scale: f64,
    /// The seed ω and b were drawn from.
    pub seed: u64,
}

/// The penalty file's scalars, written by the stage as JSON beside the
/// tensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenaltyMeta {
    /// Always [`FORMAT_VERSION`].
    pub format_version: u32,
    /// m, the feature dimension.
    pub num_features: usize,
    /// λ, the ridge Σ was factored with.
    pub lambda: f64,
    /// α, the penalty's scale.
    pub alpha: f64,
    /// b = α q or α √q.
    pub form: PenaltyForm,
    /// The number of φ rows summed into Σ.
    pub count: u64,
    /// The random features, or `None` when φ comes from the model as it
    /// is (LV-Rep-D: the class probabilities).
    pub rff: Option<RffMeta>,
}

/// Everything b(s,a) needs: the factor, α and the form, and the random
/// features φ is built with (none for LV-Rep-D).
#[derive(Debug, Clone, PartialEq)]
pub struct Penalty {
    pub factor: Factor,
    pub alpha: f64,
    pub form: PenaltyForm,
    /// The random features and how they are taken, if φ is built from
    /// p(z|s,a) here.
    pub rff: Option<(FeatureMode, RffParams)>,
}

const L_NAME: &str = "sigma_cholesky";
const OMEGA_NAME: &str = "rff_omega";
const BIAS_NAME: &str = "rff_bias";

impl Penalty {
    /// b for every row of a φ batch.
    pub fn b(&self, phi: MatRef<'_, f64>) -> Result<Vec<f64>> {
        self.factor.penalty(phi, self.alpha, self.form)
    }

    /// The scalars to store beside the tensors.
    pub fn meta(&self) -> PenaltyMeta {
        PenaltyMeta {
            format_version: FORMAT_VERSION,
            num_features: self.factor.dim(),
            lambda: self.factor.lambda(),
            alpha: self.alpha,
            form: self.form,
            count: self.factor.count(),
            rff: self.rff.as_ref().map(|(mode, p)| RffMeta {
                mode: *mode,
                latent_dim: p.latent_dim(),
                length_scale: p.length_scale(),
                seed: p.seed(),
            }),
        }
    }

    /// The safetensors bytes of L, ω and b (float64, little-endian).
    pub fn encode_tensors(&self) -> Result<Vec<u8>> {
        let m = self.factor.dim();
        let l = self.factor.l();
        let mut tensors: Vec<(&str, Vec<usize>, Vec<f64>)> = vec![(
            L_NAME,
            vec![m, m],
            (0..m * m).map(|k| l[(k / m, k % m)]).collect(),
        )];
        if let Some((_, p)) = &self.rff {
            let w = p.omega();
            let d = p.latent_dim();
            tensors.push((
                OMEGA_NAME,
                vec![m, d],
                (0..m * d).map(|k| w[(k / d, k % d)]).collect(),
            ));
            tensors.push((BIAS_NAME, vec![m], p.bias().to_vec()));
        }
        let bytes: Vec<(&str, Vec<usize>, Vec<u8>)> = tensors
            .into_iter()
            .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
            .collect();
        let views = bytes
            .iter()
            .map(|(n, s, b)| {
                TensorView::new(Dtype::F64, s.clone(), b)
                    .map(|v| (n.to_string(), v))
                    .map_err(|e| Error::Shape(format!("tensor `{n}`: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let meta = HashMap::from([("format".to_string(), "lvrep-penalty".to_string())]);
        safetensors::serialize(views, Some(meta)).map_err(|e| Error::Shape(e.to_string()))
    }

    /// Decodes the tensors against `meta`: exactly the expected names,
    /// float64, shapes from `meta`, values checked. `path` names the file
    /// in errors.
    pub fn decode(path: &Path, bytes: &[u8], meta: &PenaltyMeta) -> Result<Penalty> {
        let bad = |msg: String| Error::Format {
            path: path.to_path_buf(),
            msg,
        };
        if meta.format_version != FORMAT_VERSION {
            return Err(bad(format!(
                "format_version {} is not supported (this lvrep reads version {FORMAT_VERSION})",
                meta.format_version
            )));
        }
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a readable safetensors file: {e}")))?;
        let m = meta.num_features;
        let mut expected = vec![(L_NAME, vec![m, m])];
        if let Some(r) = &meta.rff {
            expected.push((OMEGA_NAME, vec![m, r.latent_dim]));
            expected.push((BIAS_NAME, vec![m]));
        }
        if let Some(extra) = st
            .names()
            .into_iter()
            .find(|n| !expected.iter().any(|(e, _)| e == n))
        {
            return Err(bad(format!("unexpected tensor `{extra}`")));
        }
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f64>> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("tensor `{name}` is missing")))?;
            if t.dtype() != Dtype::F64 {
                return Err(bad(format!(
                    "tensor `{name}` is {:?}, expected F64",
                    t.dtype()
                )));
            }
            if t.shape() != shape {
                return Err(bad(format!(
                    "tensor `{name}` has shape {:?}, expected {shape:?}",
                    t.shape()
                )));
            }
            Ok(t.data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect())
        };
        let in_file = |e: Error| bad(e.to_string());
        let l = read(L_NAME, &[m, m])?;
        let factor = Factor::from_parts(
            Mat::from_fn(m, m, |i, j| l[i * m + j]),
            meta.lambda,
            meta.count,
        )
        .map_err(in_file)?;
        let rff = match &meta.rff {
            None => None,
            Some(r) => {
                let omega = read(OMEGA_NAME, &[m, r.latent_dim])?;
                let bias = read(BIAS_NAME, &[m])?;
                let p = RffParams::from_parts(omega, bias, r.latent_dim, r.length_scale, r.seed)
                    .map_err(in_file)?;
                Some((r.mode, p))
            }
        };
        check_nonnegative("alpha", meta.alpha).map_err(in_file)?;
        Ok(Penalty {
            factor,
            alpha: meta.alpha,
            form: meta.form,
            rff,
        })
    }

    /// Writes the tensors to `path` atomically (a temporary file in the
    /// same directory, then one rename) and returns the scalars to store
    /// beside them.
    pub fn save(&self, path: &Path) -> Result<PenaltyMeta> {
        let bytes = self.encode_tensors()?;
        write_atomic(path, &bytes)?;
        Ok(self.meta())
    }

    /// Reads the tensors at `path` against `meta`.
    pub fn load(path: &Path, meta: &PenaltyMeta) -> Result<Penalty> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Penalty::decode(path, &bytes, meta)
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory
/// (synced, then renamed), so a reader sees the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::io::write_atomic(path, bytes).map_err(|(path, source)| Error::Io { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::penalty::sigma::Accumulator;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn random_phi(n: usize, m: usize, seed: u64) -> Mat<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f64> = (0..n * m)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        Mat::from_fn(n, m, |i, j| v[i * m + j])
    }

    fn factor_of(phi: &Mat<f64>, lambda: f64) -> (Factor, Mat<f64>) {
        let mut acc = Accumulator::new(phi.ncols());
        acc.add(phi.as_ref()).unwrap();
        let mut sigma = acc.gram();
        for i in 0..phi.ncols() {
            sigma[(i, i)] += lambda;
        }
        (acc.finish(lambda).unwrap(), sigma)
    }

    /// x = A⁻¹ y by Gaussian elimination with partial pivoting, written
    /// out here so the check does not share code with the factor.
    fn dense_solve(a: &Mat<f64>, y: &[f64]) -> Vec<f64> {
        let n = y.len();
        let mut a: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..n).map(|j| a[(i, j)]).chain([y[i]]).collect())
            .collect();
        for k in 0..n {
            let p = (k..n)
                .max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))
                .unwrap();
            a.swap(k, p);
            let (top, rest) = a.split_at_mut(k + 1);
            let pivot = &top[k];
            for row in rest {
                let f = row[k] / pivot[k];
                for (x, p) in row[k..].iter_mut().zip(&pivot[k..]) {
                    *x -= f * p;
                }
            }
        }
        let mut x = vec![0.0; n];
        for i in (0..n).rev() {
            let s: f64 = (i + 1..n).map(|j| a[i][j] * x[j]).sum();
            x[i] = (a[i][n] - s) / a[i][i];
        }
        x
    }

    /// b from the factor against φᵀ(Σ⁻¹φ) with Σ⁻¹φ by elimination, to a
    /// relative 1e-9 (Σ's condition number here is ≈ 1e2 to 1e3, so both
    /// sides carry ≈ 1e-13 relative error).
    #[test]
    fn b_matches_a_dense_solve() {
        let (m, lambda) = (20, 0.3);
        let (factor, sigma) = factor_of(&random_phi(200, m, 1), lambda);
        assert_eq!(factor.count(), 200);
        assert_eq!(factor.lambda(), lambda);
        let probe = random_phi(2 * SOLVE_COLUMNS + 5, m, 2);
        let q = factor.quad_form(probe.as_ref()).unwrap();
        let b_sqrt = factor
            .penalty(probe.as_ref(), 2.0, PenaltyForm::Sqrt)
            .unwrap();
        let b_lin = factor
            .penalty(probe.as_ref(), 2.0, PenaltyForm::Linear)
            .unwrap();
        for r in (0..probe.nrows()).step_by(97).chain([probe.nrows() - 1]) {
            let phi: Vec<f64> = (0..m).map(|j| probe[(r, j)]).collect();
            let x = dense_solve(&sigma, &phi);
            let want: f64 = phi.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert!(
                ((q[r] - want) / want).abs() < 1e-9,
                "row {r}: {} vs {want}",
                q[r]
            );
            assert_eq!(b_lin[r], 2.0 * q[r]);
            assert_eq!(b_sqrt[r], 2.0 * q[r].sqrt());
        }
        // L Lᵀ is Σ.
        let l = factor.l();
        let llt = l * l.transpose();
        let mut d: f64 = 0.0;
        for i in 0..m {
            for j in 0..m {
                d = d.max((llt[(i, j)] - sigma[(i, j)]).abs() / sigma[(i, i)]);
            }
        }
        assert!(d < 1e-12, "{d}");
    }

    /// ‖φᵀL⁻ᵀ‖² (the form `train` differentiates) against φᵀ(Σ⁻¹φ) by
    /// elimination, to a relative 1e-9.
    #[test]
    fn inverse_transpose_gives_the_quadratic_form() {
        let m = 12;
        let (factor, sigma) = factor_of(&random_phi(80, m, 5), 0.5);
        let w = factor.inverse_transpose();
        let probe = random_phi(9, m, 6);
        let y = probe.as_ref() * w.as_ref();
        for r in 0..probe.nrows() {
            let phi: Vec<f64> = (0..m).map(|j| probe[(r, j)]).collect();
            let x = dense_solve(&sigma, &phi);
            let want: f64 = phi.iter().zip(&x).map(|(a, b)| a * b).sum();
            let got: f64 = (0..m).map(|j| y[(r, j)] * y[(r, j)]).sum();
            assert!(
                ((got - want) / want).abs() < 1e-9,
                "row {r}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn a_non_finite_sigma_never_reaches_the_factor() {
        let mut s = Mat::<f64>::identity(3, 3);
        s[(2, 1)] = f64::NAN;
        let e = Factor::cholesky(s, 1.0, 7).unwrap_err();
        assert!(e.to_string().contains("Σ[2, 1] is NaN"), "{e}");
        let mut l = Mat::<f64>::identity(3, 3);
        l[(1, 1)] = f64::INFINITY;
        assert!(Factor::from_parts(l, 1.0, 7).is_err());
    }

    #[test]
    fn quad_form_does_not_depend_on_the_thread_count() {
        let (factor, _) = factor_of(&random_phi(100, 16, 3), 1.0);
        let probe = random_phi(3 * SOLVE_COLUMNS + 1, 16, 4);
        let run = |k: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
                .install(|| factor.quad_form(probe.as_ref()).unwrap())
        };
        let bits = |v: Vec<f64>| v.into_iter().map(f64::to_bits).collect::<Vec<_>>();
        assert_eq!(bits(run(1)), bits(run(2)));
        let mut bad = probe.clone();
        bad[(5, 2)] = f64::INFINITY;
        let e = factor.quad_form(bad.as_ref()).unwrap_err();
        assert!(e.to_string().contains("row 5, column 2"), "{e}");
    }

    #[test]
    fn save_then_load_gives_identical_bits() {
        let dir = tempfile::tempdir().unwrap();
        let (factor, _) = factor_of(&random_phi(50, 8, 5), 0.7);
        let rff = RffParams::new(8, 3, 0.8, 11).unwrap();
        for (rff, form) in [
            (Some((FeatureMode::MonteCarlo, rff)), PenaltyForm::Sqrt),
            (None, PenaltyForm::Linear),
        ] {
            let p = Penalty {
                factor: factor.clone(),
                alpha: 0.25,
                form,
                rff,
            };
            let path = dir.path().join("penalty.safetensors");
            let meta = p.save(&path).unwrap();
            // The scalars survive JSON exactly, as the stage will store them.
            let json = serde_json::to_string(&meta).unwrap();
            let meta: PenaltyMeta = serde_json::from_str(&json).unwrap();
            let back = Penalty::load(&path, &meta).unwrap();
            assert_eq!(back, p);
            assert_eq!(
                back.encode_tensors().unwrap(),
                std::fs::read(&path).unwrap()
            );
            let l = |f: &Factor| {
                (0..64)
                    .map(|k| f.l()[(k / 8, k % 8)].to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(l(&back.factor), l(&p.factor));
        }
        // Only the file itself is left in the directory.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["penalty.safetensors"]);
    }

    #[test]
    fn files_that_disagree_with_their_scalars_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (factor, _) = factor_of(&random_phi(50, 6, 6), 1.0);
        let p = Penalty {
            factor,
            alpha: 1.0,
            form: PenaltyForm::Linear,
            rff: Some((
                FeatureMode::ClosedForm,
                RffParams::new(6, 2, 1.0, 1).unwrap(),
            )),
        };
        let path = dir.path().join("p.safetensors");
        let meta = p.save(&path).unwrap();
        type Edit = Box<dyn Fn(&mut PenaltyMeta)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|m| m.num_features = 5), "expected [5, 5]"),
            (Box::new(|m| m.rff = None), "unexpected tensor `rff_"),
            (
                Box::new(|m| m.rff.as_mut().unwrap().latent_dim = 3),
                "`rff_omega` has shape [6, 2], expected [6, 3]",
            ),
            (Box::new(|m| m.format_version = 2), "format_version 2"),
            (Box::new(|m| m.alpha = -1.0), "alpha"),
        ];
        for (edit, want) in cases {
            let mut m = meta.clone();
            edit(&mut m);
            let e = Penalty::load(&path, &m).unwrap_err();
            assert!(e.to_string().contains(want), "{want}: {e}");
            assert!(e.is_bad_input());
        }
        let e = Penalty::decode(&path, b"not safetensors", &meta).unwrap_err();
        assert!(e.to_string().contains("not a readable safetensors"), "{e}");
        let e = Penalty::load(&dir.path().join("missing"), &meta).unwrap_err();
        assert!(matches!(e, Error::Io { .. }) && e.is_bad_input());
        // A factor with something above the diagonal is not a Cholesky factor.
        let mut l = p.factor.l().to_owned();
        l[(0, 1)] = 1.0;
        assert!(Factor::from_parts(l, 1.0, 50).is_err());
    }
}
