//! [`ModelConfig`]: every number that shapes the latent model or its fit,
//! with its default written once, in [`ModelConfig::default`]. It is read
//! from TOML or JSON (unknown keys are an error) and saved in `model.json`
//! beside the weights, so a loaded model knows how it was made.

use serde::{Deserialize, Serialize};

use super::{Error, Result};

/// Which latent variable the model has (DESIGN.md 2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatentKind {
    /// LV-Rep-C: z ∈ R^latent_dim, diagonal Gaussian prior and posterior,
    /// analytic KL.
    #[default]
    Gaussian,
    /// LV-Rep-D: z is `categoricals` independent one-hot vectors of
    /// `classes` classes each, straight-through gradients, exact KL.
    Categorical,
}

impl LatentKind {
    /// The name used in configs (`gaussian`, `categorical`).
    pub fn name(self) -> &'static str {
        match self {
            LatentKind::Gaussian => "gaussian",
            LatentKind::Categorical => "categorical",
        }
    }
}

/// The latent model and how it is fitted. Missing fields take the
/// defaults of [`ModelConfig::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// `gaussian` (LV-Rep-C) or `categorical` (LV-Rep-D). Default
    /// `gaussian`.
    pub kind: LatentKind,
    /// Size of z for `gaussian`. Default 256: the paper's "LV-Rep feature
    /// embedding dim (MuJoCo)" (its hyperparameter table; its ablation
    /// calls the same number the latent dimension, and the authors'
    /// implementation sizes the Gaussian latent with it).
    pub latent_dim: usize,
    /// Number of independent categoricals for `categorical`. Default 16.
    pub categoricals: usize,
    /// Classes of each categorical for `categorical`. Default 16 (16×16 =
    /// 256 features, the paper's feature dimension).
    pub classes: usize,
    /// Hidden widths of every network (prior, posterior, decoder trunk),
    /// input side first. Default `[256, 256]` (the paper's network size).
    pub hidden: Vec<usize>,
    /// Adam learning rate. Default 3e-4 (the paper's "model lr").
    pub lr: f64,
    /// Adam β₁. Default 0.9 (PyTorch's).
    pub adam_beta1: f64,
    /// Adam β₂. Default 0.999 (PyTorch's).
    pub adam_beta2: f64,
    /// Adam ε. Default 1e-8 (PyTorch's; burn's own default is 1e-5).
    pub adam_eps: f64,
    /// Transitions per minibatch. Default 256 (the paper's batch size).
    pub batch_size: usize,
    /// Most epochs to run (early stopping may end sooner; a fit whose best
    /// epoch is its last warns that more may fit a better model). Default 50.
    pub epochs: usize,
    /// Minibatches per epoch; `None` (the default) means one pass over the
    /// training rows. Set it for huge datasets (validate more often than
    /// once a pass) or tiny budgets.
    pub steps_per_epoch: Option<usize>,
    /// Weight β of KL(q‖p) in the objective E_q[log p(s'|z)] + w_r E_q[log
    /// p(r|z)] − β KL. Default 1.0 (the ELBO itself).
    pub kl_weight: f64,
    /// Weight w_r of the reward log-likelihood (a Gaussian on the
    /// normalised reward, from the reward head). Default 1.0: the reward is
    /// treated as one more observed dimension of the transition.
    pub reward_weight: f64,
    /// Fraction of the episodes (whole episodes, chosen by the seed) held
    /// out for validation. Default 0.1; 0 disables validation and early
    /// stopping.
    pub validation_fraction: f64,
    /// Epochs without a better validation ELBO before stopping; the best
    /// epoch's weights are kept. 0 disables early stopping (the best
    /// epoch's weights are still the ones returned). Default 5.
    pub early_stopping_patience: usize,
    /// Samples of z per validation transition for the validation ELBO, the
    /// importance-sampled log-likelihood and the predicted next state.
    /// Default 8.
    pub eval_samples: usize,
    /// Lower clamp of every log standard deviation (latents and decoder).
    /// Default -10.
    pub log_std_min: f64,
    /// Upper clamp of every log standard deviation. Default 2.
    pub log_std_max: f64,
    /// Root seed of the initialisation, the validation split, the
    /// minibatch order and the reparameterisation noise. Default 0.
    pub seed: u64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            kind: LatentKind::Gaussian,
            latent_dim: 256,
            categoricals: 16,
            classes: 16,
            hidden: vec![256, 256],
            lr: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            batch_size: 256,
            epochs: 50,
            steps_per_epoch: None,
            kl_weight: 1.0,
            reward_weight: 1.0,
            validation_fraction: 0.1,
            early_stopping_patience: 5,
            eval_samples: 8,
            log_std_min: -10.0,
            log_std_max: 2.0,
            seed: 0,
        }
    }
}

