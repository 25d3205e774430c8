//! The `train` stage: a policy trained on a dataset by penalised SAC on the
//! fitted model's features, or by behaviour cloning (DESIGN.md 2.4,
//! [`crate::policy::train`]).
//!
//! ```toml
//! [stages.policy]
//! kind = "train"
//! data = { stage = "dataset" }     # or a dataset file
//! penalty = { stage = "penalty" }  # or a penalty directory; not for `bc`
//! [stages.policy.train]            # any TrainConfig field; defaults elsewhere
//! steps = 20000
//! ```
//! The penalty directory holds the model it was computed with, so the
//! model is read from there; `lvrep train --model DIR` checks that DIR is
//! that model. Outputs: the policy directory's `config.json` and
//! `actor.safetensors` (the last step's actor) at the top, `best/` (the
//! best-scoring evaluated actor, when the dataset names an environment),
//! `train.json` (the config, the learning curve, the final and best scores),
//! `curve.csv` and `learning_curve.svg`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::fit::DataRef;
use super::penalty::{FACTOR_FILE, REPORT_FILE as PENALTY_REPORT};
use super::{Context, Error, Stage};
use crate::model::LatentModel;
use crate::model::checkpoint::{CONFIG_FILE as MODEL_CONFIG, WEIGHTS_FILE as MODEL_WEIGHTS};
use crate::policy::train::{Algo, CurveRow, Inputs, Snapshot, TrainConfig, TrainOutput};

/// The training report.
pub const REPORT_FILE: &str = "train.json";
/// The learning curve as CSV.
pub const CURVE_FILE: &str = "curve.csv";
/// The learning curve as a plot.
pub const PLOT_FILE: &str = "learning_curve.svg";
/// The best evaluated policy.
pub const BEST_DIR: &str = "best";

/// Where the penalty (and its model) comes from: a penalty directory or an
/// upstream `penalty` stage.
pub type PenaltyRef = super::InputRef;

/// The stage's config, as written in a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainStageConfig {
    pub data: DataRef,
    /// Required by `lvrep_sac`; `bc` reads none.
    #[serde(default)]
    pub penalty: Option<PenaltyRef>,
    #[serde(default)]
    pub train: TrainConfig,
}

/// `train.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport<'a> {
    pub algo: Algo,
    pub steps: u64,
    pub updates_per_second: f64,
    pub last: Summary,
    pub best: Option<Summary>,
    pub curve: &'a [CurveRow],
    pub config: &'a TrainConfig,
}

/// One saved policy's step and score.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub step: u64,
    pub eval: Option<crate::policy::train::EvalPoint>,
}

impl From<&Snapshot> for Summary {
    fn from(s: &Snapshot) -> Self {
        Summary {
            step: s.step,
            eval: s.eval,
        }
    }
}

pub struct TrainStage {
    pub name: String,
    config: TrainStageConfig,
}

impl TrainStage {
    /// From a `[stages.NAME]` table.
    pub fn from_toml(name: &str, table: &toml::Table) -> Result<Self, Error> {
        let config: TrainStageConfig = super::parse_table(name, table)?;
        Self::new(name, &config)
    }

    /// From a resolved config; the stand-alone `lvrep train` builds one this way.
    pub fn new(name: &str, config: &TrainStageConfig) -> Result<Self, Error> {
        let bad = |msg: String| Error::Config {
            stage: name.to_string(),
            msg,
        };
        config.train.validate().map_err(|e| bad(e.to_string()))?;
        if config.train.algo == Algo::LvrepSac && config.penalty.is_none() {
            return Err(bad(
                "`penalty` is missing: `lvrep_sac` trains on a penalty directory (or use `algo = \"bc\"` or `\"sac\"`)".into(),
            ));
        }
        Ok(TrainStage {
            name: name.to_string(),
            config: config.clone(),
        })
    }

    /// The penalty, when the algorithm reads one (`bc` and `sac` do not).
    fn penalty(&self) -> Option<&PenaltyRef> {
        self.config
            .penalty
            .as_ref()
            .filter(|_| self.config.train.algo == Algo::LvrepSac)
    }

    /// The penalty directory, when the algorithm reads one.
    fn penalty_dir(&self, ctx: &Context<'_>) -> Result<Option<PathBuf>, Error> {
        self.penalty()
            .map(|p| p.locate(ctx, &self.name, None))
            .transpose()
    }
}

/// The files of a penalty directory the stage reads.
fn penalty_files(dir: &Path) -> Vec<PathBuf> {
    [FACTOR_FILE, PENALTY_REPORT, MODEL_CONFIG, MODEL_WEIGHTS]
        .iter()
        .map(|f| dir.join(f))
        .collect()
}

