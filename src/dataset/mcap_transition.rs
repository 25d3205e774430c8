//! The MCAP transition layout: one message per transition on one topic
//! (`/lvrep/transition` unless told otherwise), with fields `episode`,
//! `step`, `obs`, `action`, `reward`, `next_obs`, `terminated`,
//! `truncated`, in any of the message encodings `io::mcap` decodes. This is
//! what `lvrep collect` writes ([`super::mcap_log`]); the environment id is
//! taken from its `lvrep.collect` metadata record when the file has one.

use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::cdr::{FlatField, Ros2Decoder};
use crate::io::json::Cursor;
use crate::io::mcap::{Raw, read_topics_fold};
use crate::io::protobuf::FieldDecl;
use crate::io::ros2msg::Primitive;
use crate::progress::Progress;
use prost_reflect::Kind;
use rayon::slice::ParallelSliceMut;

/// The topic `lvrep collect` writes and `ingest` reads by default.
pub const DEFAULT_TOPIC: &str = "/lvrep/transition";

/// One transition message as read, whatever its encoding ([`parse`]).
/// JSON is read by the strict lexer [`parse_json_fast`] or, when it
/// declines, deserialised into it by serde_json; anything both reject goes
/// through the general [`Value`] path, which is more lenient (`2.0` for an
/// integer) and names the field.
///
/// [`Value`]: crate::io::Value
#[derive(serde::Deserialize, Debug, Clone, PartialEq, Default)]
struct TransitionMsg {
    episode: u32,
    step: u32,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f64,
    next_obs: Vec<f32>,
    terminated: bool,
    truncated: bool,
}

/// The strict fast path ([`Cursor`]): exactly the eight fields, once
/// each, in any order, read into `out` (its arrays reused); `None` for
/// anything else (the serde path then decides), leaving `out` partly
/// written.
fn parse_json_fast(data: &[u8], out: &mut TransitionMsg) -> Option<()> {
    let mut c = Cursor::new(data);
    if !c.eat(b'{') {
        return None;
    }
    let mut seen = 0u8;
    let mut once = |bit: u8| {
        let fresh = seen & bit == 0;
        seen |= bit;
        fresh.then_some(())
    };
    loop {
        match c.key()? {
            b"episode" => {
                once(1)?;
                out.episode = u32::try_from(c.uint()?).ok()?;
            }
            b"step" => {
                once(2)?;
                out.step = u32::try_from(c.uint()?).ok()?;
            }
            b"reward" => {
                once(4)?;
                out.reward = c.number()?;
            }
            b"terminated" => {
                once(8)?;
                out.terminated = c.boolean()?;
            }
            b"truncated" => {
                once(16)?;
                out.truncated = c.boolean()?;
            }
            b"obs" => {
                once(32)?;
                out.obs.clear();
                c.floats_f32(&mut out.obs)?;
            }
            b"action" => {
                once(64)?;
                out.action.clear();
                c.floats_f32(&mut out.action)?;
            }
            b"next_obs" => {
                once(128)?;
                out.next_obs.clear();
                c.floats_f32(&mut out.next_obs)?;
            }
            _ => return None,
        }
        if c.eat(b'}') {
            break;
        }
        if !c.eat(b',') {
            return None;
        }
    }
    (c.at_end() && seen == u8::MAX).then_some(())
}

/// The protobuf form `lvrep collect` writes
/// ([`super::mcap_log::transition_descriptor_set`]), decoded by prost's
/// derive when a channel's schema declares exactly these fields
/// ([`PROTO_FIELDS`]); any other schema is decoded dynamically.
#[derive(Clone, PartialEq, prost::Message)]
struct ProtoTransition {
    #[prost(uint32, tag = "1")]
    episode: u32,
    #[prost(uint32, tag = "2")]
    step: u32,
    #[prost(float, repeated, tag = "3")]
    obs: Vec<f32>,
    #[prost(float, repeated, tag = "4")]
    action: Vec<f32>,
    #[prost(float, tag = "5")]
    reward: f32,
    #[prost(float, repeated, tag = "6")]
    next_obs: Vec<f32>,
    #[prost(bool, tag = "7")]
    terminated: bool,
    #[prost(bool, tag = "8")]
    truncated: bool,
}

/// [`ProtoTransition`]'s fields as a schema declares them.
const PROTO_FIELDS: [FieldDecl<'static>; 8] = [
    ("episode", 1, Kind::Uint32, false),
    ("step", 2, Kind::Uint32, false),
    ("obs", 3, Kind::Float, true),
    ("action", 4, Kind::Float, true),
    ("reward", 5, Kind::Float, false),
    ("next_obs", 6, Kind::Float, true),
    ("terminated", 7, Kind::Bool, false),
    ("truncated", 8, Kind::Bool, false),
];

