//! Running a policy in the simulator: [`collect`] writes every step of N
//! seeded episodes into an MCAP log, [`evaluate`] measures the returns and
//! the D4RL normalised score ([`score`]).
//!
//! Episodes run in parallel on rayon's pool, in batches written (or
//! summed) in episode order; episode `i` draws everything (reset noise,
//! random or sampled actions) from `env::rng_for_episode(seed, i)` alone,
//! and the actor's forward pass is sequential, so results do not depend on
//! the thread count.

pub mod collect;
pub mod evaluate;
pub mod score;

use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::env::{Env, EnvError, EnvId, EnvSpec, shared_model};
use crate::policy::Target;
use crate::progress::{Task, interrupted};

/// Errors of collecting and evaluating.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Policy(#[from] crate::policy::Error),
    #[error(transparent)]
    Io(#[from] crate::io::Error),
    /// A request that makes no sense (no episodes, negative noise).
    #[error("{0}")]
    Usage(String),
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Env(e) => e.is_bad_input(),
            Error::Policy(e) => e.is_bad_input(),
            Error::Io(e) => e.is_bad_input(),
            Error::Usage(_) => true,
            Error::Interrupted => false,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The shapes of `id`'s environment (builds one to read them).
pub fn env_spec(id: EnvId) -> Result<EnvSpec> {
    Ok(Env::new(id)?.spec().clone())
}

/// What a policy must fit to act in an environment.
pub fn target(spec: &EnvSpec) -> Target {
    Target {
        env: spec.id.to_string(),
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        action_low: spec.action_low.clone(),
        action_high: spec.action_high.clone(),
    }
}

/// The largest episode count a log can hold (`episode` is a uint32).
pub const MAX_EPISODES: u64 = u32::MAX as u64;

fn check_episodes(episodes: u64) -> Result<()> {
    if episodes == 0 {
        return Err(Error::Usage(
            "the number of episodes must be at least 1".into(),
        ));
    }
    if episodes > MAX_EPISODES {
        return Err(Error::Usage(format!(
            "at most {MAX_EPISODES} episodes (episode ids are 32-bit)"
        )));
    }
    Ok(())
}

/// Runs `run(env, i)` for every episode `i` of `episodes` in parallel, in
/// batches of a few per thread, and hands the results to `sink` in episode
/// order. Each rayon worker builds one [`Env`] over the shared model and
/// reuses it (every episode resets it). Stops between batches when the
/// process is interrupted.
fn par_episodes<T, F, S>(id: EnvId, episodes: Range<u64>, run: F, mut sink: S) -> Result<()>
where
    T: Send,
    F: Fn(&mut Env, u64) -> Result<T> + Sync,
    S: FnMut(T) -> Result<()>,
{
    let model = shared_model(id)?;
    let batch = (rayon::current_num_threads() as u64 * 4).max(8);
    let mut start = episodes.start;
    while start < episodes.end {
        if interrupted() {
            return Err(Error::Interrupted);
        }
        let end = start.saturating_add(batch).min(episodes.end);
        let results: Vec<Result<T>> = (start..end)
            .into_par_iter()
            .map_init(
                || Env::with_model(id, Arc::clone(&model)),
                |env, i| match env {
                    Ok(env) => run(env, i),
                    Err(e) => Err(e.clone().into()),
                },
            )
            .collect();
        for r in results {
            sink(r?)?;
        }
        start = end;
    }
    Ok(())
}

/// Episode progress: count, steps per second, mean return so far.
struct Meter {
    task: Box<dyn Task>,
    started: Instant,
    episodes: u64,
    steps: u64,
    return_sum: f64,
}

impl Meter {
    fn new(task: Box<dyn Task>) -> Meter {
        Meter {
            task,
            started: Instant::now(),
            episodes: 0,
            steps: 0,
            return_sum: 0.0,
        }
    }

    fn episode(&mut self, ret: f64, length: u32) {
        self.episodes += 1;
        self.steps += u64::from(length);
        self.return_sum += ret;
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        self.task.set_message(format!(
            "{:.0} steps/s, mean return {:.1}",
            self.steps as f64 / secs,
            self.return_sum / self.episodes as f64
        ));
        self.task.inc(1);
    }
}

impl Drop for Meter {
    fn drop(&mut self) {
        self.task.finish();
    }
}
