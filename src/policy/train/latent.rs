//! The latent model kept training during `train` (the paper's
//! `feature_updates_per_step`): `feature_updates_per_step` ELBO steps on
//! dataset minibatches per SAC step, a target latent network
//! θ̄ ← τθ + (1 − τ)θ̄ (`latent_tau`, the paper's 0.005) that φ is read
//! from, and Σ (so b) recomputed from the target network's φ over the whole
//! dataset every `penalty_refresh_every` steps
//! ([`crate::penalty::dataset::refit`]: the stored Σ belongs to the fitted
//! model, not to a moving one). The random features (ω, b) stay the
//! penalty's.

use burn::module::{Module, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::{Error, Result};
use crate::dataset::Transitions;
use crate::model::net::{Decoder, Mlp, Networks};
use crate::model::{LatentModel, elbo};

/// The online latent model, its optimiser, and the target network.
pub struct LatentTrainer {
    model: LatentModel,
    /// The networks the ELBO steps train (`online` checkpoints them).
    pub(crate) online: Networks,
    pub(crate) target: Networks,
    pub(crate) optim: burn::optim::ModuleOptimizer,
    pub(crate) rng: ChaCha8Rng,
    device: Device,
}

impl LatentTrainer {
    pub fn new(model: &LatentModel, rng: ChaCha8Rng, device: &Device) -> Self {
        // `train`: the loaded model is a validation snapshot (no autodiff).
        let online = model.networks().clone().to_device(device).train();
        let c = model.config();
        LatentTrainer {
            model: model.clone(),
            target: online.clone().no_grad(),
            online,
            optim: crate::optim::FusedAdam::of(c).init(),
            rng,
            device: device.clone(),
        }
    }

    /// `updates` ELBO steps of `batch` rows of `data` (the model's own
    /// learning rate, batch rows drawn uniformly), then the target update;
    /// returns the mean ELBO of the steps.
    pub fn update(
        &mut self,
        data: &Transitions,
        updates: usize,
        batch: usize,
        tau: f64,
    ) -> Result<f64> {
        let c = self.model.config().clone();
        let mut sum = 0.0;
        for _ in 0..updates {
            let rows: Vec<usize> = (0..batch)
                .map(|_| self.rng.random_range(0..data.len()))
                .collect();
            let b = crate::model::fit::gather(data, &rows, self.model.normaliser(), &self.device);
            let noise = elbo::draw_noise(&c, batch, &mut self.rng);
            let noise = elbo::matrix(noise, batch, c.z_dim(), &self.device);
            let pass = elbo::elbo(&self.online, &b, noise, &c);
            let loss = pass.terms.elbo.mean().neg();
            let value = -f64::from(crate::model::net::read(loss.clone().detach())?[0]);
            if !value.is_finite() {
                return Err(Error::Diverged {
                    step: 0,
                    what: "latent model's ELBO",
                    value,
                });
            }
            sum += value;
            let grads = GradientsParams::from_grads(loss.backward(), &self.online);
            self.online = self.optim.step(c.lr, self.online.clone(), grads);
        }
        self.target = lerp_networks(self.target.clone(), &self.online, tau);
        Ok(sum / updates.max(1) as f64)
    }

    /// The target network, frozen, for φ.
    pub fn target(&self) -> Networks {
        self.target.clone()
    }

    /// The target network as a model (for Σ and b).
    pub fn target_model(&self) -> LatentModel {
        LatentModel::new(
            self.model.config().clone(),
            self.model.obs_dim(),
            self.model.act_dim(),
            self.model.env().map(String::from),
            self.model.normaliser().clone(),
            self.target.clone(),
        )
    }
}

fn lerp<const D: usize>(t: Param<Tensor<D>>, o: &Param<Tensor<D>>, tau: f64) -> Param<Tensor<D>> {
    Param::from_tensor((t.val() * (1.0 - tau) + o.val() * tau).detach())
}

pub fn lerp_linear(t: burn::nn::Linear, o: &burn::nn::Linear, tau: f64) -> burn::nn::Linear {
    burn::nn::Linear {
        weight: lerp(t.weight, &o.weight, tau),
        bias: match (t.bias, &o.bias) {
            (Some(t), Some(o)) => Some(lerp(t, o, tau)),
            _ => None,
        },
    }
}

/// τ·online + (1 − τ)·target for every layer (Polyak averaging; also the
/// critics' target update).
pub fn lerp_mlp(t: Mlp, o: &Mlp, tau: f64) -> Mlp {
    Mlp {
        layers: t
            .layers
            .into_iter()
            .zip(&o.layers)
            .map(|(t, o)| lerp_linear(t, o, tau))
            .collect(),
    }
}

/// [`lerp_mlp`] for the whole latent model, frozen.
pub fn lerp_networks(t: Networks, o: &Networks, tau: f64) -> Networks {
    Networks {
        prior: lerp_mlp(t.prior, &o.prior, tau),
        posterior: lerp_mlp(t.posterior, &o.posterior, tau),
        decoder: Decoder {
            trunk: lerp_mlp(t.decoder.trunk, &o.decoder.trunk, tau),
            mean: lerp_linear(t.decoder.mean, &o.decoder.mean, tau),
            reward: lerp_linear(t.decoder.reward, &o.decoder.reward, tau),
            log_std: lerp(t.decoder.log_std, &o.decoder.log_std, tau),
            reward_log_std: lerp(t.decoder.reward_log_std, &o.decoder.reward_log_std, tau),
        },
    }
    .no_grad()
}
