//! The `evaluate` stage: a policy's deterministic return over N seeded
//! episodes, as `evaluate.json` ([`crate::sim::evaluate::EvalReport`]) and
//! `returns.svg` (the return histogram, which the pipeline report shows).
//!
//! ```toml
//! [stages.eval]
//! kind = "evaluate"
//! env = "Hopper-v5"
//! policy = "random"            # or a policy directory, or { stage = "train" }
//! episodes = 10                # default 10
//! seed = 0                     # default: the pipeline seed
//! ```
//! The key holds the environment, episodes, seed and where the policy comes
//! from; the policy's content enters as the hashes of its two files (a
//! directory) or as the upstream stage's key, never as a path.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Context, Error, Stage};
use crate::env::EnvId;
use crate::policy::{Policy, PolicySource, format};
use crate::sim::evaluate::{DEFAULT_EPISODES, EvalReport, EvaluateSpec};

/// The report file inside the stage output.
pub const REPORT_FILE: &str = "evaluate.json";
/// The return histogram inside the stage output.
pub const PLOT_FILE: &str = "returns.svg";

/// Where the policy comes from, as a pipeline file says it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PolicyRef {
    /// `random`, or a policy directory relative to the pipeline file.
    Named(String),
    /// The output of an upstream stage (its directory, or its `policy/`).
    Stage { stage: String },
}

impl PolicyRef {
    /// The random policy or a directory (for `Named`).
    fn source(&self) -> Option<PolicySource> {
        match self {
            PolicyRef::Named(s) => s.parse().ok(),
            PolicyRef::Stage { .. } => None,
        }
    }
}

/// The stage's config, as written in a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateConfig {
    pub env: String,
    pub policy: PolicyRef,
    #[serde(default = "default_episodes")]
    pub episodes: u64,
    /// Default: the pipeline's seed.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_episodes() -> u64 {
    DEFAULT_EPISODES
}

pub struct EvaluateStage {
    pub name: String,
    env: EnvId,
    policy: PolicyRef,
    episodes: u64,
    seed: u64,
}

impl EvaluateStage {
    /// From a `[stages.NAME]` table; `seed` is the pipeline's.
    pub fn from_toml(name: &str, table: &toml::Table, seed: u64) -> Result<Self, Error> {
        let config: EvaluateConfig = super::parse_table(name, table)?;
        Self::new(name, &config, seed)
    }

    /// From a resolved config; the stand-alone `lvrep evaluate` builds one
    /// this way.
    pub fn new(name: &str, config: &EvaluateConfig, default_seed: u64) -> Result<Self, Error> {
        let bad = |msg: String| Error::Config {
            stage: name.to_string(),
            msg,
        };
        let env: EnvId = config.env.parse().map_err(|e| bad(format!("{e}")))?;
        if config.episodes == 0 {
            return Err(bad("`episodes` must be at least 1".into()));
        }
        match &config.policy {
            PolicyRef::Named(s) if s.is_empty() => {
                return Err(bad(
                    "`policy` is empty (use \"random\", a policy directory or { stage = \"NAME\" })"
                        .into(),
                ));
            }
            PolicyRef::Stage { stage } if stage.is_empty() => {
                return Err(bad("`policy.stage` is empty".into()));
            }
            _ => {}
        }
        Ok(EvaluateStage {
            name: name.to_string(),
            env,
            policy: config.policy.clone(),
            episodes: config.episodes,
            seed: config.seed.unwrap_or(default_seed),
        })
    }

    /// The policy directory named in the config, if it names one.
    fn policy_dir(&self) -> Option<PathBuf> {
        match self.policy.source() {
            Some(PolicySource::Dir(d)) => Some(d),
            _ => None,
        }
    }
}

