//! The networks `train` optimises, as burn modules: the tanh-Gaussian
//! actor (exported in the policy directory format, [`crate::policy::format`])
//! and the twin critics, on φ (DESIGN.md 2.4):
//! Q(s,a) = w₀ r̂(s,a) + w₁ᵀφ(s,a) + MLP(φ(s,a)), where MLP is
//! `critic_hidden` ReLU layers and a scalar output (with one hidden layer it
//! is the paper's w₂ᵀσ(W₃ᵀφ)), or on (s, a) for plain SAC (the MLP alone);
//! and the expectile critic's V(s). Weights start as PyTorch's `nn.Linear`
//! default, drawn from the run's seeded generator.

use std::collections::BTreeMap;
use std::f64::consts::PI;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::model::elbo::Latent;
use crate::model::net::{self, Mlp, Named};
use crate::policy::actor::{LOG_STD_MAX, LOG_STD_MIN};
use crate::policy::format::{self, Tensors};

use super::Result;
use super::latent::{lerp_linear, lerp_mlp};

/// π(a|s): `trunk` (ReLU after every layer), then the `mean` and `log_std`
/// heads, on normalised observations; the action is tanh(u) scaled to the box.
#[derive(Module, Debug)]
pub struct ActorNet {
    pub trunk: Mlp,
    pub mean: Linear,
    pub log_std: Linear,
}

/// A reparameterised draw of π(·|s): the action in `[-1, 1]` units and
/// log π of it, `[B, act_dim]` and `[B, 1]`.
pub struct Draw {
    pub action: Tensor<2>,
    pub log_prob: Tensor<2>,
}

impl ActorNet {
    pub fn init(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let widths = net::widths(obs_dim, hidden, None);
        let trunk = net::mlp(rng, &widths, device);
        let h = *widths.last().unwrap_or(&obs_dim);
        ActorNet {
            trunk,
            mean: net::uniform_linear(rng, h, act_dim, device),
            log_std: net::uniform_linear(rng, h, act_dim, device),
        }
    }

    pub(crate) fn heads(&self, obs_n: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = self.trunk.forward(obs_n, true);
        (
            self.mean.forward(h.clone()),
            // The policy format's forward pass clamps the same.
            self.log_std
                .forward(h)
                .clamp(f64::from(LOG_STD_MIN), f64::from(LOG_STD_MAX)),
        )
    }

    /// tanh(mean), the deterministic action `[B, act_dim]` in `[-1, 1]`.
    pub fn deterministic(&self, obs_n: Tensor<2>) -> Tensor<2> {
        self.heads(obs_n).0.tanh()
    }

    /// u = mean + σ ε, a = tanh(u), log π(a|s) = Σ [log N(u; mean, σ) −
    /// log(1 − tanh²u)], the last term as 2(log 2 − u − softplus(−2u)).
    pub fn sample(&self, obs_n: Tensor<2>, eps: Tensor<2>) -> Draw {
        let (mean, log_std) = self.heads(obs_n);
        let u = mean + log_std.clone().exp() * eps.clone();
        let gauss = (eps.square() * -0.5 - log_std - 0.5 * (2.0 * PI).ln()).sum_dim(1);
        let squash =
            ((u.clone() * -1.0 + 2f64.ln() - softplus(u.clone() * -2.0, 1.0)) * 2.0).sum_dim(1);
        Draw {
            action: u.tanh(),
            log_prob: gauss - squash,
        }
    }

    /// The weights as the policy format names them.
    pub fn tensors(&self) -> Result<Tensors> {
        let mut named = BTreeMap::<String, Named>::new();
        for (i, l) in self.trunk.layers.iter().enumerate() {
            net::put_linear(&mut named, &format!("trunk.{i}"), l)?;
        }
        net::put_linear(&mut named, "mean", &self.mean)?;
        net::put_linear(&mut named, "log_std", &self.log_std)?;
        Ok(named
            .into_iter()
            .map(|(k, n)| {
                (
                    k,
                    format::Tensor {
                        shape: n.shape,
                        data: n.data,
                    },
                )
            })
            .collect())
    }
}

/// The linear terms of a critic on φ: w₀ r̂ + w₁ᵀφ.
#[derive(Module, Debug)]
pub struct LinearTerms {
    /// w₀ (1 → 1, no bias).
    pub reward: Linear,
    /// w₁ (m → 1, no bias).
    pub linear: Linear,
}

