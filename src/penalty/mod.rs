//! The pessimistic penalty of LV-Rep (DESIGN.md §2.2–2.3, paper eq. 5–6):
//! the features φ(s,a) built from the latent model's p(z|s,a), the
//! regularised feature covariance Σ = Σᵢ φᵢφᵢᵀ + λI, its Cholesky factor, and
//! the penalty b(s,a) = α φᵀΣ⁻¹φ (or α √(φᵀΣ⁻¹φ)).
//!
//! The pieces, in the order a stage uses them:
//! - [`features`]: random Fourier features of a Gaussian kernel on z
//!   ([`RffParams`]), for a batch of Gaussians p(z|s,a) = N(μ, diag σ²),
//!   either in closed form (the expectation over z, no noise) or by Monte
//!   Carlo (one z per feature, as the paper writes it). LV-Rep-D needs none
//!   of this: its φ is the class probabilities the model gives.
//! - [`sigma`]: an [`Accumulator`] that streams φ batches into Σ φφᵀ in
//!   float64 (never holding all features), sums across shards, and
//!   factors Σ once.
//! - [`factor`]: the [`Factor`] L (Σ = LLᵀ), b for a batch by one triangular
//!   solve, and the penalty file ([`Penalty`]: safetensors tensors beside a
//!   serde [`PenaltyMeta`] of the scalars).
//!
//! Results do not depend on the thread count: features are computed row by
//! row, and Σ is summed over fixed chunks of the row sequence in order (see
//! [`sigma`]). This module knows nothing of the CLI or of stages; the inputs
//! are plain matrices.

pub mod dataset;
pub mod factor;
pub mod features;
pub mod sigma;

use std::path::PathBuf;

use faer::{MatRef, unzip, zip};
use serde::{Deserialize, Serialize};

pub use factor::{Factor, Penalty, PenaltyForm, PenaltyMeta, RffMeta};
pub use features::{FeatureMode, Gaussians, Noise, RffParams};
pub use sigma::Accumulator;

/// Errors of the penalty maths and of the penalty file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a penalty file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A penalty file that does not decode or does not match its scalars.
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// A configuration value out of its range; the message names the field.
    #[error("penalty config: {0}")]
    Config(String),
    /// Sizes that disagree (a φ batch of the wrong width, μ and σ of
    /// different lengths, shards of different m).
    #[error("{0}")]
    Shape(String),
    /// A NaN or infinity in an input; `row` counts from the first row the
    /// receiver has seen (for [`Accumulator::add`], over all batches).
    #[error("{what}: row {row}, column {col} is {value} (inputs must be finite)")]
    NonFinite {
        what: &'static str,
        row: u64,
        col: usize,
        value: f64,
    },
    /// Σ + λI could not be factored safely.
    #[error(
        "Σ + λI cannot be factored with lambda = {lambda} over {count} rows: {detail}; raise `lambda`"
    )]
    Factor {
        lambda: f64,
        count: u64,
        detail: String,
    },
    /// The latent model that gives φ.
    #[error(transparent)]
    Model(#[from] crate::model::Error),
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    /// True when the error is the input's fault (data, config or a penalty
    /// file) rather than the system's.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Io { source, .. } => crate::io::is_bad_input_kind(source.kind()),
            Error::Format { .. }
            | Error::Config(_)
            | Error::Shape(_)
            | Error::NonFinite { .. }
            | Error::Factor { .. } => true,
            Error::Model(e) => e.is_bad_input(),
            Error::Interrupted => false,
        }
    }
}

