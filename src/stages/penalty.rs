//! The `penalty` stage: the pessimistic penalty b(s,a) = α φᵀΣ⁻¹φ of a
//! fitted latent model over a dataset (DESIGN.md 2.3).
//!
//! ```toml
//! [stages.penalty]
//! kind = "penalty"
//! data = { stage = "dataset" }      # or a dataset file
//! model = { stage = "model" }       # or a model directory
//! [stages.penalty.penalty]          # any PenaltyConfig field; defaults elsewhere
//! lambda = 1.0
//! ```
//! Outputs: `penalty.safetensors` (the Cholesky factor of Σ + λI and the
//! random-feature parameters), `penalty.json` (their scalars, the
//! distribution of b over the dataset and its [`Separation`]),
//! `penalty.parquet` (episode, step, b at every transition),
//! `b_histogram.svg`, and a copy of the model's
//! `model.json` + `model.safetensors`, so the directory alone answers
//! [`query`] for any other dataset. The key holds the resolved
//! penalty config; the inputs enter by content (files) or by upstream key.

use std::path::{Path, PathBuf};

use arrow::array::{Float64Array, RecordBatch, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use super::fit::DataRef;
use super::{Context, Error, Stage};
use crate::model::LatentModel;
use crate::model::checkpoint::{CONFIG_FILE, WEIGHTS_FILE};
use crate::penalty::dataset::Separation;
use crate::penalty::{PenaltyConfig, PenaltyMeta};

/// The penalty's factor and feature parameters.
pub const FACTOR_FILE: &str = "penalty.safetensors";
/// Scalars and the distribution of b.
pub const REPORT_FILE: &str = "penalty.json";
/// b at every transition of the dataset.
pub const VALUES_FILE: &str = "penalty.parquet";
/// The histogram of b.
pub const PLOT_FILE: &str = "b_histogram.svg";
/// φ at every transition, with `export_features`.
pub const FEATURES_FILE: &str = "features.parquet";

/// Where the latent model comes from: a model directory (`model.json` +
/// `model.safetensors`) or an upstream `fit` stage.
pub type ModelRef = super::InputRef;

/// The stage's config, as written in a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenaltyStageConfig {
    pub data: DataRef,
    pub model: ModelRef,
    #[serde(default)]
    pub penalty: PenaltyConfig,
    /// Also write φ at every transition (`features.parquet`). Default false.
    #[serde(default)]
    pub export_features: bool,
}

/// Quantiles, mean and extremes of b over the dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Distribution {
    pub count: usize,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    /// (q, b_q) for q in 0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99 (nearest
    /// rank).
    pub quantiles: Vec<(f64, f64)>,
}

impl Distribution {
    pub fn of(b: &[f64]) -> Distribution {
        let mut sorted = b.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let at = |q: f64| {
            if n == 0 {
                f64::NAN
            } else {
                sorted[((q * n as f64).ceil() as usize).clamp(1, n) - 1]
            }
        };
        Distribution {
            count: n,
            mean: b.iter().sum::<f64>() / n.max(1) as f64,
            min: at(0.0),
            max: sorted.last().copied().unwrap_or(f64::NAN),
            quantiles: [0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99]
                .into_iter()
                .map(|q| (q, at(q)))
                .collect(),
        }
    }
}

/// `penalty.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PenaltyReport<'a> {
    pub penalty: &'a PenaltyMeta,
    pub b: &'a Distribution,
    /// b at uniform random actions in the data's action range, at the
    /// data's states, against b there.
    pub separation: &'a Separation,
    pub config: &'a PenaltyConfig,
}

pub struct PenaltyStage {
    pub name: String,
    config: PenaltyStageConfig,
}

impl PenaltyStage {
    /// From a `[stages.NAME]` table.
    pub fn from_toml(name: &str, table: &toml::Table) -> Result<Self, Error> {
        let config: PenaltyStageConfig = super::parse_table(name, table)?;
        Self::new(name, &config)
    }

    /// From a resolved config; the stand-alone `lvrep penalty` builds one
    /// this way.
    pub fn new(name: &str, config: &PenaltyStageConfig) -> Result<Self, Error> {
        config.penalty.validate().map_err(|e| Error::Config {
            stage: name.to_string(),
            msg: e.to_string(),
        })?;
        Ok(PenaltyStage {
            name: name.to_string(),
            config: config.clone(),
        })
    }
}

