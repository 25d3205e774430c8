//! `evaluate`: N seeded episodes of a policy's deterministic action
//! (`tanh` of the mean; the random policy stays random), with the returns'
//! statistics and the D4RL normalised score.
//!
//! The report ([`EvalReport`]) is a function of the policy's content, the
//! environment, the seed and the episode count only: it names the policy by
//! its hash, never by its path, and serialises with a fixed field order and
//! shortest round-trip floats ([`EvalReport::to_json`]), so the same inputs
//! give the same bytes on any number of threads.

use serde::Serialize;

use super::score::{Reference, Stats, reference};
use super::{Error, Meter, Result, check_episodes, par_episodes};
use crate::env::EnvId;
use crate::env::rollout::{RolloutConfig, run_episode};
use crate::policy::{Policy, Sampling};
use crate::progress::Progress;

/// Everything `evaluate` needs besides the policy.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluateSpec {
    pub env: EnvId,
    pub episodes: u64,
    pub seed: u64,
}

/// The default number of evaluation episodes.
pub const DEFAULT_EPISODES: u64 = 10;

/// The normalised score of the mean return, and the standard deviation of
/// the per-episode normalised scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Normalized {
    pub mean: f64,
    pub std: f64,
}

/// What `evaluate` measured (`evaluate.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub env: String,
    /// `random` or the policy's kind (`tanh_gaussian_mlp`).
    pub policy: String,
    /// The policy directory's content hash; `null` for `random`.
    pub policy_hash: Option<String>,
    pub seed: u64,
    pub episodes: u64,
    #[serde(rename = "return")]
    pub ret: Stats,
    pub length_mean: f64,
    /// Episodes ended by the health check (the rest by the time limit).
    pub terminated: u64,
    /// D4RL normalised score; `null` for an environment without reference
    /// returns.
    pub normalized_score: Option<Normalized>,
    pub d4rl_reference: Option<Reference>,
    /// Per episode, in episode order.
    pub returns: Vec<f64>,
    pub lengths: Vec<u32>,
    pub lvrep_version: String,
}

impl EvalReport {
    /// The canonical bytes of `evaluate.json`: pretty JSON, fields in
    /// declaration order, a final newline.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }
}

/// Runs the evaluation episodes.
pub fn evaluate(
    spec: &EvaluateSpec,
    policy: &Policy,
    progress: &dyn Progress,
) -> Result<EvalReport> {
    check_episodes(spec.episodes)?;
    let config = RolloutConfig {
        env: spec.env,
        episodes: 0..spec.episodes,
        seed: spec.seed,
        record: false,
    };
    let act = |obs: &[f64], rng: &mut rand_chacha::ChaCha8Rng| {
        let mut a = Vec::new();
        policy.act(obs, Sampling::DETERMINISTIC, rng, &mut a);
        a
    };
    let mut meter = Meter::new(progress.task(
        &format!("evaluate {} ({})", spec.env, policy.label()),
        Some(spec.episodes),
    ));
    let mut returns = Vec::new();
    let mut lengths = Vec::new();
    let mut terminated = 0u64;
    par_episodes(
        spec.env,
        config.episodes.clone(),
        |env, i| run_episode(env, &config, i, &act).map_err(Error::from),
        |r| {
            meter.episode(r.ret, r.length);
            returns.push(r.ret);
            lengths.push(r.length);
            terminated += u64::from(r.terminated);
            Ok(())
        },
    )?;
    drop(meter);
    let ret = Stats::of(&returns).ok_or_else(|| Error::Usage("no episode ran".into()))?;
    let lengths_f: Vec<f64> = lengths.iter().map(|&l| f64::from(l)).collect();
    let d4rl = reference(spec.env.name());
    let normalized_score = d4rl.map(|r| {
        let scores: Vec<f64> = returns.iter().map(|&x| r.normalize(x)).collect();
        Normalized {
            mean: r.normalize(ret.mean),
            std: Stats::of(&scores).map_or(0.0, |s| s.std),
        }
    });
    Ok(EvalReport {
        env: spec.env.to_string(),
        policy: match policy.actor() {
            Some(a) => a.config().kind.clone(),
            None => crate::policy::RANDOM.to_string(),
        },
        policy_hash: policy.hash().map(String::from),
        seed: spec.seed,
        episodes: spec.episodes,
        ret,
        length_mean: lengths_f.iter().sum::<f64>() / lengths_f.len() as f64,
        terminated,
        normalized_score,
        d4rl_reference: d4rl,
        returns,
        lengths,
        lvrep_version: crate::VERSION.to_string(),
    })
}
