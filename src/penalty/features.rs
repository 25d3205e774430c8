//! Random Fourier features of a Gaussian kernel on the latent z
//! (DESIGN.md §2.2, the random-feature derivation after paper eq. 5):
//! ψ(z; ωᵢ, bᵢ) = √(2/m) cos(ωᵢᵀz + bᵢ), ωᵢ ~ N(0, I/ℓ²), bᵢ ~ U[0, 2π), so that
//! E_ω,b[Σᵢ ψ(z; ωᵢ, bᵢ) ψ(z'; ωᵢ, bᵢ)] = exp(−‖z−z'‖²/(2ℓ²)).
//!
//! φ(s,a) is ψ taken under p(z|s,a) = N(μ, diag σ²), in one of two ways:
//! - closed form: φᵢ = √(2/m) exp(−½ Σⱼ ωᵢⱼ² σⱼ²) cos(ωᵢᵀμ + bᵢ), the exact
//!   expectation E_z[ψᵢ(z)];
//! - Monte Carlo (the paper's form): φᵢ = √(2/m) cos(ωᵢᵀzᵢ + bᵢ) with one
//!   independent zᵢ ~ N(μ, diag σ²) per feature i.
//!
//! Noise rule (Monte Carlo): row r of a batch whose first row has global
//! index `first_row` draws from `ChaCha8Rng::seed_from_u64(seed)` switched to
//! stream `first_row + r`; it draws its standard normals εᵢⱼ feature by
//! feature (i outer, j inner) and sets zᵢ = μ + σ ⊙ εᵢ. A row's features thus
//! depend on (seed, its global index, its μ and σ) only: not on the thread
//! count, nor on how rows are split into batches.
//!
//! ω and b are drawn from `ChaCha8Rng::seed_from_u64(seed)`: first ω in
//! row-major order (feature i outer, latent j inner, standard normal / ℓ),
//! then b (uniform on [0, 2π)).

use std::f64::consts::TAU;

use faer::{Mat, MatRef};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Error, PenaltyConfig, Result, check_positive};

/// How φ is computed from p(z|s,a).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureMode {
    /// The expectation over z in closed form (no sampling noise).
    ClosedForm,
    /// One z per feature drawn from p(z|s,a), as the paper writes it.
    MonteCarlo,
}

/// The closed-form features of one row at a time, computed so that each
/// feature's two sums (ωᵢᵀμ + bᵢ and Σⱼ (ωᵢⱼσⱼ)²) run over j = 0, 1, … in
/// order, as a loop per feature adds them, while a block of features
/// advances together (j outside, the block inside, ω transposed so a
/// block's weights at one j are adjacent): the sums become independent
/// chains the CPU runs side by side in vector registers, not one long chain
/// of dependent additions. Same additions in the same order (and no fused
/// multiply-add, which Rust never forms by itself): the same bits as the
/// loop per feature on every instruction set (tested), several times
/// faster.
struct ClosedForm {
    /// ωᵀ, d_z × `width`, the features padded to whole blocks of the
    /// widest kernel with zero weights (computed and dropped).
    omega_t: Vec<f64>,
    /// b, padded the same way.
    bias: Vec<f64>,
    width: usize,
    scale: f64,
}

/// The vector instructions a [`ClosedForm`] row runs on, with a block of
/// features sized to keep its 2 × block running sums in registers.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Simd {
    /// SSE2, every x86-64 (and any other target): 8 features, 8 registers.
    Baseline,
    /// AVX2: 16 features, 8 of 16 registers.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512: 32 features, 8 of 32 registers.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Simd {
    /// Every kernel this CPU runs, narrowest first.
    fn available() -> Vec<Simd> {
        let mut out = vec![Simd::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                out.push(Simd::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                out.push(Simd::Avx512);
            }
        }
        out
    }

    /// The widest this CPU runs.
    fn best() -> Simd {
        Simd::available().pop().unwrap_or(Simd::Baseline)
    }
}

/// Features per block of the widest kernel ([`Simd::Avx512`]).
const WIDEST_BLOCK: usize = 32;