/// Decodes a [`ProtoTransition`] into `out`, its arrays reused; `None`
/// when prost rejects the bytes (the dynamic path then names the error).
fn parse_proto_fast(data: &[u8], out: &mut TransitionMsg) -> Option<()> {
    use prost::Message as _;
    let mut p = ProtoTransition {
        obs: std::mem::take(&mut out.obs),
        action: std::mem::take(&mut out.action),
        next_obs: std::mem::take(&mut out.next_obs),
        ..Default::default()
    };
    p.obs.clear();
    p.action.clear();
    p.next_obs.clear();
    let decoded = p.merge(data).is_ok();
    *out = TransitionMsg {
        episode: p.episode,
        step: p.step,
        obs: p.obs,
        action: p.action,
        reward: f64::from(p.reward),
        next_obs: p.next_obs,
        terminated: p.terminated,
        truncated: p.truncated,
    };
    decoded.then_some(())
}

/// The ROS 2 form `lvrep collect` writes
/// ([`super::mcap_log::TRANSITION_ROS2_DEF`]), read field by field when a
/// channel's schema declares exactly these fields.
const ROS2_FIELDS: [FlatField<'static>; 8] = [
    ("episode", Primitive::UInt32, false),
    ("step", Primitive::UInt32, false),
    ("obs", Primitive::Float32, true),
    ("action", Primitive::Float32, true),
    ("reward", Primitive::Float32, false),
    ("next_obs", Primitive::Float32, true),
    ("terminated", Primitive::Bool, false),
    ("truncated", Primitive::Bool, false),
];

/// Reads a message of [`ROS2_FIELDS`] into `out`, its arrays reused;
/// `None` where the general decoder would fail (it then names the error).
fn parse_cdr_fast(dec: &Ros2Decoder, data: &[u8], out: &mut TransitionMsg) -> Option<()> {
    let mut c = dec.flat_reader(data)?;
    out.episode = c.u32()?;
    out.step = c.u32()?;
    c.f32_seq(&mut out.obs)?;
    c.f32_seq(&mut out.action)?;
    out.reward = f64::from(c.f32()?);
    c.f32_seq(&mut out.next_obs)?;
    out.terminated = c.bool()?;
    out.truncated = c.bool()?;
    Some(())
}

/// Reads one message into `out`: JSON by the fast path or serde_json,
/// protobuf of [`ProtoTransition`]'s schema by prost's derive, CDR of
/// [`ROS2_FIELDS`] field by field, anything else (and what those reject)
/// through the general [`Value`] path.
///
/// [`Value`]: crate::io::Value
fn parse(path: &Path, topic: &str, raw: &Raw<'_>, out: &mut TransitionMsg) -> Result<()> {
    if raw.is_json() {
        if parse_json_fast(raw.data, out).is_some() {
            return Ok(());
        }
        if let Ok(j) = serde_json::from_slice::<TransitionMsg>(raw.data) {
            *out = j;
            return Ok(());
        }
    }
    if raw.protobuf().is_some_and(|p| p.declares(&PROTO_FIELDS))
        && parse_proto_fast(raw.data, out).is_some()
    {
        return Ok(());
    }
    if let Some(dec) = raw.ros2().filter(|d| d.declares(&ROS2_FIELDS))
        && parse_cdr_fast(dec, raw.data, out).is_some()
    {
        return Ok(());
    }
    let value = raw
        .decode()
        .map_err(|e| Error::input(path, format!("topic {topic}, message {}: {e}", raw.index)))?;
    *out = parse_value(path, topic, raw.index, &value)?;
    Ok(())
}

fn parse_value(
    path: &Path,
    topic: &str,
    index: u64,
    v: &crate::io::Value,
) -> Result<TransitionMsg> {
    let at = |what: String| Error::input(path, format!("topic {topic}, message {index}: {what}"));
    let field = |name: &str| {
        v.get_path(name)
            .ok_or_else(|| at(format!("missing field `{name}`")))
    };
    let uint = |name: &str| -> Result<u32> {
        let f = field(name)?;
        f.as_u64()
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| {
                at(format!(
                    "`{name}` must be an unsigned 32-bit integer, found {f}"
                ))
            })
    };
    let flag = |name: &str| -> Result<bool> {
        let f = field(name)?;
        f.as_bool()
            .ok_or_else(|| at(format!("`{name}` must be a bool, found {f}")))
    };
    let floats = |name: &str| -> Result<Vec<f32>> {
        let f = field(name)?;
        let mut out = Vec::new();
        f.extend_f32(&mut out)
            .ok_or_else(|| at(format!("`{name}` must be an array of numbers, found {f}")))?;
        Ok(out)
    };
    let reward = field("reward")?;
    let reward = reward
        .as_f64()
        .ok_or_else(|| at(format!("`reward` must be a number, found {reward}")))?;
    Ok(TransitionMsg {
        episode: uint("episode")?,
        step: uint("step")?,
        obs: floats("obs")?,
        action: floats("action")?,
        next_obs: floats("next_obs")?,
        reward,
        terminated: flag("terminated")?,
        truncated: flag("truncated")?,
    })
}

/// The first of (field, values, expected) whose count differs from the
/// file's, as the error's text.
fn check_dims(fields: &[(&str, usize, usize)]) -> Result<(), String> {
    match fields.iter().find(|(_, got, want)| got != want) {
        Some((name, got, want)) => Err(format!(
            "`{name}` has {got} values, expected {want} (the dimension of the first message)"
        )),
        None => Ok(()),
    }
}

