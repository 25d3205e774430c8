//! The latent variable model of LV-Rep (DESIGN.md 2.1, paper eq. 4):
//! T(s'|s,a) = ∫ p(z|s,a) p(s'|z) dz with a prior p(z|s,a), a posterior
//! q(z|s,a,s') and a decoder p(s'|z) plus a reward head r̂(z), fitted by
//! maximising the ELBO.
//!
//! - [`config`]: [`ModelConfig`], every number of the model and its fit;
//! - [`net`]: the networks (burn modules) and their named tensors;
//! - [`elbo`]: the objective, KLs, straight-through sampling;
//! - [`normalise`]: the dataset statistics stored with the model;
//! - [`fit()`]: training with a whole-episode validation split and early
//!   stopping;
//! - [`checkpoint`]: `model.safetensors` + `model.json`.
//!
//! [`LatentModel`] is what later stages use: the prior's (μ, σ) or class
//! probabilities for the features φ(s,a), and samples (s', r̂) for model
//! rollouts, all in raw (un-normalised) units. The inference side runs on
//! burn's `flex` CPU backend without autodiff (docs/deep-learning-crate.md).

pub mod checkpoint;
pub mod config;
pub mod elbo;
pub mod fit;
pub mod net;
pub mod normalise;

#[cfg(test)]
pub(crate) mod tests;

use std::path::PathBuf;

use burn::module::Module;
use burn::tensor::Device;
use rand::Rng;

pub use config::{LatentKind, ModelConfig};
pub use fit::{Baselines, EpochMetrics, FitOutput, SplitSummary, TermMeans, ValMetrics, fit};
pub use normalise::Normaliser;

use elbo::Latent;
use net::Networks;

/// Errors of fitting, using, saving and loading a latent model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config field out of range; the message names it.
    #[error("model config: {0}")]
    Config(String),
    /// A dataset the model cannot be fitted on (empty, too few episodes,
    /// non-finite values, dimensions unlike its metadata).
    #[error("dataset: {0}")]
    Data(String),
    /// A model used with data of other dimensions.
    #[error(
        "{what} has obs_dim {data_obs} and act_dim {data_act}, but the model was fitted for obs_dim {model_obs} and act_dim {model_act}"
    )]
    Mismatch {
        what: String,
        model_obs: usize,
        model_act: usize,
        data_obs: usize,
        data_act: usize,
    },
    /// Arrays handed to the model whose lengths do not fit its dimensions.
    #[error("{0}")]
    Shape(String),
    /// A query that needs the other latent kind (the Gaussian prior of a
    /// categorical model, or the reverse).
    #[error("this is a {have} latent model; {wanted} needs a {needs} one")]
    WrongKind {
        have: &'static str,
        needs: &'static str,
        wanted: &'static str,
    },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint file that is missing, unreadable or inconsistent; the
    /// message says what is wrong in it.
    #[error("{}: {msg}", path.display())]
    File { path: PathBuf, msg: String },
    /// The objective became NaN or infinite (usually a learning rate too
    /// high for the data).
    #[error(
        "the fit diverged at epoch {epoch}, step {step}: the ELBO is {value} (try a lower `lr`)"
    )]
    Diverged { epoch: usize, step: u64, value: f64 },
    /// The tensor backend failed.
    #[error("tensor backend: {0}")]
    Backend(String),
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    /// True when the error is the input's fault (config, data, a model
    /// directory) rather than the system's.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Config(_)
            | Error::Data(_)
            | Error::Mismatch { .. }
            | Error::Shape(_)
            | Error::WrongKind { .. }
            | Error::File { .. }
            | Error::Diverged { .. } => true,
            // AlreadyExists: `save` into an output path that is taken.
            Error::Io { source, .. } => {
                crate::io::is_bad_input_kind(source.kind())
                    || source.kind() == std::io::ErrorKind::AlreadyExists
            }
            Error::Backend(_) | Error::Interrupted => false,
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The device inference runs on: the `flex` CPU backend; with a GPU
/// feature (Cargo.toml) the first of CUDA device 0 (`gpu-cuda`), the
/// default Vulkan device through burn's SPIR-V compiler (`gpu-vulkan`), or
/// the default wgpu adapter with WGSL shaders (`gpu`). For the wgpu ones
/// `CUBECL_WGPU_DEFAULT_DEVICE` picks another adapter.
pub fn inference_device() -> Device {
    #[cfg(feature = "gpu-cuda")]
    {
        Device::cuda(0usize)
    }
    #[cfg(all(feature = "gpu-vulkan", not(feature = "gpu-cuda")))]
    {
        Device::vulkan(burn::tensor::DeviceKind::DefaultDevice)
    }
    #[cfg(all(
        feature = "gpu",
        not(any(feature = "gpu-vulkan", feature = "gpu-cuda"))
    ))]
    {
        Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)
    }
    #[cfg(not(any(feature = "gpu", feature = "gpu-vulkan", feature = "gpu-cuda")))]
    {
        Device::flex()
    }
}

