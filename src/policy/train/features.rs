//! φ(s,a), r̂(s,a) and b(s,a) as tensors, differentiable in the action, for
//! the critic and the actor of `train` (DESIGN.md 2.2–2.4). The same maths
//! as [`crate::penalty::features`] and [`crate::penalty::Factor`], on the
//! training device:
//!
//! - LV-Rep-C, closed form: φᵢ = √(2/m) exp(−½ Σⱼ ωᵢⱼ² σⱼ²) cos(ωᵢᵀμ + bᵢ);
//! - LV-Rep-C, Monte Carlo: φᵢ = √(2/m) cos(ωᵢᵀμ + bᵢ + √(Σⱼ ωᵢⱼ² σⱼ²) εᵢ),
//!   εᵢ ~ N(0, 1): ωᵢᵀ(σ ⊙ ε'ᵢ) with ε'ᵢ ~ N(0, I) has exactly this law, so
//!   this is the paper's one-z-per-feature form drawn with m normals
//!   instead of m·d_z;
//! - LV-Rep-D: φ = the prior's class probabilities;
//! - r̂(s,a): the decoder's reward head at the prior's mean (C) or class
//!   probabilities (D), in raw units;
//! - b = α q or α √q with q = φᵀΣ⁻¹φ = ‖φ L⁻ᵀ‖² (L⁻ᵀ computed once).
//!
//! The latent model's parameters are frozen (`no_grad`): gradients reach
//! the action input only.

use burn::module::Module;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor};

use crate::model::elbo::{self, Latent};
use crate::model::{LatentKind, LatentModel, ModelConfig};
use crate::penalty::{FeatureMode, Penalty, PenaltyForm};

use super::{Error, Result};

/// Random Fourier feature parameters as tensors.
struct Rff {
    /// ωᵀ, `[d_z, m]`.
    omega_t: Tensor<2>,
    /// (ω²)ᵀ, `[d_z, m]`.
    omega_sq_t: Tensor<2>,
    /// b, `[1, m]`.
    bias: Tensor<2>,
    scale: f64,
    mode: FeatureMode,
}

/// φ, r̂ and b of a fitted model and its penalty, on one device.
pub struct FeatureMap {
    net: crate::model::net::Networks,
    config: ModelConfig,
    /// Normalisation of [s, a] as `[1, ·]` rows.
    sa_mean: Tensor<2>,
    sa_std: Tensor<2>,
    reward_mean: f64,
    reward_std: f64,
    rff: Option<Rff>,
    /// L⁻ᵀ, `[m, m]`.
    inv_lt: Tensor<2>,
    alpha: f64,
    form: PenaltyForm,
    m: usize,
    /// The critics' input is [φ, z̄] (z̄ the prior's mean, or its class
    /// probabilities) instead of φ ([`FeatureMap::with_latent`]).
    latent_input: bool,
    device: Device,
}

/// A `[1, n]` tensor of `values`.
pub(super) fn row(values: Vec<f32>, device: &Device) -> Tensor<2> {
    let n = values.len();
    elbo::matrix(values, 1, n, device)
}

impl FeatureMap {
    /// Checks that `penalty` was built for `model` (its φ size and kind)
    /// and moves both onto `device`.
    pub fn new(model: &LatentModel, penalty: &Penalty, device: &Device) -> Result<FeatureMap> {
        let m = penalty.factor.dim();
        let rff = match (model.kind(), &penalty.rff) {
            (LatentKind::Gaussian, Some((mode, p))) => {
                if p.latent_dim() != model.z_dim() {
                    return Err(Error::Inputs(format!(
                        "the penalty's random features take d_z = {}, the model's latent has {}",
                        p.latent_dim(),
                        model.z_dim()
                    )));
                }
                let (dz, mm) = (p.latent_dim(), p.num_features());
                let omega = p.omega();
                let mut t = Vec::with_capacity(dz * mm);
                let mut t2 = Vec::with_capacity(dz * mm);
                for j in 0..dz {
                    for i in 0..mm {
                        let w = omega[(i, j)];
                        t.push(w as f32);
                        t2.push((w * w) as f32);
                    }
                }
                Some(Rff {
                    omega_t: elbo::matrix(t, dz, mm, device),
                    omega_sq_t: elbo::matrix(t2, dz, mm, device),
                    bias: row(p.bias().iter().map(|&x| x as f32).collect(), device),
                    scale: (2.0 / mm as f64).sqrt(),
                    mode: *mode,
                })
            }
            (LatentKind::Categorical, None) if model.z_dim() == m => None,
            (kind, _) => {
                return Err(Error::Inputs(format!(
                    "the penalty (φ of size {m}, {}) was not built for this {} model (z of size {})",
                    if penalty.rff.is_some() {
                        "random features"
                    } else {
                        "class probabilities"
                    },
                    kind.name(),
                    model.z_dim()
                )));
            }
        };
        let inv = penalty.factor.inverse_transpose();
        let inv: Vec<f32> = (0..m)
            .flat_map(|r| (0..m).map(move |c| (r, c)))
            .map(|(r, c)| inv[(r, c)] as f32)
            .collect();
        let s = model.normaliser();
        let sa_mean: Vec<f32> = s.obs_mean.iter().chain(&s.act_mean).copied().collect();
        let sa_std: Vec<f32> = s.obs_std.iter().chain(&s.act_std).copied().collect();
        Ok(FeatureMap {
            net: model.networks().clone().to_device(device).no_grad(),
            config: model.config().clone(),
            sa_mean: row(sa_mean, device),
            sa_std: row(sa_std, device),
            reward_mean: f64::from(s.reward_mean),
            reward_std: f64::from(s.reward_std),
            rff,
            inv_lt: elbo::matrix(inv, m, m, device),
            alpha: penalty.alpha,
            form: penalty.form,
            m,
            latent_input: false,
            device: device.clone(),
        })
    }

