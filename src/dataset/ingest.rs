//! `ingest`: inputs of any supported format into one normalised dataset.
//!
//! The inputs' rows, each input sorted by (episode, step) and its episodes
//! renumbered after the last input's, go into one Parquet file as they are
//! read, a temporary file that appears at the output path only when every
//! input was read without error (so bad input leaves no output, and a
//! pre-existing output untouched).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::mcap_transition::Halt;
use super::schema::{Episodes, Source, merge_drops};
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

fn read_one(
    path: &Path,
    format: Format,
    spec: &IngestSpec,
    progress: &dyn Progress,
) -> Result<Ingested> {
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

/// The dataset being written: the inputs' rows, sorted, each input's
/// episodes renumbered after the last input's.
struct Output<'a> {
    out: &'a Path,
    /// Made by the first rows, with the path of the input they came from.
    writer: Option<(super::parquet::Writer, PathBuf)>,
    episodes: Episodes,
}

impl Output<'_> {
    /// Appends `path`'s next rows, sorted, their episodes the source's.
    fn push(&mut self, path: &Path, mut t: Transitions) -> Result<()> {
        if t.is_empty() {
            return Ok(());
        }
        let (w, p0) = match &mut self.writer {
            Some(w) => w,
            None => self.writer.insert((
                super::parquet::Writer::create(self.out, t.obs_dim, t.act_dim, true)?,
                path.to_path_buf(),
            )),
        };
        let (o, a) = w.dims();
        if (o, a) != (t.obs_dim, t.act_dim) {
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
        self.episodes.renumber(&mut t);
        w.push(t)
    }

    fn rows(&self) -> u64 {
        self.writer.as_ref().map_or(0, |(w, _)| w.rows())
    }
}

/// Reads all inputs into the dataset at `out` (atomically: it appears only
/// when every input has been read without error). An MCAP transition log
/// whose messages come in (episode, step) order is streamed into the file
/// as it is read; every other input is read whole and sorted. When a log
/// turns out not to be in order, the whole ingest starts again with that
/// log read whole (`unsorted`).
pub fn ingest(spec: &IngestSpec, out: &Path, progress: &dyn Progress) -> Result<IngestReport> {
    if spec.inputs.is_empty() {
        return Err(Error::input(".", "no input files"));
    }
    if spec.mapping.is_some() && !matches!(spec.format, Format::Auto | Format::Mcap) {
        return Err(Error::input(".", "--mapping applies to MCAP inputs only"));
    }
    let mut unsorted = vec![false; spec.inputs.len()];
    loop {
        match write(spec, out, progress, &unsorted)? {
            Ok(report) => return Ok(report),
            Err(i) => {
                tracing::debug!(
                    "{}: not in (episode, step) order; read whole and sorted",
                    spec.inputs[i].display()
                );
                unsorted[i] = true;
            }
        }
    }
}

/// One attempt of [`ingest`]: `Ok(Err(i))` when input `i`, streamed, was
/// not in order.
fn write(
    spec: &IngestSpec,
    out: &Path,
    progress: &dyn Progress,
    unsorted: &[bool],
) -> Result<Result<IngestReport, usize>> {
    let mut output = Output {
        out,
        writer: None,
        episodes: Episodes::default(),
    };
    let mut sources = Vec::new();
    let mut inputs = Vec::new();
    let mut dropped = DropCounts::new();
    let mut env: Option<(String, PathBuf)> = None;
    for (i, path) in spec.inputs.iter().enumerate() {
        if crate::progress::interrupted() {
            return Err(Error::Interrupted);
        }
        let start = std::time::Instant::now();
        let (rows, episodes) = (output.rows(), output.episodes.count());
        output.episodes.next_input();
        let format = match spec.format {
            Format::Auto => detect(path)?,
            f => f,
        };
        // The source's hash is read from the file while its rows are read
        // (streamed) or sorted.
        let (got, sha256) = if format == Format::Mcap && spec.mapping.is_none() && !unsorted[i] {
            let (got, sha256) = rayon::join(
                || {
                    super::mcap_transition::stream(path, &spec.read, progress, |t| {
                        output.push(path, t)
                    })
                },
                || sha256_file(path),
            );
            tracing::debug!(
                "{}: read and written in {:.3} s",
                path.display(),
                start.elapsed().as_secs_f64()
            );
            match got {
                Ok(got) => (got, sha256?),
                Err(Halt::Unsorted) => return Ok(Err(i)),
                Err(Halt::Error(e)) => return Err(e),
            }
        } else {
            let mut got = read_one(path, format, spec, progress)?;
            let read = start.elapsed();
            let rows = std::mem::take(&mut got.transitions);
            let (t, sha256) = rayon::join(|| rows.sorted(), || sha256_file(path));
            let sha256 = sha256?;
            tracing::debug!(
                "{}: read in {:.3} s, sorted and hashed in {:.3} s",
                path.display(),
                read.as_secs_f64(),
                (start.elapsed() - read).as_secs_f64()
            );
            output.push(path, t)?;
            (got, sha256)
        };
        let transitions = output.rows() - rows;
        if transitions == 0 {
            return Err(Error::input(
                path,
                format!("no transitions left (dropped: {:?})", got.dropped),
            ));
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
            transitions,
            episodes: output.episodes.count() - episodes,
            dropped: got.dropped,
        });
        sources.push(Source {
            path: path.display().to_string(),
            sha256,
            format: got.format.into(),
        });
    }
    let Some((writer, _)) = output.writer else {
        unreachable!("every input adds rows or is an error")
    };
    let (obs_dim, act_dim) = writer.dims();
    let meta = DatasetMeta {
        obs_dim,
        act_dim,
        env: spec.env.clone().or(env.map(|(e, _)| e)),
        source: sources,
        episodes: output.episodes.count(),
        transitions: writer.rows(),
        lvrep_version: crate::VERSION.to_string(),
    };
    if crate::progress::interrupted() {
        return Err(Error::Interrupted);
    }
    let start = std::time::Instant::now();
    writer.finish(&meta)?;
    tracing::debug!(
        "{}: written in {:.3} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(Ok(IngestReport {
        out: out.display().to_string(),
        meta,
        dropped,
        inputs,
    }))
}