impl ClosedForm {
    fn new(p: &RffParams) -> ClosedForm {
        let (m, d) = (p.num_features(), p.latent_dim);
        let width = m.div_ceil(WIDEST_BLOCK) * WIDEST_BLOCK;
        let mut omega_t = vec![0.0; width * d];
        for (i, w) in p.omega.chunks_exact(d).enumerate() {
            for (j, &w) in w.iter().enumerate() {
                omega_t[j * width + i] = w;
            }
        }
        let mut bias = p.bias.clone();
        bias.resize(width, 0.0);
        ClosedForm {
            omega_t,
            bias,
            width,
            scale: p.scale(),
        }
    }

    /// φ of the row (μ, σ) into `out` (m values) on `simd`'s instructions.
    fn row(&self, simd: Simd, mu: &[f32], sigma: &[f32], out: &mut [f64]) {
        match simd {
            Simd::Baseline => self.blocks::<8>(mu, sigma, out),
            // SAFETY: `Simd::available` lists these only where the CPU has
            // them.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.avx2(mu, sigma, out) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.avx512(mu, sigma, out) },
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn avx2(&self, mu: &[f32], sigma: &[f32], out: &mut [f64]) {
        self.blocks::<16>(mu, sigma, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn avx512(&self, mu: &[f32], sigma: &[f32], out: &mut [f64]) {
        self.blocks::<WIDEST_BLOCK>(mu, sigma, out)
    }

    /// The row in blocks of `N` features (`N` divides [`WIDEST_BLOCK`]);
    /// inlined into each caller, so compiled for its instructions.
    #[inline(always)]
    fn blocks<const N: usize>(&self, mu: &[f32], sigma: &[f32], out: &mut [f64]) {
        for (b, out) in out.chunks_mut(N).enumerate() {
            let first = b * N;
            let mut phase: [f64; N] = std::array::from_fn(|k| self.bias[first + k]);
            let mut var = [0.0; N];
            for (j, (&mj, &sj)) in mu.iter().zip(sigma).enumerate() {
                let (mj, sj) = (f64::from(mj), f64::from(sj));
                let w: &[f64; N] = self.omega_t[j * self.width + first..][..N]
                    .try_into()
                    .expect("blocks of N within the padded width");
                for k in 0..N {
                    phase[k] += w[k] * mj;
                    let ws = w[k] * sj;
                    var[k] += ws * ws;
                }
            }
            for ((o, &p), &v) in out.iter_mut().zip(&phase).zip(&var) {
                *o = self.scale * (-0.5 * v).exp() * p.cos();
            }
        }
    }
}

/// The random features' parameters: ω (m × d_z) and b (m), drawn once from
/// a seed and stored with the penalty.
#[derive(Debug, Clone, PartialEq)]
pub struct RffParams {
    /// ω, row-major m × d_z: feature i's frequencies are
    /// `omega[i * latent_dim..(i + 1) * latent_dim]`.
    omega: Vec<f64>,
    bias: Vec<f64>,
    latent_dim: usize,
    length_scale: f64,
    seed: u64,
}

/// Where Monte Carlo noise comes from: the seed, and the global index of
/// the batch's first row (see the module's noise rule).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Noise {
    /// The seed every row's generator starts from.
    pub seed: u64,
    /// The global index of the batch's first row (its generator's stream).
    pub first_row: u64,
}

/// A batch of diagonal Gaussians p(z|s,a) = N(μ, diag σ²): μ and σ
/// row-major n × d_z, as the latent model gives them (float32), checked
/// finite with σ ≥ 0.
#[derive(Debug, Clone, Copy)]
pub struct Gaussians<'a> {
    mean: &'a [f32],
    std: &'a [f32],
    dim: usize,
}

impl<'a> Gaussians<'a> {
    /// Checks shapes and values; errors name the row.
    pub fn new(mean: &'a [f32], std: &'a [f32], dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(Error::Shape(
                "the latent dimension must be at least 1".into(),
            ));
        }
        if mean.len() != std.len() || !mean.len().is_multiple_of(dim) {
            return Err(Error::Shape(format!(
                "μ has {} values and σ {}: both must be n × {dim}",
                mean.len(),
                std.len()
            )));
        }
        for (what, v) in [("μ", mean), ("σ", std)] {
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    what,
                    row: (k / dim) as u64,
                    col: k % dim,
                    value: f64::from(v[k]),
                });
            }
        }
        if let Some(k) = std.iter().position(|&s| s < 0.0) {
            return Err(Error::Shape(format!(
                "σ: row {}, column {} is {} (must be ≥ 0)",
                k / dim,
                k % dim,
                std[k]
            )));
        }
        Ok(Gaussians { mean, std, dim })
    }

    /// n, the number of Gaussians.
    pub fn rows(&self) -> usize {
        self.mean.len() / self.dim
    }

    /// d_z, the latent dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    fn row(&self, r: usize) -> (&[f32], &[f32]) {
        let s = r * self.dim..(r + 1) * self.dim;
        (&self.mean[s.clone()], &self.std[s])
    }
}