/// The transitions of one part of the file (a chunk, or a slice of a
/// batch), read on one thread.
#[derive(Default)]
struct Part {
    /// Sized by the part's first message.
    t: Option<Transitions>,
    /// The message index of the part's first message.
    first: u64,
    /// (episode << 32 | step, message index), checked for repeats at the end.
    keys: Vec<(u64, u64)>,
    dropped: DropCounts,
    /// The first error in the part; its later messages are not read. It is
    /// reported after a dimension mismatch of the part's first message
    /// with the file's, which comes earlier in the file.
    error: Option<Error>,
    /// The message being read, its arrays reused from message to message.
    scratch: TransitionMsg,
}

impl Part {
    fn add(&mut self, path: &Path, topic: &str, opts: &ReadOptions, raw: &Raw<'_>) -> Result<()> {
        let at = |what: String| {
            Error::input(
                path,
                format!("topic {topic}, message {}: {what}", raw.index),
            )
        };
        parse(path, topic, raw, &mut self.scratch)?;
        let p = &self.scratch;
        let t = self.t.get_or_insert_with(|| {
            self.first = raw.index;
            Transitions::new(p.obs.len(), p.action.len())
        });
        check_dims(&[
            ("obs", p.obs.len(), t.obs_dim),
            ("action", p.action.len(), t.act_dim),
            ("next_obs", p.next_obs.len(), t.obs_dim),
        ])
        .map_err(at)?;
        self.keys
            .push(((u64::from(p.episode) << 32) | u64::from(p.step), raw.index));
        let row = Row {
            episode: p.episode,
            step: p.step,
            obs: &p.obs,
            action: &p.action,
            reward: p.reward as f32,
            next_obs: &p.next_obs,
            terminated: p.terminated,
            truncated: p.truncated,
            timestamp_ns: i64::try_from(raw.log_time).ok(),
        };
        if check_finite(&row, opts, &mut self.dropped, path, || {
            format!("topic {topic}, message {}", raw.index)
        })? {
            t.push(&row);
        }
        Ok(())
    }
}

/// Reads the file's transition messages part by part (in parallel), giving
/// `sink` each part's rows (dimensions checked against the file's first
/// message) and (episode << 32 | step, message index) keys, of every
/// message, kept or dropped, in file order. Returns the drops and the
/// environment the log names. `expected` gets the summary's message count
/// where the file has one.
fn read_parts<E: From<Error> + From<crate::io::Error> + Send>(
    path: &Path,
    opts: &ReadOptions,
    progress: &dyn Progress,
    expected: impl FnOnce(u64),
    mut sink: impl FnMut(Transitions, Vec<(u64, u64)>) -> Result<(), E>,
) -> Result<(DropCounts, Option<String>), E> {
    let topic = opts.topic.as_deref().unwrap_or(DEFAULT_TOPIC);
    let mut dims: Option<(usize, usize)> = None;
    let mut dropped = DropCounts::new();
    let fold = |part: &mut Part, raw: Raw<'_>| -> Result<(), E> {
        if part.error.is_none()
            && let Err(e) = part.add(path, topic, opts, &raw)
        {
            part.error = Some(e);
        }
        Ok(())
    };
    let stats = read_topics_fold(
        path,
        &[topic],
        progress,
        &Part::default,
        &fold,
        expected,
        |part| {
            if let Some(pt) = part.t {
                // The first message of the file fixes the dimensions.
                let (o, a) = *dims.get_or_insert((pt.obs_dim, pt.act_dim));
                check_dims(&[("obs", pt.obs_dim, o), ("action", pt.act_dim, a)]).map_err(
                    |what| {
                        Error::input(
                            path,
                            format!("topic {topic}, message {}: {what}", part.first),
                        )
                    },
                )?;
                if let Some(e) = part.error {
                    return Err(e.into());
                }
                super::schema::merge_drops(&mut dropped, &part.dropped);
                sink(pt, part.keys)?;
            }
            Ok(())
        },
    )?;
    if dims.is_none() {
        return Err(Error::input(path, format!("topic {topic} has no messages")).into());
    }
    // A log `lvrep collect` (or `lvrep export`) wrote names its environment
    // in its metadata record; a log without one (or with an unreadable
    // summary) names none.
    let env = [
        super::mcap_log::METADATA_NAME,
        super::mcap_log::EXPORT_METADATA_NAME,
    ]
    .iter()
    .find_map(|name| stats.metadata.get(*name)?.get("env").cloned());
    Ok((dropped, env))
}

/// Reads every transition message of the file.
pub fn read(path: &Path, opts: &ReadOptions, progress: &dyn Progress) -> Result<Ingested> {
    let topic = opts.topic.as_deref().unwrap_or(DEFAULT_TOPIC);
    let mut t: Option<Transitions> = None;
    let mut keys: Vec<(u64, u64)> = Vec::new();
    // The summary's message count, to size the columns once.
    let expected = std::cell::Cell::new(0usize);
    let hint = |n: u64| expected.set(usize::try_from(n).unwrap_or(0));
    let (dropped, env) = read_parts::<Error>(path, opts, progress, hint, |pt, part_keys| {
        let t = t.get_or_insert_with(|| {
            keys.reserve(expected.get());
            Transitions::with_capacity(pt.obs_dim, pt.act_dim, expected.get())
        });
        t.append(&pt, 0);
        keys.extend_from_slice(&part_keys);
        Ok(())
    })?;
    keys.par_sort_unstable();
    if let Some(w) = keys.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::input(
            path,
            format!(
                "topic {topic}, message {}: episode {} step {} appears twice (first in message {})",
                w[1].1,
                w[0].0 >> 32,
                w[0].0 & 0xffff_ffff,
                w[0].1
            ),
        ));
    }
    Ok(Ingested {
        transitions: t.unwrap_or_default(),
        dropped,
        format: "mcap",
        env,
    })
}