    /// Whether the critics also see the latent z̄(s,a) beside φ (`train`'s
    /// `critic_latent`); b is still computed from φ alone.
    pub fn with_latent(mut self, on: bool) -> Self {
        self.latent_input = on;
        self
    }

    /// The size of the critics' input: m, plus z̄'s with the latent.
    pub fn critic_dim(&self) -> usize {
        self.m
            + if self.latent_input {
                self.config.z_dim()
            } else {
                0
            }
    }

    /// Replaces the latent model's networks (a target network kept by
    /// [`super::latent::LatentTrainer`]), frozen.
    pub fn set_networks(&mut self, net: crate::model::net::Networks) {
        self.net = net.to_device(&self.device).no_grad();
    }

    /// m, the size of φ.
    pub fn dim(&self) -> usize {
        self.m
    }

    /// Whether φ needs noise ([`FeatureMap::phi`]'s `noise`, `[B, m]`
    /// standard normals).
    pub fn needs_noise(&self) -> bool {
        matches!(&self.rff, Some(r) if r.mode == FeatureMode::MonteCarlo)
    }

    /// (φ `[B, m]`, r̂ `[B, 1]`) of raw observations `[B, obs_dim]` and raw
    /// actions `[B, act_dim]`.
    pub fn phi(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        noise: Option<Tensor<2>>,
    ) -> (Tensor<2>, Tensor<2>) {
        let (phi, r_hat, _) = self.phi_latent(obs, act, noise);
        (phi, r_hat)
    }

    /// [`FeatureMap::phi`] and z̄, the prior's mean (Gaussian) or class
    /// probabilities (categorical), `[B, d_z]`.
    fn phi_latent(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        noise: Option<Tensor<2>>,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let x = (Tensor::cat(vec![obs, act], 1) - self.sa_mean.clone()) / self.sa_std.clone();
        let latent = elbo::prior(&self.net, x, &self.config);
        let (phi, z_mean) = match latent {
            Latent::Gaussian { mean, log_std } => {
                let r = self
                    .rff
                    .as_ref()
                    .expect("FeatureMap::new pairs a Gaussian model with random features");
                let phase = mean.clone().matmul(r.omega_t.clone()) + r.bias.clone();
                let var = (log_std * 2.0).exp().matmul(r.omega_sq_t.clone());
                let phi = match (r.mode, noise) {
                    (FeatureMode::MonteCarlo, Some(eps)) => (phase + var.sqrt() * eps).cos(),
                    _ => (var * -0.5).exp() * phase.cos(),
                };
                (phi * r.scale, mean)
            }
            Latent::Categorical { logits } => {
                let [b, k, c] = logits.dims();
                let p = softmax(logits, 2).reshape([b, k * c]);
                (p.clone(), p)
            }
        };
        let bounds = (self.config.log_std_min, self.config.log_std_max);
        let r_n = self.net.decoder.forward(z_mean.clone(), bounds).reward;
        let r_hat = r_n * self.reward_std + self.reward_mean;
        (phi, r_hat, z_mean)
    }

    /// [`FeatureMap::phi`] with the Monte Carlo noise, when the features
    /// need it, drawn from `rng` (`[B, m]` standard normals, row-major).
    pub fn phi_drawing(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> (Tensor<2>, Tensor<2>) {
        let noise = self.noise(obs.dims()[0], rng);
        self.phi(obs, act, noise)
    }

    /// The Monte Carlo features' `[rows, m]` standard normals from `rng`
    /// (row-major), when they need them.
    fn noise(&self, rows: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Option<Tensor<2>> {
        self.needs_noise().then(|| {
            let eps = super::normals(rng, rows * self.m);
            elbo::matrix(eps, rows, self.m, &self.device)
        })
    }

    /// b(s,a) `[B, 1]` from φ `[B, m]`.
    pub fn penalty(&self, phi: Tensor<2>) -> Tensor<2> {
        let q = phi.matmul(self.inv_lt.clone()).square().sum_dim(1);
        match self.form {
            PenaltyForm::Linear => q * self.alpha,
            // √ has an infinite slope at 0: q is floored at 1e-12.
            PenaltyForm::Sqrt => q.clamp_min(1e-12).sqrt() * self.alpha,
        }
    }

    pub fn device(&self) -> &Device {
        &self.device
    }
}

impl super::sac::CriticInput for FeatureMap {
    /// φ, or [φ, z̄] with the latent input, and r̂.
    fn encode(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> (Tensor<2>, Tensor<2>) {
        let noise = self.noise(obs.dims()[0], rng);
        let (phi, r_hat, z) = self.phi_latent(obs, act, noise);
        if self.latent_input {
            (Tensor::cat(vec![phi, z], 1), r_hat)
        } else {
            (phi, r_hat)
        }
    }

    /// b of the input's φ (its first m columns).
    fn penalty(&self, x: Tensor<2>) -> Tensor<2> {
        let x = if self.latent_input {
            x.narrow(1, 0, self.m)
        } else {
            x
        };
        FeatureMap::penalty(self, x)
    }
}
