//! The MCAP transition layout: one message per transition on one topic
//! (`/lvrep/transition` unless told otherwise), with fields `episode`,
//! `step`, `obs`, `action`, `reward`, `next_obs`, `terminated`,
//! `truncated`, in any of the message encodings `io::mcap` decodes. This is
//! what `lvrep collect` writes ([`super::mcap_log`]); the environment id is
//! taken from its `lvrep.collect` metadata record when the file has one.

use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::json::Cursor;
use crate::io::mcap::{Raw, read_topics_with};
use crate::progress::Progress;
use rayon::slice::ParallelSliceMut;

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

/// The JSON form: read by the strict lexer [`parse_json_fast`] or, when it
/// declines, deserialised by serde_json; anything both reject goes through
/// the general [`Value`] path, which is more lenient (`2.0` for an integer)
/// and names the field.
///
/// [`Value`]: crate::io::Value
#[derive(serde::Deserialize, Debug, PartialEq)]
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

/// The strict fast path ([`Cursor`]): exactly the eight fields, once
/// each, in any order; `None` for anything else (the serde path then
/// decides).
fn parse_json_fast(data: &[u8]) -> Option<JsonTransition> {
    let mut c = Cursor::new(data);
    if !c.eat(b'{') {
        return None;
    }
    let (mut episode, mut step, mut reward, mut terminated, mut truncated) =
        (None, None, None, None, None);
    let (mut obs, mut action, mut next_obs) = (None, None, None);
    let floats = |c: &mut Cursor<'_>| {
        let mut v = Vec::with_capacity(32);
        c.floats_f32(&mut v).map(|()| v)
    };
    loop {
        match c.key()? {
            "episode" if episode.is_none() => episode = Some(u32::try_from(c.uint()?).ok()?),
            "step" if step.is_none() => step = Some(u32::try_from(c.uint()?).ok()?),
            "reward" if reward.is_none() => reward = Some(c.number()?),
            "terminated" if terminated.is_none() => terminated = Some(c.boolean()?),
            "truncated" if truncated.is_none() => truncated = Some(c.boolean()?),
            "obs" if obs.is_none() => obs = Some(floats(&mut c)?),
            "action" if action.is_none() => action = Some(floats(&mut c)?),
            "next_obs" if next_obs.is_none() => next_obs = Some(floats(&mut c)?),
            _ => return None,
        }
        if c.eat(b'}') {
            break;
        }
        if !c.eat(b',') {
            return None;
        }
    }
    c.at_end().then_some(())?;
    Some(JsonTransition {
        episode: episode?,
        step: step?,
        obs: obs?,
        action: action?,
        reward: reward?,
        next_obs: next_obs?,
        terminated: terminated?,
        truncated: truncated?,
    })
}

fn parse(path: &Path, topic: &str, raw: Raw<'_>) -> Result<Parsed> {
    if raw.is_json()
        && let Some(j) = parse_json_fast(raw.data)
            .or_else(|| serde_json::from_slice::<JsonTransition>(raw.data).ok())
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
    // The summary's message count, to size the columns once.
    let expected = std::cell::Cell::new(0usize);
    let hint = |n: u64| expected.set(usize::try_from(n).unwrap_or(0));
    let stats = read_topics_with(
        path,
        &[topic],
        progress,
        &map,
        hint,
        |p: Parsed| -> Result<()> {
            let at = |what: String| {
                Error::input(path, format!("topic {topic}, message {}: {what}", p.index))
            };
            // The first message fixes the dimensions.
            let t = t.get_or_insert_with(|| {
                keys.reserve(expected.get());
                Transitions::with_capacity(p.obs.len(), p.action.len(), expected.get())
            });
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
        },
    )?;
    let transitions =
        t.ok_or_else(|| Error::input(path, format!("topic {topic} has no messages")))?;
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
    // A log `lvrep collect` (or `lvrep export`) wrote names its environment
    // in its metadata record; a log without one (or with an unreadable
    // summary) names none.
    let env = [
        super::mcap_log::METADATA_NAME,
        super::mcap_log::EXPORT_METADATA_NAME,
    ]
    .iter()
    .find_map(|name| stats.metadata.get(*name)?.get("env").cloned());
    Ok(Ingested {
        transitions,
        dropped,
        format: "mcap",
        env,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn serde(s: &str) -> Option<JsonTransition> {
        serde_json::from_slice(s.as_bytes()).ok()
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
            let got = parse_json_fast(msg.as_bytes());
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
        assert!(parse_json_fast(ok.as_bytes()).is_some());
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
            assert!(parse_json_fast(bad.as_bytes()).is_none(), "{bad}");
        }
    }
}
