//! The MCAP transition layout: one message per transition on one topic
//! (`/lvrep/transition` unless told otherwise), with fields `episode`,
//! `step`, `obs`, `action`, `reward`, `next_obs`, `terminated`,
//! `truncated`, in any of the message encodings `io::mcap` decodes. This is
//! what `lvrep collect` writes ([`super::mcap_log`]); the environment id is
//! taken from its `lvrep.collect` metadata record when the file has one.

use std::collections::HashSet;
use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::mcap::{Decoded, read_topics};
use crate::progress::Progress;

/// The topic `lvrep collect` writes and `ingest` reads by default.
pub const DEFAULT_TOPIC: &str = "/lvrep/transition";

/// Reads every transition message of the file.
pub fn read(path: &Path, opts: &ReadOptions, progress: &dyn Progress) -> Result<Ingested> {
    let topic = opts.topic.as_deref().unwrap_or(DEFAULT_TOPIC);
    let mut dims: Option<(usize, usize)> = None;
    let mut t = Transitions::new(0, 0);
    let mut dropped = DropCounts::new();
    let mut seen = HashSet::new();
    let (mut obs, mut action, mut next_obs) = (Vec::new(), Vec::new(), Vec::new());
    read_topics(path, &[topic], progress, |msg: Decoded| -> Result<()> {
        let at = |what: String| {
            Error::input(
                path,
                format!("topic {topic}, message {}: {what}", msg.index),
            )
        };
        let v = &msg.value;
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
        let floats = |name: &str, out: &mut Vec<f32>| -> Result<usize> {
            out.clear();
            let f = field(name)?;
            f.extend_f32(out)
                .ok_or_else(|| at(format!("`{name}` must be an array of numbers, found {f}")))
        };
        let episode = uint("episode")?;
        let step = uint("step")?;
        let od = floats("obs", &mut obs)?;
        let ad = floats("action", &mut action)?;
        let nd = floats("next_obs", &mut next_obs)?;
        let (obs_dim, act_dim) = *dims.get_or_insert((od, ad));
        if t.obs_dim != obs_dim || t.act_dim != act_dim {
            t = Transitions::new(obs_dim, act_dim);
        }
        for (name, got, want) in [
            ("obs", od, obs_dim),
            ("action", ad, act_dim),
            ("next_obs", nd, obs_dim),
        ] {
            if got != want {
                return Err(at(format!(
                    "`{name}` has {got} values, expected {want} (the dimension of the first message)"
                )));
            }
        }
        let reward = field("reward")?;
        let reward = reward
            .as_f64()
            .ok_or_else(|| at(format!("`reward` must be a number, found {reward}")))?;
        let row = Row {
            episode,
            step,
            obs: &obs,
            action: &action,
            reward: reward as f32,
            next_obs: &next_obs,
            terminated: flag("terminated")?,
            truncated: flag("truncated")?,
            timestamp_ns: i64::try_from(msg.log_time).ok(),
        };
        if !seen.insert((episode, step)) {
            return Err(at(format!("episode {episode} step {step} appears twice")));
        }
        if check_finite(&row, opts, &mut dropped, path, || {
            format!("topic {topic}, message {}", msg.index)
        })? {
            t.push(&row);
        }
        Ok(())
    })?;
    if dims.is_none() {
        return Err(Error::input(path, format!("topic {topic} has no messages")));
    }
    // A log `lvrep collect` wrote names its environment in its metadata
    // record; a log without one (or with an unreadable summary) names none.
    let env = super::mcap_log::read_metadata(path)
        .ok()
        .flatten()
        .and_then(|m| m.get("env").cloned());
    Ok(Ingested {
        transitions: t,
        dropped,
        format: "mcap",
        env,
    })
}
