//! The MCAP log `lvrep collect` writes: the transition layout that
//! [`super::mcap_transition`] reads, plus the simulator state of every step,
//! in one of three message encodings.
//!
//! - topic `/lvrep/transition`, schema `lvrep.Transition`: `episode, step
//!   (uint32), obs[], action[] (float32), reward (float32), next_obs[]
//!   (float32), terminated, truncated (bool)`, one message per step;
//! - topic `/lvrep/sim_state`, schema `lvrep.SimState`: `episode, step
//!   (uint32), qpos[], qvel[] (float64)`: the MuJoCo state *before* the step,
//!   so any step can be replayed with `Env::set_state`;
//! - a metadata record `lvrep.collect` (string map) saying what produced
//!   the log.
//!
//! [`export`] writes a dataset in the same layout (the transition topic, an
//! empty simulator-state topic, and an `lvrep.export` record naming the
//! environment), so any dataset can travel as a log that `ingest` reads
//! back to the same transitions.
//!
//! Encodings, with the schema each registers:
//! - `json`: UTF-8 JSON objects, schema encoding `jsonschema` (draft
//!   2020-12). Floats are written in their shortest round-trip form (float32
//!   values as float32), so they read back bit for bit; JSON has no NaN, so
//!   a non-finite value is written as `null` (which `ingest` refuses).
//! - `protobuf`: proto3 messages, schema encoding `protobuf` with a
//!   serialized `FileDescriptorSet` holding `lvrep/transition.proto` or
//!   `lvrep/sim_state.proto`, as Python's `mcap-protobuf-support` writer
//!   registers a message class;
//! - `cdr`: ROS 2 CDR (little-endian), schema encoding `ros2msg`, types
//!   `lvrep_msgs/msg/Transition` and `lvrep_msgs/msg/SimState`.

use std::collections::BTreeMap;
use std::fmt;
use std::num::NonZeroU64;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use prost::Message as _;
use prost_reflect::{DescriptorPool, DynamicMessage, MessageDescriptor, Value as PValue};
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use serde::{Deserialize, Serialize};

use super::mcap_transition::DEFAULT_TOPIC;
use crate::io::cdr_write::CdrWriter;
use crate::io::mcap_write::{McapWriter, SchemaDef};
use crate::io::{Error, Result};

/// The transition topic (the one `ingest` reads by default).
pub const TRANSITION_TOPIC: &str = DEFAULT_TOPIC;
/// The simulator-state topic.
pub const SIM_STATE_TOPIC: &str = "/lvrep/sim_state";
/// The name of the metadata record describing the log.
pub const METADATA_NAME: &str = "lvrep.collect";
/// The name of the metadata record of an exported dataset.
pub const EXPORT_METADATA_NAME: &str = "lvrep.export";

/// A message encoding of the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    #[default]
    Json,
    Protobuf,
    Cdr,
}

impl Encoding {
    pub const ALL: [Encoding; 3] = [Encoding::Json, Encoding::Protobuf, Encoding::Cdr];

    pub fn name(self) -> &'static str {
        match self {
            Encoding::Json => "json",
            Encoding::Protobuf => "protobuf",
            Encoding::Cdr => "cdr",
        }
    }
}

impl fmt::Display for Encoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Encoding {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Encoding::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| format!("unknown encoding `{s}` (json, protobuf, cdr)"))
    }
}

/// One transition message.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TransitionMsg<'a> {
    pub episode: u32,
    pub step: u32,
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminated: bool,
    pub truncated: bool,
}

/// One simulator-state message: the state before step `step`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimStateMsg<'a> {
    pub episode: u32,
    pub step: u32,
    pub qpos: &'a [f64],
    pub qvel: &'a [f64],
}

/// The `ros2msg` definition of `lvrep_msgs/msg/Transition` (the same text
/// as the fixtures' `TRANSITION_ROS2_DEF`).
pub const TRANSITION_ROS2_DEF: &str = "\
uint32 episode
uint32 step
float32[] obs
float32[] action
float32 reward
float32[] next_obs
bool terminated
bool truncated
";