impl RffParams {
    /// Draws m = `num_features` features for a `latent_dim`-dimensional z
    /// from `seed` (see the module doc for the order of the draws).
    pub fn new(
        num_features: usize,
        latent_dim: usize,
        length_scale: f64,
        seed: u64,
    ) -> Result<Self> {
        if num_features == 0 || latent_dim == 0 {
            return Err(Error::Shape(format!(
                "random features need m ≥ 1 and d_z ≥ 1 (got m = {num_features}, d_z = {latent_dim})"
            )));
        }
        check_positive("length_scale", length_scale)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let omega = (0..num_features * latent_dim)
            .map(|_| {
                let x: f64 = StandardNormal.sample(&mut rng);
                x / length_scale
            })
            .collect();
        let uniform = Uniform::new(0.0, TAU).map_err(|e| Error::Config(e.to_string()))?;
        let bias = (0..num_features)
            .map(|_| uniform.sample(&mut rng))
            .collect();
        Ok(RffParams {
            omega,
            bias,
            latent_dim,
            length_scale,
            seed,
        })
    }

    /// The features `config` asks for, on a `latent_dim`-dimensional z.
    pub fn from_config(config: &PenaltyConfig, latent_dim: usize) -> Result<Self> {
        config.validate()?;
        RffParams::new(
            config.num_features,
            latent_dim,
            config.length_scale,
            config.seed,
        )
    }

