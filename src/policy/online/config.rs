//! [`OnlineConfig`]: every number of `online`, with its default written
//! once, in [`OnlineConfig::default`]. Read from TOML (unknown keys are an
//! error); written into `online.json` and checked on resume.

use serde::{Deserialize, Serialize};

use super::{Error, Result};

/// What `online` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlineAlgo {
    /// Soft actor-critic with twin critics on (s, a): the same actor, critic
    /// MLP and update as `train` ([`crate::policy::train::sac`]).
    #[default]
    Sac,
}

/// `online`'s config. Missing fields take the defaults of
/// [`OnlineConfig::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineConfig {
    /// `sac` (the only one so far).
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
        for (name, v) in [("gamma", self.gamma), ("tau", self.tau)] {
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
