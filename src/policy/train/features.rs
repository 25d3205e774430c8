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

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

use crate::dataset::Transitions;
use crate::model::elbo::{self, Latent};
use crate::model::{LatentKind, LatentModel, ModelConfig};
use crate::penalty::{FeatureMode, Penalty, PenaltyForm, RffParams};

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

/// ωᵀ `[d_z, m]` and b `[m]` of random features `p`, in f32.
fn rff_tensors(p: &RffParams, device: &Device) -> (Tensor<2>, Tensor<1>) {
    let (dz, m, omega) = (p.latent_dim(), p.num_features(), p.omega());
    let omega_t = (0..dz)
        .flat_map(|j| (0..m).map(move |i| omega[(i, j)] as f32))
        .collect();
    let bias = p.bias().iter().map(|&x| x as f32).collect();
    (
        elbo::matrix(omega_t, dz, m, device),
        Tensor::from_data(TensorData::new(bias, [m]), device),
    )
}

/// Random features `p` as a linear layer d_z → m (weight ωᵀ, bias b):
/// where learned random features start, so that at the start they are
/// the penalty's φ.
pub fn learned_start(p: &RffParams, device: &Device) -> Linear {
    let (weight, bias) = rff_tensors(p, device);
    Linear {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(bias)),
    }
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
    input: Input,
    device: Device,
}

/// What [`FeatureMap`] gives the critics besides φ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    /// φ alone (the paper's critic).
    Phi,
    /// [φ, z̄], z̄ the prior's mean or its class probabilities
    /// ([`FeatureMap::with_latent`]).
    PhiLatent,
    /// [φ, μ, σ²], the prior's moments, from which critics with learned
    /// random features compute their own φ ([`FeatureMap::with_learned`]).
    PhiMoments,
    /// [φ, x], x = (s, a) normalised as the model's input
    /// ([`FeatureMap::with_state_action`]).
    PhiStateAction,
}

