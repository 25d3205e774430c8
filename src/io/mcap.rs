//! MCAP files: the messages of chosen topics, decoded to [`Value`] by their
//! channel's message encoding (`json`, `protobuf`, `cdr` with `ros2msg`).
//!
//! Chunks are decompressed in file order (lz4, zstd or none, CRCs checked),
//! and messages are decoded in parallel batches, delivered to the caller in
//! file order with their log time and their index within their topic.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::SyncSender;

use mcap::read::{Options, RawMessageStream};
use rayon::prelude::*;

use super::{Error, Value, cdr::Ros2Decoder, json, protobuf::ProtoDecoder};
use crate::progress::{Progress, interrupted};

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

/// Messages decoded per parallel batch.
const BATCH: usize = 16 * 1024;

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
    sink: impl FnMut(Decoded) -> Result<(), E>,
) -> Result<ReadStats, E> {
    let decode = |raw: Raw<'_>| -> Result<Decoded, E> {
        let value = raw.decode().map_err(|e| {
            Error::invalid(
                path,
                format!("topic {}, message {}: {e}", topics[raw.topic], raw.index),
            )
        })?;
        Ok(Decoded {
            topic: raw.topic,
            log_time: raw.log_time,
            index: raw.index,
            value,
        })
    };
    read_topics_with(path, topics, progress, &decode, |_| {}, sink)
}

/// [`read_topics`] with a `map` that decodes each message into what the
/// caller keeps, run in parallel (so decoding and per-message extraction
/// cost no sequential time); `sink` gets the results in file order.
/// `expected` is called first with the summary's message count of the
/// topics, when the file has a summary with statistics (a sizing hint).
pub fn read_topics_with<T: Send, E: From<Error> + Send>(
    path: &Path,
    topics: &[&str],
    progress: &dyn Progress,
    map: &(dyn Fn(Raw<'_>) -> Result<T, E> + Sync),
    expected: impl FnOnce(u64),
    mut sink: impl FnMut(T) -> Result<(), E>,
) -> Result<ReadStats, E> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if !bytes.starts_with(MAGIC) {
        return Err(Error::invalid(path, "not an MCAP file (bad magic)").into());
    }
    let summary = mcap::Summary::read(&bytes).ok().flatten();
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
    // One thread reads the file and decompresses its chunks while the
    // others decode the previous batch: a bounded channel of batches keeps
    // the two overlapped and the memory bounded.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Batch, Error>>(2);
    let (back, recycled) = std::sync::mpsc::channel::<Batch>();
    let scanned = std::thread::scope(|scope| -> Result<Scan, E> {
        let producer = scope.spawn(|| scan(&bytes, path, topics, tx, recycled));
        // Owned here, so an early return hangs up and the producer stops.
        let rx = rx;
        for batch in rx.iter() {
            let batch = batch?;
            if interrupted() {
                return Err(Error::Decode("interrupted".into()).into());
            }
            let decoded: Vec<Result<T, E>> = batch
                .messages
                .par_iter()
                .map(|p| {
                    map(Raw {
                        topic: p.topic,
                        log_time: p.log_time,
                        index: p.index,
                        data: &batch.data[p.span.clone()],
                        decoder: &p.decoder,
                    })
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
    })?;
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
                    let m = mcap::read::metadata(&bytes, i).ok()?;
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