/// One critic: MLP(x) on its input x, plus w₀ r̂ + w₁ᵀx for a critic on φ
/// (`train`); a critic on x = (s, a) (`online`) is the MLP alone. A critic
/// with learned random features reads [φ, μ, σ²] and puts its own
/// φ_θ = √(2/m) exp(−½ σ²(ω⊙ω)ᵀ) ⊙ cos(μωᵀ + b) in φ's place: the same
/// closed form as φ (E cos(ωᵀz + b) for z ~ N(μ, diag σ²)), with ω and b
/// trained by the critic's loss. A critic with its own prior network
/// (`tune_prior`) reads [φ, x], x = (s, a) normalised as the model's
/// input, and computes μ and σ² from x itself, so that the critic's loss
/// trains the prior too.
#[derive(Module, Debug)]
pub struct QNet {
    /// ω and b of learned random features (weight ωᵀ `[d_z, m]`, bias b).
    pub rff: Option<Linear>,
    pub terms: Option<LinearTerms>,
    /// x → hidden… → 1.
    pub mlp: Mlp,
    /// The critic's copy of the model's prior network (`tune_prior`).
    pub prior: Option<TunedPrior>,
}

/// A copy of the latent model's prior network p(z|s,a) inside a critic
/// (`train`'s `tune_prior`): (s, a) normalised → p(z|s,a), read as the
/// model reads its prior ([`crate::model::elbo::prior`]).
#[derive(Module, Debug)]
pub struct TunedPrior {
    pub net: Mlp,
    /// The model's config, for reading the network's head.
    #[module(skip)]
    pub config: crate::model::ModelConfig,
}

impl TunedPrior {
    /// The model's prior network on `device`, trainable (the loaded model
    /// is a validation snapshot, without autodiff).
    pub fn of(model: &crate::model::LatentModel, device: &Device) -> Self {
        TunedPrior {
            net: model.networks().prior.clone().to_device(device).train(),
            config: model.config().clone(),
        }
    }

    /// (μ, σ²), `[B, d_z]` each, of x `[B, obs_dim + act_dim]`.
    fn moments(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        match Latent::from_head(self.net.forward(x, false), &self.config) {
            Latent::Gaussian { mean, log_std } => (mean, (log_std * 2.0).exp()),
            Latent::Categorical { .. } => {
                unreachable!("FeatureMap::with_tuned_prior refuses a categorical latent")
            }
        }
    }
}

/// `m`'s layers with parameters of their own (new ids, for the optimiser).
fn copy_mlp(m: &Mlp) -> Mlp {
    Mlp {
        layers: m.layers.iter().map(copy_linear).collect(),
    }
}

fn copy_linear(l: &Linear) -> Linear {
    Linear {
        weight: Param::from_tensor(l.weight.val()),
        bias: l.bias.as_ref().map(|b| Param::from_tensor(b.val())),
    }
}

impl QNet {
    fn init(m: usize, hidden: &[usize], terms: bool, rng: &mut impl Rng, device: &Device) -> Self {
        let no_bias = |mut l: Linear| {
            l.bias = None;
            l
        };
        let terms = terms.then(|| LinearTerms {
            reward: no_bias(net::uniform_linear(rng, 1, 1, device)),
            linear: no_bias(net::uniform_linear(rng, m, 1, device)),
        });
        QNet {
            rff: None,
            terms,
            mlp: net::mlp(rng, &net::widths(m, hidden, Some(1)), device),
            prior: None,
        }
    }

    /// Q `[B, 1]` from x `[B, m]` (`[B, m + 2 d_z]` with learned features,
    /// `[B, m + obs_dim + act_dim]` with a prior of its own) and r̂ `[B, 1]`
    /// (unused without the linear terms).
    pub fn forward(&self, x: Tensor<2>, r_hat: Tensor<2>) -> Tensor<2> {
        let x = match (&self.rff, &self.prior) {
            (Some(l), Some(p)) => {
                let m = l.weight.dims()[1];
                let sa = x.clone().narrow(1, m, x.dims()[1] - m);
                let (mu, var) = p.moments(sa);
                rff_of_moments(l, mu, var)
            }
            (Some(l), None) => learned_features(l, x),
            (None, _) => x,
        };
        match &self.terms {
            Some(t) => {
                t.reward.forward(r_hat) + t.linear.forward(x.clone()) + self.mlp.forward(x, false)
            }
            None => self.mlp.forward(x, false),
        }
    }
}

/// φ_θ `[B, m]` of [φ, μ, σ²] `[B, m + 2 d_z]` ([`QNet`]).
pub(super) fn learned_features(l: &Linear, x: Tensor<2>) -> Tensor<2> {
    let [dz, m] = l.weight.dims();
    let mu = x.clone().narrow(1, m, dz);
    let var = x.narrow(1, m + dz, dz);
    rff_of_moments(l, mu, var)
}

/// φ_θ `[B, m]` of μ and σ² `[B, d_z]` each.
fn rff_of_moments(l: &Linear, mu: Tensor<2>, var: Tensor<2>) -> Tensor<2> {
    let m = l.weight.dims()[1];
    let damping = (var.matmul(l.weight.val().square()) * -0.5).exp();
    damping * l.forward(mu).cos() * (2.0 / m as f64).sqrt()
}

/// The twin critics.
#[derive(Module, Debug)]
pub struct Critics {
    pub q1: QNet,
    pub q2: QNet,
}

