//! [`OnlineConfig`]: every number of `online`, with its default written
//! once, in [`OnlineConfig::default`]. Read from TOML (unknown keys are an
//! error); written into `online.json` and checked on resume.

use serde::{Deserialize, Serialize};

use super::{Error, Result};
use crate::model::{LatentKind, ModelConfig};
use crate::penalty::PenaltyConfig;

/// What `online` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlineAlgo {
    /// Soft actor-critic with twin critics on (s, a): the same actor, critic
    /// MLP and update as `train` ([`crate::policy::train::sac`]).
    #[default]
    Sac,
    /// The paper's Algorithm 1: a latent model trained by ELBO on the
    /// growing buffer (`feature_updates_per_step` steps a step, a target
    /// latent network), the critics on its φ, and the UCB bonus
    /// `bonus_weight` · b(s,a), b = α φᵀΣ⁻¹φ, added to the reward.
    Lvrep,
}

/// `online`'s config. Missing fields take the defaults of
/// [`OnlineConfig::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineConfig {
    /// `sac` (default) or `lvrep`.
    pub algo: OnlineAlgo,
    /// Environment steps. Default 300000.
    pub steps: u64,
    /// Steps of uniformly random actions before learning starts. Default 5000.
    pub start_steps: u64,
    /// Gradient updates per environment step once learning has started.
    /// Default 1.
    pub updates_per_step: u64,
    /// Transitions per update. Default 256.
    pub batch_size: usize,
    /// Actor hidden widths. Default `[256, 256]`.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden widths. Default `[256, 256]`.
    pub critic_hidden: Vec<usize>,
    /// Adam learning rate of the actor. Default 3e-4.
    pub actor_lr: f64,
    /// Adam learning rate of the critics. Default 3e-4.
    pub critic_lr: f64,
    /// Adam learning rate of log α. Default 3e-4.
    pub alpha_lr: f64,
    /// Discount γ. Default 0.99.
    pub gamma: f64,
    /// Target critic Polyak rate τ. Default 0.005.
    pub tau: f64,
    /// Initial entropy temperature α. Default 1.0.
    pub init_temperature: f64,
    /// Target entropy; default (absent) −act_dim.
    pub target_entropy: Option<f64>,
    /// Environment steps between evaluations of the deterministic policy
    /// (and the last step). Default 5000.
    pub eval_every: u64,
    /// Episodes per evaluation. Default 10.
    pub eval_episodes: u64,
    /// Environment steps between checkpoints (and the last step); a
    /// checkpoint ends the episode in flight as truncated, so a resumed run
    /// is the run that was not stopped. Default 25000.
    pub checkpoint_every: u64,
    /// The run's seed (weights, exploration, resets, batches, evaluations).
    /// Default 0.
    pub seed: u64,
    /// `lvrep`: the latent model (the `fit` config's fields; its epochs and
    /// validation fields are unused online). Default: `fit`'s defaults.
    pub model: ModelConfig,
    /// `lvrep`: φ and Σ (the `penalty` config's fields; `alpha` scales b).
    /// Default: `penalty`'s defaults.
    pub penalty: PenaltyConfig,
    /// `lvrep`: ELBO steps of the latent model per environment step (the
    /// paper's feature-updates-per-step). Default 1.
    pub feature_updates_per_step: usize,
    /// `lvrep`: Polyak rate of the target latent network φ is read from.
    /// Default 0.005 (the paper's).
    pub latent_tau: f64,
    /// `lvrep`: environment steps between recomputations of Σ over the
    /// whole buffer from the target network's φ (and at every checkpoint).
    /// Default 1000.
    pub sigma_refresh_every: u64,
    /// `lvrep`: the weight of b in the reward, r + w·b. Default 1.0 (b
    /// already carries the penalty's α).
    pub bonus_weight: f64,
    /// `lvrep`: the critics learn their own random features of the latent
    /// (`train`'s `learn_features`: ω and b start at the penalty's and are
    /// trained by the critic's loss; b stays the fixed φ's). Needs a
    /// Gaussian latent. Default false (the paper's fixed features).
    pub learn_features: bool,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        OnlineConfig {
            algo: OnlineAlgo::Sac,
            steps: 300_000,
            start_steps: 5000,
            updates_per_step: 1,
            batch_size: 256,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            init_temperature: 1.0,
            target_entropy: None,
            eval_every: 5000,
            eval_episodes: 10,
            checkpoint_every: 25_000,
            seed: 0,
            model: ModelConfig::default(),
            penalty: PenaltyConfig::default(),
            feature_updates_per_step: 1,
            latent_tau: 0.005,
            sigma_refresh_every: 1000,
            bonus_weight: 1.0,
            learn_features: false,
        }
    }
}

impl OnlineConfig {
    /// Checks every field; the error names the one that is wrong.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Config(msg));
        for (name, v) in [
            ("steps", self.steps),
            ("updates_per_step", self.updates_per_step),
            ("batch_size", self.batch_size as u64),
            ("eval_every", self.eval_every),
            ("eval_episodes", self.eval_episodes),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if v == 0 {
                return bad(format!("`{name}` must be at least 1"));
            }
        }
        if self.actor_hidden.contains(&0) || self.critic_hidden.contains(&0) {
            return bad("hidden widths must be at least 1".into());
        }
        for (name, v) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("alpha_lr", self.alpha_lr),
            ("init_temperature", self.init_temperature),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("`{name}` must be a positive number (got {v})"));
            }
        }
        if self.sigma_refresh_every == 0 || self.feature_updates_per_step == 0 {
            return bad(
                "`sigma_refresh_every` and `feature_updates_per_step` must be at least 1".into(),
            );
        }
        if !(self.bonus_weight.is_finite() && self.bonus_weight >= 0.0) {
            return bad(format!(
                "`bonus_weight` must be ≥ 0 (got {})",
                self.bonus_weight
            ));
        }
        if self.algo == OnlineAlgo::Lvrep {
            self.model
                .validate()
                .map_err(|e| Error::Config(format!("`model`: {e}")))?;
            self.penalty
                .validate()
                .map_err(|e| Error::Config(format!("`penalty`: {e}")))?;
        }
        if self.learn_features
            && (self.algo != OnlineAlgo::Lvrep || self.model.kind != LatentKind::Gaussian)
        {
            return bad("`learn_features` needs `algo = \"lvrep\"` with a Gaussian latent".into());
        }
        for (name, v) in [
            ("gamma", self.gamma),
            ("tau", self.tau),
            ("latent_tau", self.latent_tau),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("`{name}` must be in [0, 1] (got {v})"));
            }
        }
        if let Some(t) = self.target_entropy
            && !t.is_finite()
        {
            return bad(format!("`target_entropy` must be finite (got {t})"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `learn_features` is refused where there are no random features to
    /// learn: plain SAC, or a categorical latent.
    #[test]
    fn learned_features_need_lvrep_with_a_gaussian_latent() {
        let lvrep = OnlineConfig {
            algo: OnlineAlgo::Lvrep,
            learn_features: true,
            ..Default::default()
        };
        assert!(lvrep.validate().is_ok());
        let sac = OnlineConfig {
            algo: OnlineAlgo::Sac,
            ..lvrep.clone()
        };
        let mut categorical = lvrep.clone();
        categorical.model.kind = LatentKind::Categorical;
        for c in [sac, categorical] {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("learn_features"), "{e}");
        }
    }
}
