//! Minari datasets: the `main_data.hdf5` that minari's HDF5 storage writes,
//! one group `episode_{id}` per episode holding `observations` ((N+1)×ds:
//! the reset observation, then one after each step), `actions` (N×da),
//! `rewards` (N), `terminations` and `truncations` (N booleans). Every step
//! is a transition with next_obs = observations[i + 1].
//!
//! Only Box spaces are read: a Dict or Tuple space is stored as a nested
//! group, and is refused with an error naming it. The environment id comes
//! from the gymnasium `env_spec` JSON, which minari up to 0.4 kept in root
//! attributes and minari 0.5 keeps in `metadata.json` beside the HDF5 file.

use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::hdf5::{self as h5, Member};
use crate::progress::{Progress, interrupted};

/// The format name recorded in the dataset's `source` metadata.
pub const FORMAT: &str = "minari";

/// Whether `path` looks like a Minari file: the HDF5 signature and at least
/// one root group `episode_<id>`. Never errors.
pub fn sniff(path: &Path) -> bool {
    if !h5::has_magic(path) {
        return false;
    }
    let Ok(file) = h5::File::open(path) else {
        return false;
    };
    let root = file.root();
    let Ok(names) = root.member_names() else {
        return false;
    };
    names
        .iter()
        .any(|n| episode_id(n).is_some() && matches!(root.member(n), Ok(Some(Member::Group))))
}

/// The id of a group named `episode_<id>`, in the canonical decimal form
/// minari writes (`episode_007` is not one: read as 7 it could collide with
/// `episode_7`).
fn episode_id(name: &str) -> Option<u32> {
    let digits = name.strip_prefix("episode_")?;
    let id: u32 = digits.parse().ok()?;
    (id.to_string() == digits).then_some(id)
}

/// One episode, as checked before any array is read.
struct Episode {
    id: u32,
    name: String,
    steps: usize,
}

/// Reads every step of every episode, in the order of the numeric episode
/// ids (`episode_10` after `episode_2`). Source episode ids are those ids.
pub fn read(path: &Path, opts: &ReadOptions, progress: &dyn Progress) -> Result<Ingested> {
    let file = h5::File::open(path)?;
    let root = file.root();
    let mut names: Vec<(u32, String)> = root
        .member_names()?
        .into_iter()
        .filter_map(|n| episode_id(&n).map(|id| (id, n)))
        .collect();
    if names.is_empty() {
        return Err(Error::input(
            path,
            "no `episode_<id>` groups: not a Minari main_data.hdf5",
        ));
    }
    names.sort_unstable_by_key(|(id, _)| *id);

    // Every episode's shapes are checked before any array is read.
    let mut episodes = Vec::with_capacity(names.len());
    // (obs_dim, act_dim, the episode they were first seen in)
    let mut dims: Option<(usize, usize, &str)> = None;
    let mut total = 0usize;
    for (id, name) in &names {
        let g = root.group(name)?;
        let (obs_rows, obs_dim) = box_dims(path, &g, "observations")?;
        if obs_rows == 0 {
            return Err(Error::input(
                path,
                format!(
                    "{name}/observations: no rows (an episode holds its steps + 1 observations)"
                ),
            ));
        }
        let steps = obs_rows - 1;
        if u32::try_from(steps).is_err() {
            return Err(Error::input(
                path,
                format!("{name}: {steps} steps; at most {} are supported", u32::MAX),
            ));
        }
        let (act_rows, act_dim) = box_dims(path, &g, "actions")?;
        expect_rows(path, name, "actions", act_rows, steps)?;
        for key in ["rewards", "terminations", "truncations"] {
            let rows = g.dataset(key)?.column_rows()?;
            expect_rows(path, name, key, rows, steps)?;
        }
        match dims {
            None => {
                for (key, dim) in [("observations", obs_dim), ("actions", act_dim)] {
                    if dim == 0 {
                        return Err(Error::input(path, format!("{name}/{key}: has 0 columns")));
                    }
                }
                dims = Some((obs_dim, act_dim, name));
            }
            Some((o, a, first)) => {
                for (key, found, want) in [("observations", obs_dim, o), ("actions", act_dim, a)] {
                    if found != want {
                        return Err(Error::input(
                            path,
                            format!("{name}/{key}: {found} columns, but {first}/{key} has {want}"),
                        ));
                    }
                }
            }
        }
        total += steps;
        episodes.push(Episode {
            id: *id,
            name: name.clone(),
            steps,
        });
    }
    // Some: `names` is not empty.
    let (obs_dim, act_dim, _) = dims.unwrap_or((0, 0, ""));
    let env = env_id(path, &root)?;

    let task = progress.task(&format!("reading {}", path.display()), Some(total as u64));
    let mut transitions = Transitions::with_capacity(obs_dim, act_dim, total);
    let mut dropped = DropCounts::new();
    for ep in &episodes {
        if interrupted() {
            return Err(Error::Interrupted);
        }
        let g = root.group(&ep.name)?;
        let obs = g.dataset("observations")?.read_f32()?;
        let actions = g.dataset("actions")?.read_f32()?;
        let rewards = g.dataset("rewards")?.read_f32()?;
        let terminations = g.dataset("terminations")?.read_flags()?;
        let truncations = g.dataset("truncations")?.read_flags()?;
        for i in 0..ep.steps {
            let row = Row {
                episode: ep.id,
                // Checked against u32 above.
                step: i as u32,
                obs: &obs[i * obs_dim..(i + 1) * obs_dim],
                action: &actions[i * act_dim..(i + 1) * act_dim],
                reward: rewards[i],
                next_obs: &obs[(i + 1) * obs_dim..(i + 2) * obs_dim],
                terminated: terminations[i],
                truncated: truncations[i],
                timestamp_ns: None,
            };
            if check_finite(&row, opts, &mut dropped, path, || {
                format!("episode_{} step {i}", ep.id)
            })? {
                transitions.push(&row);
            }
        }
        task.inc(ep.steps as u64);
    }
    task.finish();
    Ok(Ingested {
        transitions,
        dropped,
        format: FORMAT,
        env,
    })
}

