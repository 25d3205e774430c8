//! The `ingest` stage: logs into `dataset.parquet`, plus `ingest.json` (what
//! was read and dropped) and `inspect.json` (the dataset's statistics).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Context, Error, Stage};
use crate::dataset::ReadOptions;
use crate::dataset::ingest::{Format, IngestSpec};
use crate::dataset::mcap_transition::DEFAULT_TOPIC;

/// The file name of the dataset inside the stage output.
pub const DATASET_FILE: &str = "dataset.parquet";

/// The stage's config, as written in a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestConfig {
    /// Input files, relative to the pipeline file's directory.
    pub inputs: Vec<PathBuf>,
    /// auto, mcap, d4rl, minari, parquet.
    #[serde(default)]
    pub format: Format,
    /// Stream-layout mapping for MCAP inputs.
    #[serde(default)]
    pub mapping: Option<PathBuf>,
    /// The MCAP transition topic.
    #[serde(default = "default_topic")]
    pub topic: String,
    #[serde(default)]
    pub drop_nonfinite: bool,
    /// Environment id to record, overriding the sources.
    #[serde(default)]
    pub env: Option<String>,
}

fn default_topic() -> String {
    DEFAULT_TOPIC.to_string()
}

pub struct IngestStage {
    pub name: String,
    pub config: IngestConfig,
    pub root: PathBuf,
}

impl IngestStage {
    pub fn from_toml(name: &str, table: &toml::Table, root: &Path) -> Result<Self, Error> {
        let config: IngestConfig = super::parse_table(name, table)?;
        if config.inputs.is_empty() {
            return Err(Error::Config {
                stage: name.to_string(),
                msg: "`inputs` is empty".into(),
            });
        }
        Ok(IngestStage {
            name: name.to_string(),
            config,
            root: root.to_path_buf(),
        })
    }

    fn resolve(&self, p: &Path) -> PathBuf {
        self.root.join(p)
    }
}

impl Stage for IngestStage {
    fn kind(&self) -> &'static str {
        "ingest"
    }

    fn key_config(&self) -> serde_json::Value {
        // Input and mapping paths are left out: their content is hashed.
        serde_json::json!({
            "format": self.config.format,
            "mapping": self.config.mapping.is_some(),
            "topic": self.config.topic,
            "drop_nonfinite": self.config.drop_nonfinite,
            "env": self.config.env,
        })
    }

    fn external_inputs(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = self.config.inputs.iter().map(|p| self.resolve(p)).collect();
        v.extend(self.config.mapping.iter().map(|p| self.resolve(p)));
        v
    }

    fn upstream(&self) -> Vec<String> {
        vec![]
    }

    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error> {
        let spec = IngestSpec {
            inputs: self.config.inputs.iter().map(|p| self.resolve(p)).collect(),
            format: self.config.format,
            mapping: self.config.mapping.as_ref().map(|p| self.resolve(p)),
            read: ReadOptions {
                drop_nonfinite: self.config.drop_nonfinite,
                topic: Some(self.config.topic.clone()),
            },
            env: self.config.env.clone(),
        };
        let out = ctx.out_dir.join(DATASET_FILE);
        let report = crate::dataset::ingest::ingest(&spec, &out, ctx.progress)?;
        let inspection = crate::dataset::inspect::inspect(&out)?;
        super::write_json(&ctx.out_dir.join("ingest.json"), &report)?;
        super::write_json(&ctx.out_dir.join("inspect.json"), &inspection)?;
        Ok(serde_json::json!({
            "dataset": DATASET_FILE,
            "transitions": report.meta.transitions,
            "episodes": report.meta.episodes,
            "obs_dim": report.meta.obs_dim,
            "act_dim": report.meta.act_dim,
            "env": report.meta.env,
            "dropped": report.dropped,
            "inputs": report.inputs,
            "inspection": inspection,
        }))
    }
}
