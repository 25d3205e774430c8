//! The MCAP stream layout: topics logged at their own rates, as robots log
//! them, turned into transitions by a mapping TOML that names the step clock,
//! the field paths of obs, action and reward, and the episode markers. Every
//! field is aligned to a clock message by log time (latest at or before), and
//! a step whose fields are missing or too old is dropped and counted, never
//! filled in.
//!
//! Reading is two passes: [`read`] extracts from each decoded message only
//! the numbers the mapping asks for into compact per-topic arrays, then a
//! pure function (`align`) sorts them by log time and builds the transitions,
//! so every alignment rule is testable without a file.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::Value;
use crate::io::mcap::{Decoded, read_topics};
use crate::progress::{Progress, interrupted};

/// The largest age, in milliseconds, of a message aligned to a step when the
/// mapping has no `align.max_gap_ms`.
pub const DEFAULT_MAX_GAP_MS: f64 = 50.0;

/// The episode event value that closes an episode when the mapping has no
/// `episode.end_value`.
pub const DEFAULT_END_VALUE: &str = "end";

/// The format name recorded in the dataset's `source` metadata.
pub const FORMAT: &str = "mcap-stream";

/// How the topics of one kind of log become transitions (the mapping TOML).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    pub clock: Clock,
    /// Concatenated in this order into `obs` (and `next_obs`).
    pub obs: Vec<Field>,
    pub action: Field,
    pub reward: Field,
    /// Without it, the whole file is one episode.
    pub episode: Option<EpisodeSpec>,
    #[serde(default)]
    pub align: Align,
}

/// The topic whose messages define the steps.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Clock {
    pub topic: String,
}

/// A value at a dotted path (`state.q`) in the messages of a topic.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Field {
    pub topic: String,
    pub path: String,
}

/// Episode boundaries: a message whose `path` equals `end_value` closes the
/// episode; `terminated_path`, when given, says whether it ended in a
/// terminal state (otherwise it was cut: truncated).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSpec {
    pub topic: String,
    pub path: String,
    pub terminated_path: Option<String>,
    #[serde(default = "default_end_value")]
    pub end_value: String,
}

fn default_end_value() -> String {
    DEFAULT_END_VALUE.to_string()
}

/// How far an aligned message may lag the time it is aligned at.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Align {
    #[serde(default = "default_max_gap_ms")]
    pub max_gap_ms: f64,
}

fn default_max_gap_ms() -> f64 {
    DEFAULT_MAX_GAP_MS
}

impl Default for Align {
    fn default() -> Self {
        Align {
            max_gap_ms: DEFAULT_MAX_GAP_MS,
        }
    }
}

impl Mapping {
    /// Reads a mapping TOML. Unknown keys, missing sections and an empty
    /// `obs` list are errors naming the file and the key.
    pub fn load(path: &Path) -> Result<Mapping> {
        let text = std::fs::read_to_string(path).map_err(|e| crate::io::Error::io(path, e))?;
        Mapping::parse(&text).map_err(|msg| Error::Mapping {
            path: path.to_path_buf(),
            msg,
        })
    }

    /// Parses and validates mapping text; the error is toml's message (with
    /// its line and column) or names the offending key.
    fn parse(text: &str) -> Result<Mapping, String> {
        let m: Mapping = toml::from_str(text).map_err(|e| e.to_string().trim_end().to_string())?;
        m.validate()?;
        Ok(m)
    }

    /// What serde cannot check: values that parse but mean nothing.
    fn validate(&self) -> Result<(), String> {
        if self.obs.is_empty() {
            return Err("`obs` is empty: at least one [[obs]] entry is needed".into());
        }
        let mut topics = vec![("clock.topic".to_string(), &self.clock.topic)];
        topics.extend(
            self.obs
                .iter()
                .enumerate()
                .map(|(i, o)| (format!("obs[{i}].topic"), &o.topic)),
        );
        topics.push(("action.topic".into(), &self.action.topic));
        topics.push(("reward.topic".into(), &self.reward.topic));
        if let Some(e) = &self.episode {
            topics.push(("episode.topic".into(), &e.topic));
        }
        if let Some((key, _)) = topics.iter().find(|(_, t)| t.is_empty()) {
            return Err(format!("`{key}` is empty"));
        }
        let gap = self.align.max_gap_ms;
        if !(gap.is_finite() && gap >= 0.0) {
            return Err(format!(
                "`align.max_gap_ms` must be a non-negative number of milliseconds, not {gap}"
            ));
        }
        Ok(())
    }

    /// The distinct topics to read, in the order the mapping first names them.
    pub fn topics(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        let named = std::iter::once(&self.clock.topic)
            .chain(self.obs.iter().map(|o| &o.topic))
            .chain([&self.action.topic, &self.reward.topic])
            .chain(self.episode.iter().map(|e| &e.topic));
        for t in named {
            if !out.contains(t) {
                out.push(t.clone());
            }
        }
        out
    }
}

/// Reads the transitions of an MCAP file in the stream layout that `mapping`
/// describes (format `mcap-stream`).
pub fn read(
    path: &Path,
    mapping: &Mapping,
    opts: &ReadOptions,
    progress: &dyn Progress,
) -> Result<Ingested> {
    // A mapping built in code has not been through `load`.
    mapping
        .validate()
        .map_err(|msg| Error::input(path, format!("mapping: {msg}")))?;
    let topics = mapping.topics();
    let names: Vec<&str> = topics.iter().map(String::as_str).collect();
    let mut collector = Collector::new(path, mapping, &topics);
    read_topics(path, &names, progress, |d| collector.add(d))?;
    let streams = collector.finish()?;
    let (transitions, dropped) = align(path, streams, opts, mapping.align.max_gap_ms)?;
    Ok(Ingested {
        transitions,
        dropped,
        format: FORMAT,
        env: None,
    })
}

// ---------------------------------------------------------------------------
// What the alignment needs from the file
// ---------------------------------------------------------------------------

/// The numbers at one path in the messages of one topic: in file order as
/// collected, sorted by log time once `align` has them.
#[derive(Debug, Clone)]
struct Series {
    path: String,
    /// Values per message that has the path; known from the first such one.
    dim: Option<usize>,
    /// Index (within the topic) of the first message that has the path.
    first_with: u64,
    time: Vec<u64>,
    /// Where each message's values start in `values` (in units of `dim`),
    /// or `None` when the message lacks the path.
    slot: Vec<Option<u32>>,
    values: Vec<f32>,
}

impl Series {
    fn new(path: &str) -> Self {
        Series {
            path: path.to_string(),
            dim: None,
            first_with: 0,
            time: Vec::new(),
            slot: Vec::new(),
            values: Vec::new(),
        }
    }

