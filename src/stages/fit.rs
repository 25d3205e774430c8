//! The `fit` stage: a latent variable model fitted by ELBO on a dataset
//! (DESIGN.md 2.1), written as the model directory
//! ([`crate::model::checkpoint`]: `model.json` + `model.safetensors`) plus
//! `fit.json` (per-epoch metrics, the split, the baselines, the best epoch).
//!
//! ```toml
//! [stages.model]
//! kind = "fit"
//! data = "datasets/hopper.parquet"   # or { stage = "ingest" }
//! [stages.model.model]               # any ModelConfig field; defaults elsewhere
//! kind = "gaussian"
//! epochs = 20
//! ```
//! The key holds the full resolved model config (defaults filled in, the
//! seed among them); the dataset enters as its file's hash or as the
//! upstream stage's key, never as a path.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Context, Error, Stage};
use crate::model::{FitOutput, ModelConfig};

/// The per-epoch report inside the stage output.
pub const REPORT_FILE: &str = "fit.json";

/// Where a dataset comes from: a dataset file, or an upstream `ingest`
/// stage (its `dataset.parquet`).
pub type DataRef = super::InputRef;

impl DataRef {
    /// The dataset file for a run of stage `stage`.
    pub fn dataset(&self, ctx: &Context<'_>, stage: &str) -> Result<PathBuf, Error> {
        self.locate(ctx, stage, Some(super::ingest::DATASET_FILE))
    }
}

/// The stage's config, as written in a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitConfig {
    pub data: DataRef,
    /// The model and its fit; missing fields take their defaults.
    #[serde(default)]
    pub model: ModelConfig,
}

/// `fit.json`.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport<'a> {
    pub best_epoch: usize,
    pub stopped_early: bool,
    pub split: &'a crate::model::SplitSummary,
    pub baselines: &'a Option<crate::model::Baselines>,
    pub epochs: &'a [crate::model::EpochMetrics],
    pub config: &'a ModelConfig,
}

impl<'a> FitReport<'a> {
    pub fn new(out: &'a FitOutput) -> Self {
        FitReport {
            best_epoch: out.best_epoch,
            stopped_early: out.stopped_early,
            split: &out.split,
            baselines: &out.baselines,
            epochs: &out.epochs,
            config: out.model.config(),
        }
    }
}

pub struct FitStage {
    pub name: String,
    data: DataRef,
    model: ModelConfig,
}

impl FitStage {
    /// From a `[stages.NAME]` table.
    pub fn from_toml(name: &str, table: &toml::Table) -> Result<Self, Error> {
        let config: FitConfig = super::parse_table(name, table)?;
        Self::new(name, &config)
    }

    /// From a resolved config; the stand-alone `lvrep fit` builds one this
    /// way.
    pub fn new(name: &str, config: &FitConfig) -> Result<Self, Error> {
        let bad = |msg: String| Error::Config {
            stage: name.to_string(),
            msg,
        };
        config.model.validate().map_err(|e| bad(e.to_string()))?;
        match &config.data {
            DataRef::Path(p) if p.as_os_str().is_empty() => {
                return Err(bad("`data` is empty".into()));
            }
            DataRef::Stage { stage } if stage.is_empty() => {
                return Err(bad("`data.stage` is empty".into()));
            }
            _ => {}
        }
        Ok(FitStage {
            name: name.to_string(),
            data: config.data.clone(),
            model: config.model.clone(),
        })
    }
}

impl Stage for FitStage {
    fn kind(&self) -> &'static str {
        "fit"
    }

    fn key_config(&self) -> serde_json::Value {
        serde_json::json!({
            "model": self.model,
            "data": self.data.key_word("file"),
        })
    }

    fn external_inputs(&self) -> Vec<PathBuf> {
        self.data
            .path()
            .map(Path::to_path_buf)
            .into_iter()
            .collect()
    }

    fn upstream(&self) -> Vec<String> {
        self.data.upstream().map(String::from).into_iter().collect()
    }

    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error> {
        let path = self.data.dataset(ctx, &self.name)?;
        let (meta, data) = crate::dataset::parquet::load(&path)?;
        let out = crate::model::fit(&data, &meta, &self.model, ctx.progress)?;
        out.model.save(ctx.out_dir)?;
        let report = FitReport::new(&out);
        super::write_json(&ctx.out_dir.join(REPORT_FILE), &report)?;
        let best = &out.epochs[out.best_epoch - 1];
        Ok(serde_json::json!({
            "best_epoch": out.best_epoch,
            "epochs": out.epochs.len(),
            "stopped_early": out.stopped_early,
            "train": best.train,
            "val": best.val,
            "baselines": out.baselines,
            "split": out.split,
        }))
    }
}