/// Runs `f` on a rayon pool of one thread, so every tensor operation inside
/// (burn's `flex` backend parallelises over the current rayon pool) runs on
/// one core. At the sizes of LV-Rep's networks this is faster than two
/// threads (`reports/bench/learn.json`: waking the second thread for each
/// small GEMM costs more than it saves), and the result's bits then do not
/// depend on the machine's thread count. Falls back to the current pool if
/// a pool cannot be built.
pub fn on_one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(pool) => pool.install(f),
        Err(_) => f(),
    }
}

/// A second pool of one thread for [`both`], when `threads` (the caller's
/// pool size) has a second core to give; `None` at one thread or if a pool
/// cannot be built.
pub fn second_thread(threads: usize) -> Option<rayon::ThreadPool> {
    (threads >= 2)
        .then(|| rayon::ThreadPoolBuilder::new().num_threads(1).build().ok())
        .flatten()
}

/// Runs `a` on this thread and `b` on `helper`'s thread at once, or `a`
/// then `b` here without a helper. Each runs its tensor operations on its
/// own single thread, so two independent computations give the same bits
/// either way: only their order in time changes, never an operation.
pub fn both<A, B: Send>(
    helper: Option<&rayon::ThreadPool>,
    a: impl FnOnce() -> A,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    match helper {
        Some(pool) => {
            let mut out_b = None;
            let out_a = pool.in_place_scope(|s| {
                s.spawn(|_| out_b = Some(b()));
                a()
            });
            // The scope ends only when `b` has run (a panic in it resumes here).
            (out_a, out_b.expect("the scope waits for its spawned job"))
        }
        None => {
            let out_a = a();
            (out_a, b())
        }
    }
}

/// Rows per forward pass when a caller hands in more (bounds memory).
const CHUNK_ROWS: usize = 4096;

/// The prior p(z|s,a) = N(μ, diag σ²) of a batch, row-major `[n, latent_dim]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianPrior {
    pub latent_dim: usize,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// One model step for a batch, raw units: s' ~ T̂(·|s,a) row-major
/// `[n, obs_dim]` and r̂(z) `[n]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelStep {
    pub next_obs: Vec<f32>,
    pub reward: Vec<f32>,
}

/// A fitted latent variable model, ready for inference: config, sizes,
/// normalisation statistics and weights.
#[derive(Debug, Clone)]
pub struct LatentModel {
    config: ModelConfig,
    obs_dim: usize,
    act_dim: usize,
    env: Option<String>,
    stats: Normaliser,
    net: Networks,
    device: Device,
}

impl LatentModel {
    pub(crate) fn new(
        config: ModelConfig,
        obs_dim: usize,
        act_dim: usize,
        env: Option<String>,
        stats: Normaliser,
        net: Networks,
    ) -> LatentModel {
        let device = inference_device();
        LatentModel {
            config,
            obs_dim,
            act_dim,
            env,
            stats,
            net: net.valid().to_device(&device),
            device,
        }
    }