impl Critics {
    /// Critics on φ of dimension `m`: w₀ r̂ + w₁ᵀφ + MLP(φ).
    pub fn on_features(m: usize, hidden: &[usize], rng: &mut impl Rng, device: &Device) -> Self {
        Critics {
            q1: QNet::init(m, hidden, true, rng, device),
            q2: QNet::init(m, hidden, true, rng, device),
        }
    }

    /// Critics on φ whose random features are learned, both starting from
    /// `start` (ω and b, [`super::features::learned_start`]);
    /// their other weights are drawn as [`Critics::on_features`]'s, so at
    /// the start they equal those critics.
    pub fn on_learned_features(
        start: &Linear,
        hidden: &[usize],
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let m = start.weight.dims()[1];
        // Fresh parameters (their own ids, for the optimiser) per critic.
        let q = |rng: &mut _| QNet {
            rff: Some(copy_linear(start)),
            ..QNet::init(m, hidden, true, rng, device)
        };
        Critics {
            q1: q(rng),
            q2: q(rng),
        }
    }

    /// [`Critics::on_learned_features`] that also hold a copy each of the
    /// model's prior network ([`TunedPrior`]), so that at the start they
    /// equal those critics and the critic's loss then trains the prior.
    pub fn on_tuned_prior(
        start: &Linear,
        prior: &TunedPrior,
        hidden: &[usize],
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let own = |q: QNet| QNet {
            prior: Some(TunedPrior {
                net: copy_mlp(&prior.net),
                ..prior.clone()
            }),
            ..q
        };
        let c = Critics::on_learned_features(start, hidden, rng, device);
        Critics {
            q1: own(c.q1),
            q2: own(c.q2),
        }
    }

    /// Critics on an input of `dim` values (the MLP alone).
    pub fn on_input(dim: usize, hidden: &[usize], rng: &mut impl Rng, device: &Device) -> Self {
        Critics {
            q1: QNet::init(dim, hidden, false, rng, device),
            q2: QNet::init(dim, hidden, false, rng, device),
        }
    }

    /// (Q₁, Q₂), `[B, 1]` each.
    pub fn forward(&self, x: Tensor<2>, r_hat: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            self.q1.forward(x.clone(), r_hat.clone()),
            self.q2.forward(x, r_hat),
        )
    }

    /// Q₁ alone, `[B, 1]`.
    pub fn first(&self, x: Tensor<2>, r_hat: Tensor<2>) -> Tensor<2> {
        self.q1.forward(x, r_hat)
    }

    /// min(Q₁, Q₂), `[B, 1]`.
    pub fn min(&self, x: Tensor<2>, r_hat: Tensor<2>) -> Tensor<2> {
        let (a, b) = self.forward(x, r_hat);
        a.min_pair(b)
    }

    /// A graph-free copy, for the target critics.
    pub fn frozen(&self) -> Critics {
        self.clone().no_grad()
    }

    /// Polyak averaging: τ·online + (1 − τ)·self, frozen.
    pub fn soft_update(self, online: &Critics, tau: f64) -> Critics {
        let q = |t: QNet, o: &QNet| QNet {
            rff: match (t.rff, &o.rff) {
                (Some(t), Some(o)) => Some(lerp_linear(t, o, tau)),
                _ => None,
            },
            terms: match (t.terms, &o.terms) {
                (Some(t), Some(o)) => Some(LinearTerms {
                    reward: lerp_linear(t.reward, &o.reward, tau),
                    linear: lerp_linear(t.linear, &o.linear, tau),
                }),
                _ => None,
            },
            mlp: lerp_mlp(t.mlp, &o.mlp, tau),
            prior: match (t.prior, &o.prior) {
                (Some(t), Some(o)) => Some(TunedPrior {
                    net: lerp_mlp(t.net, &o.net, tau),
                    ..t
                }),
                _ => None,
            },
        };
        Critics {
            q1: q(self.q1, &online.q1),
            q2: q(self.q2, &online.q2),
        }
        .no_grad()
    }
}

/// V(s) of the expectile critic (`train`'s `value_expectile`): `hidden`
/// ReLU layers and a scalar output on the normalised state.
#[derive(Module, Debug)]
pub struct ValueNet {
    pub mlp: Mlp,
}

impl ValueNet {
    pub fn init(obs_dim: usize, hidden: &[usize], rng: &mut impl Rng, device: &Device) -> Self {
        ValueNet {
            mlp: net::mlp(rng, &net::widths(obs_dim, hidden, Some(1)), device),
        }
    }

    /// V `[B, 1]` of normalised states `[B, obs_dim]`.
    pub fn forward(&self, obs_n: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(obs_n, false)
    }
}

/// log α of the entropy temperature, learned.
#[derive(Module, Debug)]
pub struct LogAlpha {
    pub value: Param<Tensor<1>>,
}

impl LogAlpha {
    pub fn new(init_temperature: f64, device: &Device) -> Self {
        LogAlpha {
            value: Param::from_tensor(Tensor::from_floats([init_temperature.ln() as f32], device)),
        }
    }
}
