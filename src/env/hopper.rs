//! Hopper-v5 (Gymnasium 1.4.0 `hopper_v5.py`, default arguments).
//!
//! Observation: `qpos[1:]`, `clip(qvel, -10, 10)`. Reward:
//! `x_velocity + healthy_reward − 0.001 · Σ action²`, where the healthy
//! reward (1 or 0) is judged on the state after the step; terminated when
//! unhealthy. Healthy: every element of `qpos[2:]` and `qvel` in
//! (−100, 100), `0.7 < z = qpos[1]`, `−0.2 < angle = qpos[2] < 0.2`, all
//! strict (a NaN is unhealthy).

use super::{Data, Noise, Position, ResetNoise, ctrl_cost};

pub(super) const FRAME_SKIP: usize = 4;
pub(super) const RESET_NOISE: ResetNoise = ResetNoise { qpos: Noise::Uniform(0.005), qvel: Noise::Uniform(0.005) };
const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f32 = 0.001f64 as f32;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_STATE_RANGE: (f64, f64) = (-100.0, 100.0);
const HEALTHY_Z_RANGE: (f64, f64) = (0.7, f64::INFINITY);
const HEALTHY_ANGLE_RANGE: (f64, f64) = (-0.2, 0.2);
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
    let (z, angle) = (qpos[1], qpos[2]);
    let inside = |x: f64, (lo, hi): (f64, f64)| lo < x && x < hi;
    qpos[2..].iter().chain(d.qvel()).all(|&s| inside(s, HEALTHY_STATE_RANGE))
        && inside(z, HEALTHY_Z_RANGE)
        && inside(angle, HEALTHY_ANGLE_RANGE)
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