/// The `ros2msg` definition of `lvrep_msgs/msg/SimState`.
pub const SIM_STATE_ROS2_DEF: &str = "\
uint32 episode
uint32 step
float64[] qpos
float64[] qvel
";

fn json_schema_transition() -> serde_json::Value {
    let num_array = serde_json::json!({"type": "array", "items": {"type": "number"}});
    let uint32 = serde_json::json!({"type": "integer", "minimum": 0, "maximum": 4294967295u64});
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "lvrep.Transition",
        "title": "lvrep.Transition",
        "description": "One offline-RL transition (s, a, r, s') of one episode.",
        "type": "object",
        "properties": {
            "episode": uint32,
            "step": uint32,
            "obs": num_array,
            "action": num_array,
            "reward": {"type": "number"},
            "next_obs": num_array,
            "terminated": {"type": "boolean"},
            "truncated": {"type": "boolean"},
        },
        "required": ["episode", "step", "obs", "action", "reward", "next_obs", "terminated", "truncated"],
        "additionalProperties": false,
    })
}

fn json_schema_sim_state() -> serde_json::Value {
    let num_array = serde_json::json!({"type": "array", "items": {"type": "number"}});
    let uint32 = serde_json::json!({"type": "integer", "minimum": 0, "maximum": 4294967295u64});
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "lvrep.SimState",
        "title": "lvrep.SimState",
        "description": "The MuJoCo state (qpos, qvel) before step `step` of episode `episode`.",
        "type": "object",
        "properties": {
            "episode": uint32,
            "step": uint32,
            "qpos": num_array,
            "qvel": num_array,
        },
        "required": ["episode", "step", "qpos", "qvel"],
        "additionalProperties": false,
    })
}

/// A proto3 file `lvrep/<file>.proto` in package `lvrep` with one message.
fn proto_file(file: &str, message: &str, fields: &[(&str, Type, Label)]) -> FileDescriptorSet {
    let field = fields
        .iter()
        .zip(1..)
        .map(|(&(name, ty, label), number)| FieldDescriptorProto {
            name: Some(name.to_string()),
            number: Some(number),
            label: Some(label as i32),
            r#type: Some(ty as i32),
            json_name: Some(lower_camel(name)),
            ..Default::default()
        })
        .collect();
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(format!("lvrep/{file}.proto")),
            package: Some("lvrep".to_string()),
            message_type: vec![DescriptorProto {
                name: Some(message.to_string()),
                field,
                ..Default::default()
            }],
            syntax: Some("proto3".to_string()),
            ..Default::default()
        }],
    }
}

