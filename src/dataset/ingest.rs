//! `ingest`: inputs of any supported format into one normalised dataset.
//!
//! Plan, then write: every input is read and checked first (so bad input
//! fails before any output exists), then the concatenation, with episodes
//! renumbered across inputs, is written in one atomic Parquet write.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::schema::{Source, merge_drops};
use super::{DatasetMeta, DropCounts, Error, Ingested, ReadOptions, Result, Transitions};
use crate::progress::Progress;

/// Input formats. `Auto` offers each file to every reader in turn; each says
/// "not mine" from the first bytes (and, for HDF5, the root keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    #[default]
    Auto,
    /// MCAP; the transition layout, or the stream layout when a mapping is given.
    Mcap,
    D4rl,
    Minari,
    Parquet,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Format::Auto),
            "mcap" => Ok(Format::Mcap),
            "d4rl" => Ok(Format::D4rl),
            "minari" => Ok(Format::Minari),
            "parquet" => Ok(Format::Parquet),
            other => Err(format!(
                "unknown format `{other}` (auto, mcap, d4rl, minari, parquet)"
            )),
        }
    }
}

/// Everything `ingest` needs.
#[derive(Debug, Clone, Default)]
pub struct IngestSpec {
    pub inputs: Vec<PathBuf>,
    pub format: Format,
    /// A stream-layout mapping TOML for MCAP inputs.
    pub mapping: Option<PathBuf>,
    pub read: ReadOptions,
    /// Overrides the environment id the sources name (e.g. `Hopper-v5`).
    pub env: Option<String>,
}

/// What one input gave.
#[derive(Debug, Clone, Serialize)]
pub struct InputReport {
    pub path: String,
    pub format: String,
    pub transitions: u64,
    pub episodes: u64,
    pub dropped: DropCounts,
}

/// What `ingest` did.
#[derive(Debug, Clone, Serialize)]
pub struct IngestReport {
    pub out: String,
    pub meta: DatasetMeta,
    pub dropped: DropCounts,
    pub inputs: Vec<InputReport>,
}

fn detect(path: &Path) -> Result<Format> {
    if std::fs::metadata(path).is_ok_and(|m| m.is_dir()) {
        return Err(Error::input(path, "is a directory, not a dataset file"));
    }
    if crate::io::mcap::sniff(path) {
        return Ok(Format::Mcap);
    }
    if crate::io::parquet::sniff(path) {
        return Ok(Format::Parquet);
    }
    if super::d4rl::sniff(path) {
        return Ok(Format::D4rl);
    }
    if super::minari::sniff(path) {
        return Ok(Format::Minari);
    }
    // An HDF5 file neither reader claims (a key missing, a damaged file):
    // the D4RL reader's error says what is wrong better than "unknown".
    if crate::io::hdf5::has_magic(path) {
        return Ok(Format::D4rl);
    }
    // Let a missing or unreadable file report itself as such.
    std::fs::File::open(path).map_err(|e| crate::io::Error::io(path, e))?;
    Err(Error::input(
        path,
        "not a recognised dataset (MCAP, D4RL HDF5 with `observations` and `actions`, Minari `main_data.hdf5`, or lvrep Parquet); use --format to say which",
    ))
}

fn read_one(path: &Path, spec: &IngestSpec, progress: &dyn Progress) -> Result<Ingested> {
    let format = match spec.format {
        Format::Auto => detect(path)?,
        f => f,
    };
    match format {
        Format::Mcap => match &spec.mapping {
            Some(mapping) => {
                let m = super::align::Mapping::load(mapping)?;
                super::align::read(path, &m, &spec.read, progress)
            }
            None => super::mcap_transition::read(path, &spec.read, progress),
        },
        Format::D4rl => super::d4rl::read(path, &spec.read, progress),
        Format::Minari => super::minari::read(path, &spec.read, progress),
        Format::Parquet => super::parquet::read(path, &spec.read, progress),
        Format::Auto => unreachable!("resolved above"),
    }
}

/// SHA-256 of a file's content, hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| crate::io::Error::io(path, e))?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h).map_err(|e| crate::io::Error::io(path, e))?;
    Ok(format!("{:x}", h.finalize()))
}

