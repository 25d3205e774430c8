//! Pipelines: a TOML file naming stages with their full config
//! ([`spec`]), ordered by their upstream dependencies and run through the
//! stage cache so only what is dirty runs ([`runner`]). The runner drives
//! [`crate::stages::Stage`] values only; which kinds exist is the caller's
//! business (the CLI passes a [`Factory`]), so this module never names a
//! concrete stage.

pub mod runner;
pub mod spec;

pub use runner::{
    Event, Factory, Plan, PlannedStage, RunOptions, StageEnv, StageJob, StageOutcome, plan, run,
    run_stage,
};
pub use spec::{Spec, StageSpec, load, parse};

use std::path::{Path, PathBuf};

/// What went wrong loading or running a pipeline. Spec errors name the
/// file, and the stage where there is one.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    /// The spec is wrong outside any one stage (unknown key in `[pipeline]`).
    #[error("{}: {msg}", path.display())]
    Spec { path: PathBuf, msg: String },
    /// One stage's entry in the spec is wrong (no `kind`, unknown upstream).
    #[error("{}: stage `{stage}`: {msg}", path.display())]
    StageSpec {
        path: PathBuf,
        stage: String,
        msg: String,
    },
    /// The stage factory refused a stage's config (unknown kind or key, bad
    /// value).
    #[error("{}: {}", path.display(), with_stage(stage, source))]
    Factory {
        path: PathBuf,
        stage: String,
        #[source]
        source: crate::stages::Error,
    },
    #[error("{}: dependency cycle: {}", path.display(), cycle.join(" → "))]
    Cycle { path: PathBuf, cycle: Vec<String> },
    /// A stage named as upstream was not run first (only reachable through
    /// [`run_stage`]; [`run`] orders stages so it cannot happen).
    #[error("stage `{stage}`: upstream stage `{upstream}` has no output yet")]
    MissingUpstream { stage: String, upstream: String },
    #[error("{}", match stage {
        Some(s) => format!("stage `{s}`: {source}"),
        None => source.to_string(),
    })]
    Cache {
        stage: Option<String>,
        #[source]
        source: crate::cache::Error,
    },
    /// The stage itself failed; its partial output was discarded.
    #[error("{}", with_stage(stage, source))]
    Run {
        stage: String,
        #[source]
        source: crate::stages::Error,
    },
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    /// True when the error is the user's input's fault (the spec, a config,
    /// an input file) rather than ours or the system's.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Read { source, .. } => crate::io::is_bad_input_kind(source.kind()),
            Error::Parse { .. }
            | Error::Spec { .. }
            | Error::StageSpec { .. }
            | Error::Cycle { .. }
            | Error::MissingUpstream { .. } => true,
            Error::Factory { source, .. } | Error::Run { source, .. } => source.is_bad_input(),
            Error::Cache { source, .. } => source.is_bad_input(),
            Error::Interrupted => false,
        }
    }

    /// True when the run stopped because the user interrupted it.
    pub fn is_interrupted(&self) -> bool {
        matches!(self, Error::Interrupted)
    }

    pub(crate) fn stage_spec(path: &Path, stage: &str, msg: impl Into<String>) -> Self {
        Error::StageSpec {
            path: path.to_path_buf(),
            stage: stage.to_string(),
            msg: msg.into(),
        }
    }
}

/// A stage error prefixed with the stage's name, unless the error already
/// starts with it (`stages::Error::Config` does), so it is not said twice.
fn with_stage(stage: &str, source: &crate::stages::Error) -> String {
    let msg = source.to_string();
    let prefix = format!("stage `{stage}`");
    if msg.starts_with(&prefix) {
        msg
    } else {
        format!("{prefix}: {msg}")
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
