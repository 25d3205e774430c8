//! [`TrainConfig`]: every number of `train`, with its default written once,
//! in [`TrainConfig::default`] (the paper's hyperparameter table where it
//! has one). Read from TOML (unknown keys are an error) and written into
//! `train.json` beside the policy.

use serde::{Deserialize, Serialize};

use super::{Error, Result};

/// What is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algo {
    /// Soft actor-critic with the critic on φ and the penalty b (DESIGN.md 2.4).
    #[default]
    LvrepSac,
    /// Behaviour cloning: the actor's deterministic action regressed on the
    /// logged one (mean squared error in `[-1, 1]` units); no model, no
    /// penalty. The sanity baseline.
    Bc,
    /// Soft actor-critic with the critic on (s, a) (s normalised as the
    /// actor's input): no model, no penalty; with `bc_weight`, SAC+BC. The
    /// control for what φ does to the critic.
    Sac,
}

/// How the pessimism reaches the policy's actions (DESIGN.md 2.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pessimism {
    /// Targets y = r − β b(s,a) + γ(1−d)(min Q̄(s',a') − β b(s',a') − α log π(a'|s')),
    /// and the actor maximises Q(s,a) − β b(s,a) − α log π.
    #[default]
    PenalisedBootstrap,
    /// Short rollouts of π in the learned model T̂ from dataset states with
    /// reward r̂ − β b, mixed with real transitions (Algorithm 2).
    ModelRollouts,
}

