//! Stages: one file a stage. A stage reads its inputs (files outside the
//! cache, or the outputs of upstream stages), calls the library, and writes
//! its outputs into a fresh directory that the cache then moves into place.
//! The pipeline runner and the stand-alone commands both go through
//! [`Stage`], so a stage behaves the same either way.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::progress::Progress;

/// Errors of a stage run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Dataset(#[from] crate::dataset::Error),
    #[error(transparent)]
    Io(#[from] crate::io::Error),
    #[error(transparent)]
    Model(#[from] crate::model::Error),
    #[error(transparent)]
    Penalty(#[from] crate::penalty::Error),
    #[error(transparent)]
    Policy(#[from] crate::policy::Error),
    #[error(transparent)]
    Sim(#[from] crate::sim::Error),
    #[error(transparent)]
    Train(#[from] crate::policy::train::Error),
    /// The stage's config is wrong (unknown key, bad value).
    #[error("stage `{stage}`: {msg}")]
    Config { stage: String, msg: String },
    /// An upstream output the stage needs is missing.
    #[error("stage `{stage}`: {msg}")]
    Missing { stage: String, msg: String },
}

impl Error {
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Dataset(e) => e.is_bad_input(),
            Error::Io(e) => e.is_bad_input(),
            Error::Model(e) => e.is_bad_input(),
            Error::Penalty(e) => e.is_bad_input(),
            Error::Policy(e) => e.is_bad_input(),
            Error::Sim(e) => e.is_bad_input(),
            Error::Train(e) => e.is_bad_input(),
            Error::Config { .. } | Error::Missing { .. } => true,
        }
    }
}

/// What a stage is given when it runs.
pub struct Context<'a> {
    /// An empty directory for the stage's outputs (a temporary directory
    /// inside the cache; renamed into place only when `run` succeeds).
    pub out_dir: &'a Path,
    /// Output directories of the upstream stages, by stage name.
    pub upstream: &'a BTreeMap<String, PathBuf>,
    /// Where relative paths in the config are resolved (the pipeline file's
    /// project root, or the working directory for a stand-alone command).
    pub root: &'a Path,
    pub progress: &'a dyn Progress,
}

impl Context<'_> {
    /// The output directory of upstream stage `upstream`, for a run of
    /// stage `stage` (named in the error when it is missing).
    pub fn upstream_dir(&self, stage: &str, upstream: &str) -> Result<&Path, Error> {
        self.upstream
            .get(upstream)
            .map(PathBuf::as_path)
            .ok_or_else(|| Error::Missing {
                stage: stage.to_string(),
                msg: format!("upstream stage `{upstream}` has no output"),
            })
    }
}

/// A stage: a pure function of its config, its inputs' content and the
/// lvrep version, so its output can be cached under a key made of those.
pub trait Stage: Send + Sync {
    /// The stage kind (`ingest`, `fit`, ...), part of the cache key.
    fn kind(&self) -> &'static str;
    /// The revision of what the stage writes, part of the cache key: 1 until
    /// a change alters the stage's output for the same config and inputs (a
    /// fix, a new field in its files). That change overrides this with the
    /// next number, so that entries an earlier build cached are computed
    /// again rather than served in their old form.
    fn revision(&self) -> u32 {
        1
    }
    /// The resolved config values the stage reads, defaults filled in, as
    /// JSON. Paths of external inputs are left out (their content is hashed
    /// instead), so a moved project keeps its cache.
    fn key_config(&self) -> serde_json::Value;
    /// Files outside the cache the stage reads, relative to `root` or absolute.
    fn external_inputs(&self) -> Vec<PathBuf>;
    /// Names of the upstream stages whose outputs the stage reads.
    fn upstream(&self) -> Vec<String>;
    /// Runs the stage. Returns a JSON summary (metrics a report can show),
    /// which is also stored as `summary.json` in the output.
    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error>;
}

pub mod evaluate;
pub mod fit;
pub mod ingest;
pub mod penalty;
pub mod train;

/// Builds a stage of the given kind from its pipeline table: the factory
/// `lvrep run` hands to the pipeline runner.
pub fn build(
    kind: &str,
    name: &str,
    table: &toml::Table,
    env: &crate::pipeline::StageEnv,
) -> Result<Box<dyn Stage>, Error> {
    match kind {
        "ingest" => Ok(Box::new(ingest::IngestStage::from_toml(
            name, table, &env.root,
        )?)),
        "evaluate" => Ok(Box::new(evaluate::EvaluateStage::from_toml(
            name, table, env.seed,
        )?)),
        "fit" => Ok(Box::new(fit::FitStage::from_toml(
            name,
            &with_root_seed(table, "model", env.seed),
        )?)),
        "penalty" => Ok(Box::new(penalty::PenaltyStage::from_toml(
            name,
            &with_root_seed(table, "penalty", env.seed),
        )?)),
        "train" => Ok(Box::new(train::TrainStage::from_toml(
            name,
            &with_root_seed(table, "train", env.seed),
        )?)),
        other => Err(Error::Config {
            stage: name.to_string(),
            msg: format!("unknown stage kind `{other}` (ingest, fit, penalty, train, evaluate)"),
        }),
    }
}

/// The stage table with `seed` of its `sub` table (`[stages.NAME.model]`,
/// …) set to the pipeline's root seed when the file leaves it out, so one
/// `[pipeline] seed` reseeds every stage that draws random numbers. A `sub`
/// that is not a table is left for the config parser to refuse.
fn with_root_seed(table: &toml::Table, sub: &str, seed: u64) -> toml::Table {
    let mut t = table.clone();
    let entry = t
        .entry(sub.to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(s) = entry {
        s.entry("seed".to_string())
            .or_insert(toml::Value::Integer(seed as i64));
    }
    t
}

/// A stage's `[stages.NAME]` table as its config type (unknown keys are
/// errors, if the type says so), with the stage named in the error.
pub fn parse_table<T: serde::de::DeserializeOwned>(
    name: &str,
    table: &toml::Table,
) -> Result<T, Error> {
    table
        .clone()
        .try_into()
        .map_err(|e: toml::de::Error| Error::Config {
            stage: name.to_string(),
            msg: e.message().to_string(),
        })
}

/// An input of a stage as a pipeline file names it: a path (a file or a
/// directory, relative to the pipeline file) or an upstream stage's output
/// (`{ stage = "NAME" }`). Only the content enters the cache key, never
/// the path.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum InputRef {
    Path(PathBuf),
    Stage { stage: String },
}

impl InputRef {
    /// The path it names, if it names one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            InputRef::Path(p) => Some(p),
            InputRef::Stage { .. } => None,
        }
    }

    /// The upstream stage it names, if it names one.
    pub fn upstream(&self) -> Option<&str> {
        match self {
            InputRef::Stage { stage } => Some(stage),
            InputRef::Path(_) => None,
        }
    }

    /// What the key records of it: `path_word` (`file`, `directory`) or
    /// `upstream`.
    pub fn key_word(&self, path_word: &'static str) -> &'static str {
        match self {
            InputRef::Path(_) => path_word,
            InputRef::Stage { .. } => "upstream",
        }
    }

    /// Where it is for a run of stage `stage`: the path under the root, or
    /// the upstream output directory (joined with `in_output`, the file the
    /// upstream stage writes, when given).
    pub fn locate(
        &self,
        ctx: &Context<'_>,
        stage: &str,
        in_output: Option<&str>,
    ) -> Result<PathBuf, Error> {
        match self {
            InputRef::Path(p) => Ok(resolve(ctx.root, p)),
            InputRef::Stage { stage: up } => {
                let dir = ctx.upstream_dir(stage, up)?;
                Ok(in_output.map_or_else(|| dir.to_path_buf(), |f| dir.join(f)))
            }
        }
    }
}

