//! The dataset statistics the model's inputs and targets are normalised by:
//! mean and standard deviation of the observation, the action, the
//! observation delta s' − s and the reward, computed on the training split
//! only (so the validation split stays unseen) and stored in `model.json`.

use serde::{Deserialize, Serialize};

use crate::dataset::Transitions;

/// A standard deviation below this (a constant column) is replaced by 1, so
/// the column passes through centred but unscaled instead of blowing up.
pub const MIN_STD: f64 = 1e-6;

/// Per-dimension mean and standard deviation of the model's inputs and
/// targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normaliser {
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    pub act_mean: Vec<f32>,
    pub act_std: Vec<f32>,
    /// Of s' − s.
    pub delta_mean: Vec<f32>,
    pub delta_std: Vec<f32>,
    pub reward_mean: f32,
    pub reward_std: f32,
}

/// Running sums for one vector column, in f64.
struct Moments {
    n: f64,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

impl Moments {
    fn new(dim: usize) -> Self {
        Moments {
            n: 0.0,
            sum: vec![0.0; dim],
            sq: vec![0.0; dim],
        }
    }

    fn add(&mut self, x: impl Iterator<Item = f64>) {
        self.n += 1.0;
        for ((s, q), v) in self.sum.iter_mut().zip(&mut self.sq).zip(x) {
            *s += v;
            *q += v * v;
        }
    }

    /// Mean and population standard deviation (constant columns get 1).
    fn finish(&self) -> (Vec<f32>, Vec<f32>) {
        let n = self.n.max(1.0);
        self.sum
            .iter()
            .zip(&self.sq)
            .map(|(&s, &q)| {
                let mean = s / n;
                let var = (q / n - mean * mean).max(0.0);
                let std = var.sqrt();
                let std = if std > MIN_STD { std } else { 1.0 };
                (mean as f32, std as f32)
            })
            .unzip()
    }
}

impl Normaliser {
    /// The statistics of `rows` of `data`. Sums are in f64 (two passes
    /// would be more exact, but at a million rows of float32 data the
    /// one-pass variance loses nothing that matters for a normaliser).
    pub fn from_rows(data: &Transitions, rows: &[usize]) -> Normaliser {
        let (od, ad) = (data.obs_dim, data.act_dim);
        let mut obs = Moments::new(od);
        let mut act = Moments::new(ad);
        let mut delta = Moments::new(od);
        let mut rew = Moments::new(1);
        for &i in rows {
            let r = data.row(i);
            obs.add(r.obs.iter().map(|&v| v as f64));
            act.add(r.action.iter().map(|&v| v as f64));
            delta.add(
                r.next_obs
                    .iter()
                    .zip(r.obs)
                    .map(|(&n, &o)| n as f64 - o as f64),
            );
            rew.add(std::iter::once(r.reward as f64));
        }
        let (obs_mean, obs_std) = obs.finish();
        let (act_mean, act_std) = act.finish();
        let (delta_mean, delta_std) = delta.finish();
        let (rm, rs) = rew.finish();
        Normaliser {
            obs_mean,
            obs_std,
            act_mean,
            act_std,
            delta_mean,
            delta_std,
            reward_mean: rm[0],
            reward_std: rs[0],
        }
    }

    /// Appends the normalised `[obs, action]` of one transition to `out`.
    pub fn push_obs_act(&self, obs: &[f32], act: &[f32], out: &mut Vec<f32>) {
        out.extend(
            obs.iter()
                .zip(&self.obs_mean)
                .zip(&self.obs_std)
                .map(|((&x, &m), &s)| (x - m) / s),
        );
        out.extend(
            act.iter()
                .zip(&self.act_mean)
                .zip(&self.act_std)
                .map(|((&x, &m), &s)| (x - m) / s),
        );
    }

    /// Appends the normalised delta `(s' − s − mean) / std` to `out`.
    pub fn push_delta(&self, obs: &[f32], next_obs: &[f32], out: &mut Vec<f32>) {
        out.extend(
            next_obs
                .iter()
                .zip(obs)
                .zip(&self.delta_mean)
                .zip(&self.delta_std)
                .map(|(((&n, &o), &m), &s)| (n - o - m) / s),
        );
    }

    /// The normalised reward.
    pub fn reward(&self, r: f32) -> f32 {
        (r - self.reward_mean) / self.reward_std
    }

    /// s' in raw units from s and a normalised delta of dimension `d`.
    pub fn next_obs(&self, obs: f32, delta_n: f32, d: usize) -> f32 {
        obs + self.delta_mean[d] + self.delta_std[d] * delta_n
    }

    /// A reward in raw units from a normalised one.
    pub fn raw_reward(&self, r_n: f32) -> f32 {
        self.reward_mean + self.reward_std * r_n
    }

    /// Σ_d log(delta_std_d): what a log density of the normalised delta
    /// loses when it is turned into a density of s' in raw units.
    pub fn log_delta_scale(&self) -> f64 {
        self.delta_std.iter().map(|&s| (s as f64).ln()).sum()
    }

    /// Whether every statistic has the dimensions given.
    pub fn fits(&self, obs_dim: usize, act_dim: usize) -> bool {
        [
            &self.obs_mean,
            &self.obs_std,
            &self.delta_mean,
            &self.delta_std,
        ]
        .iter()
        .all(|v| v.len() == obs_dim)
            && self.act_mean.len() == act_dim
            && self.act_std.len() == act_dim
            && self
                .obs_std
                .iter()
                .chain(&self.act_std)
                .chain(&self.delta_std)
                .chain(std::iter::once(&self.reward_std))
                .all(|s| s.is_finite() && *s > 0.0)
    }
}
