//! Walker2d-v5 (Gymnasium 1.4.0 `walker2d_v5.py`, default arguments, model
//! `walker2d_v5.xml`).
//!
//! Observation: `qpos[1:]`, `clip(qvel, -10, 10)`. Reward:
//! `x_velocity + healthy_reward − 0.001 · Σ action²`, the healthy reward
//! judged after the step; terminated when unhealthy. Healthy:
//! `0.8 < z = qpos[1] < 2`, `−1 < angle = qpos[2] < 1`, strict.

use super::{Data, Noise, Position, ResetNoise, ctrl_cost};

pub(super) const FRAME_SKIP: usize = 4;
pub(super) const RESET_NOISE: ResetNoise = ResetNoise { qpos: Noise::Uniform(0.005), qvel: Noise::Uniform(0.005) };
const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f32 = 0.001f64 as f32;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_Z_RANGE: (f64, f64) = (0.8, 2.0);
const HEALTHY_ANGLE_RANGE: (f64, f64) = (-1.0, 1.0);
/// `np.clip(qvel, -10, 10)` in the observation.
const VELOCITY_CLIP: f64 = 10.0;

pub(super) fn obs_dim(nq: usize, nv: usize) -> usize {
    nq - 1 + nv
}

pub(super) fn observe(d: &Data, obs: &mut Vec<f64>) {
    obs.extend_from_slice(&d.qpos()[1..]);
    obs.extend(d.qvel().iter().map(|v| v.clamp(-VELOCITY_CLIP, VELOCITY_CLIP)));
}

fn is_healthy(d: &Data) -> bool {
    let qpos = d.qpos();
    let inside = |x: f64, (lo, hi): (f64, f64)| lo < x && x < hi;
    inside(qpos[1], HEALTHY_Z_RANGE) && inside(qpos[2], HEALTHY_ANGLE_RANGE)
}

/// `(reward, terminated)` after a step from `before` to `after`.
pub(super) fn reward(d: &Data, before: Position, after: Position, dt: f64, action: &[f32]) -> (f64, bool) {
    let x_velocity = (after[0] - before[0]) / dt;
    let forward_reward = FORWARD_REWARD_WEIGHT * x_velocity;
    let healthy = is_healthy(d);
    let healthy_reward = if healthy { HEALTHY_REWARD } else { 0.0 };
    let ctrl = ctrl_cost(CTRL_COST_WEIGHT, action);
    ((forward_reward + healthy_reward) - f64::from(ctrl), !healthy)
}