/// `train`'s config. Missing fields take the defaults of
/// [`TrainConfig::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// `lvrep_sac` (default), `bc` or `sac`.
    pub algo: Algo,
    /// `penalised_bootstrap` (default) or `model_rollouts`.
    pub pessimism: Pessimism,
    /// Gradient steps. Default 100000.
    pub steps: u64,
    /// Transitions per step. Default 256 (the paper's).
    pub batch_size: usize,
    /// Actor hidden widths. Default `[256, 256]` (the paper's).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of the critic's MLP on φ. Default `[256, 256]` (the
    /// paper's critic (256, 256, 1)).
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
    /// β, the weight of b in targets, actor loss and model rewards.
    /// Default 1.0 (b already carries the penalty's α).
    pub penalty_weight: f64,
    /// TD3+BC's behaviour term in the actor's loss (not in the paper's
    /// algorithm). Above 0 the actor minimises
    /// (α log π − Q + β b)/mean|Q| + `bc_weight`·mean (ã − a)², the Q term
    /// scaled by its batch's mean magnitude and ã − a in `[-1, 1]` units,
    /// so 0.4 is TD3+BC's α = 2.5. Default 0 (the paper's actor).
    pub bc_weight: f64,
    /// Critic updates per actor (and temperature) update: TD3's policy
    /// delay (2 there). Default 1 (SAC's, the paper's).
    pub actor_every: u64,
    /// The std of the Gaussian noise added to the target's action a′ (in
    /// `[-1, 1]` units, clipped at ±`target_noise_clip`, the sum clipped to
    /// `[-1, 1]`): TD3's target policy smoothing (0.2 there), which keeps
    /// the critic from fitting sharp peaks of a near-deterministic actor.
    /// Default 0 (none: SAC's target, the paper's).
    pub target_noise: f64,
    /// The clip of `target_noise`. Default 0.5 (TD3's).
    pub target_noise_clip: f64,
    /// The actor's Q term is Q₁ alone, as TD3 (and d3rlpy's TD3+BC) have
    /// it. Default false (min(Q₁, Q₂), SAC's, the paper's).
    pub actor_q1: bool,
    /// Above 0, the actor's loss is an advantage-weighted behaviour term
    /// instead of the Q term (IQL's and AWAC's form of the actor, not the
    /// paper's): α log π + mean wᵢ (ãᵢ − aᵢ)², aᵢ the logged action, with
    /// weights wᵢ = min(exp(τ_A (Aᵢ − mean A) / sd(A)), `awr_max_weight`)
    /// of the advantage Aᵢ = Q(sᵢ, aᵢ) − Q(sᵢ, π(sᵢ)) (min Q̄(sᵢ, aᵢ) −
    /// V(sᵢ) under `value_expectile`; no gradient; mean
    /// and sd over the batch, so that τ_A = `awr_temperature` is free of
    /// the reward's scale). The actor then only reweights the data's
    /// actions; β b reaches it through the critic's targets alone.
    /// Default 0 (off).
    pub awr_temperature: f64,
    /// The cap of the advantage weights. Default 100 (IQL's).
    pub awr_max_weight: f64,
    /// Above 0 (below 1), IQL's in-sample critic: a state-value network
    /// V(s) (on `critic_hidden`, at `critic_lr`) fitted by the expectile loss
    /// mean |τ − 1(u < 0)| u², u = min Q̄(s,a) − V(s), to the target
    /// critics at the data's own actions; the critics' targets r +
    /// γ(1−d) V(s′) (with `pessimism = "penalised_bootstrap"`, r − β b(s,a));
    /// with `awr_temperature`, the actor's advantage min Q̄(s,a) − V(s), so
    /// that nothing reads a policy action. With the Q-term actor (SAC's,
    /// `bc_weight`'s) the critics still learn in-sample and only the
    /// actor's loss reads Q at π(s). Not with `bc`. Default 0 (off: SAC's
    /// targets).
    pub value_expectile: f64,
    /// With `value_expectile`: the weight λ of the actor's next action in
    /// the critics' targets, r − β b(s,a) + γ(1−d)[(1−λ) V(s′) + λ (min
    /// Q̄(s′,a′) − β b(s′,a′) − α log π(a′|s′))], a′ drawn as SAC's (with
    /// `target_noise`'s smoothing): between IQL's in-sample targets (0)
    /// and SAC's (1). Not the paper's, nor IQL's. Default 0 (in-sample).
    pub policy_target_weight: f64,
    /// With `policy_target_weight` λ: row i's weight of the actor's next
    /// action is λ·min(1, d̄/dᵢ) instead of λ, dᵢ = |Q̄₁ − Q̄₂| of the target
    /// critics at (s′ᵢ, a′ᵢ) and d̄ the batch's mean of it at the data's own
    /// (s, a): where the twin critics disagree more at the actor's next
    /// action than at the data, the target leans to V(s′). Not the
    /// paper's, nor IQL's. Default false.
    pub policy_target_gate: bool,
    /// `lvrep_sac`: the critics see the latent z̄(s,a) (the prior's mean,
    /// or its class probabilities) beside φ, as public LV-Rep code feeds
    /// z to a learned layer in its critic; b stays φᵀΣ⁻¹φ. Not the paper's
    /// critic (an MLP on φ alone). Default false.
    pub critic_latent: bool,
    /// `lvrep_sac`: the critics see (s, a), normalised as the latent
    /// model's input, beside φ, so that their basis holds the plain
    /// critic's; φ still carries b = φᵀΣ⁻¹φ to targets and actor. Not the
    /// paper's critic (an MLP on φ alone): the probe of whether LV-Rep's
    /// penalty adds to a critic on (s, a). Not with `critic_latent` or
    /// `learn_features`. Default false.
    pub critic_state_action: bool,
    /// `lvrep_sac`: each critic learns its own random features of the
    /// latent, φ_θ = √(2/m) exp(−½ σ²(ω⊙ω)ᵀ) ⊙ cos(μωᵀ + b) from the
    /// prior's μ and σ², ω and b starting at the penalty's (so at the start
    /// φ_θ = φ) and trained by the critic's loss, as public LV-Rep code
    /// trains the layer its critic puts on samples of z; b stays the fixed
    /// φ's φᵀΣ⁻¹φ. Needs a Gaussian latent; not with `critic_latent`.
    /// Default false (the paper's fixed features).
    pub learn_features: bool,
    /// `lvrep_sac`: `learn_features`, and each critic also holds its own
    /// copy of the fitted model's prior network p(z|s,a), so that the
    /// critic's loss trains the μ and σ² its features are computed from:
    /// the representation starts as the ELBO's and is then fine-tuned for
    /// Q (not the paper's critic, whose φ stays the fitted model's). b stays
    /// the fixed φ's φᵀΣ⁻¹φ. Needs a Gaussian latent; not with the other
    /// critic inputs. Default false.
    pub tune_prior: bool,
    /// `model_rollouts`: steps of each rollout. Default 5.
    pub rollout_horizon: usize,
    /// `model_rollouts`: dataset states each rollout round starts from.
    /// Default 1000.
    pub rollout_batch: usize,
    /// `model_rollouts`: gradient steps between rollout rounds. Default 250.
    pub rollout_every: u64,
    /// `model_rollouts`: model transitions kept (the oldest go first).
    /// Default 100000.
    pub model_buffer: usize,
    /// `model_rollouts`: the fraction of each batch from the dataset.
    /// Default 0.5.
    pub real_ratio: f64,
    /// Gradient steps between evaluations in MuJoCo (when the dataset
    /// names an environment); 0 evaluates only at the end. Default 5000
    /// (the paper's).
    pub eval_every: u64,
    /// Episodes per evaluation. Default 10 (the paper's).
    pub eval_episodes: u64,
    /// Gradient steps between learning-curve rows of the losses. Default 1000.
    pub log_every: u64,
    /// ELBO steps of the latent model per SAC step (the paper's
    /// `feature-updates-per-step`, tuned in {1, 3, 5, 10, 20} there); φ is
    /// then read from a target latent network. Default 0: the fitted model
    /// stays as it is (Algorithm 2 fixes it before the penalty).
    pub feature_updates_per_step: usize,
    /// Polyak rate of the target latent network. Default 0.005 (the paper's).
    pub latent_tau: f64,
    /// With feature updates: SAC steps between recomputations of Σ (and so
    /// b) from the target network's φ over the dataset. Default 1000.
    pub penalty_refresh_every: u64,
    /// The run's seed (weights, batches, noise, evaluation episodes). Default 0.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            algo: Algo::LvrepSac,
            pessimism: Pessimism::PenalisedBootstrap,
            steps: 100_000,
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
            penalty_weight: 1.0,
            bc_weight: 0.0,
            actor_every: 1,
            target_noise: 0.0,
            target_noise_clip: 0.5,
            actor_q1: false,
            awr_temperature: 0.0,
            awr_max_weight: 100.0,
            value_expectile: 0.0,
            policy_target_weight: 0.0,
            policy_target_gate: false,
            critic_latent: false,
            critic_state_action: false,
            learn_features: false,
            tune_prior: false,
            rollout_horizon: 5,
            rollout_batch: 1000,
            rollout_every: 250,
            model_buffer: 100_000,
            real_ratio: 0.5,
            eval_every: 5000,
            eval_episodes: 10,
            log_every: 1000,
            feature_updates_per_step: 0,
            latent_tau: 0.005,
            penalty_refresh_every: 1000,
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// Checks every field; the error names the one that is wrong.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Config(msg));
        if self.steps == 0 || self.batch_size == 0 || self.log_every == 0 || self.actor_every == 0 {
            return bad(
                "`steps`, `batch_size`, `log_every` and `actor_every` must be at least 1".into(),
            );
        }
        for (name, v) in [
            ("target_noise", self.target_noise),
            ("target_noise_clip", self.target_noise_clip),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("`{name}` must be ≥ 0 (got {v})"));
            }
        }
        if self.algo == Algo::Bc && (self.actor_every != 1 || self.target_noise > 0.0) {
            return bad(
                "`actor_every` and `target_noise` shape `sac`'s and `lvrep_sac`'s updates; `bc` has no critic".into(),
            );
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
        for (name, v) in [
            ("gamma", self.gamma),
            ("tau", self.tau),
            ("latent_tau", self.latent_tau),
            ("real_ratio", self.real_ratio),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("`{name}` must be in [0, 1] (got {v})"));
            }
        }
        if !(self.bc_weight.is_finite() && self.bc_weight >= 0.0) {
            return bad(format!("`bc_weight` must be ≥ 0 (got {})", self.bc_weight));
        }
        if self.bc_weight > 0.0 && self.algo == Algo::Bc {
            return bad(
                "`bc_weight` weighs the behaviour term of `sac`'s and `lvrep_sac`'s actor; `bc` is behaviour cloning alone".into(),
            );
        }
        if !(self.awr_temperature.is_finite() && self.awr_temperature >= 0.0) {
            return bad(format!(
                "`awr_temperature` must be ≥ 0 (got {})",
                self.awr_temperature
            ));
        }
        if !(self.awr_max_weight.is_finite() && self.awr_max_weight > 0.0) {
            return bad(format!(
                "`awr_max_weight` must be a positive number (got {})",
                self.awr_max_weight
            ));
        }
        if self.awr_temperature > 0.0 && (self.algo == Algo::Bc || self.bc_weight > 0.0) {
            return bad(
                "`awr_temperature` replaces the Q term of `sac`'s and `lvrep_sac`'s actor by a weighted behaviour term: not with `bc`, nor beside `bc_weight`'s term".into(),
            );
        }
        if !(0.0..1.0).contains(&self.value_expectile) {
            return bad(format!(
                "`value_expectile` must be in [0, 1) (got {})",
                self.value_expectile
            ));
        }
        if self.value_expectile > 0.0 && self.algo == Algo::Bc {
            return bad(
                "`value_expectile` sets how `sac`'s and `lvrep_sac`'s critics learn; `bc` has none"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&self.policy_target_weight) {
            return bad(format!(
                "`policy_target_weight` must be in [0, 1] (got {})",
                self.policy_target_weight
            ));
        }
        if self.policy_target_weight > 0.0 && self.value_expectile == 0.0 {
            return bad(
                "`policy_target_weight` mixes the expectile critic's V(s′) with the actor's next action in the critics' targets: it needs `value_expectile`"
                    .into(),
            );
        }
        if self.policy_target_gate && self.policy_target_weight == 0.0 {
            return bad(
                "`policy_target_gate` scales the actor's next action's weight in the critics' targets: it needs `policy_target_weight` above 0"
                    .into(),
            );
        }
        if !(self.penalty_weight.is_finite() && self.penalty_weight >= 0.0) {
            return bad(format!(
                "`penalty_weight` must be ≥ 0 (got {})",
                self.penalty_weight
            ));
        }
        if let Some(t) = self.target_entropy
            && !t.is_finite()
        {
            return bad(format!("`target_entropy` must be finite (got {t})"));
        }
        if self.pessimism == Pessimism::ModelRollouts
            && (self.rollout_horizon == 0
                || self.rollout_batch == 0
                || self.rollout_every == 0
                || self.model_buffer == 0)
        {
            return bad(
                "`rollout_horizon`, `rollout_batch`, `rollout_every` and `model_buffer` must be at least 1"
                    .into(),
            );
        }
        if self.penalty_refresh_every == 0 {
            return bad("`penalty_refresh_every` must be at least 1".into());
        }
        if self.eval_episodes == 0 {
            return bad("`eval_episodes` must be at least 1".into());
        }
        let inputs = [
            ("critic_latent", self.critic_latent),
            ("critic_state_action", self.critic_state_action),
            ("learn_features", self.learn_features),
            ("tune_prior", self.tune_prior),
        ];
        for (name, on) in inputs {
            if on && self.algo != Algo::LvrepSac {
                return bad(format!("`{name}` applies to `algo = \"lvrep_sac\"` only"));
            }
        }
        if inputs.iter().filter(|(_, on)| *on).count() > 1 {
            return bad(
                "`critic_latent`, `critic_state_action`, `learn_features` and `tune_prior` are four critic inputs: pick one".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field that only one algorithm reads is an error with another.
    #[test]
    fn critic_inputs_need_lvrep_sac() {
        let with = |algo, [latent, sa, learned, tuned]: [bool; 4]| TrainConfig {
            algo,
            critic_latent: latent,
            critic_state_action: sa,
            learn_features: learned,
            tune_prior: tuned,
            ..Default::default()
        };
        for (on, name) in [
            ([true, false, false, false], "critic_latent"),
            ([false, true, false, false], "critic_state_action"),
            ([false, false, true, false], "learn_features"),
            ([false, false, false, true], "tune_prior"),
        ] {
            assert!(with(Algo::LvrepSac, on).validate().is_ok());
            for algo in [Algo::Bc, Algo::Sac] {
                let e = with(algo, on).validate().unwrap_err().to_string();
                assert!(e.contains(name), "{e}");
            }
        }
        for two in [
            [true, true, false, false],
            [true, false, true, false],
            [false, true, true, false],
            [false, false, true, true],
            [false, true, false, true],
        ] {
            let e = with(Algo::LvrepSac, two)
                .validate()
                .unwrap_err()
                .to_string();
            assert!(e.contains("pick one"), "{e}");
        }
    }

    /// `actor_every` ≥ 1, the target noise and its clip ≥ 0, and neither
    /// with `bc`; each error names its field.
    #[test]
    fn td3_fields_are_checked() {
        let ok = TrainConfig {
            actor_every: 2,
            target_noise: 0.2,
            ..Default::default()
        };
        assert!(ok.validate().is_ok());
        for (bad, name) in [
            (
                TrainConfig {
                    actor_every: 0,
                    ..ok.clone()
                },
                "actor_every",
            ),
            (
                TrainConfig {
                    target_noise: -0.1,
                    ..ok.clone()
                },
                "target_noise",
            ),
            (
                TrainConfig {
                    target_noise_clip: f64::NAN,
                    ..ok.clone()
                },
                "target_noise_clip",
            ),
            (
                TrainConfig {
                    algo: Algo::Bc,
                    ..ok.clone()
                },
                "`bc` has no critic",
            ),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
    }

    /// `bc_weight` is a weight (≥ 0) of the SAC actors' behaviour term:
    /// refused with `bc`, which would ignore it.
    #[test]
    fn bc_weight_is_a_weight_of_the_sac_actors() {
        let with = |algo, bc_weight| TrainConfig {
            algo,
            bc_weight,
            ..Default::default()
        };
        assert!(with(Algo::Sac, 0.4).validate().is_ok());
        assert!(with(Algo::LvrepSac, 0.4).validate().is_ok());
        assert!(with(Algo::Bc, 0.0).validate().is_ok());
        for (algo, w) in [(Algo::Bc, 0.4), (Algo::Sac, -1.0), (Algo::Sac, f64::NAN)] {
            let e = with(algo, w).validate().unwrap_err().to_string();
            assert!(e.contains("bc_weight"), "{e}");
        }
    }

    /// The advantage weights' temperature ≥ 0 and cap > 0; the weighted
    /// actor is refused with `bc` and beside `bc_weight`'s term. The
    /// expectile is in [0, 1), not with `bc`, and goes with either actor.
    #[test]
    fn awr_fields_are_checked() {
        let ok = TrainConfig {
            awr_temperature: 3.0,
            ..Default::default()
        };
        assert!(ok.validate().is_ok());
        let in_sample = TrainConfig {
            value_expectile: 0.7,
            ..ok.clone()
        };
        assert!(in_sample.validate().is_ok());
        let q_term = TrainConfig {
            awr_temperature: 0.0,
            bc_weight: 0.4,
            ..in_sample.clone()
        };
        assert!(q_term.validate().is_ok());
        let mixed = TrainConfig {
            policy_target_weight: 1.0,
            ..q_term.clone()
        };
        assert!(mixed.validate().is_ok());
        let gated = TrainConfig {
            policy_target_gate: true,
            ..mixed.clone()
        };
        assert!(gated.validate().is_ok());
        for (bad, name) in [
            (
                TrainConfig {
                    awr_temperature: -1.0,
                    ..ok.clone()
                },
                "awr_temperature",
            ),
            (
                TrainConfig {
                    awr_max_weight: 0.0,
                    ..ok.clone()
                },
                "awr_max_weight",
            ),
            (
                TrainConfig {
                    algo: Algo::Bc,
                    ..ok.clone()
                },
                "not with `bc`",
            ),
            (
                TrainConfig {
                    bc_weight: 0.4,
                    ..ok.clone()
                },
                "beside `bc_weight`",
            ),
            (
                TrainConfig {
                    value_expectile: 1.0,
                    ..ok.clone()
                },
                "`value_expectile` must be in [0, 1)",
            ),
            (
                TrainConfig {
                    value_expectile: f64::NAN,
                    ..ok.clone()
                },
                "`value_expectile` must be in [0, 1)",
            ),
            (
                TrainConfig {
                    algo: Algo::Bc,
                    awr_temperature: 0.0,
                    ..in_sample.clone()
                },
                "`bc` has none",
            ),
            (
                TrainConfig {
                    policy_target_weight: 0.5,
                    ..ok.clone()
                },
                "it needs `value_expectile`",
            ),
            (
                TrainConfig {
                    policy_target_weight: 1.5,
                    ..in_sample.clone()
                },
                "`policy_target_weight` must be in [0, 1]",
            ),
            (
                TrainConfig {
                    policy_target_weight: f64::NAN,
                    ..in_sample.clone()
                },
                "`policy_target_weight` must be in [0, 1]",
            ),
            (
                TrainConfig {
                    policy_target_gate: true,
                    ..in_sample.clone()
                },
                "needs `policy_target_weight` above 0",
            ),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
    }
}
