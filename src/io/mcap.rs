//! MCAP files: the messages of chosen topics, decoded to [`Value`] by their
//! channel's message encoding (`json`, `protobuf`, `cdr` with `ros2msg`).
//!
//! An indexed file (a summary with chunk and message indexes that account
//! for every message, as MCAP writers make by default) is read chunk by
//! chunk in parallel, each chunk decompressed and its messages decoded on
//! one thread; any other file is read in order, its chunks decompressed on
//! one thread while its messages are decoded in parallel batches. Either
//! way chunks are lz4, zstd or uncompressed with their CRCs checked, and
//! messages reach the caller in file order with their log time and their
//! index within their topic.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::SyncSender;

use mcap::read::{Options, RawMessageStream};
use rayon::prelude::*;

use super::{Error, Value, cdr::Ros2Decoder, json, protobuf::ProtoDecoder};
use crate::progress::{Progress, Task, interrupted};

/// The MCAP magic that opens every file.
pub const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Whether the file starts with the MCAP magic (cheap: reads 8 bytes).
pub fn sniff(path: &Path) -> bool {
    use std::io::Read;
    let mut buf = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut buf))
        .is_ok()
        && buf == MAGIC
}

/// A decoded message of one of the requested topics.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// Position of the topic in the requested list.
    pub topic: usize,
    pub log_time: u64,
    /// 0-based index of the message within its topic, in file order.
    pub index: u64,
    pub value: Value,
}

/// A message of one of the requested topics before decoding, for callers
/// that decode some encodings their own way (straight into a typed struct).
pub struct Raw<'a> {
    pub topic: usize,
    pub log_time: u64,
    pub index: u64,
    pub data: &'a [u8],
    decoder: &'a Decoder,
}

impl Raw<'_> {
    /// Whether the message is JSON (so `data` can be deserialised directly).
    pub fn is_json(&self) -> bool {
        matches!(self.decoder, Decoder::Json)
    }

    /// The channel's protobuf decoder, when its messages are protobuf.
    pub fn protobuf(&self) -> Option<&ProtoDecoder> {
        match self.decoder {
            Decoder::Protobuf(p) => Some(p),
            _ => None,
        }
    }

    /// The channel's CDR decoder, when its messages are ROS 2 CDR.
    pub fn ros2(&self) -> Option<&Ros2Decoder> {
        match self.decoder {
            Decoder::Ros2(r) => Some(r),
            _ => None,
        }
    }

    /// Decodes the message by its channel's encoding.
    pub fn decode(&self) -> Result<Value, String> {
        self.decoder.decode(self.data)
    }
}

/// A per-channel message decoder, chosen from its encoding and schema.
#[derive(Debug)]
enum Decoder {
    Json,
    Protobuf(ProtoDecoder),
    Ros2(Ros2Decoder),
}

impl Decoder {
    fn for_channel(ch: &mcap::Channel<'_>) -> Result<Self, String> {
        let schema = ch.schema.as_deref();
        match ch.message_encoding.as_str() {
            "json" => match schema.map(|s| s.encoding.as_str()) {
                None | Some("") | Some("jsonschema") => Ok(Decoder::Json),
                Some(other) => Err(format!(
                    "json messages with a `{other}` schema are not supported"
                )),
            },
            "protobuf" => {
                let s = schema.ok_or("protobuf messages without a schema cannot be decoded")?;
                if s.encoding != "protobuf" {
                    return Err(format!(
                        "protobuf messages need a `protobuf` schema, not `{}`",
                        s.encoding
                    ));
                }
                Ok(Decoder::Protobuf(ProtoDecoder::new(&s.name, &s.data)?))
            }
            "cdr" => {
                let s = schema.ok_or("cdr messages without a schema cannot be decoded")?;
                if s.encoding != "ros2msg" {
                    return Err(format!(
                        "cdr messages need a `ros2msg` schema, not `{}`",
                        s.encoding
                    ));
                }
                let text = std::str::from_utf8(&s.data)
                    .map_err(|_| "the ros2msg schema is not UTF-8".to_string())?;
                Ok(Decoder::Ros2(Ros2Decoder::new(&s.name, text)?))
            }
            other => Err(format!(
                "message encoding `{other}` is not supported (json, protobuf, cdr)"
            )),
        }
    }

