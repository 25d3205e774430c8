//! Writing MCAP files: zstd-compressed chunks, channels with their schemas,
//! metadata records, and a file that appears at its path only when complete
//! (a temporary file in the target directory, fsync, rename).
//!
//! The output is a pure function of what is written: zstd runs on the
//! calling thread (`compression_threads(0)`; the crate's default would use
//! as many workers as the machine has cores, and zstd's output depends on
//! whether it has workers), and no wall-clock time is recorded anywhere.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use mcap::write::{Metadata, WriteOptions, Writer};

use super::{Error, Result};

/// Uncompressed bytes per chunk: small enough that a reader streams with
/// little memory, large enough for zstd to compress well.
pub const CHUNK_SIZE: u64 = 1024 * 1024;

/// A channel's schema as MCAP records it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaDef {
    pub name: String,
    /// `jsonschema`, `protobuf`, `ros2msg`, ...
    pub encoding: String,
    pub data: Vec<u8>,
}

/// An MCAP file being written. Dropping it without [`McapWriter::finish`]
/// removes the temporary file and leaves `path` as it was.
pub struct McapWriter {
    path: PathBuf,
    inner: Writer<BufWriter<File>>,
    tmp: tempfile::TempPath,
}

impl McapWriter {
    /// Starts a file that will appear at `path`; `library` goes into the
    /// MCAP header (`lvrep 0.1.0`).
    pub fn create(path: &Path, library: &str) -> Result<McapWriter> {
        let tmp = super::temp_file_beside(path, ".mcap").map_err(|(p, e)| Error::io(&p, e))?;
        let (file, tmp) = tmp.into_parts();
        let opts = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(library);
        let inner = opts
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(McapWriter {
            path: path.to_path_buf(),
            inner,
            tmp,
        })
    }

    /// Registers a channel (and its schema, if any); returns the channel id.
    pub fn add_channel(
        &mut self,
        topic: &str,
        message_encoding: &str,
        schema: Option<&SchemaDef>,
    ) -> Result<u16> {
        let schema_id = match schema {
            Some(s) => self
                .inner
                .add_schema(&s.name, &s.encoding, &s.data)
                .map_err(|e| mcap_err(&self.path, e))?,
            None => 0,
        };
        self.inner
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| mcap_err(&self.path, e))
    }

    /// Writes one message; `log_time` and `publish_time` are both set to
    /// `log_time` (nanoseconds).
    pub fn write(&mut self, channel: u16, sequence: u32, log_time: u64, data: &[u8]) -> Result<()> {
        let header = MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time: log_time,
        };
        self.inner
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&self.path, e))
    }

    /// Writes a metadata record.
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        self.inner
            .write_metadata(&Metadata {
                name: name.to_string(),
                metadata: entries,
            })
            .map_err(|e| mcap_err(&self.path, e))
    }

    /// Writes the summary and footer, syncs, and moves the file into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.inner.finish().map_err(|e| mcap_err(&self.path, e))?;
        let buf = self.inner.into_inner();
        let file = buf
            .into_inner()
            .map_err(|e| Error::io(&self.path, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&self.path, e))?;
        drop(file);
        self.tmp
            .persist(&self.path)
            .map_err(|e| Error::io(&self.path, e.error))?;
        Ok(self.path)
    }
}

fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    match e {
        mcap::McapError::Io(source) => Error::io(path, source),
        other => Error::Invalid {
            path: path.to_path_buf(),
            msg: format!("writing MCAP: {other}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::NoProgress;

    #[test]
    fn writes_a_file_the_reader_decodes_and_is_deterministic() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str| {
            let p = dir.path().join(name);
            let mut w = McapWriter::create(&p, "lvrep test").unwrap();
            let schema = SchemaDef {
                name: "t".into(),
                encoding: "jsonschema".into(),
                data: br#"{"type":"object"}"#.to_vec(),
            };
            let a = w.add_channel("/a", "json", Some(&schema)).unwrap();
            let b = w.add_channel("/b", "json", None).unwrap();
            w.metadata("m", BTreeMap::from([("k".into(), "v".into())]))
                .unwrap();
            for i in 0..5000u32 {
                let data = format!(r#"{{"i":{i},"x":[{}.5]}}"#, i * 3);
                w.write(
                    if i % 2 == 0 { a } else { b },
                    i,
                    u64::from(i) * 10,
                    data.as_bytes(),
                )
                .unwrap();
            }
            w.finish().unwrap()
        };
        let p1 = write("one.mcap");
        let p2 = write("two.mcap");
        assert_eq!(std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
        let mut seen = Vec::new();
        let stats = crate::io::mcap::read_topics(&p1, &["/b"], &NoProgress, |d| {
            seen.push((d.log_time, d.value.get_path("i").and_then(|v| v.as_u64())));
            Ok::<(), Error>(())
        })
        .unwrap();
        assert_eq!(stats.messages, [2500]);
        assert_eq!(seen[0], (10, Some(1)));
        assert_eq!(seen[2499], (49990, Some(4999)));
        // Several zstd chunks, and no temporary file left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn a_writer_dropped_unfinished_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.mcap");
        std::fs::write(&p, b"old").unwrap();
        {
            let mut w = McapWriter::create(&p, "lvrep test").unwrap();
            let c = w.add_channel("/a", "json", None).unwrap();
            w.write(c, 0, 0, b"{}").unwrap();
        }
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