/// Why [`stream`] stopped early.
#[derive(Debug)]
pub enum Halt {
    Error(Error),
    /// A message's (episode, step) is not after the one before it: the
    /// file must be read whole and sorted ([`read`]).
    Unsorted,
}

impl From<Error> for Halt {
    fn from(e: Error) -> Self {
        Halt::Error(e)
    }
}

impl From<crate::io::Error> for Halt {
    fn from(e: crate::io::Error) -> Self {
        Halt::Error(e.into())
    }
}

/// Reads the file's transitions in file order, part by part, into `push`,
/// while every message's (episode, step) comes after the one before it (as
/// a log written while the robot ran has them): the rows are then sorted
/// already, and no whole copy of the file's rows is ever held. Stops with
/// [`Halt::Unsorted`] at the first message out of that order. The
/// `Ingested` it returns holds no rows (they went to `push`).
pub fn stream(
    path: &Path,
    opts: &ReadOptions,
    progress: &dyn Progress,
    mut push: impl FnMut(Transitions) -> Result<()>,
) -> Result<Ingested, Halt> {
    let mut last: Option<u64> = None;
    let (dropped, env) = read_parts::<Halt>(
        path,
        opts,
        progress,
        |_| {},
        |pt, keys| {
            for &(k, _) in &keys {
                if last.is_some_and(|l| l >= k) {
                    return Err(Halt::Unsorted);
                }
                last = Some(k);
            }
            Ok(push(pt)?)
        },
    )?;
    Ok(Ingested {
        transitions: Transitions::default(),
        dropped,
        format: "mcap",
        env,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn serde(s: &str) -> Option<TransitionMsg> {
        serde_json::from_slice(s.as_bytes()).ok()
    }

    /// The fast path into a scratch that held another message before.
    fn fast(s: &str) -> Option<TransitionMsg> {
        let mut out = TransitionMsg {
            obs: vec![9.0; 3],
            action: vec![9.0],
            next_obs: vec![9.0; 40],
            ..Default::default()
        };
        parse_json_fast(s.as_bytes(), &mut out).map(|()| out)
    }

    /// A number written as JSON writers do: shortest round-trip f64 (Rust
    /// and Python alike), f32 widened, long digit strings, exponents.
    fn number(rng: &mut rand_chacha::ChaCha8Rng) -> String {
        let x: f64 = match rng.random_range(0..5) {
            0 => f64::from(rng.random::<f32>() * 20.0 - 10.0),
            1 => (rng.random::<f64>() - 0.5) * 1e6,
            2 => rng.random::<f64>() * 10f64.powi(rng.random_range(-40..40)),
            3 => f64::from(rng.random_range(-5i32..5)),
            _ => -(rng.random::<f64>()),
        };
        match rng.random_range(0..4) {
            0 => format!("{x:e}"),
            1 => format!("{x:.25}"),
            _ => format!("{x}"),
        }
    }

    /// On valid messages the fast path gives exactly what serde_json (with
    /// `float_roundtrip`) gives, for every float, in any field order and
    /// spacing.
    #[test]
    fn the_fast_path_reads_what_serde_json_reads() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut declined = 0;
        for _ in 0..3000 {
            let arr = |rng: &mut rand_chacha::ChaCha8Rng, n: usize| {
                let v: Vec<String> = (0..n).map(|_| number(rng)).collect();
                format!("[{}]", v.join(if rng.random() { "," } else { " , " }))
            };
            let next_len = rng.random_range(0..3);
            let mut fields = [
                format!("\"episode\": {}", rng.random::<u32>()),
                format!("\"step\":{}", rng.random_range(0..1000u32)),
                format!("\"obs\": {}", arr(&mut rng, 17)),
                format!("\"action\": {}", arr(&mut rng, 6)),
                format!("\"reward\": {}", number(&mut rng)),
                format!("\"next_obs\": {}", arr(&mut rng, next_len)),
                format!("\"terminated\": {}", rng.random::<bool>()),
                format!("\"truncated\":{}", rng.random::<bool>()),
            ];
            for i in (1..fields.len()).rev() {
                fields.swap(i, rng.random_range(0..=i));
            }
            let msg = format!(" {{ {} }}\n", fields.join(",\n "));
            let got = fast(&msg);
            // serde_json refuses a number beyond the f32 range in an f32
            // array; the fast path must decline it too.
            let Some(want) = serde(&msg) else {
                assert!(got.is_none(), "{msg}");
                declined += 1;
                continue;
            };
            let got = got.expect("the fast path reads it");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got.obs), bits(&want.obs), "{msg}");
            assert_eq!(bits(&got.action), bits(&want.action), "{msg}");
            assert_eq!(bits(&got.next_obs), bits(&want.next_obs), "{msg}");
            assert_eq!(got.reward.to_bits(), want.reward.to_bits(), "{msg}");
            assert_eq!(got, want, "{msg}");
        }
        assert!(
            declined < 1000,
            "most messages must be read ({declined} declined)"
        );
    }

    /// Anything outside the strict subset is declined (never read as
    /// something else): invalid JSON, escapes, extra or missing fields,
    /// numbers JSON does not allow or f64 cannot hold, integers written as
    /// floats.
    #[test]
    fn the_fast_path_declines_what_it_does_not_handle() {
        let ok = r#"{"episode":1,"step":2,"obs":[1.5],"action":[0],"reward":-0.5,"next_obs":[2],"terminated":false,"truncated":true}"#;
        assert!(fast(ok).is_some());
        for (from, to) in [
            ("\"step\":2", "\"step\":2.0"),
            ("\"step\":2", "\"step\":-2"),
            ("\"step\":2", "\"step\":4294967296"),
            ("1.5", "01.5"),
            ("1.5", "1."),
            ("1.5", ".5"),
            ("1.5", "+1.5"),
            ("1.5", "NaN"),
            ("1.5", "Infinity"),
            ("1.5", "1e400"),
            ("1.5", "1.5e"),
            ("[1.5]", "[1.5,]"),
            ("[1.5]", "[1e39]"),
            ("[1.5]", "[[1.5]]"),
            ("-0.5", "\"-0.5\""),
            ("false", "0"),
            ("\"obs\"", "\"o\\u0062s\""),
            ("\"truncated\":true", "\"truncated\":true,\"extra\":1"),
            (",\"truncated\":true", ""),
            ("\"episode\":1", "\"episode\":1,\"episode\":1"),
            ("}", "} x"),
            ("}", ""),
        ] {
            let bad = ok.replacen(from, to, 1);
            assert_ne!(bad, ok, "{from} not in the message");
            assert!(fast(&bad).is_none(), "{bad}");
        }
    }

    /// A decoder of `lvrep.Transition` with its file descriptor changed by
    /// `edit` (fields in `lvrep collect`'s order: episode, step, obs, ...).
    fn proto_decoder(
        edit: impl FnOnce(&mut prost_types::FileDescriptorProto),
    ) -> crate::io::protobuf::ProtoDecoder {
        use prost::Message as _;
        let mut fds = crate::dataset::mcap_log::transition_descriptor_set();
        edit(&mut fds.file[0]);
        crate::io::protobuf::ProtoDecoder::new("lvrep.Transition", &fds.encode_to_vec()).unwrap()
    }

    /// The dynamic path's reading of `data`, as `parse` falls back to it.
    fn dynamic(dec: &crate::io::protobuf::ProtoDecoder, data: &[u8]) -> TransitionMsg {
        let v = dec.decode(data).unwrap();
        parse_value(Path::new("x.mcap"), "t", 0, &v).unwrap()
    }

    /// Messages of `lvrep collect`'s schema, encoded packed (as prost and
    /// Python write them) or not, with fields left at their defaults (so
    /// absent on the wire), repeated, or unknown to the schema, and
    /// messages concatenated (a later scalar wins, arrays join): prost's
    /// derive reads each exactly as the dynamic decoder does.
    #[test]
    fn the_protobuf_fast_path_reads_what_the_dynamic_decoder_reads() {
        use prost::Message as _;
        use prost_reflect::{DynamicMessage, Value as P};
        let dec = proto_decoder(|_| {});
        assert!(dec.declares(&PROTO_FIELDS));
        // The same fields unpacked, and with an extra field 9 the reader's
        // schema does not know.
        let unpacked = proto_decoder(|file| {
            let fields = &mut file.message_type[0].field;
            for f in fields.iter_mut() {
                f.options = Some(prost_types::FieldOptions {
                    packed: Some(false),
                    ..Default::default()
                });
            }
            let mut extra = fields[0].clone();
            extra.name = Some("extra".into());
            extra.json_name = Some("extra".into());
            extra.number = Some(9);
            fields.push(extra);
        });
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut scratch = TransitionMsg::default();
        for i in 0..400 {
            let writer = if i % 2 == 0 { &dec } else { &unpacked };
            let mut bytes = Vec::new();
            for _ in 0..rng.random_range(1..4) {
                let mut m = DynamicMessage::new(writer.descriptor().clone());
                let floats = |rng: &mut rand_chacha::ChaCha8Rng, most: usize| {
                    let n = rng.random_range(0..most);
                    P::List(
                        (0..n)
                            .map(|_| P::F32(rng.random::<f32>() * 8.0 - 4.0))
                            .collect(),
                    )
                };
                let zero = rng.random_bool(0.2);
                let int =
                    |rng: &mut rand_chacha::ChaCha8Rng| P::U32(if zero { 0 } else { rng.random() });
                for (name, value) in [
                    ("episode", int(&mut rng)),
                    ("step", int(&mut rng)),
                    ("obs", floats(&mut rng, 20)),
                    ("action", floats(&mut rng, 7)),
                    ("reward", P::F32(if zero { 0.0 } else { rng.random() })),
                    ("next_obs", floats(&mut rng, 20)),
                    ("terminated", P::Bool(rng.random())),
                    ("truncated", P::Bool(rng.random())),
                    ("extra", int(&mut rng)),
                ] {
                    if rng.random_bool(0.85)
                        && writer.descriptor().get_field_by_name(name).is_some()
                    {
                        m.set_field_by_name(name, value);
                    }
                }
                bytes.extend(m.encode_to_vec());
            }
            parse_proto_fast(&bytes, &mut scratch).unwrap();
            assert_eq!(scratch, dynamic(&dec, &bytes), "message {i}");
        }
        // A wire type the schema does not allow: declined (the dynamic
        // path then reports it), like the dynamic decoder.
        let bad = [0x0d, 0, 0, 0, 0]; // field 1 as fixed32
        assert!(parse_proto_fast(&bad, &mut scratch).is_none());
        assert!(dec.decode(&bad).is_err());
    }

    /// Any other schema is left to the dynamic decoder: another field,
    /// number or type, a declared default (proto2), a oneof.
    #[test]
    fn the_protobuf_fast_path_needs_exactly_its_schema() {
        use prost_types::field_descriptor_proto::Type;
        let edits: [fn(&mut prost_types::FileDescriptorProto); 5] = [
            |file| {
                let f = &mut file.message_type[0].field;
                let mut extra = f[0].clone();
                extra.name = Some("extra".into());
                extra.json_name = Some("extra".into());
                extra.number = Some(9);
                f.push(extra);
            },
            |file| file.message_type[0].field[1].number = Some(12),
            |file| file.message_type[0].field[4].r#type = Some(Type::Double as i32),
            |file| {
                file.syntax = Some("proto2".into());
                file.message_type[0].field[0].default_value = Some("3".into());
            },
            |file| {
                let m = &mut file.message_type[0];
                m.oneof_decl.push(prost_types::OneofDescriptorProto {
                    name: Some("flag".into()),
                    ..Default::default()
                });
                m.field[6].oneof_index = Some(0);
            },
        ];
        for (i, edit) in edits.into_iter().enumerate() {
            assert!(!proto_decoder(edit).declares(&PROTO_FIELDS), "edit {i}");
        }
        // proto2 without defaults reads as proto3 does: still the fast path.
        assert!(proto_decoder(|file| file.syntax = Some("proto2".into())).declares(&PROTO_FIELDS));
    }

    /// A `lvrep_msgs/msg/Transition` in CDR written by hand in either byte
    /// order (each field aligned to its size from the body's start), and
    /// `pad` bytes after it.
    fn cdr_transition(big: bool, t: &TransitionMsg, pad: usize) -> Vec<u8> {
        let mut body: Vec<u8> = Vec::new();
        let mut put = |bytes: [u8; 4], body: &mut Vec<u8>| {
            body.resize(body.len().next_multiple_of(4), 0);
            body.extend(if big {
                bytes.iter().rev().copied().collect::<Vec<_>>()
            } else {
                bytes.to_vec()
            });
        };
        let seq = |v: &[f32], body: &mut Vec<u8>, put: &mut dyn FnMut([u8; 4], &mut Vec<u8>)| {
            put((v.len() as u32).to_le_bytes(), body);
            for x in v {
                put(x.to_le_bytes(), body);
            }
        };
        put(t.episode.to_le_bytes(), &mut body);
        put(t.step.to_le_bytes(), &mut body);
        seq(&t.obs, &mut body, &mut put);
        seq(&t.action, &mut body, &mut put);
        put((t.reward as f32).to_le_bytes(), &mut body);
        seq(&t.next_obs, &mut body, &mut put);
        body.push(u8::from(t.terminated));
        body.push(u8::from(t.truncated));
        let mut out = vec![0, u8::from(!big), 0, 0];
        out.extend(body);
        out.extend(std::iter::repeat_n(0xee, pad));
        out
    }

    fn ros2_decoder(text: &str) -> Ros2Decoder {
        Ros2Decoder::new("lvrep_msgs/msg/Transition", text).unwrap()
    }

    /// Messages in both byte orders, with empty and long arrays and bytes
    /// after the message, and every truncation of some: the field-by-field
    /// path reads what the general decoder reads and fails where it fails.
    #[test]
    fn the_cdr_fast_path_reads_what_the_general_decoder_reads() {
        let dec = ros2_decoder(crate::dataset::mcap_log::TRANSITION_ROS2_DEF);
        assert!(dec.declares(&ROS2_FIELDS));
        let general = |data: &[u8]| -> Option<TransitionMsg> {
            let v = dec.decode(data).ok()?;
            parse_value(Path::new("x.mcap"), "t", 0, &v).ok()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut scratch = TransitionMsg {
            obs: vec![9.0; 30],
            ..Default::default()
        };
        for i in 0..300 {
            let floats = |rng: &mut rand_chacha::ChaCha8Rng, most: usize| -> Vec<f32> {
                let n = rng.random_range(0..most);
                (0..n).map(|_| rng.random::<f32>() * 8.0 - 4.0).collect()
            };
            let t = TransitionMsg {
                episode: rng.random(),
                step: rng.random(),
                obs: floats(&mut rng, 20),
                action: floats(&mut rng, 7),
                reward: f64::from(rng.random::<f32>()),
                next_obs: floats(&mut rng, 20),
                terminated: rng.random(),
                truncated: rng.random(),
            };
            let big = i % 2 == 1;
            let data = cdr_transition(big, &t, rng.random_range(0..4));
            if !big {
                // The hand-written bytes are what lvrep's writer writes.
                let mut w = crate::io::cdr_write::CdrWriter::new();
                w.u32(t.episode).u32(t.step);
                w.f32_seq(&t.obs).unwrap().f32_seq(&t.action).unwrap();
                w.f32(t.reward as f32).f32_seq(&t.next_obs).unwrap();
                w.bool(t.terminated).bool(t.truncated);
                let want = w.finish();
                assert_eq!(data[..want.len()], want[..]);
            }
            parse_cdr_fast(&dec, &data, &mut scratch).unwrap();
            assert_eq!(Some(&scratch), general(&data).as_ref(), "message {i}");
            assert_eq!(scratch, t, "message {i}");
            if i < 40 {
                for cut in 0..data.len() {
                    let got = parse_cdr_fast(&dec, &data[..cut], &mut scratch).map(|()| &scratch);
                    assert_eq!(
                        got.cloned(),
                        general(&data[..cut]),
                        "message {i} cut at {cut}"
                    );
                }
            }
        }
        // Any non-zero byte is true, to both.
        let mut data = cdr_transition(false, &TransitionMsg::default(), 0);
        *data.last_mut().unwrap() = 7;
        parse_cdr_fast(&dec, &data, &mut scratch).unwrap();
        assert!(scratch.truncated);
        assert_eq!(Some(scratch), general(&data));
    }

    /// Any other schema is left to the general decoder.
    #[test]
    fn the_cdr_fast_path_needs_exactly_its_schema() {
        let def = crate::dataset::mcap_log::TRANSITION_ROS2_DEF;
        for other in [
            def.replace("float32 reward", "float64 reward"),
            def.replace("float32[] obs", "float32[17] obs"),
            def.replace("float32[] obs", "float32[<=17] obs"),
            def.replace("uint32 step", "uint64 step"),
            def.replace("bool truncated\n", "bool truncated\nuint8 extra\n"),
            def.replace("uint32 episode\nuint32 step", "uint32 step\nuint32 episode"),
        ] {
            assert!(!ros2_decoder(&other).declares(&ROS2_FIELDS), "{other}");
        }
        // Constants and comments are not fields.
        let commented = format!("# a transition\nuint8 KIND=3\n{def}");
        assert!(ros2_decoder(&commented).declares(&ROS2_FIELDS));
    }
}