/// The result of this module's functions.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Every number of the penalty that changes a result, with its one default.
/// The stage exposes it (and so it is part of the cache key).
///
/// For LV-Rep-D, φ is the model's class probabilities: `features`,
/// `num_features`, `length_scale` and `seed` are then unused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PenaltyConfig {
    /// How φ is computed from p(z|s,a) (LV-Rep-C). Default `closed_form`:
    /// the exact expectation, without sampling noise.
    pub features: FeatureMode,
    /// m, the number of random features. Default 256 (the paper's feature
    /// embedding dimension for MuJoCo).
    pub num_features: usize,
    /// ℓ, the Gaussian kernel's length scale on z: ω ~ N(0, I/ℓ²). Default
    /// 1.0 (the latent prior is on the scale of a standard normal).
    pub length_scale: f64,
    /// λ, the ridge added to Σ. Default 1.0 (the paper gives no value; 1 is
    /// the linear-MDP literature's usual choice). Must be ≥ 0.
    pub lambda: f64,
    /// α, the penalty's scale. Default 1.0 (the paper gives no value).
    pub alpha: f64,
    /// b = α q (`linear`, paper eq. 6) or α √q (`sqrt`). Default `linear`.
    pub form: PenaltyForm,
    /// The seed the random features ω, b are drawn from. Default 0.
    pub seed: u64,
}

impl Default for PenaltyConfig {
    fn default() -> Self {
        PenaltyConfig {
            features: FeatureMode::ClosedForm,
            num_features: 256,
            length_scale: 1.0,
            lambda: 1.0,
            alpha: 1.0,
            form: PenaltyForm::Linear,
            seed: 0,
        }
    }
}

impl PenaltyConfig {
    /// Checks every field's range; the message names the field.
    pub fn validate(&self) -> Result<()> {
        if self.num_features == 0 {
            return Err(Error::Config("num_features must be at least 1".into()));
        }
        check_positive("length_scale", self.length_scale)?;
        check_nonnegative("lambda", self.lambda)?;
        check_nonnegative("alpha", self.alpha)?;
        Ok(())
    }
}

/// Fails on the first row (counted from `first`) of `x` holding a NaN or
/// an infinity. The fast pass reads `x` in its storage order.
pub(crate) fn check_finite(what: &'static str, x: MatRef<'_, f64>, first: u64) -> Result<()> {
    let mut finite = true;
    zip!(x).for_each(|unzip!(v)| finite &= v.is_finite());
    if finite {
        return Ok(());
    }
    for r in 0..x.nrows() {
        for c in 0..x.ncols() {
            let value = x[(r, c)];
            if !value.is_finite() {
                return Err(Error::NonFinite {
                    what,
                    row: first + r as u64,
                    col: c,
                    value,
                });
            }
        }
    }
    Ok(())
}

fn check_positive(name: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{name} is {v} (must be finite and > 0)"
        )))
    }
}

fn check_nonnegative(name: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{name} is {v} (must be finite and ≥ 0)"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_parse_and_unknown_fields_are_refused() {
        let c: PenaltyConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(c, PenaltyConfig::default());
        c.validate().unwrap();
        let c: PenaltyConfig =
            serde_json::from_str(r#"{"form": "sqrt", "features": "monte_carlo"}"#).unwrap();
        assert_eq!(c.form, PenaltyForm::Sqrt);
        assert_eq!(c.features, FeatureMode::MonteCarlo);
        let e = serde_json::from_str::<PenaltyConfig>(r#"{"lamda": 1.0}"#).unwrap_err();
        assert!(e.to_string().contains("lamda"), "{e}");
    }

    #[test]
    fn config_ranges_are_checked_by_name() {
        type Edit = Box<dyn Fn(&mut PenaltyConfig)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|c| c.num_features = 0), "num_features"),
            (Box::new(|c| c.length_scale = 0.0), "length_scale"),
            (Box::new(|c| c.lambda = -1.0), "lambda"),
            (Box::new(|c| c.alpha = f64::NAN), "alpha"),
        ];
        for (edit, want) in cases {
            let mut c = PenaltyConfig::default();
            edit(&mut c);
            let e = c.validate().unwrap_err();
            assert!(e.to_string().contains(want), "{e}");
            assert!(e.is_bad_input());
        }
    }
}