/// Reads all inputs and returns the normalised dataset with its metadata and
/// report, writing nothing.
pub fn build(
    spec: &IngestSpec,
    progress: &dyn Progress,
) -> Result<(DatasetMeta, Transitions, IngestReport)> {
    if spec.inputs.is_empty() {
        return Err(Error::input(".", "no input files"));
    }
    if spec.mapping.is_some() && !matches!(spec.format, Format::Auto | Format::Mcap) {
        return Err(Error::input(".", "--mapping applies to MCAP inputs only"));
    }
    let mut all: Option<Transitions> = None;
    let mut sources = Vec::new();
    let mut inputs = Vec::new();
    let mut dropped = DropCounts::new();
    let mut env: Option<(String, PathBuf)> = None;
    let mut first: Option<(PathBuf, usize, usize)> = None;
    for path in &spec.inputs {
        if crate::progress::interrupted() {
            return Err(Error::Interrupted);
        }
        let start = std::time::Instant::now();
        let got = read_one(path, spec, progress)?;
        let read = start.elapsed();
        // The source's hash is read from the file while its rows are sorted.
        let (t, sha256) = rayon::join(|| got.transitions.normalise(), || sha256_file(path));
        let sha256 = sha256?;
        tracing::debug!(
            "{}: read in {:.3} s, sorted and hashed in {:.3} s",
            path.display(),
            read.as_secs_f64(),
            (start.elapsed() - read).as_secs_f64()
        );
        if t.is_empty() {
            return Err(Error::input(
                path,
                format!("no transitions left (dropped: {:?})", got.dropped),
            ));
        }
        match &first {
            None => first = Some((path.clone(), t.obs_dim, t.act_dim)),
            Some((p0, o, a)) if (*o, *a) != (t.obs_dim, t.act_dim) => {
                return Err(Error::input(
                    path,
                    format!(
                        "obs/action dimensions {}/{} differ from {}/{} of {}",
                        t.obs_dim,
                        t.act_dim,
                        o,
                        a,
                        p0.display()
                    ),
                ));
            }
            Some(_) => {}
        }
        if let Some(e) = &got.env {
            match &env {
                Some((e0, p0)) if e0 != e && spec.env.is_none() => {
                    return Err(Error::input(
                        path,
                        format!(
                            "names environment {e}, but {} names {e0} (use --env to override)",
                            p0.display()
                        ),
                    ));
                }
                Some(_) => {}
                None => env = Some((e.clone(), path.clone())),
            }
        }
        merge_drops(&mut dropped, &got.dropped);
        inputs.push(InputReport {
            path: path.display().to_string(),
            format: got.format.to_string(),
            transitions: t.len() as u64,
            episodes: t.episode_count(),
            dropped: got.dropped.clone(),
        });
        sources.push(Source {
            path: path.display().to_string(),
            sha256,
            format: got.format.into(),
        });
        match &mut all {
            None => all = Some(t),
            Some(acc) => {
                let offset = acc.episode.last().map_or(0, |e| e + 1);
                acc.append(&t, offset);
            }
        }
    }
    let t = all.expect("at least one input");
    let meta = DatasetMeta {
        obs_dim: t.obs_dim,
        act_dim: t.act_dim,
        env: spec.env.clone().or(env.map(|(e, _)| e)),
        source: sources,
        episodes: t.episode_count(),
        transitions: t.len() as u64,
        lvrep_version: crate::VERSION.to_string(),
    };
    let report = IngestReport {
        out: String::new(),
        meta: meta.clone(),
        dropped,
        inputs,
    };
    Ok((meta, t, report))
}

/// Reads all inputs and writes the dataset to `out` (atomically).
pub fn ingest(spec: &IngestSpec, out: &Path, progress: &dyn Progress) -> Result<IngestReport> {
    let (meta, t, mut report) = build(spec, progress)?;
    if crate::progress::interrupted() {
        return Err(Error::Interrupted);
    }
    let start = std::time::Instant::now();
    super::parquet::write(out, &meta, t)?;
    tracing::debug!(
        "{}: written in {:.3} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    report.out = out.display().to_string();
    Ok(report)
}