    /// Records the value at the path of one message (`None`: the message
    /// lacks it). The error says what is wrong with the value, for the
    /// caller to place.
    fn push(&mut self, time: u64, index: u64, value: Option<&Value>) -> Result<(), String> {
        let slot = match value {
            // JSON's null is how loggers write "no reading": absent, not an error.
            None | Some(Value::Null) => None,
            Some(v) => {
                let start = self.values.len();
                let n = v.extend_f32(&mut self.values).ok_or_else(|| {
                    format!(
                        "`{}` is a {}, not a number or an array of numbers",
                        self.path,
                        v.kind()
                    )
                })?;
                let dim = *self.dim.get_or_insert_with(|| {
                    self.first_with = index;
                    n
                });
                if n != dim {
                    self.values.truncate(start);
                    return Err(format!(
                        "`{}` has {n} values, but message {} (the first with this path) has {dim}",
                        self.path, self.first_with
                    ));
                }
                // With dim 0 every slot is empty, so any position will do.
                let count = start.checked_div(dim).unwrap_or(0);
                Some(
                    u32::try_from(count)
                        .map_err(|_| "more than 2^32 messages on one topic".to_string())?,
                )
            }
        };
        self.time.push(time);
        self.slot.push(slot);
        Ok(())
    }

    fn sort(&mut self) {
        if let Some(p) = sort_order(&self.time) {
            permute(&mut self.time, &p);
            permute(&mut self.slot, &p);
        }
    }

    /// Appends to `out` the values of the latest message at or before `t`.
    fn align_at(&self, t: u64, max_gap_ns: f64, out: &mut Vec<f32>) -> Aligned {
        let i = self.time.partition_point(|&x| x <= t);
        let (Some(i), Some(dim)) = (i.checked_sub(1), self.dim) else {
            return Aligned::Missing;
        };
        let Some(slot) = self.slot[i] else {
            return Aligned::Missing;
        };
        let start = slot as usize * dim;
        out.extend_from_slice(&self.values[start..start + dim]);
        if (t - self.time[i]) as f64 > max_gap_ns {
            Aligned::Gap
        } else {
            Aligned::Fresh
        }
    }
}

/// What aligning one or several series at a time found; the worse wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Aligned {
    Fresh,
    /// Present but older than the largest gap.
    Gap,
    /// No message at or before the time, or the path absent in it.
    Missing,
}

/// The clock messages.
#[derive(Debug, Clone, Default)]
struct Ticks {
    time: Vec<u64>,
    index: Vec<u64>,
}

/// The reward messages (each has a number: the collector checks).
#[derive(Debug, Clone, Default)]
struct Rewards {
    time: Vec<u64>,
    value: Vec<f32>,
}

impl Rewards {
    /// The latest reward with `after < time <= upto`.
    fn latest_in(&self, after: u64, upto: u64) -> Option<f32> {
        let i = self.time.partition_point(|&x| x <= upto).checked_sub(1)?;
        (self.time[i] > after).then(|| self.value[i])
    }
}

/// An episode message that closes an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
struct End {
    time: u64,
    terminated: bool,
}

/// Everything the alignment reads, extracted from the file.
#[derive(Debug, Clone)]
struct Streams {
    clock_topic: String,
    clock: Ticks,
    obs: Vec<Series>,
    action: Series,
    reward: Rewards,
    ends: Vec<End>,
}

/// The stable order that sorts `time`, or `None` when it is sorted already.
fn sort_order(time: &[u64]) -> Option<Vec<usize>> {
    if time.is_sorted() {
        return None;
    }
    let mut p: Vec<usize> = (0..time.len()).collect();
    p.sort_by_key(|&i| time[i]);
    Some(p)
}

fn permute<T: Copy>(v: &mut Vec<T>, order: &[usize]) {
    *v = order.iter().map(|&i| v[i]).collect();
}

// ---------------------------------------------------------------------------
// Extraction, message by message
// ---------------------------------------------------------------------------

/// Picks the mapped fields out of each decoded message as it arrives, so no
/// whole message outlives its decoding.
struct Collector<'a> {
    path: &'a Path,
    mapping: &'a Mapping,
    topics: &'a [String],
    clock: usize,
    /// Per requested topic: the obs entries it feeds.
    obs_of: Vec<Vec<usize>>,
    action: usize,
    reward: usize,
    episode: Option<usize>,
    /// Per requested topic: messages seen, and the field paths of the first
    /// (for the error about a path found in no message).
    seen: Vec<u64>,
    first_fields: Vec<Option<Vec<String>>>,
    streams: Streams,
}

impl<'a> Collector<'a> {
    fn new(path: &'a Path, mapping: &'a Mapping, topics: &'a [String]) -> Self {
        let pos = |t: &str| topics.iter().position(|x| x == t).unwrap_or(usize::MAX);
        let mut obs_of = vec![Vec::new(); topics.len()];
        for (i, o) in mapping.obs.iter().enumerate() {
            if let Some(v) = obs_of.get_mut(pos(&o.topic)) {
                v.push(i);
            }
        }
        Collector {
            path,
            mapping,
            topics,
            clock: pos(&mapping.clock.topic),
            obs_of,
            action: pos(&mapping.action.topic),
            reward: pos(&mapping.reward.topic),
            episode: mapping.episode.as_ref().map(|e| pos(&e.topic)),
            seen: vec![0; topics.len()],
            first_fields: vec![None; topics.len()],
            streams: Streams {
                clock_topic: mapping.clock.topic.clone(),
                clock: Ticks::default(),
                obs: mapping.obs.iter().map(|o| Series::new(&o.path)).collect(),
                action: Series::new(&mapping.action.path),
                reward: Rewards::default(),
                ends: Vec::new(),
            },
        }
    }

