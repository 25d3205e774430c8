//! D4RL HDF5 files: one row per step in root datasets `observations` (N×ds),
//! `actions` (N×da), `rewards` (N or N×1), `terminals` (N) and optionally
//! `timeouts` (N) and `next_observations` (N×ds). An episode ends at a row
//! with `terminals` or `timeouts` set; rows after the last such flag form a
//! last episode.
//!
//! With `next_observations` every row is a transition. Without it, a row's
//! next state is the next row of the same episode, so the last row of each
//! episode (and of the file) has none: it is dropped and counted under
//! `no_next_obs`, never given a made-up next state. The terminal flag of such
//! a row goes with it; the episode's last kept row is then marked truncated
//! by [`Transitions::normalise`].

use std::path::Path;

use super::{DropCounts, Error, Ingested, ReadOptions, Result, Row, Transitions, check_finite};
use crate::io::hdf5::{self as h5, Member};
use crate::progress::{Progress, interrupted};

/// The format name recorded in the dataset's `source` metadata.
pub const FORMAT: &str = "d4rl";

/// Root attributes that may name the environment, in order of preference.
/// D4RL's own files carry none; files written by other tools sometimes do.
const ENV_ATTRS: [&str; 3] = ["env", "env_id", "env_name"];

/// Rows between progress reports and interruption checks.
const BLOCK: usize = 1 << 16;

/// Whether `path` looks like a D4RL file: the HDF5 signature and root
/// datasets `observations` and `actions`. Never errors.
pub fn sniff(path: &Path) -> bool {
    if !h5::has_magic(path) {
        return false;
    }
    let Ok(file) = h5::File::open(path) else {
        return false;
    };
    let root = file.root();
    ["observations", "actions"]
        .iter()
        .all(|k| matches!(root.member(k), Ok(Some(Member::Dataset))))
}

