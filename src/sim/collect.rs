//! `collect`: N seeded episodes of a policy in a MuJoCo environment,
//! written step by step into an MCAP log ([`crate::dataset::mcap_log`])
//! that `lvrep ingest` reads back without a mapping.
//!
//! Log times are simulated time in nanoseconds, with the episodes laid end
//! to end on one clock: step `k` of an episode that follows `S` steps of
//! earlier episodes is logged at `(S + k) · dt_ns`, where `dt_ns` is the
//! environment step (`timestep · frame_skip`) rounded to whole nanoseconds.
//! That is the time the step starts (its state is observed and its action
//! applied); its `sim_state` message carries the same time. Times are
//! strictly increasing across the whole log, and an episode's own clock is
//! the log time minus that of its step 0.
//!
//! The transition's `action` is the action the environment applied (clipped
//! to its control range), so the dataset holds the dynamics' true inputs.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::score::Stats;
use super::{Error, Meter, Result, check_episodes, env_spec, par_episodes, target};
use crate::dataset::mcap_log::{Encoding, LogWriter, SimStateMsg, TransitionMsg};
use crate::env::{Env, EnvId, rng_for_episode};
use crate::policy::{Policy, PolicySource, Sampling};
use crate::progress::Progress;

/// Everything `collect` needs.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectSpec {
    pub env: EnvId,
    pub policy: PolicySource,
    pub episodes: u64,
    pub seed: u64,
    /// How the policy's actions are drawn (ignored by `random`, which
    /// refuses a non-default value).
    pub sampling: Sampling,
    pub encoding: Encoding,
}

/// What `collect` wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollectReport {
    pub out: String,
    pub env: String,
    /// `random`, or the policy directory as given.
    pub policy: String,
    pub policy_hash: Option<String>,
    pub seed: u64,
    pub episodes: u64,
    pub steps: u64,
    pub encoding: Encoding,
    pub noise: f32,
    pub stochastic: bool,
    /// Episodes ended by the health check (the rest by the time limit).
    pub terminated: u64,
    #[serde(rename = "return")]
    pub ret: Stats,
    pub length_mean: f64,
    /// Nanoseconds of simulated time per step.
    pub dt_ns: u64,
}

/// One recorded episode, row-major.
struct Recorded {
    ret: f64,
    length: u32,
    terminated: bool,
    /// The state before each step: `length` rows of `nq` and `nv`.
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    /// `length + 1` observations as float32 (the dataset's type).
    obs: Vec<f32>,
    /// The applied (clipped) actions.
    actions: Vec<f32>,
    rewards: Vec<f64>,
    /// `terminated` / `truncated` of the last step.
    last: (bool, bool),
}

fn record_episode(
    env: &mut Env,
    policy: &Policy,
    sampling: Sampling,
    seed: u64,
    episode: u64,
) -> Result<Recorded> {
    let mut rng = rng_for_episode(seed, episode);
    let mut obs = env.reset(&mut rng);
    let spec = env.spec().clone();
    let cap = spec.max_episode_steps as usize;
    let mut r = Recorded {
        ret: 0.0,
        length: 0,
        terminated: false,
        qpos: Vec::with_capacity(cap * spec.nq),
        qvel: Vec::with_capacity(cap * spec.nv),
        obs: Vec::with_capacity((cap + 1) * spec.obs_dim),
        actions: Vec::with_capacity(cap * spec.act_dim),
        rewards: Vec::with_capacity(cap),
        last: (false, false),
    };
    r.obs.extend(obs.iter().map(|&x| x as f32));
    let mut action = Vec::with_capacity(spec.act_dim);
    loop {
        r.qpos.extend_from_slice(env.qpos());
        r.qvel.extend_from_slice(env.qvel());
        policy.act(&obs, sampling, &mut rng, &mut action);
        let step = env.step(&action)?;
        r.actions.extend_from_slice(env.last_action());
        r.rewards.push(step.reward);
        r.obs.extend(step.obs.iter().map(|&x| x as f32));
        r.ret += step.reward;
        r.length += 1;
        if step.terminated || step.truncated {
            r.terminated = step.terminated;
            r.last = (step.terminated, step.truncated);
            return Ok(r);
        }
        obs = step.obs;
    }
}