impl Stage for PenaltyStage {
    fn kind(&self) -> &'static str {
        "penalty"
    }

    fn key_config(&self) -> serde_json::Value {
        serde_json::json!({
            "penalty": self.config.penalty,
            "export_features": self.config.export_features,
            "data": self.config.data.key_word("file"),
            "model": self.config.model.key_word("directory"),
        })
    }

    fn external_inputs(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = self
            .config
            .data
            .path()
            .map(Path::to_path_buf)
            .into_iter()
            .collect();
        if let Some(d) = self.config.model.path() {
            v.push(d.join(CONFIG_FILE));
            v.push(d.join(WEIGHTS_FILE));
        }
        v
    }

    fn upstream(&self) -> Vec<String> {
        [&self.config.data, &self.config.model]
            .iter()
            .filter_map(|r| r.upstream().map(String::from))
            .collect()
    }

    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error> {
        let data_path = self.config.data.dataset(ctx, &self.name)?;
        let model_dir = self.config.model.locate(ctx, &self.name, None)?;
        let (_, data) = crate::dataset::parquet::load(&data_path)?;
        let model = LatentModel::load(&model_dir)?;
        model.check_dims(&data_path.display().to_string(), data.obs_dim, data.act_dim)?;
        let (penalty, b) = crate::penalty::dataset::fit(
            &model,
            &data.obs,
            &data.action,
            &self.config.penalty,
            ctx.progress,
        )?;
        let meta = penalty.save(&ctx.out_dir.join(FACTOR_FILE))?;
        for f in [WEIGHTS_FILE, CONFIG_FILE] {
            let (from, to) = (model_dir.join(f), ctx.out_dir.join(f));
            std::fs::copy(&from, &to).map_err(|e| Error::Io(crate::io::Error::io(&from, e)))?;
        }
        let dist = Distribution::of(&b);
        let (lo, hi) = crate::penalty::dataset::action_range(&data.action, data.act_dim);
        let separation = crate::penalty::dataset::separation(
            &model,
            &penalty,
            (&data.obs, &data.action, &b),
            (&lo, &hi),
            self.config.penalty.seed,
            ctx.progress,
        )?;
        let report = PenaltyReport {
            penalty: &meta,
            b: &dist,
            separation: &separation,
            config: &self.config.penalty,
        };
        super::write_json(&ctx.out_dir.join(REPORT_FILE), &report)?;
        let title = format!("b(s,a) over {} transitions", dist.count);
        if let Ok(svg) =
            crate::report::plot::histogram_svg(&b, Some(dist.mean), &title, "b(s,a) (red: mean)")
        {
            let p = ctx.out_dir.join(PLOT_FILE);
            std::fs::write(&p, svg).map_err(|e| Error::Io(crate::io::Error::io(&p, e)))?;
        }
        write_values(&ctx.out_dir.join(VALUES_FILE), &data.episode, &data.step, b)?;
        if self.config.export_features {
            write_features(&ctx.out_dir.join(FEATURES_FILE), &model, &penalty, &data)?;
        }
        Ok(
            serde_json::json!({ "b": dist, "separation": separation, "lambda": meta.lambda,
            "alpha": meta.alpha }),
        )
    }
}

/// `penalty.parquet`: (episode, step, b) per transition, in dataset order.
pub fn write_values(path: &Path, episode: &[u32], step: &[u32], b: Vec<f64>) -> Result<(), Error> {
    let schema = std::sync::Arc::new(Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("b", DataType::Float64, false),
    ]));
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            std::sync::Arc::new(UInt32Array::from(episode.to_vec())),
            std::sync::Arc::new(UInt32Array::from(step.to_vec())),
            std::sync::Arc::new(Float64Array::from(b)),
        ],
    )
    .map_err(|e| Error::Io(crate::io::Error::invalid(path, e.to_string())))?;
    crate::io::parquet::write::<Error>(path, schema, &[], [Ok(batch)])
}

