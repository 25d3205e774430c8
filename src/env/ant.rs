//! Ant-v5 (Gymnasium 1.4.0 `ant_v5.py`, default arguments).
//!
//! Observation: `qpos[2:]` (x and y excluded), `qvel`, and the contact forces
//! `clip(cfrc_ext[1:], -1, 1)` flattened (6 per body, the world body left
//! out). Reward: `x_velocity + healthy_reward − 0.5 · Σ action² −
//! 0.0005 · Σ clip(cfrc_ext, -1, 1)²` (this sum includes the world body),
//! where `x_velocity` is that of the torso's body frame (`xpos` of body 1)
//! and the healthy reward is judged after the step; terminated when
//! unhealthy. Healthy: qpos and qvel all finite and `0.2 ≤ qpos[2] ≤ 1`
//! (inclusive, unlike the planar walkers).

use super::{Data, Noise, Position, ResetNoise, ctrl_cost, npsum};

pub(super) const FRAME_SKIP: usize = 5;
pub(super) const RESET_NOISE: ResetNoise = ResetNoise { qpos: Noise::Uniform(0.1), qvel: Noise::Normal(0.1) };
const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f32 = 0.5f64 as f32;
const CONTACT_COST_WEIGHT: f64 = 0.0005;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_Z_RANGE: (f64, f64) = (0.2, 1.0);
const CONTACT_FORCE_RANGE: (f64, f64) = (-1.0, 1.0);
/// Gymnasium's `main_body`: the torso.
const MAIN_BODY: usize = 1;
/// Values in `cfrc_ext` (6 per body), on the stack for the contact cost.
const MAX_CFRC: usize = 6 * 16;

pub(super) fn obs_dim(nq: usize, nv: usize, nbody: usize) -> usize {
    nq - 2 + nv + 6 * (nbody - 1)
}

pub(super) fn position(d: &Data) -> Position {
    let xpos = d.xpos()[MAIN_BODY];
    [xpos[0], xpos[1]]
}

fn clip_force(f: f64) -> f64 {
    f.clamp(CONTACT_FORCE_RANGE.0, CONTACT_FORCE_RANGE.1)
}

pub(super) fn observe(d: &Data, obs: &mut Vec<f64>) {
    obs.extend_from_slice(&d.qpos()[2..]);
    obs.extend_from_slice(d.qvel());
    obs.extend(d.cfrc_ext()[1..].iter().flatten().map(|&f| clip_force(f)));
}

fn is_healthy(d: &Data) -> bool {
    let z = d.qpos()[2];
    d.qpos().iter().chain(d.qvel()).all(|s| s.is_finite()) && HEALTHY_Z_RANGE.0 <= z && z <= HEALTHY_Z_RANGE.1
}

/// `contact_cost_weight · np.sum(np.square(clip(cfrc_ext)))`: NumPy sums the
/// flat (nbody × 6) buffer pairwise.
fn contact_cost(d: &Data) -> f64 {
    let forces = d.cfrc_ext().as_flattened();
    let mut stack = [0.0f64; MAX_CFRC];
    let mut heap = Vec::new();
    let squares: &mut [f64] = if forces.len() <= MAX_CFRC {
        &mut stack[..forces.len()]
    } else {
        heap.resize(forces.len(), 0.0);
        &mut heap
    };
    for (s, &f) in squares.iter_mut().zip(forces) {
        let c = clip_force(f);
        *s = c * c;
    }
    CONTACT_COST_WEIGHT * npsum::pairwise_sum_f64(squares)
}

/// `(reward, terminated)` after a step from `before` to `after`.
pub(super) fn reward(d: &Data, before: Position, after: Position, dt: f64, action: &[f32]) -> (f64, bool) {
    let x_velocity = (after[0] - before[0]) / dt;
    let forward_reward = x_velocity * FORWARD_REWARD_WEIGHT;
    let healthy = is_healthy(d);
    let healthy_reward = if healthy { HEALTHY_REWARD } else { 0.0 };
    let costs = f64::from(ctrl_cost(CTRL_COST_WEIGHT, action)) + contact_cost(d);
    ((forward_reward + healthy_reward) - costs, !healthy)
}