/// What one pass through the model's prior gives: φ and r̂, and what the
/// critics' other inputs are made of.
struct Prior {
    phi: Tensor<2>,
    r_hat: Tensor<2>,
    /// The prior's mean (Gaussian) or class probabilities, `[B, d_z]`.
    z: Tensor<2>,
    /// The Gaussian prior's variance σ², `[B, d_z]`.
    var: Option<Tensor<2>>,
    /// (s, a) normalised, the prior's input, `[B, obs_dim + act_dim]`.
    x: Tensor<2>,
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
                let t2 = (0..dz)
                    .flat_map(|j| (0..mm).map(move |i| (omega[(i, j)] * omega[(i, j)]) as f32))
                    .collect();
                let (omega_t, bias) = rff_tensors(p, device);
                Some(Rff {
                    omega_t,
                    omega_sq_t: elbo::matrix(t2, dz, mm, device),
                    bias: bias.reshape([1, mm]),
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
            input: Input::Phi,
            device: device.clone(),
        })
    }

    /// Whether the critics also see the latent z̄(s,a) beside φ (`train`'s
    /// `critic_latent`); b is still computed from φ alone.
    pub fn with_latent(mut self, on: bool) -> Self {
        if on {
            self.input = Input::PhiLatent;
        }
        self
    }

    /// Whether the critics also see (s, a), normalised as the model's
    /// input, beside φ (`train`'s `critic_state_action`); b is still
    /// computed from φ alone.
    pub fn with_state_action(mut self, on: bool) -> Self {
        if on {
            self.input = Input::PhiStateAction;
        }
        self
    }

    /// Whether the critics learn their own random features (`train`'s and
    /// `online`'s `learn_features`): their input is then [φ, μ, σ²] (they
    /// start from [`learned_start`]). A Gaussian latent only; b is still
    /// computed from the fixed φ.
    pub fn with_learned(mut self, on: bool) -> Result<Self> {
        if on {
            self.random_features_for("learn_features")?;
            self.input = Input::PhiMoments;
        }
        Ok(self)
    }

    /// Refuses `field` (a critic input that learns random features) when
    /// the model has none to learn (a categorical latent).
    fn random_features_for(&self, field: &str) -> Result<()> {
        match self.rff {
            Some(_) => Ok(()),
            None => Err(Error::Inputs(format!(
                "`{field}` needs a Gaussian latent (random features to learn)"
            ))),
        }
    }

    /// Whether the critics hold their own prior networks (`train`'s
    /// `tune_prior`): their input is then [φ, x] as with
    /// [`FeatureMap::with_state_action`], x the prior's input. A Gaussian
    /// latent only; b is still computed from the fixed φ.
    pub fn with_tuned_prior(self, on: bool) -> Result<Self> {
        if on {
            self.random_features_for("tune_prior")?;
        }
        Ok(self.with_state_action(on))
    }

    /// Whether the critics learn their random features
    /// ([`FeatureMap::with_learned`]).
    pub fn learned(&self) -> bool {
        self.input == Input::PhiMoments
    }

    /// The size of the critics' input: m, plus z̄'s with the latent, plus
    /// μ's and σ²'s with learned features, plus (s, a)'s.
    pub fn critic_dim(&self) -> usize {
        self.m
            + match self.input {
                Input::Phi => 0,
                Input::PhiLatent => self.config.z_dim(),
                Input::PhiMoments => 2 * self.config.z_dim(),
                Input::PhiStateAction => self.sa_mean.dims()[1],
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
        let p = self.prior(obs, act, noise);
        (p.phi, p.r_hat)
    }

    /// [`FeatureMap::phi`] and the rest of the prior's pass ([`Prior`]).
    fn prior(&self, obs: Tensor<2>, act: Tensor<2>, noise: Option<Tensor<2>>) -> Prior {
        let x = (Tensor::cat(vec![obs, act], 1) - self.sa_mean.clone()) / self.sa_std.clone();
        let latent = elbo::prior(&self.net, x.clone(), &self.config);
        let (phi, z_mean, z_var) = match latent {
            Latent::Gaussian { mean, log_std } => {
                let r = self
                    .rff
                    .as_ref()
                    .expect("FeatureMap::new pairs a Gaussian model with random features");
                let phase = mean.clone().matmul(r.omega_t.clone()) + r.bias.clone();
                let z_var = (log_std * 2.0).exp();
                let var = z_var.clone().matmul(r.omega_sq_t.clone());
                let phi = match (r.mode, noise) {
                    (FeatureMode::MonteCarlo, Some(eps)) => (phase + var.sqrt() * eps).cos(),
                    _ => (var * -0.5).exp() * phase.cos(),
                };
                (phi * r.scale, mean, Some(z_var))
            }
            Latent::Categorical { logits } => {
                let [b, k, c] = logits.dims();
                let p = softmax(logits, 2).reshape([b, k * c]);
                (p.clone(), p, None)
            }
        };
        let bounds = (self.config.log_std_min, self.config.log_std_max);
        let r_n = self.net.decoder.forward(z_mean.clone(), bounds).reward;
        let r_hat = r_n * self.reward_std + self.reward_mean;
        Prior {
            phi,
            r_hat,
            z: z_mean,
            var: z_var,
            x,
        }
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

    /// The critics' input ([`Input`]) of a pass through the prior.
    fn input(&self, p: Prior) -> Tensor<2> {
        match (self.input, p.var) {
            (Input::Phi, _) => p.phi,
            (Input::PhiLatent, _) => Tensor::cat(vec![p.phi, p.z], 1),
            (Input::PhiMoments, Some(var)) => Tensor::cat(vec![p.phi, p.z, var], 1),
            (Input::PhiMoments, None) => {
                unreachable!("FeatureMap::with_learned refuses a categorical latent")
            }
            (Input::PhiStateAction, _) => Tensor::cat(vec![p.phi, p.x], 1),
        }
    }

    /// x, r̂ and b of every (s, a) row of `data`: what `encode` and
    /// `penalty` give a batch of those rows, bit for bit, computed `chunk`
    /// rows at a time (the batch size, so that every matrix product has a
    /// batch's shape). For a frozen model with closed-form features, whose
    /// values never change (Monte Carlo features are drawn anew each batch).
    pub fn encode_rows(&self, data: &Transitions, chunk: usize) -> Result<Encoded> {
        debug_assert!(
            !self.needs_noise(),
            "Monte Carlo features are drawn per batch"
        );
        let (od, ad, n) = (data.obs_dim, data.act_dim, data.len());
        let dim = self.critic_dim();
        let mut out = Encoded {
            x: Vec::with_capacity(n * dim),
            r_hat: Vec::with_capacity(n),
            b: Vec::with_capacity(n),
            dim,
        };
        for start in (0..n).step_by(chunk.max(1)) {
            let rows = chunk.min(n - start);
            let obs = data.obs[start * od..(start + rows) * od].to_vec();
            let act = data.action[start * ad..(start + rows) * ad].to_vec();
            let p = self.prior(
                elbo::matrix(obs, rows, od, &self.device),
                elbo::matrix(act, rows, ad, &self.device),
                None,
            );
            let read = |t: Tensor<2>| crate::model::net::read(t.detach());
            out.b
                .extend(read(FeatureMap::penalty(self, p.phi.clone()))?);
            out.r_hat.extend(read(p.r_hat.clone())?);
            out.x.extend(read(self.input(p))?);
        }
        Ok(out)
    }
}

/// Every dataset row's critic input x (`dim` values a row, row-major), r̂
/// and b, computed once ([`FeatureMap::encode_rows`]).
pub struct Encoded {
    pub x: Vec<f32>,
    pub r_hat: Vec<f32>,
    pub b: Vec<f32>,
    pub dim: usize,
}

impl super::sac::CriticInput for FeatureMap {
    /// φ, [φ, z̄] with the latent input, [φ, μ, σ²] for learned features
    /// or [φ, x] with (s, a), and r̂.
    fn encode(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> (Tensor<2>, Tensor<2>) {
        let noise = self.noise(obs.dims()[0], rng);
        let p = self.prior(obs, act, noise);
        let r_hat = p.r_hat.clone();
        (self.input(p), r_hat)
    }

    /// b of the input's φ (its first m columns).
    fn penalty(&self, x: Tensor<2>) -> Tensor<2> {
        let x = match self.input {
            Input::Phi => x,
            _ => x.narrow(1, 0, self.m),
        };
        FeatureMap::penalty(self, x)
    }
}