    /// Rebuilds stored parameters (ω row-major m × d_z), checking shapes
    /// and values; the message says what is wrong.
    pub fn from_parts(
        omega: Vec<f64>,
        bias: Vec<f64>,
        latent_dim: usize,
        length_scale: f64,
        seed: u64,
    ) -> Result<Self> {
        if bias.is_empty() || latent_dim == 0 || omega.len() != bias.len() * latent_dim {
            return Err(Error::Shape(format!(
                "ω has {} values and b {}: expected ω m × d_z with m = {} ≥ 1, d_z = {latent_dim} ≥ 1",
                omega.len(),
                bias.len(),
                bias.len()
            )));
        }
        check_positive("length_scale", length_scale)?;
        for (what, v, w) in [("ω", &omega, latent_dim), ("b", &bias, 1)] {
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    what,
                    row: (k / w) as u64,
                    col: k % w,
                    value: v[k],
                });
            }
        }
        Ok(RffParams {
            omega,
            bias,
            latent_dim,
            length_scale,
            seed,
        })
    }

    /// m, the number of features.
    pub fn num_features(&self) -> usize {
        self.bias.len()
    }

    /// d_z, the latent dimension the features take.
    pub fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    /// ℓ, the kernel's length scale.
    pub fn length_scale(&self) -> f64 {
        self.length_scale
    }

    /// The seed ω and b were drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// ω, m × d_z.
    pub fn omega(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.omega, self.num_features(), self.latent_dim)
    }

    /// b, m phases in [0, 2π).
    pub fn bias(&self) -> &[f64] {
        &self.bias
    }

    /// φ (n × m) in `mode`; `noise` is used by Monte Carlo only.
    pub fn features(&self, mode: FeatureMode, g: &Gaussians<'_>, noise: Noise) -> Result<Mat<f64>> {
        match mode {
            FeatureMode::ClosedForm => self.closed_form(g),
            FeatureMode::MonteCarlo => self.monte_carlo(g, noise),
        }
    }

    /// φᵢ = √(2/m) exp(−½ Σⱼ ωᵢⱼ² σⱼ²) cos(ωᵢᵀμ + bᵢ) for every row (n × m),
    /// by [`ClosedForm`].
    pub fn closed_form(&self, g: &Gaussians<'_>) -> Result<Mat<f64>> {
        self.closed_form_by(g, Simd::best())
    }

    fn closed_form_by(&self, g: &Gaussians<'_>, simd: Simd) -> Result<Mat<f64>> {
        self.check_dim(g)?;
        let k = ClosedForm::new(self);
        Ok(self.per_row(g, |r, out| {
            let (mu, sigma) = g.row(r);
            k.row(simd, mu, sigma, out);
        }))
    }

    /// φᵢ = √(2/m) cos(ωᵢᵀzᵢ + bᵢ), zᵢ ~ N(μ, diag σ²) independent per
    /// feature, for every row (n × m), with noise by the module's rule.
    pub fn monte_carlo(&self, g: &Gaussians<'_>, noise: Noise) -> Result<Mat<f64>> {
        self.check_dim(g)?;
        let scale = self.scale();
        let base = ChaCha8Rng::seed_from_u64(noise.seed);
        Ok(self.per_row(g, |r, out| {
            let (mu, sigma) = g.row(r);
            let mut rng = base.clone();
            rng.set_stream(noise.first_row.wrapping_add(r as u64));
            for (i, (o, w)) in out
                .iter_mut()
                .zip(self.omega.chunks_exact(self.latent_dim))
                .enumerate()
            {
                let mut phase = self.bias[i];
                for ((&w, &m), &s) in w.iter().zip(mu).zip(sigma) {
                    let eps: f64 = StandardNormal.sample(&mut rng);
                    phase += w * (f64::from(m) + f64::from(s) * eps);
                }
                *o = scale * phase.cos();
            }
        }))
    }

    fn scale(&self) -> f64 {
        (2.0 / self.num_features() as f64).sqrt()
    }

    fn check_dim(&self, g: &Gaussians<'_>) -> Result<()> {
        if g.dim() != self.latent_dim {
            return Err(Error::Shape(format!(
                "the Gaussians have d_z = {} but the random features take d_z = {}",
                g.dim(),
                self.latent_dim
            )));
        }
        Ok(())
    }

    /// Fills each row of an n × m result with `row(r, out)`, rows in
    /// parallel (each row is computed alone, so the thread count cannot
    /// change it).
    fn per_row<F>(&self, g: &Gaussians<'_>, row: F) -> Mat<f64>
    where
        F: Fn(usize, &mut [f64]) + Sync,
    {
        let (n, m) = (g.rows(), self.num_features());
        let mut out = vec![0.0; n * m];
        out.par_chunks_mut(m)
            .with_min_len(16)
            .enumerate()
            .for_each(|(r, o)| row(r, o));
        MatRef::from_row_major_slice(&out, n, m).to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussians(n: usize, d: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mean = (0..n * d)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let std = (0..n * d)
            .map(|k| 0.1 + 0.6 * ((k % 7) as f32) / 7.0)
            .collect();
        (mean, std)
    }

    fn bits(m: &Mat<f64>) -> Vec<u64> {
        (0..m.nrows())
            .flat_map(|i| (0..m.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| m[(i, j)].to_bits())
            .collect()
    }

    #[test]
    fn draws_are_deterministic_and_scaled_by_the_length_scale() {
        let a = RffParams::new(64, 3, 0.5, 9).unwrap();
        let b = RffParams::new(64, 3, 0.5, 9).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, RffParams::new(64, 3, 0.5, 10).unwrap());
        assert!(a.bias().iter().all(|&b| (0.0..TAU).contains(&b)));
        // ω ~ N(0, 1/ℓ²): the sample variance of 192 draws is near 4.
        let w = &a.omega;
        let var = w.iter().map(|x| x * x).sum::<f64>() / w.len() as f64;
        assert!((var - 4.0).abs() < 1.2, "var {var}");
        // The same draws at ℓ = 1 are exactly ℓ times as large.
        let c = RffParams::new(64, 3, 1.0, 9).unwrap();
        assert!(c.omega.iter().zip(w).all(|(c, a)| *c == a * 0.5));
    }

    /// The blocked closed form gives, to the bit, what one loop per feature
    /// gives (the formula as written), on every kernel this CPU runs, for m
    /// below, at and across the block sizes and a d_z of 1 and of the
    /// paper's 256.
    #[test]
    fn closed_form_is_the_per_feature_sum_to_the_bit() {
        for (m, d, n) in [
            (1, 1, 3),
            (31, 5, 4),
            (32, 3, 2),
            (100, 7, 9),
            (256, 256, 5),
        ] {
            let p = RffParams::new(m, d, 1.7, 4).unwrap();
            let (mean, std) = gaussians(n, d, 9);
            let g = Gaussians::new(&mean, &std, d).unwrap();
            let got: Vec<_> = Simd::available()
                .into_iter()
                .map(|k| (k, p.closed_form_by(&g, k).unwrap()))
                .collect();
            let scale = (2.0 / m as f64).sqrt();
            for r in 0..n {
                let (mu, sigma) = g.row(r);
                for i in 0..m {
                    let w = &p.omega[i * d..(i + 1) * d];
                    let (mut phase, mut var) = (p.bias[i], 0.0);
                    for j in 0..d {
                        phase += w[j] * f64::from(mu[j]);
                        let ws = w[j] * f64::from(sigma[j]);
                        var += ws * ws;
                    }
                    let want = scale * (-0.5 * var).exp() * phase.cos();
                    for (k, got) in &got {
                        assert_eq!(
                            got[(r, i)].to_bits(),
                            want.to_bits(),
                            "{k:?}: m {m} d {d} row {r} feature {i}"
                        );
                    }
                }
            }
        }
    }

    /// The closed form is the expectation of the Monte Carlo feature: over
    /// 20 000 draws (20 000 rows, each its own noise stream) each feature's
    /// average lies within
    /// 5 standard errors of it (the CLT; the per-feature standard deviation
    /// is estimated from the same draws).
    #[test]
    fn closed_form_is_the_expectation_of_monte_carlo() {
        let (d, m, draws) = (3, 16, 20_000);
        let p = RffParams::new(m, d, 1.0, 1).unwrap();
        let (mean, std) = gaussians(2, d, 2);
        let g = Gaussians::new(&mean, &std, d).unwrap();
        let exact = p.closed_form(&g).unwrap();
        // One batch of `draws` copies of the same Gaussian: row r draws from
        // its own stream, so the rows are independent draws.
        for row in 0..2 {
            let (mu, sigma) = g.row(row);
            let mean_rep: Vec<f32> = (0..draws).flat_map(|_| mu.to_vec()).collect();
            let std_rep: Vec<f32> = (0..draws).flat_map(|_| sigma.to_vec()).collect();
            let rep = Gaussians::new(&mean_rep, &std_rep, d).unwrap();
            let mc = p
                .monte_carlo(
                    &rep,
                    Noise {
                        seed: 3,
                        first_row: 0,
                    },
                )
                .unwrap();
            for i in 0..m {
                let xs: Vec<f64> = (0..draws).map(|k| mc[(k, i)]).collect();
                let avg = xs.iter().sum::<f64>() / draws as f64;
                let var = xs.iter().map(|x| (x - avg).powi(2)).sum::<f64>() / (draws - 1) as f64;
                let se = (var / draws as f64).sqrt();
                let err = (avg - exact[(row, i)]).abs();
                assert!(
                    err < 5.0 * se,
                    "row {row} feature {i}: {avg} vs {} (se {se})",
                    exact[(row, i)]
                );
            }
        }
    }

    /// For point masses (σ = 0) the features are ψ(z) itself, and with
    /// m = 20 000 their inner products approximate the Gaussian kernel:
    /// φ(z)ᵀφ(z') = (1/m) Σᵢ [cos(ωᵢᵀ(z−z')) + cos(ωᵢᵀ(z+z') + 2bᵢ)] is a sum
    /// of m independent terms of mean k/m and variance ≤ 1/m², so its
    /// standard deviation is ≤ 1/√m; the tolerance is 5/√m ≈ 0.035.
    #[test]
    fn inner_products_approximate_the_gaussian_kernel() {
        let (d, m, ell) = (4, 20_000, 1.5);
        let p = RffParams::new(m, d, ell, 4).unwrap();
        let (mean, _) = gaussians(6, d, 5);
        let zeros = vec![0.0; mean.len()];
        let g = Gaussians::new(&mean, &zeros, d).unwrap();
        let phi = p.closed_form(&g).unwrap();
        // σ = 0: Monte Carlo has no noise left and agrees.
        let mc = p
            .monte_carlo(
                &g,
                Noise {
                    seed: 1,
                    first_row: 0,
                },
            )
            .unwrap();
        assert_eq!(bits(&phi), bits(&mc));
        for a in 0..6 {
            for b in 0..6 {
                let dot: f64 = (0..m).map(|i| phi[(a, i)] * phi[(b, i)]).sum();
                let dist2: f64 = (0..d)
                    .map(|j| f64::from(mean[a * d + j] - mean[b * d + j]).powi(2))
                    .sum();
                let k = (-dist2 / (2.0 * ell * ell)).exp();
                assert!(
                    (dot - k).abs() < 5.0 / (m as f64).sqrt(),
                    "{a},{b}: {dot} vs {k}"
                );
            }
        }
    }

    /// Same seed → identical bits, on pools of 1 and 2 threads, and Monte
    /// Carlo rows do not depend on how the rows are split into batches.
    #[test]
    fn features_do_not_depend_on_threads_or_batches() {
        let (d, m, n) = (5, 32, 300);
        let p = RffParams::new(m, d, 1.0, 6).unwrap();
        let (mean, std) = gaussians(n, d, 7);
        let g = Gaussians::new(&mean, &std, d).unwrap();
        let noise = Noise {
            seed: 8,
            first_row: 1000,
        };
        let run = |k: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
                .install(|| {
                    (
                        bits(&p.closed_form(&g).unwrap()),
                        bits(&p.monte_carlo(&g, noise).unwrap()),
                    )
                })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(
            one.0,
            bits(
                &RffParams::new(m, d, 1.0, 6)
                    .unwrap()
                    .closed_form(&g)
                    .unwrap()
            )
        );
        // Rows 100.. alone, starting at global row 1100, are the same rows.
        let tail = Gaussians::new(&mean[100 * d..], &std[100 * d..], d).unwrap();
        let mc_tail = p
            .monte_carlo(
                &tail,
                Noise {
                    seed: 8,
                    first_row: 1100,
                },
            )
            .unwrap();
        assert_eq!(bits(&mc_tail), one.1[100 * m..]);
        // Another noise seed gives other draws.
        let other = p
            .monte_carlo(
                &g,
                Noise {
                    seed: 9,
                    first_row: 1000,
                },
            )
            .unwrap();
        assert_ne!(bits(&other), one.1);
    }

    #[test]
    fn bad_gaussians_are_refused_by_row() {
        let mean = [0.0, 1.0, 2.0, f32::NAN];
        let std = [1.0; 4];
        let e = Gaussians::new(&mean, &std, 2).unwrap_err();
        assert!(e.to_string().contains("row 1, column 1"), "{e}");
        let e = Gaussians::new(&[0.0; 4], &[1.0, 1.0, -1.0, 1.0], 2).unwrap_err();
        assert!(e.to_string().contains("row 1, column 0"), "{e}");
        assert!(Gaussians::new(&[0.0; 4], &[1.0; 3], 2).is_err());
        let g = Gaussians::new(&[0.0; 4], &[1.0; 4], 2).unwrap();
        let e = RffParams::new(8, 3, 1.0, 0)
            .unwrap()
            .closed_form(&g)
            .unwrap_err();
        assert!(e.to_string().contains("d_z = 2"), "{e}");
        assert!(e.is_bad_input());
    }
}