/// protoc's `json_name`: `next_obs` → `nextObs`.
fn lower_camel(name: &str) -> String {
    let mut out = String::new();
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

/// The `FileDescriptorSet` of `lvrep.Transition`.
pub fn transition_descriptor_set() -> FileDescriptorSet {
    use Label::{Optional, Repeated};
    proto_file(
        "transition",
        "Transition",
        &[
            ("episode", Type::Uint32, Optional),
            ("step", Type::Uint32, Optional),
            ("obs", Type::Float, Repeated),
            ("action", Type::Float, Repeated),
            ("reward", Type::Float, Optional),
            ("next_obs", Type::Float, Repeated),
            ("terminated", Type::Bool, Optional),
            ("truncated", Type::Bool, Optional),
        ],
    )
}

/// The `FileDescriptorSet` of `lvrep.SimState`.
pub fn sim_state_descriptor_set() -> FileDescriptorSet {
    use Label::{Optional, Repeated};
    proto_file(
        "sim_state",
        "SimState",
        &[
            ("episode", Type::Uint32, Optional),
            ("step", Type::Uint32, Optional),
            ("qpos", Type::Double, Repeated),
            ("qvel", Type::Double, Repeated),
        ],
    )
}

/// The schema each encoding registers for the two topics:
/// `(transition, sim_state)`.
pub fn schemas(encoding: Encoding) -> (SchemaDef, SchemaDef) {
    let json = |v: serde_json::Value| {
        let mut s = serde_json::to_vec_pretty(&v).unwrap_or_default();
        s.push(b'\n');
        s
    };
    match encoding {
        Encoding::Json => (
            SchemaDef {
                name: "lvrep.Transition".into(),
                encoding: "jsonschema".into(),
                data: json(json_schema_transition()),
            },
            SchemaDef {
                name: "lvrep.SimState".into(),
                encoding: "jsonschema".into(),
                data: json(json_schema_sim_state()),
            },
        ),
        Encoding::Protobuf => (
            SchemaDef {
                name: "lvrep.Transition".into(),
                encoding: "protobuf".into(),
                data: transition_descriptor_set().encode_to_vec(),
            },
            SchemaDef {
                name: "lvrep.SimState".into(),
                encoding: "protobuf".into(),
                data: sim_state_descriptor_set().encode_to_vec(),
            },
        ),
        Encoding::Cdr => (
            SchemaDef {
                name: "lvrep_msgs/msg/Transition".into(),
                encoding: "ros2msg".into(),
                data: TRANSITION_ROS2_DEF.as_bytes().to_vec(),
            },
            SchemaDef {
                name: "lvrep_msgs/msg/SimState".into(),
                encoding: "ros2msg".into(),
                data: SIM_STATE_ROS2_DEF.as_bytes().to_vec(),
            },
        ),
    }
}

/// The message bytes of one encoding.
enum Encoder {
    Json,
    Protobuf {
        transition: MessageDescriptor,
        sim_state: MessageDescriptor,
    },
    Cdr,
}

fn descriptor(fds: FileDescriptorSet, name: &str) -> Result<MessageDescriptor> {
    let pool = DescriptorPool::from_file_descriptor_set(fds)
        .map_err(|e| Error::Decode(format!("building the {name} descriptor: {e}")))?;
    pool.get_message_by_name(name)
        .ok_or_else(|| Error::Decode(format!("the descriptor set does not define {name}")))
}

fn f32_list(v: &[f32]) -> PValue {
    PValue::List(v.iter().map(|&x| PValue::F32(x)).collect())
}

fn f64_list(v: &[f64]) -> PValue {
    PValue::List(v.iter().map(|&x| PValue::F64(x)).collect())
}

impl Encoder {
    fn new(encoding: Encoding) -> Result<Encoder> {
        Ok(match encoding {
            Encoding::Json => Encoder::Json,
            Encoding::Protobuf => Encoder::Protobuf {
                transition: descriptor(transition_descriptor_set(), "lvrep.Transition")?,
                sim_state: descriptor(sim_state_descriptor_set(), "lvrep.SimState")?,
            },
            Encoding::Cdr => Encoder::Cdr,
        })
    }

    fn transition(&self, m: &TransitionMsg<'_>) -> Result<Vec<u8>> {
        match self {
            Encoder::Json => {
                serde_json::to_vec(m).map_err(|e| Error::Decode(format!("encoding JSON: {e}")))
            }
            Encoder::Protobuf { transition, .. } => {
                let mut d = DynamicMessage::new(transition.clone());
                d.set_field_by_name("episode", PValue::U32(m.episode));
                d.set_field_by_name("step", PValue::U32(m.step));
                d.set_field_by_name("obs", f32_list(m.obs));
                d.set_field_by_name("action", f32_list(m.action));
                d.set_field_by_name("reward", PValue::F32(m.reward));
                d.set_field_by_name("next_obs", f32_list(m.next_obs));
                d.set_field_by_name("terminated", PValue::Bool(m.terminated));
                d.set_field_by_name("truncated", PValue::Bool(m.truncated));
                Ok(d.encode_to_vec())
            }
            Encoder::Cdr => {
                let n = 4 * (m.obs.len() * 2 + m.action.len()) + 32;
                let mut w = CdrWriter::with_capacity(n);
                w.u32(m.episode).u32(m.step);
                w.f32_seq(m.obs).map_err(Error::Decode)?;
                w.f32_seq(m.action).map_err(Error::Decode)?;
                w.f32(m.reward);
                w.f32_seq(m.next_obs).map_err(Error::Decode)?;
                w.bool(m.terminated).bool(m.truncated);
                Ok(w.finish())
            }
        }
    }

    fn sim_state(&self, m: &SimStateMsg<'_>) -> Result<Vec<u8>> {
        match self {
            Encoder::Json => {
                serde_json::to_vec(m).map_err(|e| Error::Decode(format!("encoding JSON: {e}")))
            }
            Encoder::Protobuf { sim_state, .. } => {
                let mut d = DynamicMessage::new(sim_state.clone());
                d.set_field_by_name("episode", PValue::U32(m.episode));
                d.set_field_by_name("step", PValue::U32(m.step));
                d.set_field_by_name("qpos", f64_list(m.qpos));
                d.set_field_by_name("qvel", f64_list(m.qvel));
                Ok(d.encode_to_vec())
            }
            Encoder::Cdr => {
                let mut w = CdrWriter::with_capacity(8 * (m.qpos.len() + m.qvel.len()) + 24);
                w.u32(m.episode).u32(m.step);
                w.f64_seq(m.qpos).map_err(Error::Decode)?;
                w.f64_seq(m.qvel).map_err(Error::Decode)?;
                Ok(w.finish())
            }
        }
    }
}

/// A log being written. Dropping it unfinished leaves nothing at its path.
pub struct LogWriter {
    w: McapWriter,
    encoder: Encoder,
    transition: u16,
    sim_state: u16,
    /// Per-channel sequence numbers.
    seq: [u32; 2],
    path: PathBuf,
}

impl LogWriter {
    /// Starts a log at `path` with the two channels and the `lvrep.collect`
    /// metadata record.
    pub fn create(
        path: &Path,
        encoding: Encoding,
        metadata: BTreeMap<String, String>,
    ) -> Result<LogWriter> {
        Self::create_with_record(path, encoding, METADATA_NAME, metadata)
    }

    /// [`LogWriter::create`] with the metadata record named `record`.
    fn create_with_record(
        path: &Path,
        encoding: Encoding,
        record: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<LogWriter> {
        let encoder = Encoder::new(encoding)?;
        let mut w = McapWriter::create(path, &format!("lvrep {}", crate::VERSION))?;
        let (ts, ss) = schemas(encoding);
        let transition = w.add_channel(TRANSITION_TOPIC, encoding.name(), Some(&ts))?;
        let sim_state = w.add_channel(SIM_STATE_TOPIC, encoding.name(), Some(&ss))?;
        w.metadata(record, metadata)?;
        Ok(LogWriter {
            w,
            encoder,
            transition,
            sim_state,
            seq: [0, 0],
            path: path.to_path_buf(),
        })
    }

    fn next_seq(&mut self, i: usize) -> u32 {
        let s = self.seq[i];
        self.seq[i] = s.wrapping_add(1);
        s
    }

    pub fn transition(&mut self, log_time: u64, m: &TransitionMsg<'_>) -> Result<()> {
        let data = self
            .encoder
            .transition(m)
            .map_err(|e| Error::invalid(&self.path, e.to_string()))?;
        let seq = self.next_seq(0);
        self.w.write(self.transition, seq, log_time, &data)
    }

    pub fn sim_state(&mut self, log_time: u64, m: &SimStateMsg<'_>) -> Result<()> {
        let data = self
            .encoder
            .sim_state(m)
            .map_err(|e| Error::invalid(&self.path, e.to_string()))?;
        let seq = self.next_seq(1);
        self.w.write(self.sim_state, seq, log_time, &data)
    }

    /// Finishes the file and moves it into place.
    pub fn finish(self) -> Result<PathBuf> {
        self.w.finish()
    }
}

/// What [`export`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportReport {
    pub out: String,
    pub transitions: u64,
    pub episodes: u64,
    pub encoding: Encoding,
    pub env: Option<String>,
}

/// Writes the dataset `t` (with its metadata `meta`) as a log at `out`:
/// one transition message per row, in row order, at the row's timestamp
/// (its row index in nanoseconds when it has none), and the `lvrep.export`
/// record naming the environment and the dataset it came from. With an
/// `episode_stride` N above 1, only every N-th episode (the first, the
/// (N+1)-th, ... in row order) is written, whole, and the record says N.
pub fn export(
    out: &Path,
    encoding: Encoding,
    meta: &super::DatasetMeta,
    source_sha256: &str,
    t: &super::Transitions,
    episode_stride: NonZeroU64,
) -> Result<ExportReport> {
    let mut metadata = BTreeMap::from([
        ("source_sha256".to_string(), source_sha256.to_string()),
        ("lvrep_version".to_string(), crate::VERSION.to_string()),
    ]);
    if episode_stride.get() > 1 {
        metadata.insert("episode_stride".into(), episode_stride.to_string());
    }
    if let Some(env) = &meta.env {
        metadata.insert("env".into(), env.clone());
    }
    let mut log = LogWriter::create_with_record(out, encoding, EXPORT_METADATA_NAME, metadata)?;
    // The episode ordinal of row i (counted from 0 as the episode id
    // changes), so that the stride does not depend on how episodes are
    // numbered.
    let (mut ordinal, mut last) = (0u64, None);
    let (mut transitions, mut episodes) = (0u64, 0u64);
    for i in 0..t.len() {
        let r = t.row(i);
        let starts = last != Some(r.episode);
        if starts && last.is_some() {
            ordinal += 1;
        }
        last = Some(r.episode);
        if ordinal % episode_stride != 0 {
            continue;
        }
        episodes += u64::from(starts);
        transitions += 1;
        log.transition(
            r.timestamp_ns.map_or(i as u64, |ns| ns.max(0) as u64),
            &TransitionMsg {
                episode: r.episode,
                step: r.step,
                obs: r.obs,
                action: r.action,
                reward: r.reward,
                next_obs: r.next_obs,
                terminated: r.terminated,
                truncated: r.truncated,
            },
        )?;
    }
    let path = log.finish()?;
    Ok(ExportReport {
        out: path.display().to_string(),
        transitions,
        episodes,
        encoding,
        env: meta.env.clone(),
    })
}

/// The `lvrep.collect` metadata record of an MCAP file, if it has one
/// (read from the summary's metadata index; a file without a summary, or
/// an unreadable one, has none).
pub fn read_metadata(path: &Path) -> Result<Option<BTreeMap<String, String>>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let Ok(Some(summary)) = mcap::Summary::read(&bytes) else {
        return Ok(None);
    };
    let Some(index) = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == METADATA_NAME)
    else {
        return Ok(None);
    };
    let m = mcap::read::metadata(&bytes, index)
        .map_err(|e| Error::invalid(path, format!("metadata record {METADATA_NAME}: {e}")))?;
    Ok(Some(m.metadata))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mcap::read_topics;
    use crate::progress::NoProgress;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("datasets/fixtures")
            .join(name)
    }

    /// The schema the fixture (written by the Python writers) registers for
    /// the transition topic.
    fn fixture_schema(name: &str) -> SchemaDef {
        let bytes = std::fs::read(fixture(name)).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let ch = summary
            .channels
            .values()
            .find(|c| c.topic == TRANSITION_TOPIC)
            .unwrap();
        let s = ch.schema.as_ref().unwrap();
        SchemaDef {
            name: s.name.clone(),
            encoding: s.encoding.clone(),
            data: s.data.to_vec(),
        }
    }

    #[test]
    fn schemas_are_the_ones_the_python_writers_register() {
        let (proto, _) = schemas(Encoding::Protobuf);
        assert_eq!(proto, fixture_schema("transition-protobuf.mcap"));
        let (ros2, _) = schemas(Encoding::Cdr);
        assert_eq!(ros2, fixture_schema("transition-ros2.mcap"));
        let (json, _) = schemas(Encoding::Json);
        let theirs = fixture_schema("transition-json-zstd.mcap");
        assert_eq!(
            (&json.name, &json.encoding),
            (&theirs.name, &theirs.encoding)
        );
        let a: serde_json::Value = serde_json::from_slice(&json.data).unwrap();
        let b: serde_json::Value = serde_json::from_slice(&theirs.data).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn every_encoding_reads_back_bit_for_bit() {
        let obs = [0.1f32, -3.0e-39, f32::MAX];
        let next = [1.0f32 / 3.0, 0.0, -0.0];
        let qpos = [1.25, std::f64::consts::PI, -1e-300];
        let qvel = [0.0, 2.0f64.sqrt()];
        let dir = tempfile::tempdir().unwrap();
        for enc in Encoding::ALL {
            let p = dir.path().join(format!("{enc}.mcap"));
            let meta = BTreeMap::from([("env".to_string(), "Hopper-v5".to_string())]);
            let mut w = LogWriter::create(&p, enc, meta.clone()).unwrap();
            for step in 0..3u32 {
                w.sim_state(
                    u64::from(step) * 8,
                    &SimStateMsg {
                        episode: 0,
                        step,
                        qpos: &qpos,
                        qvel: &qvel,
                    },
                )
                .unwrap();
                w.transition(
                    u64::from(step) * 8,
                    &TransitionMsg {
                        episode: 0,
                        step,
                        obs: &obs,
                        action: &[0.5, -1.0],
                        reward: 0.7,
                        next_obs: &next,
                        terminated: step == 2,
                        truncated: false,
                    },
                )
                .unwrap();
            }
            w.finish().unwrap();
            assert_eq!(read_metadata(&p).unwrap(), Some(meta), "{enc}");

            let mut got = Vec::new();
            read_topics(&p, &[TRANSITION_TOPIC, SIM_STATE_TOPIC], &NoProgress, |d| {
                got.push(d);
                Ok::<(), Error>(())
            })
            .unwrap();
            assert_eq!(got.len(), 6, "{enc}");
            let f32s = |v: &crate::io::Value, k: &str| {
                let mut out = Vec::new();
                v.get_path(k).unwrap().extend_f32(&mut out).unwrap();
                out
            };
            for d in &got {
                let v = &d.value;
                let step = v.get_path("step").and_then(|s| s.as_u64()).unwrap();
                assert_eq!(d.log_time, step * 8, "{enc}");
                if d.topic == 0 {
                    assert_eq!(f32s(v, "obs"), obs, "{enc}");
                    assert_eq!(
                        f32s(v, "next_obs")
                            .iter()
                            .map(|x| x.to_bits())
                            .collect::<Vec<_>>(),
                        next.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                        "{enc}"
                    );
                    assert_eq!(f32s(v, "action"), [0.5, -1.0]);
                    // JSON carries float32's shortest decimal: exact once read as float32.
                    assert_eq!(
                        v.get_path("reward")
                            .and_then(|r| r.as_f64())
                            .map(|r| r as f32),
                        Some(0.7f32),
                        "{enc}"
                    );
                    assert_eq!(
                        v.get_path("terminated").and_then(|r| r.as_bool()),
                        Some(step == 2),
                        "{enc}"
                    );
                } else {
                    assert_eq!(
                        v.get_path("qpos").unwrap().to_f64_vec().unwrap(),
                        qpos,
                        "{enc}"
                    );
                    assert_eq!(
                        v.get_path("qvel").unwrap().to_f64_vec().unwrap(),
                        qvel,
                        "{enc}"
                    );
                }
            }
        }
    }

    #[test]
    fn encodings_parse_and_files_without_the_record_have_none() {
        assert_eq!("cdr".parse::<Encoding>(), Ok(Encoding::Cdr));
        assert!(
            "ros"
                .parse::<Encoding>()
                .unwrap_err()
                .contains("json, protobuf, cdr")
        );
        assert_eq!(
            read_metadata(&fixture("transition-protobuf.mcap")).unwrap(),
            None
        );
    }
}