/// The (rows, columns) of a Box-space array `key` of episode group `g`.
fn box_dims(path: &Path, g: &h5::Group<'_>, key: &str) -> Result<(usize, usize)> {
    let name = g.name();
    let space = if key == "actions" {
        "action"
    } else {
        "observation"
    };
    if g.member(key)? == Some(Member::Group) {
        return Err(Error::input(
            path,
            format!(
                "{name}/{key} is a group: a Dict or Tuple {space} space, which lvrep does not \
                 support (only Box spaces, stored as one array)"
            ),
        ));
    }
    let ds = g.dataset(key)?;
    if let [rows] = ds.shape()[..] {
        return Err(Error::input(
            path,
            format!(
                "{name}/{key}: shape [{rows}], one value per step (a Discrete {space} space?); \
                 lvrep needs a Box {space} space (steps × dimensions)"
            ),
        ));
    }
    Ok(ds.rows_cols()?)
}

fn expect_rows(path: &Path, group: &str, key: &str, found: usize, steps: usize) -> Result<()> {
    if found == steps {
        Ok(())
    } else {
        Err(Error::input(
            path,
            format!(
                "{group}/{key}: expected {steps} rows, found {found} (observations has {})",
                steps + 1
            ),
        ))
    }
}

/// The environment id named by the dataset's gymnasium `env_spec`: a root
/// attribute in minari up to 0.4, a key of `metadata.json` beside the file
/// in minari 0.5. `None` when neither names one (the environment is
/// informational, so an unreadable `metadata.json` is not an error).
fn env_id(path: &Path, root: &h5::Group<'_>) -> Result<Option<String>> {
    if let Some(id) = root.attr_string("env_spec")?.as_deref().and_then(spec_id) {
        return Ok(Some(id));
    }
    let meta = path.with_file_name("metadata.json");
    let Some(meta) = std::fs::read_to_string(meta)
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
    else {
        return Ok(None);
    };
    // minari stores the spec as a JSON string inside the JSON.
    Ok(match meta.get("env_spec") {
        Some(serde_json::Value::String(spec)) => spec_id(spec),
        Some(spec) => spec.get("id").and_then(|v| v.as_str()).map(str::to_string),
        None => None,
    })
}

/// The `id` of a gymnasium `EnvSpec` in JSON.
fn spec_id(spec: &str) -> Option<String> {
    let spec: serde_json::Value = serde_json::from_str(spec).ok()?;
    spec.get("id")?.as_str().map(str::to_string)
}
