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

/// Writes a normalised dataset with its metadata (atomically: see
/// [`io::parquet::write`]). The row groups are slices of one record batch
/// that takes over `t`'s memory, so nothing is copied before encoding.
pub fn write(path: &Path, meta: &DatasetMeta, t: Transitions) -> Result<()> {
    let schema = Arc::new(arrow_schema(t.obs_dim, t.act_dim));
    let json = serde_json::to_string(meta).map_err(|e| Error::input(path, e.to_string()))?;
    let arrow = |source| {
        Error::Io(io::Error::Arrow {
            path: path.to_path_buf(),
            source,
        })
    };
    let batch = t.into_record_batch().map_err(arrow)?;
    let (n, step) = (batch.num_rows(), io::parquet::ROW_GROUP_ROWS);
    let batches = (0..n.div_ceil(step).max(1)).map(|b| {
        let start = b * step;
        Ok::<_, Error>(batch.slice(start, step.min(n - start)))
    });
    io::parquet::write(path, schema, &[(METADATA_KEY, json)], batches)
}