impl Stage for EvaluateStage {
    fn kind(&self) -> &'static str {
        "evaluate"
    }

    fn key_config(&self) -> serde_json::Value {
        let policy = match (&self.policy, self.policy.source()) {
            (_, Some(PolicySource::Random)) => serde_json::json!("random"),
            (PolicyRef::Stage { .. }, _) => serde_json::json!("upstream"),
            _ => serde_json::json!("directory"),
        };
        serde_json::json!({
            "env": self.env.name(),
            "episodes": self.episodes,
            "seed": self.seed,
            "policy": policy,
        })
    }

    fn external_inputs(&self) -> Vec<PathBuf> {
        // Exactly the two files of the format, so a note or a plot saved
        // beside them does not make the stage dirty.
        self.policy_dir()
            .map(|d| vec![d.join(format::CONFIG_FILE), d.join(format::WEIGHTS_FILE)])
            .unwrap_or_default()
    }

    fn upstream(&self) -> Vec<String> {
        match &self.policy {
            PolicyRef::Stage { stage } => vec![stage.clone()],
            PolicyRef::Named(_) => vec![],
        }
    }

    fn run(&self, ctx: &Context<'_>) -> Result<serde_json::Value, Error> {
        let source = match (&self.policy, self.policy.source()) {
            (PolicyRef::Stage { stage }, _) => {
                let dir = ctx.upstream_dir(&self.name, stage)?;
                PolicySource::Dir(crate::policy::policy_dir_in(dir))
            }
            (_, Some(PolicySource::Dir(d))) => PolicySource::Dir(super::resolve(ctx.root, &d)),
            (_, Some(PolicySource::Random)) | (_, None) => PolicySource::Random,
        };
        let env = crate::sim::env_spec(self.env)?;
        let policy = Policy::load(&source, &crate::sim::target(&env))?;
        let spec = EvaluateSpec {
            env: self.env,
            episodes: self.episodes,
            seed: self.seed,
        };
        let report = crate::sim::evaluate::evaluate(&spec, &policy, ctx.progress)?;
        write_outputs(ctx.out_dir, &report)?;
        serde_json::to_value(&report).map_err(|e| Error::Config {
            stage: self.name.clone(),
            msg: format!("cannot encode the report: {e}"),
        })
    }
}

/// `evaluate.json` and `returns.svg` into `dir`.
pub fn write_outputs(dir: &Path, report: &EvalReport) -> Result<(), Error> {
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |e| Error::Io(crate::io::Error::io(&p, e))
    };
    let json = dir.join(REPORT_FILE);
    std::fs::write(&json, report.to_json()).map_err(io(&json))?;
    let title = format!(
        "{}: return over {} episodes (seed {})",
        report.env, report.episodes, report.seed
    );
    let svg = crate::report::plot::histogram_svg(
        &report.returns,
        Some(report.ret.mean),
        &title,
        "episode return (red: mean)",
    );
    // A plot needs one finite return; without one there is nothing to draw,
    // and the JSON still says what happened.
    if let Ok(svg) = svg {
        let p = dir.join(PLOT_FILE);
        std::fs::write(&p, svg).map_err(io(&p))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn config_defaults_and_errors() {
        let s =
            EvaluateStage::from_toml("e", &table("env = \"Hopper-v5\"\npolicy = \"random\"\n"), 7)
                .unwrap();
        assert_eq!(
            s.key_config(),
            serde_json::json!({"env": "Hopper-v5", "episodes": 10, "seed": 7, "policy": "random"})
        );
        assert!(s.external_inputs().is_empty() && s.upstream().is_empty());

        let s = EvaluateStage::from_toml(
            "e",
            &table("env = \"Ant-v5\"\npolicy = \"runs/p\"\nseed = 3\nepisodes = 2\n"),
            7,
        )
        .unwrap();
        assert_eq!(s.key_config()["policy"], "directory");
        assert_eq!(s.key_config()["seed"], 3);
        assert_eq!(
            s.external_inputs(),
            [
                PathBuf::from("runs/p/config.json"),
                PathBuf::from("runs/p/actor.safetensors")
            ]
        );

        let s = EvaluateStage::from_toml(
            "e",
            &table("env = \"Ant-v5\"\npolicy = { stage = \"train\" }\n"),
            0,
        )
        .unwrap();
        assert_eq!(s.upstream(), ["train"]);
        assert_eq!(s.key_config()["policy"], "upstream");

        for (text, want) in [
            (
                "env = \"Hopper-v4\"\npolicy = \"random\"\n",
                "unknown environment 'Hopper-v4'",
            ),
            ("env = \"Hopper-v5\"\n", "missing field `policy`"),
            (
                "env = \"Hopper-v5\"\npolicy = \"random\"\nepisode = 3\n",
                "unknown field `episode`",
            ),
            (
                "env = \"Hopper-v5\"\npolicy = \"random\"\nepisodes = 0\n",
                "at least 1",
            ),
            ("env = \"Hopper-v5\"\npolicy = \"\"\n", "`policy` is empty"),
        ] {
            let err = EvaluateStage::from_toml("e", &table(text), 0)
                .err()
                .unwrap_or_else(|| panic!("{text} was accepted"));
            assert!(err.to_string().contains(want), "{text}: {err}");
            assert!(err.is_bad_input());
        }
    }
}