#[cfg(test)]
mod part_tests {
    use super::*;
    use crate::io::mcap_write::McapWriter;
    use crate::progress::NoProgress;

    /// A JSON transition message with `obs_dim` observation values.
    fn message(i: u32, obs_dim: usize) -> String {
        let obs = vec!["0.25"; obs_dim].join(",");
        format!(
            r#"{{"episode":0,"step":{i},"obs":[{obs}],"action":[0.5],"reward":1,"next_obs":[{obs}],"terminated":false,"truncated":false}}"#
        )
    }

    /// Writes `n` messages (obs 40), `bad` replacing some of them, and
    /// returns the path and the index of the second chunk's first message.
    fn log(dir: &Path, n: u32, bad: &[(u32, String)]) -> (std::path::PathBuf, u32) {
        let path = dir.join(format!("log-{}.mcap", bad.first().map_or(0, |b| b.0)));
        let mut w = McapWriter::create(&path, "test").unwrap();
        let ch = w.add_channel(DEFAULT_TOPIC, "json", None).unwrap();
        for i in 0..n {
            let good = message(i, 40);
            // A bad message padded to the good one's length, so the
            // chunks hold the same messages whatever is bad.
            let msg = bad
                .iter()
                .find(|(at, _)| *at == i)
                .map_or_else(|| good.clone(), |(_, m)| format!("{m:<w$}", w = good.len()));
            w.write(ch, i, 1000 + u64::from(i), msg.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut chunks: Vec<_> = summary.chunk_indexes.iter().collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        assert!(chunks.len() >= 2, "{} chunks", chunks.len());
        let first = summary.read_message_indexes(&bytes, chunks[0]).unwrap();
        let second = first.values().map(Vec::len).sum::<usize>() as u32;
        (path, second)
    }

    /// The error of reading the file, the same whether it is read whole or
    /// streamed (its messages are in order).
    fn error(path: &Path) -> String {
        let opts = ReadOptions::default();
        let err = read(path, &opts, &NoProgress)
            .expect_err("an error")
            .to_string();
        match stream(path, &opts, &NoProgress, |_| Ok(())) {
            Err(Halt::Error(e)) => assert_eq!(e.to_string(), err),
            other => panic!("streamed: {other:?}, read: {err}"),
        }
        err
    }

    fn streamed(path: &Path) -> Result<(Transitions, usize), Halt> {
        let mut all = Transitions::new(40, 1);
        let mut parts = 0;
        stream(path, &ReadOptions::default(), &NoProgress, |t| {
            all.append(&t, 0);
            parts += 1;
            Ok(())
        })?;
        Ok((all, parts))
    }

    /// A log in (episode, step) order streams, part by part, the rows a
    /// whole read gives; one message out of order (a swap, a repeat) stops
    /// the stream, and only the whole read says what is wrong.
    #[test]
    fn an_ordered_log_streams_and_a_disordered_one_halts() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = log(dir.path(), 8000, &[]);
        let whole = read(&path, &ReadOptions::default(), &NoProgress).unwrap();
        let (rows, parts) = streamed(&path).unwrap();
        assert!(parts >= 2, "{parts} parts");
        assert_eq!(rows, whole.transitions);

        let (swapped, _) = log(
            dir.path(),
            8000,
            &[(5000, message(7000, 40)), (7000, message(5000, 40))],
        );
        assert!(matches!(streamed(&swapped), Err(Halt::Unsorted)));
        let sorted = read(&swapped, &ReadOptions::default(), &NoProgress).unwrap();
        assert_eq!(sorted.transitions.sorted().step, whole.transitions.step);

        let (repeated, _) = log(dir.path(), 8000, &[(6000, message(3, 40))]);
        assert!(matches!(streamed(&repeated), Err(Halt::Unsorted)));
        let err = read(&repeated, &ReadOptions::default(), &NoProgress).unwrap_err();
        assert!(
            err.to_string()
                .contains("message 6000: episode 0 step 3 appears twice"),
            "{err}"
        );
    }

    /// `ingest` streams an ordered log, and starts again, reading the log
    /// whole, at one found out of order after most of it was streamed: the
    /// dataset is the same as from two ordered logs. A bad second log
    /// leaves no output (a previous one untouched) and no temporary file.
    #[test]
    fn ingest_streams_in_order_starts_again_when_not_and_leaves_nothing_on_error() {
        use crate::dataset::ingest::{IngestSpec, ingest};
        let dir = tempfile::tempdir().unwrap();
        let (ordered, _) = log(dir.path(), 8000, &[]);
        let (swapped, _) = log(
            dir.path(),
            8000,
            &[(7000, message(7900, 40)), (7900, message(7000, 40))],
        );
        let (bad, _) = log(dir.path(), 8000, &[(7500, "{".into())]);
        let out = dir.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let run = |inputs: &[&Path], name: &str| {
            let spec = IngestSpec {
                inputs: inputs.iter().map(|p| p.to_path_buf()).collect(),
                ..Default::default()
            };
            let path = out.join(name);
            ingest(&spec, &path, &NoProgress).map(|r| (r, path))
        };
        let (a, pa) = run(&[&ordered, &ordered], "a.parquet").unwrap();
        let (b, pb) = run(&[&ordered, &swapped], "b.parquet").unwrap();
        assert_eq!((a.meta.transitions, a.meta.episodes), (16000, 2));
        assert_eq!((b.meta.transitions, b.meta.episodes), (16000, 2));
        // The same rows; only the swapped messages' log times moved with them.
        let load = |p: &Path| {
            let mut t = crate::dataset::parquet::load(p).unwrap().1;
            t.timestamp_ns.clear();
            t
        };
        assert!(load(&pa) == load(&pb), "the same rows");

        std::fs::write(out.join("c.parquet"), b"before").unwrap();
        let err = run(&[&ordered, &bad], "c.parquet").unwrap_err().to_string();
        assert!(err.contains("message 7500"), "{err}");
        assert_eq!(std::fs::read(out.join("c.parquet")).unwrap(), b"before");
        let mut left: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, ["a.parquet", "b.parquet", "c.parquet"]);
    }

    /// Chunks are read in parallel, each into its own part; the error is
    /// still the file's first bad message, whether it opens a chunk (a
    /// dimension that differs from the file's, found only when the parts
    /// are joined) or lies inside one, and whatever follows it in its chunk.
    #[test]
    fn the_first_bad_message_is_named_across_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let n = 8000;
        let (_, b) = log(dir.path(), n, &[]);
        let short = |i| message(i, 2);
        let broken = || "{".to_string();
        for (bad, at, what) in [
            (
                vec![(b, short(b)), (b + 1, broken())],
                b,
                "`obs` has 2 values, expected 40",
            ),
            (
                vec![(b - 1, short(b - 1)), (b, broken())],
                b - 1,
                "`obs` has 2 values",
            ),
            (
                vec![(b + 3, broken()), (b + 4, short(b + 4))],
                b + 3,
                "message",
            ),
            (vec![(0, short(0))], 1, "`obs` has 40 values, expected 2"),
        ] {
            let (path, second) = log(dir.path(), n, &bad);
            assert_eq!(
                second, b,
                "the chunking does not depend on the bad messages"
            );
            let err = error(&path);
            assert!(
                err.contains(&format!("message {at}:")) && err.contains(what),
                "{at}: {err}"
            );
        }
    }
}
