//! The transition dataset: its schema (DESIGN.md 1.1), and the readers that
//! give RL meaning to what `io` decodes (MCAP transition and stream layouts,
//! D4RL and Minari HDF5, Parquet), and `ingest`, which turns inputs into one
//! normalised dataset file.

pub mod align;
pub mod d4rl;
pub mod ingest;
pub mod inspect;
pub mod mcap_log;
pub mod mcap_transition;
pub mod minari;
pub mod parquet;
pub mod schema;

pub use schema::{DatasetMeta, DropCounts, Row, Transitions};

use std::path::PathBuf;

/// Errors of the dataset layer.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Io(#[from] crate::io::Error),
    /// Input that is readable but wrong: names the file and the place.
    #[error("{}: {msg}", path.display())]
    Input { path: PathBuf, msg: String },
    #[error("{}: the mapping file: {msg}", path.display())]
    Mapping { path: PathBuf, msg: String },
    #[error("inspect: {0}")]
    Polars(#[from] polars::error::PolarsError),
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    pub fn input(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            msg: msg.into(),
        }
    }

    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Io(e) => e.is_bad_input(),
            Error::Input { .. } | Error::Mapping { .. } => true,
            Error::Polars(_) | Error::Interrupted => false,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What a reader made of one input file: transitions still carrying the
/// source's episode ids (not yet normalised) and the steps it dropped.
#[derive(Debug, Clone)]
pub struct Ingested {
    pub transitions: Transitions,
    pub dropped: DropCounts,
    /// The format name recorded in the dataset's `source` metadata.
    pub format: &'static str,
    /// The environment the source names, where it names one.
    pub env: Option<String>,
}

/// Options every reader honours.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Turn steps with NaN or infinite values into counted drops instead of
    /// an error.
    pub drop_nonfinite: bool,
    /// The MCAP transition topic (default `/lvrep/transition`).
    pub topic: Option<String>,
}

/// Records a step with a non-finite value: an error naming `place`, or a
/// counted drop with `--drop-nonfinite`. Returns whether to keep the row.
pub fn check_finite(
    row: &Row<'_>,
    opts: &ReadOptions,
    dropped: &mut DropCounts,
    path: &std::path::Path,
    place: impl FnOnce() -> String,
) -> Result<bool> {
    match row.nonfinite_field() {
        None => Ok(true),
        Some(_) if opts.drop_nonfinite => {
            *dropped.entry("nonfinite".into()).or_default() += 1;
            Ok(false)
        }
        Some(field) => Err(Error::input(
            path,
            format!(
                "{}: non-finite value in `{field}` (use --drop-nonfinite to drop such steps)",
                place()
            ),
        )),
    }
}