/// `features.parquet`: (episode, step, phi) per transition, φ as a
/// fixed-size list of m float64 (the values Σ was accumulated from),
/// computed and written batch by batch.
fn write_features(
    path: &Path,
    model: &LatentModel,
    penalty: &crate::penalty::Penalty,
    data: &crate::dataset::Transitions,
) -> Result<(), Error> {
    use arrow::array::FixedSizeListArray;
    let m = penalty.factor.dim();
    let item = std::sync::Arc::new(Field::new("item", DataType::Float64, false));
    let schema = std::sync::Arc::new(Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("step", DataType::UInt32, false),
        Field::new(
            "phi",
            DataType::FixedSizeList(item.clone(), m as i32),
            false,
        ),
    ]));
    let batches =
        crate::penalty::dataset::batches(model, penalty.rff.as_ref(), &data.obs, &data.action).map(
            |batch| {
                let (start, phi) = batch?;
                let end = start + phi.nrows();
                let values: Vec<f64> = (0..end - start)
                    .flat_map(|i| (0..m).map(move |j| (i, j)))
                    .map(|(i, j)| phi[(i, j)])
                    .collect();
                let list = FixedSizeListArray::try_new(
                    item.clone(),
                    m as i32,
                    std::sync::Arc::new(Float64Array::from(values)),
                    None,
                )
                .map_err(|e| Error::Io(crate::io::Error::invalid(path, e.to_string())))?;
                RecordBatch::try_new(
                    schema.clone(),
                    vec![
                        std::sync::Arc::new(UInt32Array::from(data.episode[start..end].to_vec())),
                        std::sync::Arc::new(UInt32Array::from(data.step[start..end].to_vec())),
                        std::sync::Arc::new(list),
                    ],
                )
                .map_err(|e| Error::Io(crate::io::Error::invalid(path, e.to_string())))
            },
        );
    crate::io::parquet::write::<Error>(path, schema.clone(), &[], batches)
}

/// The penalty and its model from a penalty directory (a `penalty`
/// stage's output).
pub fn load_dir(dir: &Path) -> Result<(crate::penalty::Penalty, LatentModel), Error> {
    let report_path = dir.join(REPORT_FILE);
    let bad = |msg: String| Error::Io(crate::io::Error::invalid(&report_path, msg));
    let text = std::fs::read_to_string(&report_path)
        .map_err(|e| Error::Io(crate::io::Error::io(&report_path, e)))?;
    let report: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let meta: PenaltyMeta = serde_json::from_value(report["penalty"].clone())
        .map_err(|e| bad(format!("field `penalty`: {e}")))?;
    let penalty = crate::penalty::Penalty::load(&dir.join(FACTOR_FILE), &meta)?;
    Ok((penalty, LatentModel::load(dir)?))
}

/// b(s,a) at every (obs, action) row of the dataset `data`, from the
/// penalty directory `dir` (a `penalty` stage's output, with its model);
/// writes (episode, step, b) to `out` and returns b's distribution.
pub fn query(
    dir: &Path,
    data: &Path,
    out: &Path,
    progress: &dyn crate::progress::Progress,
) -> Result<Distribution, Error> {
    let (penalty, model) = load_dir(dir)?;
    let (_, t) = crate::dataset::parquet::load(data)?;
    model.check_dims(&data.display().to_string(), t.obs_dim, t.act_dim)?;
    let b = crate::penalty::dataset::query(&model, &penalty, &t.obs, &t.action, progress)?;
    let dist = Distribution::of(&b);
    write_values(out, &t.episode, &t.step, b)?;
    Ok(dist)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank() {
        let b: Vec<f64> = (1..=100).map(f64::from).collect();
        let d = Distribution::of(&b);
        assert_eq!((d.min, d.max, d.mean), (1.0, 100.0, 50.5));
        assert_eq!(d.quantiles[0], (0.01, 1.0));
        assert_eq!(d.quantiles[3], (0.5, 50.0));
        assert_eq!(d.quantiles[6], (0.99, 99.0));
    }

    #[test]
    fn unknown_keys_are_refused() {
        let t: toml::Table = toml::from_str(
            "data = \"d.parquet\"\nmodel = \"m\"\n[penalty]\nlambda = 1.0\nlamda = 2.0\n",
        )
        .unwrap();
        let e = PenaltyStage::from_toml("p", &t).err().unwrap().to_string();
        assert!(e.contains("lamda"), "{e}");
    }
}
