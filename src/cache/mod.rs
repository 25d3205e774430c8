//! The stage cache: a content-addressed store of stage outputs under
//! `<cache>/<key>/`, where the key ([`key`]) is made from everything that
//! determines the output and nothing else. Entries are written in a
//! temporary directory and renamed into place only when complete; a lock per
//! entry lets several lvrep processes share one cache ([`store`], [`lock`]).
//! The cache knows nothing of stages or pipelines: the runner in
//! `crate::pipeline` feeds it key components and outputs.
//!
//! Layout of a cache directory:
//! ```text
//! <cache>/<key>/            finished entries (stage outputs, summary.json, record.json)
//! <cache>/tmp/              entries being written (<key>.<pid>.<random>)
//! <cache>/locks/<key>.lock  per-entry locks
//! <cache>/last/<pipeline>/<stage>.json   key components of the last run, for --explain
//! <cache>/hashes.json       memo of input content hashes by (path, size, mtime)
//! ```

pub mod key;
pub mod lock;
pub mod store;

pub use key::{InputHash, KeyParts, UpstreamKey, canonical_json, explain};
pub use lock::EntryLock;
pub use store::{Cache, Lookup, Pending, Record};

use std::path::{Path, PathBuf};

/// What went wrong in the cache. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An external input of a stage cannot be read (the user's file).
    #[error("input {}: {source}", path.display())]
    Input {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Reading or writing the cache itself failed.
    #[error("cache {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file the cache wrote does not parse back (or a value does not
    /// serialise).
    #[error("cache {}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn input(path: &Path, source: std::io::Error) -> Self {
        Error::Input {
            path: path.to_path_buf(),
            source,
        }
    }

    /// True when the error is the user's input's fault (a missing or
    /// unreadable input file) rather than the cache's or the system's.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Input { source, .. } => crate::io::is_bad_input_kind(source.kind()),
            Error::Io { .. } | Error::Json { .. } => false,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
