//! The MCAP transition layout: one message per transition on one topic
//! (`/lvrep/transition` unless told otherwise), with fields `episode`,
//! `step`, `obs`, `action`, `reward`, `next_obs`, `terminated`,
//! `truncated`, in any of the message encodings `io::mcap` decodes. This is
//! what `lvrep collect` writes ([`super::mcap_log`]); the environment id is
//! taken from its `lvrep.collect` metadata record when the file has one.

use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::mcap::{Raw, read_topics_with};
use crate::progress::Progress;

/// The topic `lvrep collect` writes and `ingest` reads by default.
pub const DEFAULT_TOPIC: &str = "/lvrep/transition";

/// One message's fields, extracted in parallel with the decoding.
struct Parsed {
    index: u64,
    log_time: u64,
    episode: u32,
    step: u32,
    obs: Vec<f32>,
    action: Vec<f32>,
    next_obs: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
}

/// The JSON form, deserialised straight from the bytes: the fast path for
/// the common case. Anything it rejects goes through the general [`Value`]
/// path, which is more lenient (`2.0` for an integer) and names the field.
///
/// [`Value`]: crate::io::Value
#[derive(serde::Deserialize)]
struct JsonTransition {
    episode: u32,
    step: u32,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f64,
    next_obs: Vec<f32>,
    terminated: bool,
    truncated: bool,
}

fn parse(path: &Path, topic: &str, raw: Raw<'_>) -> Result<Parsed> {
    if raw.is_json()
        && let Ok(j) = serde_json::from_slice::<JsonTransition>(raw.data)
    {
        return Ok(Parsed {
            index: raw.index,
            log_time: raw.log_time,
            episode: j.episode,
            step: j.step,
            obs: j.obs,
            action: j.action,
            next_obs: j.next_obs,
            reward: j.reward as f32,
            terminated: j.terminated,
            truncated: j.truncated,
        });
    }
    let value = raw
        .decode()
        .map_err(|e| Error::input(path, format!("topic {topic}, message {}: {e}", raw.index)))?;
    parse_value(path, topic, raw.index, raw.log_time, &value)
}

fn parse_value(
    path: &Path,
    topic: &str,
    index: u64,
    log_time: u64,
    v: &crate::io::Value,
) -> Result<Parsed> {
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
    Ok(Parsed {
        index,
        log_time,
        episode: uint("episode")?,
        step: uint("step")?,
        obs: floats("obs")?,
        action: floats("action")?,
        next_obs: floats("next_obs")?,
        reward: reward as f32,
        terminated: flag("terminated")?,
        truncated: flag("truncated")?,
    })
}

/// Reads every transition message of the file.
pub fn read(path: &Path, opts: &ReadOptions, progress: &dyn Progress) -> Result<Ingested> {
    let topic = opts.topic.as_deref().unwrap_or(DEFAULT_TOPIC);
    let mut t: Option<Transitions> = None;
    let mut dropped = DropCounts::new();
    // (episode << 32 | step, message index), checked for repeats at the end.
    let mut keys: Vec<(u64, u64)> = Vec::new();
    let map = |raw: Raw<'_>| parse(path, topic, raw);
    read_topics_with(path, &[topic], progress, &map, |p: Parsed| -> Result<()> {
        let at = |what: String| {
            Error::input(path, format!("topic {topic}, message {}: {what}", p.index))
        };
        // The first message fixes the dimensions.
        let t = t.get_or_insert_with(|| Transitions::new(p.obs.len(), p.action.len()));
        for (name, got, want) in [
            ("obs", p.obs.len(), t.obs_dim),
            ("action", p.action.len(), t.act_dim),
            ("next_obs", p.next_obs.len(), t.obs_dim),
        ] {
            if got != want {
                return Err(at(format!(
                    "`{name}` has {got} values, expected {want} (the dimension of the first message)"
                )));
            }
        }
        keys.push(((u64::from(p.episode) << 32) | u64::from(p.step), p.index));
        let row = Row {
            episode: p.episode,
            step: p.step,
            obs: &p.obs,
            action: &p.action,
            reward: p.reward,
            next_obs: &p.next_obs,
            terminated: p.terminated,
            truncated: p.truncated,
            timestamp_ns: i64::try_from(p.log_time).ok(),
        };
        if check_finite(&row, opts, &mut dropped, path, || {
            format!("topic {topic}, message {}", p.index)
        })? {
            t.push(&row);
        }
        Ok(())
    })?;
    let transitions =
        t.ok_or_else(|| Error::input(path, format!("topic {topic} has no messages")))?;
    keys.sort_unstable();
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
    // A log `lvrep collect` wrote names its environment in its metadata
    // record; a log without one (or with an unreadable summary) names none.
    let env = super::mcap_log::read_metadata(path)
        .ok()
        .flatten()
        .and_then(|m| m.get("env").cloned());
    Ok(Ingested {
        transitions,
        dropped,
        format: "mcap",
        env,
    })
}