    fn decode(&self, data: &[u8]) -> Result<Value, String> {
        match self {
            Decoder::Json => json::decode(data),
            Decoder::Protobuf(d) => d.decode(data),
            Decoder::Ros2(d) => d.decode(data),
        }
    }
}

/// What one read saw.
#[derive(Debug, Clone, Default)]
pub struct ReadStats {
    /// Messages delivered, per requested topic.
    pub messages: Vec<u64>,
    /// The metadata records the summary indexes, by name (none without a
    /// summary; a record that does not read is left out).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

/// Messages read per batch of a file read in order.
const BATCH: usize = 16 * 1024;

/// Messages per part of a batch (one thread folds a part).
const PART: usize = 1024;

struct Pending {
    topic: usize,
    log_time: u64,
    index: u64,
    decoder: Arc<Decoder>,
    /// The message's bytes in its batch's `data`.
    span: std::ops::Range<usize>,
}

/// Messages read from the file, not yet decoded: their bytes one after
/// another in one buffer (one allocation a batch, not one a message).
/// Decoded batches go back to the reader for reuse, so the buffers are not
/// fresh memory for every batch.
#[derive(Default)]
struct Batch {
    messages: Vec<Pending>,
    data: Vec<u8>,
    /// Messages of any topic read for this batch (for progress).
    read: u64,
}

/// What the scan saw besides the messages.
struct Scan {
    counts: Vec<u64>,
    seen_topics: Vec<String>,
}

/// Reads the file's records in order, decompressing chunks, and sends the
/// messages of the requested topics in batches. Errors are sent too; the
/// scan stops when the receiver hangs up.
fn scan(
    bytes: &[u8],
    path: &Path,
    topics: &[&str],
    tx: SyncSender<Result<Batch, Error>>,
    recycled: std::sync::mpsc::Receiver<Batch>,
) -> Scan {
    let mut counts = vec![0u64; topics.len()];
    let mut seen_topics: Vec<String> = Vec::new();
    let mut out = Scan {
        counts: vec![],
        seen_topics: vec![],
    };
    let fail = |e: Error| {
        let _ = tx.send(Err(e));
    };
    let mut stream =
        match RawMessageStream::new_with_options(bytes, Options::ValidateChunkCrcs.into()) {
            Ok(s) => s,
            Err(e) => {
                fail(Error::invalid(
                    path,
                    format!("not a readable MCAP file: {e}"),
                ));
                return out;
            }
        };
    // Per channel id: the requested topic and its decoder, or None to skip.
    let mut channels: HashMap<u16, Option<(usize, Arc<Decoder>)>> = HashMap::new();
    let fresh = || Batch {
        messages: Vec::with_capacity(BATCH),
        ..Default::default()
    };
    let mut pending = fresh();
    let (mut read, mut reported) = (0u64, 0u64);
    loop {
        let next = stream.next();
        let done = next.is_none();
        if let Some(msg) = next {
            let msg = match msg {
                Ok(m) => m,
                Err(e) => {
                    fail(Error::invalid(
                        path,
                        format!("corrupt or truncated MCAP after {read} messages: {e}"),
                    ));
                    return out;
                }
            };
            read += 1;
            let id = msg.header.channel_id;
            if let std::collections::hash_map::Entry::Vacant(slot) = channels.entry(id) {
                let Some(ch) = stream.get_channel(id) else {
                    fail(Error::invalid(
                        path,
                        format!("message {read} refers to unknown channel {id}"),
                    ));
                    return out;
                };
                seen_topics.push(ch.topic.clone());
                let entry = match topics.iter().position(|t| *t == ch.topic) {
                    Some(t) => match Decoder::for_channel(&ch) {
                        Ok(dec) => Some((t, Arc::new(dec))),
                        Err(e) => {
                            fail(Error::invalid(path, format!("topic {}: {e}", ch.topic)));
                            return out;
                        }
                    },
                    None => None,
                };
                slot.insert(entry);
            }
            if let Some(Some((t, dec))) = channels.get(&id) {
                let start = pending.data.len();
                pending.data.extend_from_slice(&msg.data);
                pending.messages.push(Pending {
                    topic: *t,
                    log_time: msg.header.log_time,
                    index: counts[*t],
                    decoder: dec.clone(),
                    span: start..pending.data.len(),
                });
                counts[*t] += 1;
            }
        }
        if pending.messages.len() >= BATCH || (done && !pending.messages.is_empty()) {
            let next = match recycled.try_recv() {
                Ok(mut b) => {
                    b.messages.clear();
                    b.data.clear();
                    b
                }
                Err(_) => fresh(),
            };
            let mut batch = std::mem::replace(&mut pending, next);
            batch.read = read - reported;
            reported = read;
            if tx.send(Ok(batch)).is_err() {
                return out;
            }
        }
        if done {
            break;
        }
    }
    out.counts = counts;
    out.seen_topics = seen_topics;
    out
}

/// Reads every message on `topics`, calling `sink` in file order. A topic
/// the file never declares is an error naming the topics it has; a message
/// that does not decode is an error naming its topic and index.
pub fn read_topics<E: From<Error> + Send>(
    path: &Path,
    topics: &[&str],
    progress: &dyn Progress,
    mut sink: impl FnMut(Decoded) -> Result<(), E>,
) -> Result<ReadStats, E> {
    let decode = |part: &mut Vec<Decoded>, raw: Raw<'_>| -> Result<(), E> {
        let value = raw.decode().map_err(|e| {
            Error::invalid(
                path,
                format!("topic {}, message {}: {e}", topics[raw.topic], raw.index),
            )
        })?;
        part.push(Decoded {
            topic: raw.topic,
            log_time: raw.log_time,
            index: raw.index,
            value,
        });
        Ok(())
    };
    read_topics_fold(
        path,
        topics,
        progress,
        &Vec::new,
        &decode,
        |_| {},
        |part| part.into_iter().try_for_each(&mut sink),
    )
}

