//! The ELBO of paper eq. 4, on one batch:
//!
//! ```text
//! ELBO(s,a,s',r) = E_{z~q(z|s,a,s')}[ log p(Δ_n|z) + w_r log p(r_n|z) ]
//!                  − β KL(q(z|s,a,s') ‖ p(z|s,a))
//! ```
//! with Δ_n the normalised delta s' − s and r_n the normalised reward, both
//! diagonal Gaussians from the decoder; w_r = `reward_weight`, β =
//! `kl_weight` (1 and 1 give the ELBO of the joint (s', r)). The
//! expectation is one reparameterised sample per transition:
//! - LV-Rep-C: z = μ_q + σ_q ⊙ ε, ε ~ N(0, I); KL between diagonal
//!   Gaussians in closed form;
//! - LV-Rep-D: each categorical draws its class by Gumbel-max on the
//!   posterior logits; z is the one-hot in the forward pass and carries
//!   the softmax's gradient backward (straight-through:
//!   `onehot + (p − stop_grad(p))`); KL between the categoricals summed
//!   exactly over the classes.
//!
//! All noise (ε, the Gumbel variables) is drawn by the caller from its own
//! seeded generator and handed in as tensors.

use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, RngExt};
use rand_distr::{Distribution, StandardNormal};

use super::config::{LatentKind, ModelConfig};
use super::net::Networks;

/// ln(2π).
pub const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// Σ over the last axis of log N(x; mean, exp(log_std)²), as `[B, 1]`.
/// `log_std` may be `[1, D]` (shared by every row) or `[B, D]`.
pub fn gaussian_log_prob(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let u = (x - mean) * log_std.clone().neg().exp();
    (u.powi_scalar(2).mul_scalar(-0.5) - log_std)
        .sub_scalar(0.5 * LN_2PI)
        .sum_dim(1)
}

/// KL(N(μ_q, σ_q²) ‖ N(μ_p, σ_p²)) summed over the last axis, as `[B, 1]`:
/// Σ log σ_p − log σ_q + (σ_q² + (μ_q − μ_p)²) / (2σ_p²) − ½.
pub fn gaussian_kl(
    mean_q: Tensor<2>,
    log_std_q: Tensor<2>,
    mean_p: Tensor<2>,
    log_std_p: Tensor<2>,
) -> Tensor<2> {
    let var_ratio = (log_std_q.clone() - log_std_p.clone())
        .mul_scalar(2.0)
        .exp();
    let diff = (mean_q - mean_p) * log_std_p.clone().neg().exp();
    ((log_std_p - log_std_q) + (var_ratio + diff.powi_scalar(2)).mul_scalar(0.5))
        .sub_scalar(0.5)
        .sum_dim(1)
}

/// KL(Cat(softmax(q)) ‖ Cat(softmax(p))) for logits `[B, K, C]`, summed
/// over the K categoricals, as `[B, 1]`.
pub fn categorical_kl(logits_q: Tensor<3>, logits_p: Tensor<3>) -> Tensor<2> {
    let [b, _, _] = logits_q.dims();
    let lq = log_softmax(logits_q, 2);
    let lp = log_softmax(logits_p, 2);
    (lq.clone().exp() * (lq - lp))
        .sum_dim(2)
        .sum_dim(1)
        .reshape([b, 1])
}

/// One straight-through sample per categorical from logits `[B, K, C]` and
/// Gumbel noise of the same shape: exactly one-hot in value, with the
/// gradient of `softmax(logits)`.
pub fn straight_through(logits: Tensor<3>, gumbel: Tensor<3>) -> Tensor<3> {
    let probs = softmax(logits.clone(), 2);
    let y = logits.detach() + gumbel;
    let best = y.clone().max_dim(2);
    let onehot = y.greater_equal(best).float();
    // p − stop_grad(p) is exactly 0 in value, so the sum is exactly the
    // one-hot; written `(onehot + p) − p` it would not be.
    onehot + (probs.clone() - probs.detach())
}

/// A distribution over z for a batch: what the prior or posterior head
/// says.
// Tensor handles are large (burn's type-erased dispatch); a `Latent` lives
// for one batch, so boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone)]
pub enum Latent {
    /// `[B, L]` each; `log_std` already clamped.
    Gaussian { mean: Tensor<2>, log_std: Tensor<2> },
    /// `[B, K, C]`.
    Categorical { logits: Tensor<3> },
}

impl Latent {
    /// Reads a network head `[B, head_dim]`.
    pub fn from_head(head: Tensor<2>, config: &ModelConfig) -> Latent {
        let [b, _] = head.dims();
        match config.kind {
            LatentKind::Gaussian => {
                let l = config.latent_dim;
                Latent::Gaussian {
                    mean: head.clone().narrow(1, 0, l),
                    log_std: head
                        .narrow(1, l, l)
                        .clamp(config.log_std_min, config.log_std_max),
                }
            }
            LatentKind::Categorical => Latent::Categorical {
                logits: head.reshape([b, config.categoricals, config.classes]),
            },
        }
    }