    fn add(&mut self, d: Decoded) -> Result<()> {
        let (topic, path, topics) = (d.topic, self.path, self.topics);
        let at = |msg: String| {
            Error::input(
                path,
                format!("topic {}, message {}: {msg}", topics[topic], d.index),
            )
        };
        let v = &d.value;
        if self.first_fields[topic].is_none() {
            self.first_fields[topic] = Some(field_paths(v));
        }
        self.seen[topic] += 1;
        if topic == self.clock {
            self.streams.clock.time.push(d.log_time);
            self.streams.clock.index.push(d.index);
        }
        for &i in &self.obs_of[topic] {
            let s = &mut self.streams.obs[i];
            let value = v.get_path(&self.mapping.obs[i].path);
            s.push(d.log_time, d.index, value)
                .map_err(|e| at(format!("obs[{i}] {e}")))?;
        }
        if topic == self.action {
            let value = v.get_path(&self.mapping.action.path);
            self.streams
                .action
                .push(d.log_time, d.index, value)
                .map_err(|e| at(format!("action {e}")))?;
        }
        if topic == self.reward {
            let p = &self.mapping.reward.path;
            let r = match v.get_path(p) {
                None => return Err(at(format!("reward path `{p}` is not in the message"))),
                Some(x) => x
                    .as_f64()
                    .ok_or_else(|| at(format!("reward `{p}` is a {}, not a number", x.kind())))?,
            };
            self.streams.reward.time.push(d.log_time);
            self.streams.reward.value.push(r as f32);
        }
        if let (Some(e), Some(spec)) = (self.episode, &self.mapping.episode)
            && topic == e
            && matches!(v.get_path(&spec.path), Some(Value::String(s)) if *s == spec.end_value)
        {
            let terminated = match &spec.terminated_path {
                None => false,
                Some(p) => match v.get_path(p) {
                    Some(Value::Bool(b)) => *b,
                    None => {
                        return Err(at(format!(
                            "the `{}` message has no `{p}` (terminated_path)",
                            spec.end_value
                        )));
                    }
                    Some(x) => {
                        return Err(at(format!(
                            "terminated `{p}` is a {}, not a bool",
                            x.kind()
                        )));
                    }
                },
            };
            self.streams.ends.push(End {
                time: d.log_time,
                terminated,
            });
        }
        Ok(())
    }

    /// The extracted streams, once every message is in; an obs or action
    /// path found in no message is an error (most likely a typo).
    fn finish(self) -> Result<Streams> {
        let fields = self
            .mapping
            .obs
            .iter()
            .enumerate()
            .map(|(i, o)| (format!("obs[{i}]"), o));
        let fields = fields.chain(std::iter::once((
            "action".to_string(),
            &self.mapping.action,
        )));
        let series = self
            .streams
            .obs
            .iter()
            .chain(std::iter::once(&self.streams.action));
        for ((what, field), s) in fields.zip(series) {
            if s.dim.is_some() {
                continue;
            }
            let t = self
                .topics
                .iter()
                .position(|x| *x == field.topic)
                .unwrap_or(usize::MAX);
            let n = self.seen.get(t).copied().unwrap_or(0);
            let msg = match self.first_fields.get(t).and_then(Option::as_ref) {
                None => format!(
                    "topic {}: no messages, so {what} path `{}` has no value",
                    field.topic, field.path
                ),
                Some(list) => format!(
                    "topic {}: {what} path `{}` has a value in none of its {n} messages (the first message has {})",
                    field.topic,
                    field.path,
                    describe_fields(list)
                ),
            };
            return Err(Error::input(self.path, msg));
        }
        Ok(self.streams)
    }
}