/// [`read_topics`] with the decoding in the caller's hands, run in
/// parallel: the messages are read in parts (a chunk of an indexed file, a
/// slice of a batch otherwise), each part on one thread, `fold` adding
/// each message of a part to the part's accumulator (made by `new`), so
/// decoding and extraction cost no sequential time and no allocation per
/// message; `sink` gets the parts in file order. `expected` is called
/// first with the summary's message count of the topics, when the file
/// has a summary with statistics (a sizing hint).
pub fn read_topics_fold<A: Send, E: From<Error> + Send>(
    path: &Path,
    topics: &[&str],
    progress: &dyn Progress,
    new: &(dyn Fn() -> A + Sync),
    fold: &(dyn Fn(&mut A, Raw<'_>) -> Result<(), E> + Sync),
    expected: impl FnOnce(u64),
    mut sink: impl FnMut(A) -> Result<(), E>,
) -> Result<ReadStats, E> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    if file.metadata().is_ok_and(|m| m.is_dir()) {
        return Err(Error::invalid(path, "is a directory, not an MCAP file").into());
    }
    // Mapped, not read: the file's pages come from the page cache as they
    // are touched, with no copy into fresh memory.
    // SAFETY: the map is only read; a file truncated by another process
    // while it is read is outside what any reader can defend against.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let bytes: &[u8] = &map;
    if !bytes.starts_with(MAGIC) {
        return Err(Error::invalid(path, "not an MCAP file (bad magic)").into());
    }
    let summary = mcap::Summary::read(bytes).ok().flatten();
    let total = summary
        .as_ref()
        .and_then(|s| s.stats.as_ref().map(|st| st.message_count));
    // The summary's count of the requested topics' messages, so a caller
    // can size its buffers once (a hint: the messages are still counted).
    if let Some(s) = &summary
        && let Some(stats) = &s.stats
    {
        expected(
            s.channels
                .iter()
                .filter(|(_, ch)| topics.contains(&ch.topic.as_str()))
                .filter_map(|(id, _)| stats.channel_message_counts.get(id))
                .sum(),
        );
    }
    let task = progress.task(&format!("reading {}", path.display()), total);
    let plan = summary
        .as_ref()
        .and_then(|s| ChunkPlan::new(bytes, path, s, topics))
        .transpose()?;
    let scanned = match plan {
        Some(plan) => {
            read_chunks(bytes, path, &plan, new, fold, &mut sink, &*task)?;
            Scan {
                counts: plan.counts,
                seen_topics: plan.seen_topics,
            }
        }
        None => read_linear(bytes, path, topics, new, fold, &mut sink, &*task)?,
    };
    task.finish();
    let Scan {
        counts,
        mut seen_topics,
    } = scanned;
    for (t, topic) in topics.iter().enumerate() {
        if counts[t] == 0 && !seen_topics.iter().any(|s| s == topic) {
            seen_topics.sort();
            seen_topics.dedup();
            return Err(Error::invalid(
                path,
                format!(
                    "topic {topic} is not in the file (topics: {})",
                    seen_topics.join(", ")
                ),
            )
            .into());
        }
    }
    let metadata = summary
        .as_ref()
        .map(|s| {
            s.metadata_indexes
                .iter()
                .filter_map(|i| {
                    let m = mcap::read::metadata(bytes, i).ok()?;
                    Some((i.name.clone(), m.metadata))
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(ReadStats {
        messages: counts,
        metadata,
    })
}

/// A thread's buffer for the chunk it decompresses and its zstd context,
/// reused from chunk to chunk (fresh memory per chunk is what costs).
#[derive(Default)]
struct ChunkBuf {
    bytes: Vec<u8>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

thread_local! {
    static CHUNK: std::cell::RefCell<ChunkBuf> = std::cell::RefCell::default();
}

/// A zstd or uncompressed chunk's records, decompressed in one call into
/// `buf` and checked against the chunk's CRC; `None` for another
/// compression (lz4), which the crate's streaming reader then reads.
fn chunk_records<'a>(
    bytes: &'a [u8],
    index: &mcap::records::ChunkIndex,
    buf: &'a mut ChunkBuf,
) -> Result<Option<&'a [u8]>, mcap::McapError> {
    let start = usize::try_from(index.chunk_start_offset).map_err(|_| mcap::McapError::BadIndex)?;
    let end = start
        .checked_add(usize::try_from(index.chunk_length).map_err(|_| mcap::McapError::BadIndex)?)
        .filter(|&e| e <= bytes.len() && start + 9 <= e)
        .ok_or(mcap::McapError::BadIndex)?;
    // Opcode and record length, then the chunk record.
    let (header, data) =
        match mcap::read::parse_record(mcap::records::op::CHUNK, &bytes[start + 9..end])? {
            mcap::records::Record::Chunk { header, data } => (header, data),
            _ => return Err(mcap::McapError::BadIndex),
        };
    let size = usize::try_from(header.uncompressed_size).map_err(|_| mcap::McapError::BadIndex)?;
    let records: &[u8] = match header.compression.as_str() {
        "zstd" => {
            let failed = |e: std::io::Error| mcap::McapError::DecompressionError(e.to_string());
            let zstd = match &mut buf.zstd {
                Some(z) => z,
                None => buf
                    .zstd
                    .insert(zstd::bulk::Decompressor::new().map_err(failed)?),
            };
            buf.bytes.clear();
            buf.bytes.reserve(size);
            let n = zstd
                .decompress_to_buffer(&data, &mut buf.bytes)
                .map_err(failed)?;
            if n != size {
                return Err(mcap::McapError::DecompressionError(format!(
                    "{n} bytes, the chunk says {size}"
                )));
            }
            &buf.bytes
        }
        "" => match data {
            std::borrow::Cow::Borrowed(d) => d,
            std::borrow::Cow::Owned(_) => return Ok(None),
        },
        _ => return Ok(None),
    };
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(records);
        if crc != header.uncompressed_crc {
            return Err(mcap::McapError::BadChunkCrc {
                saved: header.uncompressed_crc,
                calculated: crc,
            });
        }
    }
    Ok(Some(records))
}

/// Every message record of a chunk's records (each an opcode, a
/// little-endian u64 length and the body), in order; other records are
/// skipped. A message of a channel the summary does not know is an error,
/// as the crate's reader makes it.
/// `f` gets each message's channel id, log time and data; `bad` makes the
/// file's errors the caller's.
fn for_each_message<E: From<Error>>(
    mut records: &[u8],
    summary: &mcap::Summary,
    bad: impl Fn(mcap::McapError) -> Error,
    mut f: impl FnMut(u16, u64, &[u8]) -> Result<(), E>,
) -> Result<(), E> {
    use mcap::records::{Record, op};
    let truncated = || E::from(bad(mcap::McapError::UnexpectedEoc));
    while !records.is_empty() {
        let (&opcode, rest) = records.split_first().ok_or_else(truncated)?;
        let (len, rest) = rest.split_first_chunk::<8>().ok_or_else(truncated)?;
        let len = usize::try_from(u64::from_le_bytes(*len)).map_err(|_| truncated())?;
        if rest.len() < len {
            return Err(truncated());
        }
        let (body, rest) = rest.split_at(len);
        records = rest;
        if opcode != op::MESSAGE {
            continue;
        }
        let Record::Message { header, data } =
            mcap::read::parse_record(opcode, body).map_err(&bad)?
        else {
            continue;
        };
        if !summary.channels.contains_key(&header.channel_id) {
            return Err(bad(mcap::McapError::UnknownChannel(
                header.sequence,
                header.channel_id,
            ))
            .into());
        }
        f(header.channel_id, header.log_time, &data)?;
    }
    Ok(())
}

/// How an indexed file is read chunk by chunk in parallel: possible when
/// the summary indexes every chunk with its message indexes and those
/// account for every message of the file (so none lies outside a chunk),
/// which is what MCAP writers produce by default. The message indexes give
/// each chunk's count per channel without decompressing it, so every
/// chunk knows the index within its topic of its first message.
struct ChunkPlan<'s> {
    summary: &'s mcap::Summary,
    /// The chunks in file order, each with the index within its topic of
    /// its first message of each requested topic.
    chunks: Vec<(&'s mcap::records::ChunkIndex, Vec<u64>)>,
    /// Per channel id of a requested topic: the topic and its decoder.
    channels: HashMap<u16, (usize, Arc<Decoder>)>,
    /// Messages per requested topic.
    counts: Vec<u64>,
    /// The topics of the channels that have messages.
    seen_topics: Vec<String>,
}

impl<'s> ChunkPlan<'s> {
    /// `None` when the file cannot be read this way (it is then read in
    /// order); an error for a requested channel whose decoder cannot be made.
    fn new(
        bytes: &[u8],
        path: &Path,
        summary: &'s mcap::Summary,
        topics: &[&str],
    ) -> Option<Result<ChunkPlan<'s>, Error>> {
        let stats = summary.stats.as_ref()?;
        if summary.chunk_indexes.is_empty() {
            return None;
        }
        let mut chunks: Vec<&mcap::records::ChunkIndex> = summary.chunk_indexes.iter().collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        // The requested topic of each channel that has one.
        let topic_of: HashMap<u16, usize> = summary
            .channels
            .iter()
            .filter_map(|(&id, ch)| Some((id, topics.iter().position(|t| *t == ch.topic)?)))
            .collect();
        let mut next = vec![0u64; topics.len()];
        let mut per_channel: HashMap<u16, u64> = HashMap::new();
        let mut planned = Vec::with_capacity(chunks.len());
        // Each chunk's message count per channel, its index read in parallel.
        let counted: Vec<Option<Vec<(u16, u64)>>> = chunks
            .par_iter()
            .map(|chunk| {
                // A chunk without message indexes counts as holding none
                // (writers flush one holding only schema and channel
                // records when a metadata record follows them, as `lvrep
                // collect` does): if it holds messages after all, the total
                // below does not match and the file is read in order.
                if chunk.message_index_offsets.is_empty() {
                    return Some(Vec::new());
                }
                let indexes = summary.read_message_indexes(bytes, chunk).ok()?;
                Some(
                    indexes
                        .iter()
                        .map(|(ch, e)| (ch.id, e.len() as u64))
                        .collect(),
                )
            })
            .collect();
        for (chunk, counts) in chunks.into_iter().zip(counted) {
            planned.push((chunk, next.clone()));
            for (id, n) in counts? {
                *per_channel.entry(id).or_default() += n;
                if let Some(&t) = topic_of.get(&id) {
                    next[t] += n;
                }
            }
        }
        if per_channel.values().sum::<u64>() != stats.message_count {
            return None;
        }
        let mut channels = HashMap::new();
        let mut seen_topics = Vec::new();
        for (&id, &n) in &per_channel {
            let ch = summary.channels.get(&id)?;
            if n == 0 {
                continue;
            }
            seen_topics.push(ch.topic.clone());
            if let Some(&t) = topic_of.get(&id) {
                match Decoder::for_channel(ch) {
                    Ok(dec) => channels.insert(id, (t, Arc::new(dec))),
                    Err(e) => {
                        return Some(Err(Error::invalid(
                            path,
                            format!("topic {}: {e}", ch.topic),
                        )));
                    }
                };
            }
        }
        Some(Ok(ChunkPlan {
            summary,
            chunks: planned,
            channels,
            counts: next,
            seen_topics,
        }))
    }
}

/// Reads the chunks of `plan` in parallel (each decompressed, CRC-checked
/// and its messages mapped on one thread), a window of chunks at a time,
/// and gives `sink` the results in file order.
fn read_chunks<A: Send, E: From<Error> + Send>(
    bytes: &[u8],
    path: &Path,
    plan: &ChunkPlan<'_>,
    new: &(dyn Fn() -> A + Sync),
    fold: &(dyn Fn(&mut A, Raw<'_>) -> Result<(), E> + Sync),
    sink: &mut impl FnMut(A) -> Result<(), E>,
    task: &dyn Task,
) -> Result<(), E> {
    let chunk = |c: usize| -> Result<(A, u64), E> {
        let (index, first) = &plan.chunks[c];
        let at = index.chunk_start_offset;
        let bad = |e: mcap::McapError| Error::invalid(path, format!("chunk at byte {at}: {e}"));
        let mut next = first.clone();
        let (mut out, mut read) = (new(), 0u64);
        let mut add = |channel: u16, log_time: u64, data: &[u8]| -> Result<(), E> {
            read += 1;
            if let Some((t, decoder)) = plan.channels.get(&channel) {
                fold(
                    &mut out,
                    Raw {
                        topic: *t,
                        log_time,
                        index: next[*t],
                        data,
                        decoder,
                    },
                )?;
                next[*t] += 1;
            }
            Ok(())
        };
        let whole = CHUNK.with_borrow_mut(|buf| -> Result<bool, E> {
            let Some(records) = chunk_records(bytes, index, buf).map_err(bad)? else {
                return Ok(false);
            };
            for_each_message(records, plan.summary, bad, &mut add)?;
            Ok(true)
        })?;
        if !whole {
            for msg in plan.summary.stream_chunk(bytes, index).map_err(bad)? {
                let msg = msg.map_err(bad)?;
                add(msg.channel.id, msg.log_time, &msg.data)?;
            }
        }
        // The next chunk's first indexes came from this chunk's message
        // index: a chunk that holds other messages than it says is corrupt.
        let want = plan.chunks.get(c + 1).map_or(&plan.counts, |(_, f)| f);
        if next != *want {
            return Err(Error::invalid(
                path,
                format!("chunk at byte {at}: its messages do not match its message index"),
            )
            .into());
        }
        Ok((out, read))
    };
    let (n, window) = (plan.chunks.len(), 4 * rayon::current_num_threads().max(1));
    let mut sink_all = |decoded: Vec<Result<(A, u64), E>>| -> Result<(), E> {
        for d in decoded {
            let (out, read) = d?;
            task.inc(read);
            sink(out)?;
        }
        Ok(())
    };
    // A window of chunks is decoded while the one before it goes to the
    // sink (which may itself be heavy: an encoded row group), so the sink's
    // sequential part does not leave the other threads idle. Its errors
    // come first: they are earlier in the file.
    let mut ready = Vec::new();
    for start in (0..n).step_by(window) {
        if interrupted() {
            return Err(Error::Decode("interrupted".into()).into());
        }
        let mut decoded = Vec::new();
        // In place: the sink runs on this thread (it need not be `Send`).
        let sunk = rayon::in_place_scope(|s| {
            s.spawn(|_| {
                decoded = (start..(start + window).min(n))
                    .into_par_iter()
                    .map(chunk)
                    .collect();
            });
            sink_all(std::mem::take(&mut ready))
        });
        sunk?;
        ready = decoded;
    }
    sink_all(ready)
}

/// Reads the file in order: one thread reads it and decompresses its
/// chunks while the others decode the previous batch (a bounded channel of
/// batches keeps the two overlapped and the memory bounded).
fn read_linear<A: Send, E: From<Error> + Send>(
    bytes: &[u8],
    path: &Path,
    topics: &[&str],
    new: &(dyn Fn() -> A + Sync),
    fold: &(dyn Fn(&mut A, Raw<'_>) -> Result<(), E> + Sync),
    sink: &mut impl FnMut(A) -> Result<(), E>,
    task: &dyn Task,
) -> Result<Scan, E> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Batch, Error>>(2);
    let (back, recycled) = std::sync::mpsc::channel::<Batch>();
    std::thread::scope(|scope| -> Result<Scan, E> {
        let producer = scope.spawn(|| scan(bytes, path, topics, tx, recycled));
        // Owned here, so an early return hangs up and the producer stops.
        let rx = rx;
        for batch in rx.iter() {
            let batch = batch?;
            if interrupted() {
                return Err(Error::Decode("interrupted".into()).into());
            }
            let decoded: Vec<Result<A, E>> = batch
                .messages
                .par_chunks(PART)
                .map(|part| {
                    let mut out = new();
                    for p in part {
                        let raw = Raw {
                            topic: p.topic,
                            log_time: p.log_time,
                            index: p.index,
                            data: &batch.data[p.span.clone()],
                            decoder: &p.decoder,
                        };
                        fold(&mut out, raw)?;
                    }
                    Ok(out)
                })
                .collect();
            task.inc(batch.read);
            // The reader may have finished; a batch it will not reuse is
            // simply dropped.
            let _ = back.send(batch);
            for d in decoded {
                sink(d?)?;
            }
        }
        producer
            .join()
            .map_err(|_| Error::Decode("the MCAP reader thread panicked".into()).into())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mcap_write::McapWriter;
    use crate::progress::NoProgress;

    type Seen = (usize, u64, u64, String);

    fn seen(d: Decoded) -> Seen {
        (d.topic, d.log_time, d.index, format!("{:?}", d.value))
    }

    /// The parallel chunk reader gives exactly what the in-order reader
    /// gives (topic, log time, index within the topic, value, in file
    /// order) on a file of several chunks, interleaved topics and a topic
    /// not asked for.
    #[test]
    fn chunks_in_parallel_read_what_the_file_in_order_reads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.mcap");
        let mut w = McapWriter::create(&path, "test").unwrap();
        let ids: Vec<u16> = ["/a", "/b", "/c"]
            .iter()
            .map(|t| w.add_channel(t, "json", None).unwrap())
            .collect();
        let pad = "x".repeat(900);
        for i in 0..5000u32 {
            let ch = ids[[0, 1, 2, 0, 1][i as usize % 5]];
            let msg = format!(r#"{{"i":{i},"pad":"{pad}"}}"#);
            w.write(ch, i, 1000 + u64::from(i), msg.as_bytes()).unwrap();
        }
        w.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let topics = ["/b", "/a"];
        let plan = ChunkPlan::new(&bytes, &path, &summary, &topics)
            .expect("an indexed file")
            .unwrap();
        assert!(plan.chunks.len() >= 4, "{} chunks", plan.chunks.len());
        assert_eq!(plan.counts, vec![2000, 2000]);

        let mut parallel = Vec::new();
        let stats = read_topics(&path, &topics, &NoProgress, |d| {
            parallel.push(seen(d));
            Ok::<_, Error>(())
        })
        .unwrap();
        assert_eq!(stats.messages, vec![2000, 2000]);

        let decode = |part: &mut Vec<Decoded>, raw: Raw<'_>| -> Result<(), Error> {
            part.push(Decoded {
                topic: raw.topic,
                log_time: raw.log_time,
                index: raw.index,
                value: raw.decode().map_err(Error::Decode)?,
            });
            Ok(())
        };
        let mut linear = Vec::new();
        let task = NoProgress.task("", None);
        let scan = read_linear(
            &bytes,
            &path,
            &topics,
            &Vec::new,
            &decode,
            &mut |part: Vec<Decoded>| {
                linear.extend(part.into_iter().map(seen));
                Ok::<_, Error>(())
            },
            &*task,
        )
        .unwrap();
        assert_eq!(scan.counts, vec![2000, 2000]);
        assert_eq!(parallel.len(), 4000);
        assert_eq!(parallel, linear);
    }

    /// A chunk holding only schema and channel records (flushed by the
    /// metadata record after them, as `lvrep collect` writes its logs) has
    /// no message index: the file is still read chunk by chunk. A file
    /// whose chunks hold messages without indexes is read in order.
    #[test]
    fn a_chunk_without_messages_does_not_stop_the_chunk_plan() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.mcap");
        let mut w = McapWriter::create(&path, "test").unwrap();
        let ch = w.add_channel("/a", "json", None).unwrap();
        w.metadata("m", [("k".to_string(), "v".to_string())].into())
            .unwrap();
        for i in 0..3000u32 {
            let msg = format!(r#"{{"i":{i},"pad":"{}"}}"#, "x".repeat(900));
            w.write(ch, i, u64::from(i), msg.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(summary.chunk_indexes[0].message_index_offsets.is_empty());
        let plan = ChunkPlan::new(&bytes, &path, &summary, &["/a"])
            .expect("read chunk by chunk")
            .unwrap();
        assert_eq!(plan.counts, vec![3000]);
        let mut n = 0;
        read_topics(&path, &["/a"], &NoProgress, |_| {
            n += 1;
            Ok::<_, Error>(())
        })
        .unwrap();
        assert_eq!(n, 3000);

        // The same messages, chunked but with no message indexes at all.
        let unindexed = dir.path().join("unindexed.mcap");
        let mut w = mcap::WriteOptions::new()
            .emit_message_indexes(false)
            .chunk_size(Some(64 * 1024))
            .create(std::io::BufWriter::new(
                std::fs::File::create(&unindexed).unwrap(),
            ))
            .unwrap();
        let id = w.add_channel(0, "/a", "json", &Default::default()).unwrap();
        for i in 0..3000u32 {
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: i,
                log_time: u64::from(i),
                publish_time: u64::from(i),
            };
            w.write_to_known_channel(&header, br#"{"i":1}"#).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&unindexed).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(summary.chunk_indexes.len() > 1);
        assert!(ChunkPlan::new(&bytes, &unindexed, &summary, &["/a"]).is_none());
        let mut n = 0;
        read_topics(&unindexed, &["/a"], &NoProgress, |_| {
            n += 1;
            Ok::<_, Error>(())
        })
        .unwrap();
        assert_eq!(n, 3000);
    }

    /// A chunk whose compressed bytes or saved CRC were damaged is an error
    /// naming the chunk, never rows read from it.
    #[test]
    fn a_damaged_chunk_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.mcap");
        let mut w = McapWriter::create(&path, "test").unwrap();
        let ch = w.add_channel("/a", "json", None).unwrap();
        for i in 0..3000u32 {
            let msg = format!(r#"{{"i":{i},"pad":"{}"}}"#, "y".repeat(i as usize % 700));
            w.write(ch, i, 1000 + u64::from(i), msg.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        let good = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&good).unwrap().unwrap();
        let chunk = summary.chunk_indexes[1].clone();
        let at = chunk.chunk_start_offset as usize;
        // The saved CRC follows the opcode, the length and three u64s.
        for (offset, what) in [
            (at + 9 + 24, "crc"),
            (at + chunk.chunk_length as usize / 2, ""),
        ] {
            let mut bad = good.clone();
            bad[offset] ^= 0x5a;
            std::fs::write(&path, &bad).unwrap();
            let err = read_topics(&path, &["/a"], &NoProgress, |_| Ok::<_, Error>(()))
                .unwrap_err()
                .to_string();
            assert!(err.contains(&format!("chunk at byte {at}:")), "{err}");
            assert!(err.to_lowercase().contains(what), "{err}");
        }
    }
}