/// A config path as given, or under `root` when relative.
pub fn resolve(root: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        root.join(p)
    }
}

/// Writes a value as pretty JSON into a stage output.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::Config {
        stage: path.display().to_string(),
        msg: format!("cannot encode JSON: {e}"),
    })?;
    std::fs::write(path, text).map_err(|e| Error::Io(crate::io::Error::io(path, e)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::StageEnv;

    fn key(kind: &str, toml_text: &str, seed: u64) -> serde_json::Value {
        let table: toml::Table = toml::from_str(toml_text).unwrap();
        let env = StageEnv {
            root: PathBuf::from("."),
            seed,
        };
        build(kind, "s", &table, &env).unwrap().key_config()
    }

    /// The pipeline's seed reaches every stage that draws random numbers
    /// unless the stage names its own.
    #[test]
    fn the_root_seed_seeds_fit_penalty_and_train() {
        let fit = key("fit", "data = \"d.parquet\"\n", 7);
        assert_eq!(fit["model"]["seed"], 7);
        let fit = key("fit", "data = \"d.parquet\"\n[model]\nseed = 3\n", 7);
        assert_eq!(fit["model"]["seed"], 3);
        let p = key("penalty", "data = \"d.parquet\"\nmodel = \"m\"\n", 9);
        assert_eq!(p["penalty"]["seed"], 9);
        let t = key(
            "train",
            "data = \"d.parquet\"\npenalty = \"p\"\n[train]\nsteps = 5\n",
            11,
        );
        assert_eq!(
            (t["train"]["seed"].clone(), t["train"]["steps"].clone()),
            (11.into(), 5.into())
        );
    }
}
