//! Many seeded episodes in parallel, with results that do not depend on the
//! number of threads.
//!
//! Episodes run on rayon's current pool (install a sized pool to choose the
//! thread count). Each worker builds its own [`Env`] (one `MjData`) over the
//! one shared model, and episode `i` resets from and feeds the policy with
//! [`rng_for_episode`]`(seed, i)` only, after `mj_resetData`, so neither the
//! scheduling nor the episodes a worker ran before can change its result.
//! Results come back in episode order.

use std::ops::Range;

use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::{Env, EnvError, EnvId, rng_for_episode, shared_model};

/// Which episodes to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutConfig {
    pub env: EnvId,
    /// Episode indices: `0..n` for a whole run, a sub-range for one shard of
    /// it (the indices, and so the seeds, stay those of the whole run).
    pub episodes: Range<u64>,
    pub seed: u64,
    /// Keep each episode's [`Trajectory`].
    pub record: bool,
}

/// One episode, from its reset to termination or truncation.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    pub episode: u64,
    /// Undiscounted sum of the rewards.
    pub ret: f64,
    /// Steps taken.
    pub length: u32,
    /// Ended by the health check (`false`: by the time limit).
    pub terminated: bool,
    pub truncated: bool,
    pub trajectory: Option<Trajectory>,
}

/// What an episode saw, row-major: step `t` has observation
/// `obs[t·obs_dim..][..obs_dim]` (row `length` is the final one), the action
/// applied (after clipping) `actions[t·act_dim..][..act_dim]` and `rewards[t]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The reset state, so the episode can be replayed elsewhere (e.g. by
    /// Gymnasium's `set_state`).
    pub init_qpos: Vec<f64>,
    pub init_qvel: Vec<f64>,
    pub obs: Vec<f64>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f64>,
}

/// Runs the configured episodes in parallel on rayon's current pool.
/// `policy` maps an observation to an action, drawing any randomness it
/// needs from the episode's RNG. An action of the wrong length stops the run
/// with [`EnvError::ActionDim`].
pub fn rollout<P>(config: &RolloutConfig, policy: &P) -> Result<Vec<EpisodeResult>, EnvError>
where
    P: Fn(&[f64], &mut ChaCha8Rng) -> Vec<f32> + Sync,
{
    let model = shared_model(config.env)?;
    let episodes: Vec<u64> = config.episodes.clone().collect();
    episodes
        .into_par_iter()
        .map_init(
            || Env::with_model(config.env, model.clone()),
            |env, episode| match env {
                Ok(env) => run_episode(env, config, episode, policy),
                Err(e) => Err(e.clone()),
            },
        )
        .collect()
}

/// One episode on `env`, which may have run others before.
pub fn run_episode<P>(env: &mut Env, config: &RolloutConfig, episode: u64, policy: &P) -> Result<EpisodeResult, EnvError>
where
    P: Fn(&[f64], &mut ChaCha8Rng) -> Vec<f32>,
{
    let mut rng = rng_for_episode(config.seed, episode);
    let mut obs = env.reset(&mut rng);
    let (obs_dim, act_dim) = (env.spec().obs_dim, env.spec().act_dim);
    let mut trajectory = config.record.then(|| Trajectory {
        obs_dim,
        act_dim,
        init_qpos: env.qpos().to_vec(),
        init_qvel: env.qvel().to_vec(),
        obs: obs.clone(),
        actions: Vec::new(),
        rewards: Vec::new(),
    });
    let (mut ret, mut length) = (0.0, 0u32);
    loop {
        let action = policy(&obs, &mut rng);
        let step = env.step(&action)?;
        ret += step.reward;
        length += 1;
        if let Some(t) = trajectory.as_mut() {
            t.actions.extend_from_slice(env.last_action());
            t.rewards.push(step.reward);
            t.obs.extend_from_slice(&step.obs);
        }
        obs = step.obs;
        if step.terminated || step.truncated {
            return Ok(EpisodeResult {
                episode,
                ret,
                length,
                terminated: step.terminated,
                truncated: step.truncated,
                trajectory,
            });
        }
    }
}
