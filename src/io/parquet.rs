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
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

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
        .tempfile_in(dir)
        .map_err(|e| Error::io(dir, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).map_err(|e| {
            Error::Parquet {
                path: path.to_path_buf(),
                source: e,
            }
        })?))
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
    let mut writer = ArrowWriter::try_new(file, schema, Some(props)).map_err(pq)?;
    for batch in batches {
        writer.write(&batch?).map_err(pq)?;
    }
    let file = writer.into_inner().map_err(pq)?;
    file.sync_all().map_err(|e| Error::io(tmp.path(), e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// A whole Parquet file read back.
pub struct ParquetFile {
    pub schema: SchemaRef,
    pub metadata: HashMap<String, String>,
    pub batches: Vec<RecordBatch>,
    pub rows: usize,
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

/// Reads every row group of the file.
pub fn read(path: &Path) -> Result<ParquetFile> {
    let (schema, metadata, rows) = read_metadata(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.with_batch_size(ROW_GROUP_ROWS).build())
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))?;
    let batches = reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| Error::invalid(path, format!("corrupt Parquet data: {e}")))?;
    Ok(ParquetFile {
        schema,
        metadata,
        batches,
        rows,
    })
}