/// Dotted paths of the leaves of a message (lists count as leaves).
fn field_paths(v: &Value) -> Vec<String> {
    fn walk(v: &Value, prefix: &str, out: &mut Vec<String>) {
        if let Value::Struct(fields) = v {
            for (k, x) in fields {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match x {
                    Value::Struct(_) => walk(x, &p, out),
                    _ => out.push(p),
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(v, "", &mut out);
    out
}

fn describe_fields(list: &[String]) -> String {
    const SHOWN: usize = 40;
    if list.is_empty() {
        return "no fields".into();
    }
    let mut s = format!(
        "fields {}",
        list.iter()
            .take(SHOWN)
            .map(|f| format!("`{f}`"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if list.len() > SHOWN {
        s.push_str(&format!(", … ({} in all)", list.len()));
    }
    s
}

// ---------------------------------------------------------------------------
// Alignment
// ---------------------------------------------------------------------------

/// Why a step is dropped, in the order the checks run.
const MISSING_OBS: &str = "missing_obs";
const MISSING_ACTION: &str = "missing_action";
const GAP_EXCEEDED: &str = "gap_exceeded";
const NO_NEXT_OBS: &str = "no_next_obs";
const MISSING_REWARD: &str = "missing_reward";

/// Clock steps `start..stop` form one episode, closed by `end` if any.
struct Segment {
    start: usize,
    stop: usize,
    end: Option<End>,
}

/// Splits the sorted clock ticks into episodes: an end marker at t_e closes
/// the ticks with t_k < t_e since the previous close; one with no tick since
/// closes nothing; ticks after the last end form a trailing episode.
fn segments(ticks: &[u64], ends: &[End]) -> Vec<Segment> {
    let mut out = Vec::new();
    let mut start = 0;
    for end in ends {
        let stop = ticks.partition_point(|&t| t < end.time);
        if stop > start {
            out.push(Segment {
                start,
                stop,
                end: Some(*end),
            });
            start = stop;
        }
    }
    if start < ticks.len() {
        out.push(Segment {
            start,
            stop: ticks.len(),
            end: None,
        });
    }
    out
}

/// The first failing check names a dropped step; otherwise its reward. The
/// next observation's age is checked after `no_next_obs`, as a step without
/// one has no time to check it at (the fixtures' reference does the same).
fn verdict(
    now: Aligned,
    then: Option<Aligned>,
    action: Aligned,
    reward: Option<f32>,
) -> Result<f32, &'static str> {
    use Aligned::{Gap, Missing};
    if now == Missing || then == Some(Missing) {
        return Err(MISSING_OBS);
    }
    if action == Missing {
        return Err(MISSING_ACTION);
    }
    if now == Gap || action == Gap {
        return Err(GAP_EXCEEDED);
    }
    let Some(then) = then else {
        return Err(NO_NEXT_OBS);
    };
    if then == Gap {
        return Err(GAP_EXCEEDED);
    }
    reward.ok_or(MISSING_REWARD)
}

fn align_obs(obs: &[Series], t: u64, max_gap_ns: f64, out: &mut Vec<f32>) -> Aligned {
    out.clear();
    obs.iter()
        .map(|s| s.align_at(t, max_gap_ns, out))
        .max()
        .unwrap_or(Aligned::Fresh)
}

/// Builds the transitions from the extracted streams (in file order: they
/// are sorted here, stably, by log time). Rows carry the source episode
/// ordinal; [`Transitions::normalise`] renumbers them later.
fn align(
    path: &Path,
    mut s: Streams,
    opts: &ReadOptions,
    max_gap_ms: f64,
) -> Result<(Transitions, DropCounts)> {
    if let Some(p) = sort_order(&s.clock.time) {
        permute(&mut s.clock.time, &p);
        permute(&mut s.clock.index, &p);
    }
    for w in 0..s.clock.time.len().saturating_sub(1) {
        if s.clock.time[w] == s.clock.time[w + 1] {
            return Err(Error::input(
                path,
                format!(
                    "topic {}: clock messages {} and {} have the same log time {}, so they cannot be two steps",
                    s.clock_topic,
                    s.clock.index[w],
                    s.clock.index[w + 1],
                    s.clock.time[w]
                ),
            ));
        }
    }
    for o in &mut s.obs {
        o.sort();
    }
    s.action.sort();
    if let Some(p) = sort_order(&s.reward.time) {
        permute(&mut s.reward.time, &p);
        permute(&mut s.reward.value, &p);
    }
    // Stable: of two end markers at one time, the first written closes.
    s.ends.sort_by_key(|e| e.time);

    let max_gap_ns = max_gap_ms * 1e6;
    let obs_dim: usize = s.obs.iter().filter_map(|o| o.dim).sum();
    let act_dim = s.action.dim.unwrap_or(0);
    let mut out = Transitions::new(obs_dim, act_dim);
    let mut dropped = DropCounts::new();
    let (mut obs, mut next_obs, mut action) = (Vec::new(), Vec::new(), Vec::new());
    let ticks = &s.clock.time;
    for (ordinal, seg) in segments(ticks, &s.ends).into_iter().enumerate() {
        let episode = u32::try_from(ordinal).map_err(|_| {
            Error::input(
                path,
                format!("topic {}: more than 2^32 episodes", s.clock_topic),
            )
        })?;
        for k in seg.start..seg.stop {
            if k % 4096 == 0 && interrupted() {
                return Err(Error::Interrupted);
            }
            let t = ticks[k];
            let last = k + 1 == seg.stop;
            let next = if last {
                seg.end.map(|e| e.time)
            } else {
                Some(ticks[k + 1])
            };
            let now = align_obs(&s.obs, t, max_gap_ns, &mut obs);
            let then = next.map(|tn| align_obs(&s.obs, tn, max_gap_ns, &mut next_obs));
            action.clear();
            let act = s.action.align_at(t, max_gap_ns, &mut action);
            let reward = next.and_then(|tn| s.reward.latest_in(t, tn));
            let reward = match verdict(now, then, act, reward) {
                Ok(r) => r,
                Err(reason) => {
                    *dropped.entry(reason.to_string()).or_default() += 1;
                    continue;
                }
            };
            let step = u32::try_from(k - seg.start).map_err(|_| {
                Error::input(
                    path,
                    format!(
                        "topic {}: more than 2^32 steps in one episode",
                        s.clock_topic
                    ),
                )
            })?;
            let terminated = last && seg.end.is_some_and(|e| e.terminated);
            let row = Row {
                episode,
                step,
                obs: &obs,
                action: &action,
                reward,
                next_obs: &next_obs,
                terminated,
                truncated: last && seg.end.is_some() && !terminated,
                timestamp_ns: i64::try_from(t).ok(),
            };
            let index = s.clock.index[k];
            if check_finite(&row, opts, &mut dropped, path, || {
                format!("topic {}, clock message {index}", s.clock_topic)
            })? {
                out.push(&row);
            }
        }
    }
    Ok((out, dropped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::NoProgress;

    /// Log times in the tests are milliseconds after this.
    const T0: u64 = 1_000_000_000_000;

    fn ms(x: f64) -> u64 {
        T0 + (x * 1e6).round() as u64
    }

    /// One message in file order: topic, log time (ms), JSON body.
    type Msg = (&'static str, f64, String);

    fn tick(t: f64, a: f64) -> Msg {
        ("/cmd", t, format!(r#"{{"a": [{a}]}}"#))
    }
    fn obs(t: f64, x: f64) -> Msg {
        ("/s", t, format!(r#"{{"x": [{x}]}}"#))
    }
    fn rew(t: f64, v: f64) -> Msg {
        ("/r", t, format!(r#"{{"v": {v}}}"#))
    }
    fn end(t: f64, terminated: bool) -> Msg {
        (
            "/ep",
            t,
            format!(r#"{{"event": "end", "terminated": {terminated}}}"#),
        )
    }

    /// Clock and action `/cmd`, obs `/s` `x`, reward `/r` `v`, episodes `/ep`.
    const BASE: &str = r#"
[clock]
topic = "/cmd"

[[obs]]
topic = "/s"
path = "x"

[action]
topic = "/cmd"
path = "a"

[reward]
topic = "/r"
path = "v"

[episode]
topic = "/ep"
path = "event"
terminated_path = "terminated"

[align]
max_gap_ms = 50
"#;

    fn base() -> Mapping {
        Mapping::parse(BASE).unwrap()
    }

    /// `n` clock ticks at 100 k + 5 ms with action [k], obs every 10 ms
    /// with x = its time in ms, a reward k at 100 k + 50 ms.
    fn steady(n: usize) -> Vec<Msg> {
        let mut out = Vec::new();
        for k in 0..n {
            let t = 100.0 * k as f64;
            for j in 0..10 {
                out.push(obs(t + 10.0 * j as f64, t + 10.0 * j as f64));
            }
            out.push(tick(t + 5.0, k as f64));
            out.push(rew(t + 50.0, k as f64));
        }
        out
    }

    fn collect(mapping: &Mapping, msgs: &[Msg]) -> Result<Streams> {
        let topics = mapping.topics();
        let path = Path::new("log.mcap");
        let mut c = Collector::new(path, mapping, &topics);
        let mut counts = vec![0; topics.len()];
        for (topic, t, json) in msgs {
            let i = topics
                .iter()
                .position(|x| x == topic)
                .expect("a mapped topic");
            let value = crate::io::json::decode(json.as_bytes()).expect("test JSON");
            c.add(Decoded {
                topic: i,
                log_time: ms(*t),
                index: counts[i],
                value,
            })?;
            counts[i] += 1;
        }
        c.finish()
    }

    fn run_with(
        mapping: &Mapping,
        msgs: &[Msg],
        opts: &ReadOptions,
    ) -> Result<(Transitions, DropCounts)> {
        align(
            Path::new("log.mcap"),
            collect(mapping, msgs)?,
            opts,
            mapping.align.max_gap_ms,
        )
    }

    fn run(mapping: &Mapping, msgs: &[Msg]) -> (Transitions, DropCounts) {
        run_with(mapping, msgs, &ReadOptions::default()).unwrap()
    }

    fn drops(pairs: &[(&str, u64)]) -> DropCounts {
        pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    fn episode_steps(t: &Transitions) -> Vec<(u32, u32)> {
        t.episode
            .iter()
            .copied()
            .zip(t.step.iter().copied())
            .collect()
    }

    /// Removes the obs messages with log time in `from..to` ms.
    fn silence(msgs: &mut Vec<Msg>, topic: &str, from: f64, to: f64) {
        msgs.retain(|(tp, t, _)| !(*tp == topic && (from..to).contains(t)));
    }

    #[test]
    fn aligns_latest_at_or_before_each_tick() {
        let (t, d) = run(&base(), &steady(5));
        assert_eq!((t.obs_dim, t.act_dim), (1, 1));
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 2), (0, 3)]);
        assert_eq!(t.obs, vec![0.0, 100.0, 200.0, 300.0]);
        assert_eq!(t.next_obs, vec![100.0, 200.0, 300.0, 400.0]);
        assert_eq!(t.action, vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!(t.reward, vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!(t.timestamp_ns[1], Some(ms(105.0) as i64));
        assert!(t.terminated.iter().chain(&t.truncated).all(|f| !f));
        // The last tick has nothing to step to.
        assert_eq!(d, drops(&[("no_next_obs", 1)]));
    }

    #[test]
    fn gap_exceeded_at_the_tick_and_at_the_next_tick() {
        let mut msgs = steady(6);
        // /s silent from 210 to 310 ms: at tick 3 (305 ms) the latest obs is
        // 105 ms old, and so is tick 2's next_obs.
        silence(&mut msgs, "/s", 209.0, 311.0);
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 4)]);
        // Tick 1 keeps its next_obs (200 ms, 5 ms old) though tick 2 is dropped.
        assert_eq!(t.next_obs, vec![100.0, 200.0, 500.0]);
        assert_eq!(d, drops(&[("gap_exceeded", 2), ("no_next_obs", 1)]));
    }

    #[test]
    fn gap_is_strict_and_checked_at_the_end_marker() {
        // Obs at 0 and 100 ms; ticks 50 ms after each (age exactly the gap:
        // kept); the end marker 1 ns later still, so the last next_obs is
        // 50.000001 ms old.
        let msgs = vec![
            obs(0.0, 0.0),
            obs(100.0, 1.0),
            tick(50.0, 0.0),
            rew(60.0, 0.5),
            tick(150.0, 1.0),
            rew(150.000001, 1.5),
            end(150.000001, true),
        ];
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0)]);
        assert_eq!((t.obs.clone(), t.next_obs.clone()), (vec![0.0], vec![1.0]));
        assert_eq!(d, drops(&[("gap_exceeded", 1)]));
    }

    #[test]
    fn reward_is_the_latest_in_the_window() {
        let mut msgs = steady(4);
        msgs.retain(|m| !(m.0 == "/r" && m.1 == 150.0));
        // At t_1 exactly: step 0's window (t_0, t_1], not step 1's.
        msgs.push(rew(105.0, 77.0));
        // At t_3 exactly, after the 250 ms reward: step 2's.
        msgs.push(rew(305.0, 99.0));
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 2)]);
        assert_eq!(t.reward, vec![77.0, 99.0]);
        // Step 0 keeps its next_obs though step 1 is dropped.
        assert_eq!(t.next_obs, vec![100.0, 300.0]);
        assert_eq!(d, drops(&[("missing_reward", 1), ("no_next_obs", 1)]));
    }

    #[test]
    fn episode_end_between_ticks() {
        let mut msgs = steady(6);
        msgs.push((
            "/ep",
            150.0,
            r#"{"event": "start", "terminated": 3}"#.into(),
        ));
        msgs.push(end(270.0, true));
        // After the marker, before tick 3: in no step's window.
        msgs.push(rew(290.0, 55.0));
        let (t, d) = run(&base(), &msgs);
        assert_eq!(
            episode_steps(&t),
            vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
        );
        assert_eq!(t.next_obs, vec![100.0, 200.0, 270.0, 400.0, 500.0]);
        assert_eq!(t.reward, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(t.terminated, vec![false, false, true, false, false]);
        assert_eq!(t.truncated, vec![false; 5]);
        assert_eq!(t.timestamp_ns[3], Some(ms(305.0) as i64));
        // The trailing episode (ticks 3-5) has no end marker.
        assert_eq!(d, drops(&[("no_next_obs", 1)]));
    }

    #[test]
    fn end_marker_terminated_false_truncates() {
        let mut msgs = steady(3);
        msgs.push(end(270.0, false));
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 2)]);
        assert_eq!(t.terminated, vec![false; 3]);
        assert_eq!(t.truncated, vec![false, false, true]);
        assert_eq!(d, drops(&[]));
    }

    #[test]
    fn end_marker_without_terminated_path_truncates() {
        let mapping =
            Mapping::parse(&BASE.replace("terminated_path = \"terminated\"\n", "")).unwrap();
        assert_eq!(mapping.episode.as_ref().unwrap().terminated_path, None);
        let mut msgs = steady(3);
        // Its `terminated` is not read (and need not be there).
        msgs.push(("/ep", 270.0, r#"{"event": "end"}"#.into()));
        let (t, _) = run(&mapping, &msgs);
        assert_eq!((t.terminated[2], t.truncated[2]), (false, true));
    }

    #[test]
    fn end_marker_at_a_tick_time_leaves_that_tick_to_the_next_episode() {
        let mut msgs = steady(5);
        msgs.push(end(305.0, true));
        let (t, _) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 2), (1, 0)]);
        assert_eq!(t.next_obs[2], 300.0);
        assert!(t.terminated[2]);
    }

    #[test]
    fn end_markers_without_steps_since_close_nothing() {
        let mut msgs = steady(5);
        msgs.push(end(1.0, true)); // before the first tick
        msgs.push(end(270.0, true));
        msgs.push(end(280.0, false)); // nothing since 270
        msgs.push(end(500.0, false));
        let (t, d) = run(&base(), &msgs);
        // Source episodes are ordinals of the episodes that exist.
        assert_eq!(
            episode_steps(&t),
            vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
        );
        assert_eq!(t.terminated, vec![false, false, true, false, false]);
        assert_eq!(t.truncated, vec![false, false, false, false, true]);
        assert_eq!(d, drops(&[]));
    }

    #[test]
    fn trailing_episode_without_end_loses_its_last_step() {
        let mut msgs = steady(5);
        msgs.push(end(170.0, true));
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (1, 0), (1, 1)]);
        assert_eq!(d, drops(&[("no_next_obs", 1)]));
        // normalise (in ingest) flags the trailing episode's last kept step.
        let n = t.normalise();
        assert_eq!(n.truncated, vec![false, false, false, true]);
        assert_eq!(n.terminated, vec![false, true, false, false]);
    }

    #[test]
    fn without_episode_section_the_file_is_one_episode() {
        let mapping = Mapping::parse(BASE.split("[episode]").next().unwrap()).unwrap();
        assert_eq!(mapping.episode, None);
        assert_eq!(mapping.topics(), vec!["/cmd", "/s", "/r"]);
        let (t, d) = run(&mapping, &steady(4));
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 2)]);
        assert_eq!(d, drops(&[("no_next_obs", 1)]));
    }

    #[test]
    fn messages_are_sorted_by_log_time() {
        let mut msgs = steady(6);
        msgs.push(end(270.0, true));
        msgs.push(rew(290.0, 55.0));
        let in_order = run(&base(), &msgs);
        msgs.reverse();
        // A deterministic shuffle on top of the reversal.
        let n = msgs.len();
        for i in 0..n {
            msgs.swap(i, (i * 7 + 3) % n);
        }
        assert_eq!(run(&base(), &msgs), in_order);
        assert_eq!(in_order.0.len(), 5);
    }

    #[test]
    fn equal_log_times() {
        // Two obs at one time: the one written last is the latest, even when
        // written before an earlier message.
        let msgs = vec![
            obs(100.0, 1.0),
            obs(50.0, 0.0),
            obs(100.0, 2.0),
            obs(150.0, 3.0),
            tick(105.0, 0.0),
            rew(150.0, 1.0),
            tick(160.0, 1.0),
        ];
        let (t, _) = run(&base(), &msgs);
        assert_eq!(t.obs, vec![2.0]);
        // Two clock messages at one time: no order between the steps.
        let msgs = vec![
            tick(105.0, 0.0),
            tick(5.0, 1.0),
            tick(105.0, 2.0),
            obs(0.0, 0.0),
        ];
        let err = run_with(&base(), &msgs, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("log.mcap") && err.contains("topic /cmd: clock messages 0 and 2"),
            "{err}"
        );
    }

    #[test]
    fn separate_action_topic() {
        let toml = BASE.replace("[clock]\ntopic = \"/cmd\"", "[clock]\ntopic = \"/tick\"");
        let mapping = Mapping::parse(&toml).unwrap();
        assert_eq!(mapping.topics(), vec!["/tick", "/s", "/cmd", "/r", "/ep"]);
        let mut msgs: Vec<Msg> = steady(5).into_iter().filter(|m| m.0 != "/cmd").collect();
        for k in 0..5 {
            msgs.push((
                "/tick",
                100.0 * k as f64 + 5.0,
                format!(r#"{{"seq": {k}}}"#),
            ));
            // From tick 1 on, 3 ms before each tick, except tick 3.
            if k > 0 && k != 3 {
                msgs.push(tick(100.0 * k as f64 + 2.0, k as f64));
            }
        }
        let (t, d) = run(&mapping, &msgs);
        // Tick 0: no action yet; tick 3: the latest is 103 ms old. Tick 2 is
        // kept: the action is not checked at t_{k+1}.
        assert_eq!(episode_steps(&t), vec![(0, 1), (0, 2)]);
        assert_eq!(t.action, vec![1.0, 2.0]);
        assert_eq!(
            d,
            drops(&[
                ("gap_exceeded", 1),
                ("missing_action", 1),
                ("no_next_obs", 1)
            ])
        );
    }

    #[test]
    fn action_path_absent_in_the_clock_message_is_missing_action() {
        let mut msgs = steady(4);
        msgs.retain(|m| !(m.0 == "/cmd" && m.1 == 105.0));
        msgs.push(("/cmd", 105.0, r#"{"b": 1}"#.into()));
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 2)]);
        assert_eq!(d, drops(&[("missing_action", 1), ("no_next_obs", 1)]));
    }

    #[test]
    fn scalar_and_nested_paths_concatenate_in_order() {
        let toml = BASE.replace(
            "[[obs]]\ntopic = \"/s\"\npath = \"x\"",
            "[[obs]]\ntopic = \"/js\"\npath = \"position\"\n\n[[obs]]\ntopic = \"/robot\"\npath = \"state.q\"\n\n\
             [[obs]]\ntopic = \"/imu\"\npath = \"yaw\"",
        );
        let mapping = Mapping::parse(&toml).unwrap();
        let msgs: Vec<Msg> = vec![
            (
                "/js",
                0.0,
                r#"{"name": ["a", "b"], "position": [1, 2.5]}"#.into(),
            ),
            (
                "/robot",
                1.0,
                r#"{"state": {"q": [3, 4], "v": [0, 0]}}"#.into(),
            ),
            ("/imu", 2.0, r#"{"yaw": 0.1}"#.into()),
            tick(5.0, 9.0),
            ("/imu", 20.0, r#"{"yaw": -0.2}"#.into()),
            rew(30.0, 0.25),
            end(40.0, true),
        ];
        let (t, d) = run(&mapping, &msgs);
        assert_eq!((t.obs_dim, t.act_dim), (5, 1));
        assert_eq!(t.obs, vec![1.0, 2.5, 3.0, 4.0, 0.1f64 as f32]);
        assert_eq!(t.next_obs, vec![1.0, 2.5, 3.0, 4.0, -0.2f64 as f32]);
        assert_eq!((t.reward[0], t.terminated[0]), (0.25, true));
        assert_eq!(d, drops(&[]));
    }

    #[test]
    fn path_absent_or_null_in_the_latest_message_is_missing_obs() {
        let mut msgs = steady(6);
        // The 300 ms obs lacks `x`: tick 3's obs and tick 2's next_obs are
        // missing, though older messages have it. The 400 ms one is null.
        for (t, body) in [(300.0, r#"{"y": 1}"#), (400.0, r#"{"x": null}"#)] {
            msgs.retain(|m| !(m.0 == "/s" && m.1 == t));
            msgs.push(("/s", t, body.into()));
        }
        let (t, d) = run(&base(), &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1)]);
        assert_eq!(d, drops(&[("missing_obs", 3), ("no_next_obs", 1)]));
    }

    #[test]
    fn checks_run_in_order() {
        use Aligned::{Fresh, Gap, Missing};
        let r = Some(1.5);
        assert_eq!(verdict(Fresh, Some(Fresh), Fresh, r), Ok(1.5));
        assert_eq!(
            verdict(Fresh, Some(Missing), Missing, None),
            Err(MISSING_OBS)
        );
        assert_eq!(verdict(Missing, None, Missing, None), Err(MISSING_OBS));
        assert_eq!(verdict(Gap, Some(Gap), Missing, None), Err(MISSING_ACTION));
        assert_eq!(verdict(Fresh, Some(Fresh), Gap, None), Err(GAP_EXCEEDED));
        assert_eq!(verdict(Gap, None, Fresh, None), Err(GAP_EXCEEDED));
        assert_eq!(verdict(Fresh, None, Fresh, None), Err(NO_NEXT_OBS));
        assert_eq!(verdict(Fresh, Some(Gap), Fresh, None), Err(GAP_EXCEEDED));
        assert_eq!(
            verdict(Fresh, Some(Fresh), Fresh, None),
            Err(MISSING_REWARD)
        );
        // The same order end to end: tick 0 lacks obs and its reward.
        let mut msgs = steady(3);
        msgs.retain(|m| !matches!((m.0, m.1), ("/s", 0.0) | ("/r", 50.0)));
        let (_, d) = run(&base(), &msgs);
        assert_eq!(d, drops(&[("missing_obs", 1), ("no_next_obs", 1)]));
    }

    #[test]
    fn non_finite_values_name_the_clock_message() {
        let mut msgs = steady(4);
        msgs.retain(|m| !(m.0 == "/cmd" && m.1 == 205.0));
        msgs.push(tick(205.0, 1e39)); // infinite as f32; clock message 3 in file order
        let err = run_with(&base(), &msgs, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("topic /cmd, clock message 3") && err.contains("`action`"),
            "{err}"
        );
        let opts = ReadOptions {
            drop_nonfinite: true,
            ..Default::default()
        };
        let (t, d) = run_with(&base(), &msgs, &opts).unwrap();
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1)]);
        assert_eq!(d, drops(&[("no_next_obs", 1), ("nonfinite", 1)]));
    }

    fn collect_err(mapping: &Mapping, msgs: &[Msg]) -> String {
        match collect(mapping, msgs) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn obs_or_action_path_in_no_message_lists_the_fields() {
        let mapping = Mapping::parse(&BASE.replace("path = \"x\"", "path = \"state.qq\"")).unwrap();
        let msgs = vec![
            (
                "/s",
                0.0,
                r#"{"x": 1, "state": {"q": [1], "v": [2]}}"#.into(),
            ),
            tick(5.0, 0.0),
        ];
        let err = collect_err(&mapping, &msgs);
        assert!(
            err.starts_with(
                "log.mcap: topic /s: obs[0] path `state.qq` has a value in none of its 1 messages"
            ) && err.contains("fields `x`, `state.q`, `state.v`"),
            "{err}"
        );
        let mapping = Mapping::parse(&BASE.replace("path = \"a\"", "path = \"u\"")).unwrap();
        let err = collect_err(&mapping, &steady(2));
        assert!(
            err.contains("topic /cmd: action path `u`") && err.contains("fields `a`"),
            "{err}"
        );
        // A topic the file declares but never writes to.
        let msgs: Vec<Msg> = steady(2).into_iter().filter(|m| m.0 != "/s").collect();
        let err = collect_err(&base(), &msgs);
        assert!(err.contains("topic /s: no messages"), "{err}");
    }

    #[test]
    fn array_length_must_match_the_first_message() {
        let mut msgs = steady(2);
        msgs.push(("/s", 7.0, r#"{"x": [1, 2]}"#.into()));
        let n = msgs.iter().filter(|m| m.0 == "/s").count() - 1;
        let err = collect_err(&base(), &msgs);
        assert!(
            err.contains(&format!(
                "topic /s, message {n}: obs[0] `x` has 2 values, but message 0 (the first"
            )) && err.starts_with("log.mcap"),
            "{err}"
        );
        let msgs = vec![("/s", 0.0, r#"{"x": "high"}"#.into())];
        let err = collect_err(&base(), &msgs);
        assert!(
            err.contains("topic /s, message 0: obs[0] `x` is a string, not a number"),
            "{err}"
        );
    }

    #[test]
    fn reward_must_be_a_number() {
        let msgs = vec![rew(1.0, 0.0), ("/r", 2.0, r#"{"v": [1]}"#.into())];
        let err = collect_err(&base(), &msgs);
        assert!(
            err.contains("topic /r, message 1: reward `v` is a array, not a number"),
            "{err}"
        );
        let err = collect_err(&base(), &[("/r", 2.0, r#"{"w": 1}"#.into())]);
        assert!(
            err.contains("topic /r, message 0: reward path `v` is not in the message"),
            "{err}"
        );
    }

    #[test]
    fn end_marker_needs_its_terminated_flag() {
        let msgs = vec![
            ("/ep", 1.0, r#"{"event": "start"}"#.into()),
            ("/ep", 2.0, r#"{"event": "end"}"#.into()),
        ];
        let err = collect_err(&base(), &msgs);
        assert!(
            err.contains("topic /ep, message 1: the `end` message has no `terminated`"),
            "{err}"
        );
        let err = collect_err(
            &base(),
            &[("/ep", 2.0, r#"{"event": "end", "terminated": 1}"#.into())],
        );
        assert!(
            err.contains("terminated `terminated` is a integer, not a bool"),
            "{err}"
        );
    }

    #[test]
    fn end_value_is_configurable() {
        let toml = BASE.replace(
            "terminated_path = \"terminated\"",
            "terminated_path = \"terminated\"\nend_value = \"done\"",
        );
        let mapping = Mapping::parse(&toml).unwrap();
        let mut msgs = steady(4);
        msgs.push(end(170.0, true)); // "end" is just another event now
        msgs.push((
            "/ep",
            270.0,
            r#"{"event": "done", "terminated": true}"#.into(),
        ));
        let (t, _) = run(&mapping, &msgs);
        assert_eq!(episode_steps(&t), vec![(0, 0), (0, 1), (0, 2)]);
        assert_eq!(t.terminated, vec![false, false, true]);
    }

    #[test]
    fn mapping_defaults_and_topics() {
        let m = Mapping::parse(
            "[clock]\ntopic = \"/c\"\n[[obs]]\ntopic = \"/o\"\npath = \"p\"\n[[obs]]\ntopic = \"/c\"\npath = \"q\"\n\
             [action]\ntopic = \"/c\"\npath = \"a\"\n[reward]\ntopic = \"/o\"\npath = \"r\"\n\
             [episode]\ntopic = \"/e\"\npath = \"event\"\n",
        )
        .unwrap();
        assert_eq!(
            m.align,
            Align {
                max_gap_ms: DEFAULT_MAX_GAP_MS
            }
        );
        assert_eq!(DEFAULT_MAX_GAP_MS, 50.0);
        let ep = m.episode.as_ref().unwrap();
        assert_eq!(
            (ep.end_value.as_str(), ep.terminated_path.as_deref()),
            ("end", None)
        );
        assert_eq!(m.topics(), vec!["/c", "/o", "/e"]);
        // An [align] section without the key has the same default.
        let m2 = Mapping::parse(&BASE.replace("max_gap_ms = 50", "")).unwrap();
        assert_eq!(m2.align.max_gap_ms, DEFAULT_MAX_GAP_MS);
        // Round trip through TOML.
        let back = Mapping::parse(&toml::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn mapping_errors_name_the_key() {
        let err = Mapping::parse(&BASE.replace("max_gap_ms = 50", "max_gap = 50")).unwrap_err();
        assert!(
            err.contains("unknown field `max_gap`") && err.contains("line 23, column 1"),
            "{err}"
        );
        let err = Mapping::parse(&BASE.replace("[reward]\ntopic = \"/r\"\npath = \"v\"\n", ""))
            .unwrap_err();
        assert!(err.contains("missing field `reward`"), "{err}");
        let err = Mapping::parse(&BASE.replace("[action]\ntopic = \"/cmd\"\n", "[action]\n"))
            .unwrap_err();
        assert!(err.contains("missing field `topic`"), "{err}");
        let no_obs = BASE.replace("[[obs]]\ntopic = \"/s\"\npath = \"x\"\n", "");
        let err = Mapping::parse(&no_obs).unwrap_err();
        assert!(err.contains("missing field `obs`"), "{err}");
        let err = Mapping::parse(&no_obs.replace("[clock]", "obs = []\n[clock]")).unwrap_err();
        assert!(err.contains("`obs` is empty"), "{err}");
        let err = Mapping::parse(&BASE.replace("max_gap_ms = 50", "max_gap_ms = -1")).unwrap_err();
        assert!(err.contains("`align.max_gap_ms`"), "{err}");
        let err = Mapping::parse(&BASE.replace("topic = \"/r\"", "topic = \"\"")).unwrap_err();
        assert!(err.contains("`reward.topic` is empty"), "{err}");

        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m.toml");
        std::fs::write(&file, BASE.replace("[align]", "[align]\nmode = \"linear\"")).unwrap();
        let err = Mapping::load(&file).unwrap_err();
        assert!(matches!(err, Error::Mapping { .. }) && err.is_bad_input());
        let err = err.to_string();
        assert!(
            err.starts_with(&format!("{}: the mapping file: ", file.display()))
                && err.contains("`mode`"),
            "{err}"
        );
    }

    /// Reads a fixture with `read` and compares it, normalised as ingest
    /// does, with the reference implementation's expected JSON.
    fn check_fixture(stem: &str) {
        check_against(Path::new(FIXTURES), stem);
    }

    const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/fixtures");

    fn check_against(dir: &Path, stem: &str) {
        let mapping = Mapping::load(&dir.join(format!("{stem}.mapping.toml"))).unwrap();
        let got = read(
            &dir.join(format!("{stem}.mcap")),
            &mapping,
            &ReadOptions::default(),
            &NoProgress,
        )
        .unwrap();
        assert_eq!(got.format, "mcap-stream");
        let text = std::fs::read_to_string(dir.join(format!("{stem}.expected.json"))).unwrap();
        let want: serde_json::Value = serde_json::from_str(&text).unwrap();
        let t = got.transitions.normalise();
        assert_eq!(
            t.obs_dim as u64,
            want["obs_dim"].as_u64().unwrap(),
            "{stem}: obs_dim"
        );
        assert_eq!(
            t.act_dim as u64,
            want["act_dim"].as_u64().unwrap(),
            "{stem}: act_dim"
        );
        assert_eq!(
            t.episode_count(),
            want["episodes"].as_u64().unwrap(),
            "{stem}: episodes"
        );
        let dropped: DropCounts = serde_json::from_value(want["dropped"].clone()).unwrap();
        assert_eq!(got.dropped, dropped, "{stem}: dropped");
        let rows = want["transitions"].as_array().unwrap();
        assert_eq!(t.len(), rows.len(), "{stem}: transitions");
        let floats = |v: &serde_json::Value| -> Vec<f32> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        };
        for (i, w) in rows.iter().enumerate() {
            let r = t.row(i);
            let at = format!("{stem}: row {i}");
            assert_eq!(r.episode as u64, w["episode"].as_u64().unwrap(), "{at}");
            assert_eq!(r.step as u64, w["step"].as_u64().unwrap(), "{at}");
            assert_eq!(r.obs, floats(&w["obs"]), "{at}");
            assert_eq!(r.action, floats(&w["action"]), "{at}");
            assert_eq!(r.reward, w["reward"].as_f64().unwrap() as f32, "{at}");
            assert_eq!(r.next_obs, floats(&w["next_obs"]), "{at}");
            assert_eq!(r.terminated, w["terminated"].as_bool().unwrap(), "{at}");
            assert_eq!(r.truncated, w["truncated"].as_bool().unwrap(), "{at}");
            assert_eq!(r.timestamp_ns, w["timestamp_ns"].as_i64(), "{at}");
        }
    }

    #[test]
    fn file_errors_name_the_file_topic_and_fields() {
        let dir = Path::new(FIXTURES);
        let file = dir.join("stream-json.mcap");
        let good = Mapping::load(&dir.join("stream-json.mapping.toml")).unwrap();
        let opts = ReadOptions::default();
        let err_of = |m: &Mapping| read(&file, m, &opts, &NoProgress).unwrap_err();

        let mut m = good.clone();
        m.reward.topic = "/nope".into();
        let err = err_of(&m);
        assert!(err.is_bad_input());
        let err = err.to_string();
        assert!(
            err.starts_with(&file.display().to_string())
                && err.contains("topic /nope is not in the file"),
            "{err}"
        );

        let mut m = good.clone();
        m.obs[1].path = "state.qq".into();
        let err = err_of(&m).to_string();
        assert!(
            err.starts_with(&file.display().to_string())
                && err.contains("topic /robot: obs[1] path `state.qq` has a value in none of its")
                && err.contains("`state.q`"),
            "{err}"
        );

        let mut m = good;
        m.obs.clear();
        assert!(err_of(&m).to_string().contains("mapping: `obs` is empty"));
    }

    #[test]
    fn fixture_stream_json() {
        check_fixture("stream-json");
    }

    #[test]
    fn fixture_stream_json_tick() {
        check_fixture("stream-json-tick");
    }
}
