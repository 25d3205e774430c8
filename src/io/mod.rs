//! Readers and writers of file formats: MCAP messages, HDF5 arrays, Parquet
//! tables. This layer turns bytes into typed values and Arrow columns and
//! knows nothing of reinforcement learning; `dataset` gives them meaning.

pub mod cdr;
pub mod cdr_write;
pub mod hdf5;
pub mod json;
pub mod mcap;
pub mod mcap_write;
pub mod parquet;
pub mod protobuf;
pub mod ros2msg;
pub mod tensors;
pub mod value;

pub use value::Value;

use std::path::{Path, PathBuf};

/// What went wrong reading or writing a file. Every variant names the file;
/// `Invalid` also names the place in it (topic, key, message index or row).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file's content is not what its format promises.
    #[error("{}: {msg}", path.display())]
    Invalid { path: PathBuf, msg: String },
    /// A message or schema that does not decode (no file context yet: the
    /// MCAP reader adds it).
    #[error("{0}")]
    Decode(String),
    #[error("{}: writing Parquet: {source}", path.display())]
    Parquet {
        path: PathBuf,
        #[source]
        source: ::parquet::errors::ParquetError,
    },
    #[error("{}: Arrow: {source}", path.display())]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
}

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub fn invalid(path: &Path, msg: impl Into<String>) -> Self {
        Error::Invalid {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }

    /// True when the error is the input's fault rather than ours or the
    /// system's (a missing file counts as input; a failing disk does not).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Io { source, .. } => is_bad_input_kind(source.kind()),
            Error::Invalid { .. } | Error::Decode(_) => true,
            Error::Parquet { .. } | Error::Arrow { .. } => false,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// True for the I/O failures that are the input's fault: a path that is
/// missing, of the wrong kind or not readable, or a file cut short or not
/// what it claims (a failing disk or a full one is not). Every module's
/// `is_bad_input` asks this of its I/O errors.
pub fn is_bad_input_kind(kind: std::io::ErrorKind) -> bool {
    use std::io::ErrorKind::*;
    matches!(
        kind,
        NotFound | InvalidData | UnexpectedEof | IsADirectory | NotADirectory | PermissionDenied
    )
}

/// Creates the directory `dir` holding `files` (name, bytes): written into
/// a temporary directory beside it, then renamed, so `dir` appears whole or
/// not at all (an existing non-empty `dir` makes the rename fail). The
/// error names the path that failed.
pub fn create_dir_atomic(
    dir: &Path,
    files: &[(&str, &[u8])],
) -> std::result::Result<(), (PathBuf, std::io::Error)> {
    let parent = parent_dir(dir);
    let at = |p: &Path| {
        let p = p.to_path_buf();
        move |e| (p, e)
    };
    std::fs::create_dir_all(parent).map_err(at(parent))?;
    let tmp = tempfile::Builder::new()
        .prefix(".lvrep-tmp-")
        // 0777 before the umask, as `mkdir` makes it (not a temp dir's 0700).
        .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o777))
        .tempdir_in(parent)
        .map_err(at(parent))?;
    for (name, bytes) in files {
        write_atomic(&tmp.path().join(name), bytes)?;
    }
    let staged = tmp.keep();
    std::fs::rename(&staged, dir).map_err(|e| {
        let _ = std::fs::remove_dir_all(&staged);
        (dir.to_path_buf(), e)
    })
}

/// The directory `path` is in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A new temporary file (mode 0666 before the umask) in the directory of
/// `path`, made if missing, to be renamed to `path` once complete; dropped,
/// it removes itself. The error names the directory.
pub fn temp_file_beside(
    path: &Path,
    suffix: &str,
) -> std::result::Result<tempfile::NamedTempFile, (PathBuf, std::io::Error)> {
    let dir = parent_dir(path);
    let at = |e| (dir.to_path_buf(), e);
    std::fs::create_dir_all(dir).map_err(at)?;
    tempfile::Builder::new()
        .prefix(".lvrep-tmp-")
        .suffix(suffix)
        .permissions(world_readable())
        .tempfile_in(dir)
        .map_err(at)
}

/// Writes `bytes` to `path` through a temporary file in the same directory
/// (mode 0666 before the umask, fsynced, then renamed), so a reader sees
/// the old file or the new one, never a mix. The error names the path that
/// failed (the directory, the temporary file or `path`).
pub fn write_atomic(
    path: &Path,
    bytes: &[u8],
) -> std::result::Result<(), (PathBuf, std::io::Error)> {
    use std::io::Write;
    let at = |p: &Path| {
        let p = p.to_path_buf();
        move |e| (p, e)
    };
    let mut tmp = temp_file_beside(path, "")?;
    tmp.write_all(bytes).map_err(at(tmp.path()))?;
    tmp.as_file().sync_all().map_err(at(tmp.path()))?;
    tmp.persist(path)
        .map_err(|e| (path.to_path_buf(), e.error))?;
    Ok(())
}

/// Mode 0666 before the umask, as for any file a program creates: an output
/// written to a temporary file and renamed would otherwise keep the
/// temporary file's private 0600. (lvrep is built for Linux, where MuJoCo's
/// library is.)
pub fn world_readable() -> std::fs::Permissions {
    use std::os::unix::fs::PermissionsExt;
    std::fs::Permissions::from_mode(0o666)
}
