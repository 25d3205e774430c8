//! HalfCheetah-v5 (Gymnasium 1.4.0 `half_cheetah_v5.py`, default arguments).
//!
//! Observation: `qpos[1:]` (the x position excluded), `qvel`. Reward:
//! `forward_reward_weight · x_velocity − ctrl_cost_weight · Σ action²`, with
//! `x_velocity` of `qpos[0]` over the step. Never terminates.

use super::{Data, Noise, Position, ResetNoise, ctrl_cost};

pub(super) const FRAME_SKIP: usize = 5;
pub(super) const RESET_NOISE: ResetNoise = ResetNoise { qpos: Noise::Uniform(0.1), qvel: Noise::Normal(0.1) };
const FORWARD_REWARD_WEIGHT: f64 = 1.0;
/// A Python float meets a float32 sum in NumPy as `np.float32(0.1)`: the f64
/// rounded to f32, which is what `as` does.
const CTRL_COST_WEIGHT: f32 = 0.1f64 as f32;

pub(super) fn obs_dim(nq: usize, nv: usize) -> usize {
    nq - 1 + nv
}

pub(super) fn observe(d: &Data, obs: &mut Vec<f64>) {
    obs.extend_from_slice(&d.qpos()[1..]);
    obs.extend_from_slice(d.qvel());
}

/// `(reward, terminated)` after a step from `before` to `after`.
pub(super) fn reward(_d: &Data, before: Position, after: Position, dt: f64, action: &[f32]) -> (f64, bool) {
    let x_velocity = (after[0] - before[0]) / dt;
    let forward_reward = FORWARD_REWARD_WEIGHT * x_velocity;
    let ctrl = ctrl_cost(CTRL_COST_WEIGHT, action);
    (forward_reward - f64::from(ctrl), false)
}
