//! MCAP files: the messages of chosen topics, decoded to [`Value`] by their
//! channel's message encoding (`json`, `protobuf`, `cdr` with `ros2msg`).
//!
//! Chunks are decompressed in file order (lz4, zstd or none, CRCs checked),
//! and messages are decoded in parallel batches, delivered to the caller in
//! file order with their log time and their index within their topic.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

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
}

/// Messages decoded per parallel batch.
const BATCH: usize = 16 * 1024;

struct Pending {
    topic: usize,
    log_time: u64,
    index: u64,
    decoder: Arc<Decoder>,
    data: Vec<u8>,
}

/// Reads every message on `topics`, calling `sink` in file order. A topic
/// the file never declares is an error naming the topics it has; a message
/// that does not decode is an error naming its topic and index.
pub fn read_topics<E: From<Error>>(
    path: &Path,
    topics: &[&str],
    progress: &dyn Progress,
    mut sink: impl FnMut(Decoded) -> Result<(), E>,
) -> Result<ReadStats, E> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if !bytes.starts_with(MAGIC) {
        return Err(Error::invalid(path, "not an MCAP file (bad magic)").into());
    }
    let total = mcap::Summary::read(&bytes)
        .ok()
        .flatten()
        .and_then(|s| s.stats.map(|st| st.message_count));
    let task = progress.task(&format!("reading {}", path.display()), total);
    let stream = RawMessageStream::new_with_options(&bytes, Options::ValidateChunkCrcs.into())
        .map_err(|e| Error::invalid(path, format!("not a readable MCAP file: {e}")))?;
    let mut stream = stream;
    // Per channel id: the requested topic and its decoder, or None to skip.
    let mut channels: HashMap<u16, Option<(usize, Arc<Decoder>)>> = HashMap::new();
    let mut seen_topics: Vec<String> = Vec::new();
    let mut counts = vec![0u64; topics.len()];
    let mut pending: Vec<Pending> = Vec::with_capacity(BATCH);
    let mut read = 0u64;
    let mut reported = 0u64;
    loop {
        let next = stream.next();
        let done = next.is_none();
        if let Some(msg) = next {
            let msg = msg.map_err(|e| {
                Error::invalid(
                    path,
                    format!("corrupt or truncated MCAP after {read} messages: {e}"),
                )
            })?;
            read += 1;
            let id = msg.header.channel_id;
            if let std::collections::hash_map::Entry::Vacant(slot) = channels.entry(id) {
                let ch = stream.get_channel(id).ok_or_else(|| {
                    Error::invalid(
                        path,
                        format!("message {read} refers to unknown channel {id}"),
                    )
                })?;
                seen_topics.push(ch.topic.clone());
                let entry = match topics.iter().position(|t| *t == ch.topic) {
                    Some(t) => {
                        let dec = Decoder::for_channel(&ch).map_err(|e| {
                            Error::invalid(path, format!("topic {}: {e}", ch.topic))
                        })?;
                        Some((t, Arc::new(dec)))
                    }
                    None => None,
                };
                slot.insert(entry);
            }
            if let Some(Some((t, dec))) = channels.get(&id) {
                pending.push(Pending {
                    topic: *t,
                    log_time: msg.header.log_time,
                    index: counts[*t],
                    decoder: dec.clone(),
                    data: msg.data.into_owned(),
                });
                counts[*t] += 1;
            }
        }
        if pending.len() >= BATCH || (done && !pending.is_empty()) {
            if interrupted() {
                return Err(Error::Decode("interrupted".into()).into());
            }
            let decoded: Vec<Result<Decoded, Error>> = pending
                .par_drain(..)
                .map(|p| {
                    let value = p.decoder.decode(&p.data).map_err(|e| {
                        Error::invalid(
                            path,
                            format!("topic {}, message {}: {e}", topics[p.topic], p.index),
                        )
                    })?;
                    Ok(Decoded {
                        topic: p.topic,
                        log_time: p.log_time,
                        index: p.index,
                        value,
                    })
                })
                .collect();
            task.inc(read - reported);
            reported = read;
            for d in decoded {
                sink(d?)?;
            }
        }
        if done {
            break;
        }
    }
    task.finish();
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
    Ok(ReadStats { messages: counts })
}
