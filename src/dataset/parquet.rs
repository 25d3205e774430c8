//! Datasets in the lvrep Parquet schema: reading one back (for re-ingest,
//! merge and filter, and for every later stage), and writing one.

use std::path::Path;
use std::sync::Arc;

use super::schema::{METADATA_KEY, arrow_schema};
use super::{DatasetMeta, Error, Ingested, ReadOptions, Result, Transitions, check_finite};
use crate::io;
use crate::progress::Progress;

/// Reads a dataset file written by lvrep (or by anyone, in its schema).
pub fn load(path: &Path) -> Result<(DatasetMeta, Transitions)> {
    let file = io::parquet::read(path)?;
    let meta = match file.metadata.get(METADATA_KEY) {
        Some(json) => serde_json::from_str::<DatasetMeta>(json).map_err(|e| {
            Error::input(path, format!("metadata `{METADATA_KEY}` is not valid: {e}"))
        })?,
        None => {
            // A file in the schema written by another tool: take the
            // dimensions from the column types.
            let dim = |name: &str| match file
                .schema
                .field_with_name(name)
                .map(|f| f.data_type().clone())
            {
                Ok(arrow::datatypes::DataType::FixedSizeList(_, n)) if n > 0 => Ok(n as usize),
                _ => Err(Error::input(
                    path,
                    format!("column `{name}` is not a FixedSizeList<Float32>"),
                )),
            };
            DatasetMeta {
                obs_dim: dim("obs")?,
                act_dim: dim("action")?,
                env: None,
                source: vec![],
                episodes: 0,
                transitions: file.rows as u64,
                lvrep_version: String::new(),
            }
        }
    };
    // Batch by batch: the Arrow copy of one row group at a time, never of
    // the whole file beside the transitions.
    let mut t = Transitions::with_capacity(meta.obs_dim, meta.act_dim, file.rows);
    for batch in file.batches() {
        t.extend_from_batch(&batch?)
            .map_err(|e| Error::input(path, e))?;
    }
    Ok((meta, t))
}

/// `ingest` of a Parquet dataset: its rows, checked like any other input.
pub fn read(path: &Path, opts: &ReadOptions, _progress: &dyn Progress) -> Result<Ingested> {
    let (meta, t) = load(path)?;
    let mut dropped = super::DropCounts::new();
    let mut kept = Transitions::with_capacity(t.obs_dim, t.act_dim, t.len());
    for i in 0..t.len() {
        let row = t.row(i);
        if check_finite(&row, opts, &mut dropped, path, || format!("row {i}"))? {
            kept.push(&row);
        }
    }
    Ok(Ingested {
        transitions: kept,
        dropped,
        format: "parquet",
        env: meta.env,
    })
}

/// Writes a dataset with its metadata, as it is (atomically: see
/// [`io::parquet::Writer`]).
pub fn write(path: &Path, meta: &DatasetMeta, t: Transitions) -> Result<()> {
    let mut w = Writer::create(path, t.obs_dim, t.act_dim, false)?;
    w.push(t)?;
    w.finish(meta)
}

/// A dataset file written as its rows arrive, in row groups of
/// [`io::parquet::ROW_GROUP_ROWS`]: a row group is written once a row
/// after it has arrived, so that, for a normalised dataset, the row group's
/// last episode end is known ([`Transitions::flag_episode_ends`]).
pub struct Writer {
    path: std::path::PathBuf,
    file: io::parquet::Writer,
    pending: Transitions,
    flag_ends: bool,
    rows: u64,
}

impl Writer {
    /// `flag_ends`: flag each episode's last row as `normalise` does (the
    /// rows come sorted and renumbered); otherwise rows are written as they
    /// are.
    pub fn create(path: &Path, obs_dim: usize, act_dim: usize, flag_ends: bool) -> Result<Writer> {
        let schema = Arc::new(arrow_schema(obs_dim, act_dim));
        Ok(Writer {
            path: path.to_path_buf(),
            file: io::parquet::Writer::create(path, schema)?,
            pending: Transitions::new(obs_dim, act_dim),
            flag_ends,
            rows: 0,
        })
    }

    pub fn dims(&self) -> (usize, usize) {
        (self.pending.obs_dim, self.pending.act_dim)
    }