/// Loads the policy `spec` names for the environment and checks the
/// request; what both the command and the stage do before any episode.
pub fn prepare(spec: &CollectSpec) -> Result<Policy> {
    check_episodes(spec.episodes)?;
    let noise = spec.sampling.noise;
    if !noise.is_finite() || noise < 0.0 {
        return Err(Error::Usage(format!(
            "the noise must be a non-negative number, not {noise}"
        )));
    }
    let env = env_spec(spec.env)?;
    let policy = Policy::load(&spec.policy, &target(&env))?;
    if policy.is_random() && spec.sampling != Sampling::default() {
        return Err(Error::Usage(
            "--noise and --stochastic apply to a policy directory; `random` is already uniform in the action box".into(),
        ));
    }
    Ok(policy)
}

/// Runs the episodes and writes the log at `out` (atomically: on any error
/// nothing is left there).
pub fn collect(spec: &CollectSpec, out: &Path, progress: &dyn Progress) -> Result<CollectReport> {
    let policy = prepare(spec)?;
    collect_with(spec, &policy, out, progress)
}

/// [`collect`] with the policy already loaded (by [`prepare`]).
pub fn collect_with(
    spec: &CollectSpec,
    policy: &Policy,
    out: &Path,
    progress: &dyn Progress,
) -> Result<CollectReport> {
    let env = env_spec(spec.env)?;
    let dt_ns = (env.dt * 1e9).round() as u64;
    let metadata = BTreeMap::from(
        [
            ("env", spec.env.to_string()),
            ("policy", policy.label().to_string()),
            ("policy_hash", policy.hash().unwrap_or("").to_string()),
            ("seed", spec.seed.to_string()),
            ("episodes", spec.episodes.to_string()),
            ("noise", spec.sampling.noise.to_string()),
            ("stochastic", spec.sampling.stochastic.to_string()),
            ("encoding", spec.encoding.to_string()),
            ("dt_ns", dt_ns.to_string()),
            ("lvrep_version", crate::VERSION.to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v)),
    );
    let mut log = LogWriter::create(out, spec.encoding, metadata)?;
    let mut meter = Meter::new(progress.task(
        &format!("collect {} ({})", spec.env, policy.label()),
        Some(spec.episodes),
    ));
    let (od, ad, nq, nv) = (env.obs_dim, env.act_dim, env.nq, env.nv);
    let mut clock_steps = 0u64;
    let mut returns = Vec::new();
    let mut lengths = Vec::new();
    let mut terminated = 0u64;
    par_episodes(
        spec.env,
        0..spec.episodes,
        |e, i| record_episode(e, policy, spec.sampling, spec.seed, i),
        |r: Recorded| {
            let episode = lengths.len() as u32;
            for k in 0..r.length as usize {
                let t = (clock_steps + k as u64) * dt_ns;
                let step = k as u32;
                log.sim_state(
                    t,
                    &SimStateMsg {
                        episode,
                        step,
                        qpos: &r.qpos[k * nq..][..nq],
                        qvel: &r.qvel[k * nv..][..nv],
                    },
                )?;
                let last = k + 1 == r.length as usize;
                let (term, trunc) = if last { r.last } else { (false, false) };
                log.transition(
                    t,
                    &TransitionMsg {
                        episode,
                        step,
                        obs: &r.obs[k * od..][..od],
                        action: &r.actions[k * ad..][..ad],
                        reward: r.rewards[k] as f32,
                        next_obs: &r.obs[(k + 1) * od..][..od],
                        terminated: term,
                        truncated: trunc,
                    },
                )?;
            }
            clock_steps += u64::from(r.length);
            terminated += u64::from(r.terminated);
            meter.episode(r.ret, r.length);
            returns.push(r.ret);
            lengths.push(f64::from(r.length));
            Ok(())
        },
    )?;
    drop(meter);
    let path = log.finish()?;
    let stats = Stats::of(&returns).ok_or_else(|| Error::Usage("no episode ran".into()))?;
    Ok(CollectReport {
        out: path.display().to_string(),
        env: spec.env.to_string(),
        policy: policy.label().to_string(),
        policy_hash: policy.hash().map(String::from),
        seed: spec.seed,
        episodes: spec.episodes,
        steps: clock_steps,
        encoding: spec.encoding,
        noise: spec.sampling.noise,
        stochastic: spec.sampling.stochastic,
        terminated,
        ret: stats,
        length_mean: lengths.iter().sum::<f64>() / lengths.len() as f64,
        dt_ns,
    })
}