impl Stage for TrainStage {
    fn kind(&self) -> &'static str {
        "train"
    }

    fn key_config(&self) -> serde_json::Value {
        serde_json::json!({
            "train": self.config.train,
            "data": self.config.data.key_word("file"),
            "penalty": self.penalty().map_or("none", |p| p.key_word("directory")),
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
        if let Some(d) = self.penalty().and_then(PenaltyRef::path) {
            v.extend(penalty_files(d));
        }
        v
    }

    fn upstream(&self) -> Vec<String> {
        let penalty = self.penalty().and_then(PenaltyRef::upstream);
        self.config
            .data
            .upstream()
            .into_iter()
            .chain(penalty)
            .map(String::from)
            .collect()
    }

    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error> {
        let data_path = self.config.data.dataset(ctx, &self.name)?;
        let (meta, data) = crate::dataset::parquet::load(&data_path)?;
        let loaded = match self.penalty_dir(ctx)? {
            Some(dir) => {
                let (penalty, model) = super::penalty::load_dir(&dir)?;
                model.check_dims(&data_path.display().to_string(), data.obs_dim, data.act_dim)?;
                Some((model, penalty))
            }
            None => None,
        };
        let inputs = Inputs {
            data: &data,
            meta: &meta,
            lvrep: loaded.as_ref().map(|(m, p)| (m, p)),
        };
        let out = crate::policy::train::train(&inputs, &self.config.train, ctx.progress)?;
        write_outputs(ctx.out_dir, &out, &self.config.train)
    }
}

/// Checks that `model_dir` holds the model the penalty directory was
/// computed with (the same weights file), for `lvrep train --model`.
pub fn check_model(model_dir: &Path, penalty_dir: &Path) -> Result<(), Error> {
    let read = |p: PathBuf| std::fs::read(&p).map_err(|e| Error::Io(crate::io::Error::io(&p, e)));
    let given = read(model_dir.join(MODEL_WEIGHTS))?;
    let used = read(penalty_dir.join(MODEL_WEIGHTS))?;
    if given != used {
        return Err(Error::Config {
            stage: "train".into(),
            msg: format!(
                "the penalty in {} was computed with another model than {} (its {MODEL_WEIGHTS} differs)",
                penalty_dir.display(),
                model_dir.display()
            ),
        });
    }
    // The model must also load.
    LatentModel::load(model_dir)?;
    Ok(())
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::Io(crate::io::Error::io(path, e))
}

fn write_outputs(
    dir: &Path,
    out: &TrainOutput,
    config: &TrainConfig,
) -> Result<serde_json::Value, Error> {
    // The policy files at the top of the output, so `--out DIR` is a policy
    // directory (the output is a temporary directory until the stage ends).
    crate::policy::format::write_into(dir, &out.last.config, &out.last.tensors)?;
    if let Some(b) = &out.best {
        crate::policy::format::save(&dir.join(BEST_DIR), &b.config, &b.tensors)?;
    }
    let report = TrainReport {
        algo: config.algo,
        steps: config.steps,
        updates_per_second: out.updates_per_second,
        last: (&out.last).into(),
        best: out.best.as_ref().map(Summary::from),
        curve: &out.curve,
        config,
    };
    super::write_json(&dir.join(REPORT_FILE), &report)?;
    let csv = curve_csv(&out.curve);
    std::fs::write(dir.join(CURVE_FILE), csv).map_err(io_err(&dir.join(CURVE_FILE)))?;
    let evals: Vec<(f64, f64)> = out
        .curve
        .iter()
        .filter_map(|r| {
            r.eval
                .map(|e| (r.step as f64, e.normalized_score.unwrap_or(e.return_mean)))
        })
        .collect();
    let scored = out
        .curve
        .iter()
        .any(|r| r.eval.is_some_and(|e| e.normalized_score.is_some()));
    let loss: Vec<(f64, f64)> = out.curve.iter().map(|r| (r.step as f64, r.loss)).collect();
    let (series, y) = if evals.is_empty() {
        (vec![("loss", loss)], "loss")
    } else {
        (
            vec![(if scored { "normalised score" } else { "return" }, evals)],
            if scored {
                "D4RL normalised score"
            } else {
                "return"
            },
        )
    };
    if let Ok(svg) = crate::report::plot::lines_svg(&series, "learning curve", "gradient step", y) {
        let p = dir.join(PLOT_FILE);
        std::fs::write(&p, svg).map_err(io_err(&p))?;
    }
    Ok(serde_json::json!({
        "algo": config.algo,
        "steps": config.steps,
        "updates_per_second": out.updates_per_second,
        "last": report.last,
        "best": report.best,
    }))
}

/// The curve as CSV: one row per logged step, empty cells where a value
/// does not apply.
fn curve_csv(curve: &[CurveRow]) -> String {
    let mut s = String::from(
        "step,seconds,loss,actor_loss,alpha,q_mean,b_data,b_policy,latent_elbo,awr_share,eval_return,eval_return_std,eval_score\n",
    );
    let f = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
    for r in curve {
        let e = r.eval;
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.step,
            r.seconds,
            r.loss,
            f(r.actor_loss),
            f(r.alpha),
            f(r.q_mean),
            f(r.b_data),
            f(r.b_policy),
            f(r.latent_elbo),
            f(r.awr_share),
            f(e.map(|e| e.return_mean)),
            f(e.map(|e| e.return_std)),
            f(e.and_then(|e| e.normalized_score)),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sac_needs_a_penalty_and_unknown_keys_are_refused() {
        let t: toml::Table = toml::from_str("data = \"d.parquet\"\n").unwrap();
        let e = TrainStage::from_toml("t", &t).err().unwrap().to_string();
        assert!(e.contains("`penalty` is missing"), "{e}");
        let t: toml::Table =
            toml::from_str("data = \"d.parquet\"\n[train]\nalgo = \"bc\"\n").unwrap();
        assert!(TrainStage::from_toml("t", &t).is_ok());
        let t: toml::Table =
            toml::from_str("data = \"d.parquet\"\n[train]\nalgo = \"bc\"\nstepz = 3\n").unwrap();
        let e = TrainStage::from_toml("t", &t).err().unwrap().to_string();
        assert!(e.contains("stepz"), "{e}");
    }
}