    /// Rows pushed so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Appends rows (same dimensions), writing every row group that is
    /// complete. A piece of a row group or more that finds nothing pending
    /// has its full row groups written from its own memory, and only the
    /// rest copied to wait for more.
    pub fn push(&mut self, t: Transitions) -> Result<()> {
        self.rows += t.len() as u64;
        let step = io::parquet::ROW_GROUP_ROWS;
        if self.pending.is_empty() && t.len() >= step {
            self.pending = t;
        } else {
            // Pieces smaller than a row group (a chunk's rows) gather in a
            // buffer sized once per group: grown piece by piece it would be
            // copied at every doubling, each time into fresh pages.
            self.pending.reserve_rows(step + t.len());
            self.pending.append(&t, 0);
        }
        let full = self.pending.len().saturating_sub(1) / step;
        if full > 0 {
            let rest = self.pending.split_off(full * step);
            let head = std::mem::replace(&mut self.pending, rest);
            let next = self.pending.episode.first().copied();
            self.write_groups(head, next)?;
        }
        Ok(())
    }

    /// Writes `t` as row groups; `next` is the episode of the row after it.
    fn write_groups(&mut self, mut t: Transitions, next: Option<u32>) -> Result<()> {
        if self.flag_ends {
            t.flag_episode_ends(next);
        }
        let batch = t.into_record_batch().map_err(|source| {
            Error::Io(io::Error::Arrow {
                path: self.path.clone(),
                source,
            })
        })?;
        let (n, step) = (batch.num_rows(), io::parquet::ROW_GROUP_ROWS);
        // No rows still make one (empty) row group.
        for start in (0..n.max(1)).step_by(step) {
            self.file.write(&batch.slice(start, step.min(n - start)))?;
        }
        Ok(())
    }

    /// Writes the rest and the metadata, and moves the file to its path.
    pub fn finish(mut self, meta: &DatasetMeta) -> Result<()> {
        let json =
            serde_json::to_string(meta).map_err(|e| Error::input(&self.path, e.to_string()))?;
        let (o, a) = self.dims();
        let rest = std::mem::replace(&mut self.pending, Transitions::new(o, a));
        if !rest.is_empty() || self.rows == 0 {
            self.write_groups(rest, None)?;
        }
        Ok(self.file.finish(&[(METADATA_KEY, json)])?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Row;
    use crate::dataset::schema::Episodes;
    use rand::{RngExt, SeedableRng};

    /// Sorted rows of episodes with these lengths (source numbers sparse),
    /// none of them flagged: every episode end is `normalise`'s to mark.
    fn rows(lengths: &[usize]) -> Transitions {
        let mut t = Transitions::new(1, 1);
        for (e, &n) in lengths.iter().enumerate() {
            for s in 0..n {
                let x = [(e * 1000 + s) as f32];
                t.push(&Row {
                    episode: 3 * e as u32 + 7,
                    step: s as u32,
                    obs: &x,
                    action: &x,
                    reward: x[0],
                    next_obs: &x,
                    terminated: e % 3 == 0 && s + 1 == n,
                    truncated: false,
                    timestamp_ns: Some(s as i64),
                });
            }
        }
        t
    }

    /// Rows pushed in pieces of any size (one larger than a row group)
    /// make the same bytes as the whole dataset normalised and written at
    /// once: the same row groups, and every episode end flagged, also one
    /// that falls on a row group's last row or first row.
    #[test]
    fn rows_pushed_in_pieces_write_the_same_file_as_all_at_once() {
        let g = io::parquet::ROW_GROUP_ROWS;
        let lengths = [5, g - 5, 1, 3, 70_000, g, 2, 1000];
        let t = rows(&lengths);
        let meta = DatasetMeta {
            obs_dim: 1,
            act_dim: 1,
            env: None,
            source: vec![],
            episodes: lengths.len() as u64,
            transitions: t.len() as u64,
            lvrep_version: "test".into(),
        };
        let dir = tempfile::tempdir().unwrap();
        let (whole, pieces) = (
            dir.path().join("whole.parquet"),
            dir.path().join("pieces.parquet"),
        );
        write(&whole, &meta, t.clone().normalise()).unwrap();

        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut w = Writer::create(&pieces, 1, 1, true).unwrap();
        let mut episodes = Episodes::default();
        let mut rest = t;
        while !rest.is_empty() {
            let n = if rest.len() > 2 * g && rng.random() {
                g + 17
            } else {
                rng.random_range(1..5000).min(rest.len())
            };
            let tail = rest.split_off(n);
            let mut piece = std::mem::replace(&mut rest, tail);
            episodes.renumber(&mut piece);
            w.push(piece).unwrap();
        }
        assert_eq!(episodes.count(), meta.episodes);
        w.finish(&meta).unwrap();
        assert!(std::fs::read(&whole).unwrap() == std::fs::read(&pieces).unwrap());
        let (_, back) = load(&pieces).unwrap();
        assert!(
            back.truncated[g - 1],
            "an episode end on a row group's last row"
        );
    }
}