    /// KL(self ‖ other), `[B, 1]`. Both must be of the same kind.
    pub fn kl(&self, other: &Latent) -> Tensor<2> {
        match (self, other) {
            (
                Latent::Gaussian { mean, log_std },
                Latent::Gaussian {
                    mean: mp,
                    log_std: lp,
                },
            ) => gaussian_kl(mean.clone(), log_std.clone(), mp.clone(), lp.clone()),
            (Latent::Categorical { logits }, Latent::Categorical { logits: lp }) => {
                categorical_kl(logits.clone(), lp.clone())
            }
            _ => unreachable!("prior and posterior are built from one config"),
        }
    }

    /// A reparameterised sample `[B, z_dim]` from noise drawn by
    /// [`draw_noise`] for this kind.
    pub fn rsample(&self, noise: Tensor<2>) -> Tensor<2> {
        match self {
            Latent::Gaussian { mean, log_std } => mean.clone() + log_std.clone().exp() * noise,
            Latent::Categorical { logits } => {
                let [b, k, c] = logits.dims();
                straight_through(logits.clone(), noise.reshape([b, k, c])).reshape([b, k * c])
            }
        }
    }

    /// log density (Gaussian) or log probability (one-hot z) of `z`
    /// `[B, z_dim]`, `[B, 1]`.
    pub fn log_prob(&self, z: Tensor<2>) -> Tensor<2> {
        match self {
            Latent::Gaussian { mean, log_std } => {
                gaussian_log_prob(z, mean.clone(), log_std.clone())
            }
            Latent::Categorical { logits } => {
                let [b, k, c] = logits.dims();
                (z.reshape([b, k, c]) * log_softmax(logits.clone(), 2))
                    .sum_dim(2)
                    .sum_dim(1)
                    .reshape([b, 1])
            }
        }
    }
}

/// Noise for `rows` reparameterised samples, row-major `[rows, z_dim]`:
/// standard normal for Gaussians, standard Gumbel for categoricals.
pub fn draw_noise(config: &ModelConfig, rows: usize, rng: &mut impl Rng) -> Vec<f32> {
    let n = rows * config.z_dim();
    match config.kind {
        LatentKind::Gaussian => (0..n)
            .map(|_| {
                let e: f32 = StandardNormal.sample(rng);
                e
            })
            .collect(),
        LatentKind::Categorical => (0..n)
            .map(|_| {
                // u in (0, 1), never 0 or 1: 24 random bits, centred.
                let u = ((rng.random::<u32>() >> 8) as f64 + 0.5) / (1u64 << 24) as f64;
                (-(-u.ln()).ln()) as f32
            })
            .collect(),
    }
}

/// A `[rows, cols]` tensor from row-major values.
pub fn matrix(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// One batch, normalised, as tensors.
pub struct Batch {
    /// `[B, obs_dim + act_dim]`: `[s_n, a_n]`.
    pub obs_act: Tensor<2>,
    /// `[B, obs_dim]`: Δ_n.
    pub delta: Tensor<2>,
    /// `[B, 1]`: r_n.
    pub reward: Tensor<2>,
}

/// The per-transition terms of the objective, each `[B, 1]`.
pub struct Terms {
    /// log p(Δ_n|z) at the posterior sample.
    pub state_ll: Tensor<2>,
    /// log p(r_n|z) at the posterior sample.
    pub reward_ll: Tensor<2>,
    /// KL(q ‖ p).
    pub kl: Tensor<2>,
    /// `state_ll + reward_weight·reward_ll − kl_weight·kl`.
    pub elbo: Tensor<2>,
}

/// The heads and the posterior sample behind [`Terms`], for the
/// validation metrics.
pub struct Pass {
    pub prior: Latent,
    pub posterior: Latent,
    pub z: Tensor<2>,
    pub terms: Terms,
}

/// The prior p(z|s,a) of a batch of normalised `[s_n, a_n]`.
pub fn prior(net: &Networks, obs_act: Tensor<2>, config: &ModelConfig) -> Latent {
    Latent::from_head(net.prior.forward(obs_act, false), config)
}

/// One forward pass of the ELBO over `batch` with posterior noise `noise`
/// (from [`draw_noise`]).
pub fn elbo(net: &Networks, batch: &Batch, noise: Tensor<2>, config: &ModelConfig) -> Pass {
    let prior = prior(net, batch.obs_act.clone(), config);
    let post_in = Tensor::cat(vec![batch.obs_act.clone(), batch.delta.clone()], 1);
    let posterior = Latent::from_head(net.posterior.forward(post_in, false), config);
    let z = posterior.rsample(noise);
    let terms = terms_at(net, batch, &prior, &posterior, z.clone(), config);
    Pass {
        prior,
        posterior,
        z,
        terms,
    }
}

/// [`Terms`] at a given posterior sample `z`.
pub fn terms_at(
    net: &Networks,
    batch: &Batch,
    prior: &Latent,
    posterior: &Latent,
    z: Tensor<2>,
    config: &ModelConfig,
) -> Terms {
    let bounds = (config.log_std_min, config.log_std_max);
    let dec = net.decoder.forward(z, bounds);
    let state_ll = gaussian_log_prob(batch.delta.clone(), dec.mean, dec.log_std);
    let reward_ll = gaussian_log_prob(batch.reward.clone(), dec.reward, dec.reward_log_std);
    let kl = posterior.kl(prior);
    let elbo = state_ll.clone() + reward_ll.clone().mul_scalar(config.reward_weight)
        - kl.clone().mul_scalar(config.kl_weight);
    Terms {
        state_ll,
        reward_ll,
        kl,
        elbo,
    }
}
