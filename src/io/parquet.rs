//! Parquet files through arrow-rs: zstd-compressed writes that appear only
//! when complete (temporary file in the target directory, fsync, rename), and
//! reads of whole files as record batches plus their key-value metadata.

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::arrow_writer::{
    ArrowRowGroupWriterFactory, ArrowWriterOptions, compute_leaves,
};
use parquet::arrow::{ARROW_SCHEMA_META_KEY, ArrowWriter, encode_arrow_schema};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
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
/// metadata, one row group a batch. The file appears at `path` only once it
/// is complete; on any error (including one from `batches`) the temporary
/// file is removed and a pre-existing `path` is left untouched.
pub fn write<E: From<Error>>(
    path: &Path,
    schema: SchemaRef,
    metadata: &[(&str, String)],
    batches: impl IntoIterator<Item = Result<RecordBatch, E>>,
) -> Result<(), E> {
    let mut w = Writer::create(path, schema)?;
    for batch in batches {
        w.write(&batch?)?;
    }
    Ok(w.finish(metadata)?)
}

/// A Parquet file being written row group by row group, into a temporary
/// file in the target directory that [`Writer::finish`] syncs and renames
/// to its path; dropped unfinished (an error, an interrupt), it removes the
/// temporary file and leaves the path as it was.
pub struct Writer {
    path: std::path::PathBuf,
    schema: SchemaRef,
    tmp: tempfile::NamedTempFile,
    writer: SerializedFileWriter<File>,
    factory: ArrowRowGroupWriterFactory,
    row_groups: usize,
}

impl Writer {
    pub fn create(path: &Path, schema: SchemaRef) -> Result<Writer> {
        let tmp = super::temp_file_beside(path, ".parquet").map_err(|(p, e)| Error::io(&p, e))?;
        let descr = parquet::arrow::ArrowSchemaConverter::new()
            .convert(&schema)
            .map_err(|e| parquet_error(path, e))?;
        let mut props = WriterProperties::builder();
        // Floats as their bytes split by position (all first bytes, then all
        // second bytes, ...): the sign/exponent bytes compress well apart
        // from the noisy mantissas, and zstd skips over what it cannot
        // compress. A quarter smaller and ~7 % fewer instructions for the
        // whole ingest than plain floats; every reader in the README's list
        // decodes it.
        for column in descr.columns() {
            if matches!(
                column.physical_type(),
                parquet::basic::Type::FLOAT | parquet::basic::Type::DOUBLE
            ) {
                props = props.set_column_encoding(
                    column.path().clone(),
                    parquet::basic::Encoding::BYTE_STREAM_SPLIT,
                );
            }
        }
        let props = props
            // Level 1, as Arrow C++ (pyarrow) defaults to: most of the gain
            // for a fraction of the time.
            .set_compression(Compression::ZSTD(
                ZstdLevel::try_new(1).map_err(|e| parquet_error(path, e))?,
            ))
            // Floats rarely repeat: dictionary pages would only be built and
            // thrown away.
            .set_dictionary_enabled(false)
            .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
            .build();
        let file = tmp.reopen().map_err(|e| Error::io(tmp.path(), e))?;
        // The Arrow writer sets up the file; its encoded Arrow schema is left
        // to `finish`, so it follows the caller's metadata, which is only
        // known at the end.
        let options = ArrowWriterOptions::new()
            .with_properties(props)
            .with_skip_arrow_metadata(true);
        let (writer, factory) = ArrowWriter::try_new_with_options(file, schema.clone(), options)
            .and_then(|w| w.into_serialized_writer())
            .map_err(|e| parquet_error(path, e))?;
        Ok(Writer {
            path: path.to_path_buf(),
            schema,
            tmp,
            writer,
            factory,
            row_groups: 0,
        })
    }

    /// Writes `batch` as one row group, its columns encoded in parallel
    /// (where writing spends its time).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let pq = |e| parquet_error(&self.path, e);
        let mut leaves = Vec::new();
        for (field, array) in self.schema.fields().iter().zip(batch.columns()) {
            leaves.extend(compute_leaves(field, array).map_err(pq)?);
        }
        let columns = self
            .factory
            .create_column_writers(self.row_groups)
            .map_err(pq)?;
        let chunks = columns
            .into_par_iter()
            .zip(leaves.into_par_iter())
            .map(|(mut column, leaf)| {
                column.write(&leaf)?;
                column.close()
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(pq)?;
        let mut row_group = self.writer.next_row_group().map_err(pq)?;
        for chunk in chunks {
            chunk.append_to_row_group(&mut row_group).map_err(pq)?;
        }
        row_group.close().map_err(pq)?;
        self.row_groups += 1;
        Ok(())
    }

    /// Writes the footer with `metadata` (then the encoded Arrow schema, as
    /// the Arrow writer places it), syncs the file and moves it to its path.
    pub fn finish(mut self, metadata: &[(&str, String)]) -> Result<()> {
        for (k, v) in metadata {
            self.writer
                .append_key_value_metadata(KeyValue::new(k.to_string(), v.clone()));
        }
        // As the Arrow writer encodes it (which would first normalise
        // run-end-encoded and nested dictionary types: none are written here).
        self.writer.append_key_value_metadata(KeyValue::new(
            ARROW_SCHEMA_META_KEY.to_string(),
            encode_arrow_schema(&self.schema),
        ));
        let file = self
            .writer
            .into_inner()
            .map_err(|e| parquet_error(&self.path, e))?;
        file.sync_all().map_err(|e| Error::io(self.tmp.path(), e))?;
        self.tmp
            .persist(&self.path)
            .map_err(|e| Error::io(&self.path, e.error))?;
        Ok(())
    }
}

fn parquet_error(path: &Path, source: parquet::errors::ParquetError) -> Error {
    Error::Parquet {
        path: path.to_path_buf(),
        source,
    }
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