/// Reads every transition of a D4RL file. Source episode ids are 0, 1, 2, …
/// in row order and steps are row positions within their episode.
pub fn read(path: &Path, opts: &ReadOptions, progress: &dyn Progress) -> Result<Ingested> {
    let file = h5::File::open(path)?;
    let root = file.root();

    // Every key's presence and shape is checked before any array is read.
    let obs_ds = root.dataset("observations")?;
    let (n, obs_dim) = obs_ds.rows_cols()?;
    if obs_dim == 0 {
        return Err(Error::input(path, "key `observations`: has 0 columns"));
    }
    // Episode ids and steps are u32 in the dataset schema.
    if u32::try_from(n).is_err() {
        return Err(Error::input(
            path,
            format!(
                "key `observations`: {n} rows; at most {} are supported",
                u32::MAX
            ),
        ));
    }
    let act_ds = root.dataset("actions")?;
    let (act_rows, act_dim) = act_ds.rows_cols()?;
    expect_rows(path, "actions", act_rows, n)?;
    if act_dim == 0 {
        return Err(Error::input(path, "key `actions`: has 0 columns"));
    }
    let rew_ds = root.dataset("rewards")?;
    expect_rows(path, "rewards", rew_ds.column_rows()?, n)?;
    let term_ds = root.dataset("terminals")?;
    expect_rows(path, "terminals", term_ds.column_rows()?, n)?;
    let timeouts_ds = root.optional_dataset("timeouts")?;
    if let Some(ds) = &timeouts_ds {
        expect_rows(path, "timeouts", ds.column_rows()?, n)?;
    }
    let next_ds = root.optional_dataset("next_observations")?;
    if let Some(ds) = &next_ds {
        let (rows, cols) = ds.rows_cols()?;
        expect_rows(path, "next_observations", rows, n)?;
        if cols != obs_dim {
            return Err(Error::input(
                path,
                format!(
                    "key `next_observations`: {cols} columns, but `observations` has {obs_dim}"
                ),
            ));
        }
    }
    let mut env = None;
    for name in ENV_ATTRS {
        if let Some(s) = root.attr_string(name)? {
            env = Some(s);
            break;
        }
    }

    let task = progress.task(&format!("reading {}", path.display()), Some(n as u64));
    let terminals = term_ds.read_flags()?;
    let timeouts = timeouts_ds.map(|ds| ds.read_flags()).transpose()?;
    let timed_out = |i: usize| timeouts.as_ref().is_some_and(|t| t[i]);
    let rewards = rew_ds.read_f32()?;
    let actions = act_ds.read_f32()?;
    let obs = obs_ds.read_f32()?;
    let next = next_ds.map(|ds| ds.read_f32()).transpose()?;

    // First pass: which rows are transitions, and their small columns. The
    // vector columns are moved into place afterwards, so the arrays read are
    // reused rather than copied.
    let at = |dim: usize, i: usize| i * dim..(i + 1) * dim;
    let mut kept: Vec<usize> = Vec::with_capacity(n);
    let mut episode = Vec::with_capacity(n);
    let mut step = Vec::with_capacity(n);
    let mut terminated = Vec::with_capacity(n);
    let mut truncated = Vec::with_capacity(n);
    let mut dropped = DropCounts::new();
    // Both fit in u32: there are at most n rows, checked above.
    let (mut ep, mut start) = (0u32, 0usize);
    let mut reported = 0;
    for i in 0..n {
        if i - reported == BLOCK {
            if interrupted() {
                return Err(Error::Interrupted);
            }
            task.inc(BLOCK as u64);
            reported = i;
        }
        let ends = terminals[i] || timed_out(i);
        let (next_obs, term, trunc) = match &next {
            Some(next) => (Some(&next[at(obs_dim, i)]), terminals[i], timed_out(i)),
            None if !ends && i + 1 < n => (Some(&obs[at(obs_dim, i + 1)]), false, false),
            None => (None, false, false),
        };
        let s = (i - start) as u32;
        match next_obs {
            None => *dropped.entry("no_next_obs".into()).or_default() += 1,
            Some(next_obs) => {
                let row = Row {
                    episode: ep,
                    step: s,
                    obs: &obs[at(obs_dim, i)],
                    action: &actions[at(act_dim, i)],
                    reward: rewards[i],
                    next_obs,
                    terminated: term,
                    truncated: trunc,
                    timestamp_ns: None,
                };
                if check_finite(&row, opts, &mut dropped, path, || format!("row {i}"))? {
                    kept.push(i);
                    episode.push(ep);
                    step.push(s);
                    terminated.push(term);
                    truncated.push(trunc);
                }
            }
        }
        if ends {
            ep += 1;
            start = i + 1;
        }
    }

    // Without next_observations the next states are gathered from `obs`
    // before `obs` is compacted in place.
    let next_obs = match next {
        Some(next) => compact(next, obs_dim, &kept),
        None => {
            let mut v = Vec::with_capacity(kept.len() * obs_dim);
            for &i in &kept {
                v.extend_from_slice(&obs[at(obs_dim, i + 1)]);
            }
            v
        }
    };
    let transitions = Transitions {
        obs_dim,
        act_dim,
        timestamp_ns: vec![None; kept.len()],
        obs: compact(obs, obs_dim, &kept),
        action: compact(actions, act_dim, &kept),
        reward: compact(rewards, 1, &kept),
        next_obs,
        episode,
        step,
        terminated,
        truncated,
    };
    task.inc((n - reported) as u64);
    task.finish();
    Ok(Ingested {
        transitions,
        dropped,
        format: FORMAT,
        env,
    })
}

fn expect_rows(path: &Path, key: &str, found: usize, n: usize) -> Result<()> {
    if found == n {
        Ok(())
    } else {
        Err(Error::input(
            path,
            format!("key `{key}`: expected {n} rows (as `observations`), found {found}"),
        ))
    }
}

/// Keeps rows `kept` (increasing) of a row-major array of `dim` columns,
/// moving them to the front in place.
fn compact(mut v: Vec<f32>, dim: usize, kept: &[usize]) -> Vec<f32> {
    if kept.len() * dim == v.len() {
        return v;
    }
    for (j, &i) in kept.iter().enumerate() {
        if i != j {
            v.copy_within(i * dim..(i + 1) * dim, j * dim);
        }
    }
    v.truncate(kept.len() * dim);
    v.shrink_to_fit();
    v
}