    /// The config the model was fitted with.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// LV-Rep-C or LV-Rep-D.
    pub fn kind(&self) -> LatentKind {
        self.config.kind
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The environment of the dataset it was fitted on, if known.
    pub fn env(&self) -> Option<&str> {
        self.env.as_deref()
    }

    /// The normalisation statistics (of the training split).
    pub fn normaliser(&self) -> &Normaliser {
        &self.stats
    }

    /// Size of z: `latent_dim` (C) or `categoricals × classes` (D, which
    /// is also the size of [`LatentModel::prior_probs`]'s rows).
    pub fn z_dim(&self) -> usize {
        self.config.z_dim()
    }

    pub(crate) fn networks(&self) -> &Networks {
        &self.net
    }

    /// Refuses data of other dimensions; `what` names it in the error
    /// (e.g. the dataset's path).
    pub fn check_dims(&self, what: &str, obs_dim: usize, act_dim: usize) -> Result<()> {
        if (obs_dim, act_dim) != (self.obs_dim, self.act_dim) {
            return Err(Error::Mismatch {
                what: what.to_string(),
                model_obs: self.obs_dim,
                model_act: self.act_dim,
                data_obs: obs_dim,
                data_act: act_dim,
            });
        }
        Ok(())
    }

    /// The number of rows of `obs` `[n, obs_dim]` and `act` `[n, act_dim]`.
    fn rows(&self, obs: &[f32], act: &[f32]) -> Result<usize> {
        let n = obs.len() / self.obs_dim.max(1);
        if obs.len() != n * self.obs_dim || act.len() != n * self.act_dim {
            return Err(Error::Shape(format!(
                "{} observation values and {} action values are not n rows of obs_dim {} and act_dim {}",
                obs.len(),
                act.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        Ok(n)
    }

    /// The prior of rows `start..end` as a [`Latent`] over normalised
    /// inputs.
    fn prior_of(&self, obs: &[f32], act: &[f32], start: usize, end: usize) -> Latent {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let mut x = Vec::with_capacity((end - start) * (od + ad));
        for i in start..end {
            self.stats.push_obs_act(
                &obs[i * od..(i + 1) * od],
                &act[i * ad..(i + 1) * ad],
                &mut x,
            );
        }
        let x = elbo::matrix(x, end - start, od + ad, &self.device);
        elbo::prior(&self.net, x, &self.config)
    }

    fn chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
        (0..n)
            .step_by(CHUNK_ROWS)
            .map(move |s| (s, (s + CHUNK_ROWS).min(n)))
    }

    /// LV-Rep-C: the prior p(z|s,a) of each row as (μ, σ), for random
    /// Fourier features computed outside. `obs` is `[n, obs_dim]`, `act`
    /// `[n, act_dim]`, row-major, raw units.
    pub fn prior_gaussian(&self, obs: &[f32], act: &[f32]) -> Result<GaussianPrior> {
        if self.config.kind != LatentKind::Gaussian {
            return Err(self.wrong_kind(LatentKind::Gaussian, "prior_gaussian"));
        }
        let n = self.rows(obs, act)?;
        let l = self.config.latent_dim;
        let mut out = GaussianPrior {
            latent_dim: l,
            mean: Vec::with_capacity(n * l),
            std: Vec::with_capacity(n * l),
        };
        for (s, e) in Self::chunks(n) {
            if let Latent::Gaussian { mean, log_std } = self.prior_of(obs, act, s, e) {
                out.mean.extend(net::read(mean)?);
                out.std.extend(net::read(log_std.exp())?);
            }
        }
        Ok(out)
    }

    /// LV-Rep-D: the class probabilities of p(z|s,a), row-major `[n,
    /// categoricals × classes]` (categorical-major; each group of
    /// `classes` sums to 1). This is φ(s,a) of DESIGN.md 2.2.
    pub fn prior_probs(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        if self.config.kind != LatentKind::Categorical {
            return Err(self.wrong_kind(LatentKind::Categorical, "prior_probs"));
        }
        let n = self.rows(obs, act)?;
        let mut out = Vec::with_capacity(n * self.z_dim());
        for (s, e) in Self::chunks(n) {
            if let Latent::Categorical { logits } = self.prior_of(obs, act, s, e) {
                out.extend(net::read(burn::tensor::activation::softmax(logits, 2))?);
            }
        }
        Ok(out)
    }

    /// One model step per row: z ~ p(z|s,a), s' ~ p(s'|z), r̂(z), in raw
    /// units. All randomness comes from `rng`, so the same generator state
    /// gives the same step.
    pub fn sample(&self, obs: &[f32], act: &[f32], rng: &mut impl Rng) -> Result<ModelStep> {
        let n = self.rows(obs, act)?;
        let od = self.obs_dim;
        let mut out = ModelStep {
            next_obs: Vec::with_capacity(n * od),
            reward: Vec::with_capacity(n),
        };
        let bounds = (self.config.log_std_min, self.config.log_std_max);
        for (s, e) in Self::chunks(n) {
            let rows = e - s;
            let prior = self.prior_of(obs, act, s, e);
            let noise = elbo::draw_noise(&self.config, rows, rng);
            let noise = elbo::matrix(noise, rows, self.z_dim(), &self.device);
            let dec = self.net.decoder.forward(prior.rsample(noise), bounds);
            let mean = net::read(dec.mean)?;
            let std: Vec<f32> = net::read(dec.log_std)?.iter().map(|l| l.exp()).collect();
            let reward = net::read(dec.reward)?;
            for i in 0..rows {
                let o = &obs[(s + i) * od..(s + i + 1) * od];
                for d in 0..od {
                    let eps: f32 =
                        rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
                    let delta_n = mean[i * od + d] + std[d] * eps;
                    out.next_obs.push(self.stats.next_obs(o[d], delta_n, d));
                }
                out.reward.push(self.stats.raw_reward(reward[i]));
            }
        }
        Ok(out)
    }

    /// E[s'|z] at z = the prior's mean (C) or most likely classes (D), raw
    /// units: a deterministic one-step prediction, `[n, obs_dim]`.
    pub fn predict_mode(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let n = self.rows(obs, act)?;
        let od = self.obs_dim;
        let bounds = (self.config.log_std_min, self.config.log_std_max);
        let mut out = Vec::with_capacity(n * od);
        for (s, e) in Self::chunks(n) {
            let z = match self.prior_of(obs, act, s, e) {
                Latent::Gaussian { mean, .. } => mean,
                Latent::Categorical { logits } => {
                    let [b, k, c] = logits.dims();
                    let best = logits.clone().max_dim(2);
                    logits.greater_equal(best).float().reshape([b, k * c])
                }
            };
            let mean = net::read(self.net.decoder.forward(z, bounds).mean)?;
            for i in 0..e - s {
                for d in 0..od {
                    out.push(
                        self.stats
                            .next_obs(obs[(s + i) * od + d], mean[i * od + d], d),
                    );
                }
            }
        }
        Ok(out)
    }

    fn wrong_kind(&self, needs: LatentKind, wanted: &'static str) -> Error {
        Error::WrongKind {
            have: self.config.kind.name(),
            needs: needs.name(),
            wanted,
        }
    }
}