impl ModelConfig {
    /// The size of z as the decoder sees it: `latent_dim` for `gaussian`,
    /// `categoricals × classes` (concatenated one-hots) for `categorical`.
    /// For `categorical` this is also the size of φ(s,a).
    pub fn z_dim(&self) -> usize {
        match self.kind {
            LatentKind::Gaussian => self.latent_dim,
            LatentKind::Categorical => self.categoricals * self.classes,
        }
    }

    /// Outputs of the prior and posterior networks: (μ, log σ) for
    /// `gaussian`, the logits for `categorical`.
    pub fn head_dim(&self) -> usize {
        match self.kind {
            LatentKind::Gaussian => 2 * self.latent_dim,
            LatentKind::Categorical => self.categoricals * self.classes,
        }
    }

    /// Checks every field; the error says which one and why.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Config(msg));
        match self.kind {
            LatentKind::Gaussian if self.latent_dim == 0 => {
                return bad("`latent_dim` must be at least 1".into());
            }
            LatentKind::Categorical if self.categoricals == 0 || self.classes < 2 => {
                return bad(format!(
                    "`categoricals` must be at least 1 and `classes` at least 2 (got {} and {})",
                    self.categoricals, self.classes
                ));
            }
            _ => {}
        }
        if self.hidden.contains(&0) {
            return bad(format!(
                "`hidden` widths must be at least 1 (got {:?})",
                self.hidden
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("`lr` must be positive (got {})", self.lr));
        }
        for (name, b) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(0.0..1.0).contains(&b) {
                return bad(format!("`{name}` must be in [0, 1) (got {b})"));
            }
        }
        if !(self.adam_eps.is_finite() && self.adam_eps > 0.0) {
            return bad(format!(
                "`adam_eps` must be positive (got {})",
                self.adam_eps
            ));
        }
        if self.batch_size == 0 {
            return bad("`batch_size` must be at least 1".into());
        }
        if self.epochs == 0 {
            return bad("`epochs` must be at least 1".into());
        }
        if self.steps_per_epoch == Some(0) {
            return bad("`steps_per_epoch` must be at least 1 when given".into());
        }
        for (name, w) in [
            ("kl_weight", self.kl_weight),
            ("reward_weight", self.reward_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return bad(format!(
                    "`{name}` must be finite and non-negative (got {w})"
                ));
            }
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return bad(format!(
                "`validation_fraction` must be in [0, 1) (got {})",
                self.validation_fraction
            ));
        }
        if self.eval_samples == 0 {
            return bad("`eval_samples` must be at least 1".into());
        }
        if !(self.log_std_min.is_finite()
            && self.log_std_max.is_finite()
            && self.log_std_min < self.log_std_max)
        {
            return bad(format!(
                "`log_std_min` must be below `log_std_max` (got {} and {})",
                self.log_std_min, self.log_std_max
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_missing_fields_and_unknown_keys_are_refused() {
        let c: ModelConfig = toml::from_str("kind = \"categorical\"\nepochs = 3").unwrap();
        assert_eq!(c.kind, LatentKind::Categorical);
        assert_eq!(c.epochs, 3);
        assert_eq!(c.hidden, vec![256, 256]);
        assert_eq!(c.z_dim(), 256);
        c.validate().unwrap();
        let err = toml::from_str::<ModelConfig>("latent_dims = 3").unwrap_err();
        assert!(err.to_string().contains("latent_dims"), "{err}");
    }

    #[test]
    fn validate_names_the_field() {
        let c = ModelConfig {
            validation_fraction: 1.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err();
        assert!(e.to_string().contains("validation_fraction"), "{e}");
        assert!(e.is_bad_input());
        let c = ModelConfig {
            log_std_min: 3.0,
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("log_std_min")
        );
    }
}
