//! Parquet files through arrow-rs: zstd-compressed writes that appear only
//! when complete (temporary file in the target directory, fsync, rename), and
//! reads of whole files as record batches plus their key-value metadata.

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::arrow_writer::compute_leaves;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use rayon::prelude::*;

use super::{Error, Result};

/// The Parquet magic at both ends of every file.
pub const MAGIC: &[u8] = b"PAR1";

/// Rows per row group: large enough for good compression and fast scans,
/// small enough that a reader streaming row groups holds little memory.
pub const ROW_GROUP_ROWS: usize = 128 * 1024;

/// Whether the file starts with the Parquet magic (reads 4 bytes).
pub fn sniff(path: &Path) -> bool {
    use std::io::Read;
    let mut buf = [0u8; 4];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut buf))
        .is_ok()
        && buf == MAGIC
}

/// Writes `batches` to `path` with zstd compression and the given key-value
/// metadata. The file appears at `path` only once it is complete; on any
/// error (including one from `batches`) the temporary file is removed and a
/// pre-existing `path` is left untouched.
pub fn write<E: From<Error>>(
    path: &Path,
    schema: SchemaRef,
    metadata: &[(&str, String)],
    batches: impl IntoIterator<Item = Result<RecordBatch, E>>,
) -> Result<(), E> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let tmp = tempfile::Builder::new()
        .prefix(".lvrep-tmp-")
        .suffix(".parquet")
        .permissions(super::world_readable())
        .tempfile_in(dir)
        .map_err(|e| Error::io(dir, e))?;
    let props = WriterProperties::builder()
        // Level 1, as Arrow C++ (pyarrow) defaults to: most of the gain for
        // a fraction of the time.
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).map_err(|e| {
            Error::Parquet {
                path: path.to_path_buf(),
                source: e,
            }
        })?))
        // Floats rarely repeat: dictionary pages would only be built and
        // thrown away.
        .set_dictionary_enabled(false)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_key_value_metadata(Some(
            metadata
                .iter()
                .map(|(k, v)| KeyValue::new(k.to_string(), v.clone()))
                .collect(),
        ))
        .build();
    let pq = |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let file = tmp.reopen().map_err(|e| Error::io(tmp.path(), e))?;
    // The Arrow writer sets up the file (schema, metadata with the encoded
    // Arrow schema); the row groups are then encoded column by column in
    // parallel, which is where writing spends its time.
    let (mut writer, factory) = ArrowWriter::try_new(file, schema.clone(), Some(props))
        .and_then(|w| w.into_serialized_writer())
        .map_err(pq)?;
    for (index, batch) in batches.into_iter().enumerate() {
        let batch = batch?;
        let mut leaves = Vec::new();
        for (field, array) in schema.fields().iter().zip(batch.columns()) {
            leaves.extend(compute_leaves(field, array).map_err(pq)?);
        }
        let columns = factory.create_column_writers(index).map_err(pq)?;
        let chunks = columns
            .into_par_iter()
            .zip(leaves.into_par_iter())
            .map(|(mut column, leaf)| {
                column.write(&leaf)?;
                column.close()
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(pq)?;
        let mut row_group = writer.next_row_group().map_err(pq)?;
        for chunk in chunks {
            chunk.append_to_row_group(&mut row_group).map_err(pq)?;
        }
        row_group.close().map_err(pq)?;
    }
    let file = writer.into_inner().map_err(pq)?;
    file.sync_all().map_err(|e| Error::io(tmp.path(), e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// A Parquet file opened for reading: its schema, key-value metadata and
/// row count, and its record batches, read one at a time
/// ([`ParquetFile::batches`]), so a reader never holds the file twice.
pub struct ParquetFile {
    pub schema: SchemaRef,
    pub metadata: HashMap<String, String>,
    pub rows: usize,
    path: std::path::PathBuf,
    reader: parquet::arrow::arrow_reader::ParquetRecordBatchReader,
}

impl ParquetFile {
    /// The record batches in file order (one row group's worth each).
    pub fn batches(self) -> impl Iterator<Item = Result<RecordBatch>> {
        let path = self.path;
        self.reader.map(move |b| {
            b.map_err(|e| Error::invalid(&path, format!("corrupt Parquet data: {e}")))
        })
    }
}

/// Reads the key-value metadata only (the footer).
pub fn read_metadata(path: &Path) -> Result<(SchemaRef, HashMap<String, String>, usize)> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))?;
    let md = builder.metadata().file_metadata();
    let kv = md
        .key_value_metadata()
        .map(|kvs| {
            kvs.iter()
                .filter_map(|kv| Some((kv.key.clone(), kv.value.clone()?)))
                .collect()
        })
        .unwrap_or_default();
    Ok((builder.schema().clone(), kv, md.num_rows() as usize))
}

/// Opens the file for reading its row groups in order.
pub fn read(path: &Path) -> Result<ParquetFile> {
    let (schema, metadata, rows) = read_metadata(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.with_batch_size(ROW_GROUP_ROWS).build())
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))?;
    Ok(ParquetFile {
        schema,
        metadata,
        rows,
        path: path.to_path_buf(),
        reader,
    })
}
