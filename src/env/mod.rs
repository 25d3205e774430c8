//! MuJoCo environments with Gymnasium 1.4.0's semantics, bit for bit, and
//! parallel seeded rollouts.
//!
//! Four environments: `HalfCheetah-v5`, `Hopper-v5`, `Walker2d-v5`, `Ant-v5`,
//! on the MuJoCo 3.17.0 C library (the one in the `mujoco==3.17.0` wheel)
//! with Gymnasium 1.4.0's model XML compiled into the binary. For the same
//! state and the same float32 actions, [`Env::step`] returns the same
//! observation, reward and `terminated` as `gymnasium.make(id)` wrapped in
//! `ClipAction`, to the last bit (`tests/it/env_parity.rs` checks it against
//! Gymnasium itself):
//!
//! - actions are float32, clipped to the actuator control range (Gymnasium's
//!   `ClipAction`), and the control cost is computed in float32 as NumPy does;
//! - `frame_skip` calls of `mj_step`, then `mj_rnePostConstraint` (which fills
//!   `cfrc_ext` for Ant's observation and contact cost);
//! - observation layouts, reward terms and weights, health checks and
//!   `terminated` as in the `*_v5.py` sources, with the healthy reward taken
//!   after the step; sums in NumPy's pairwise order ([`npsum`]);
//! - `truncated` after [`MAX_EPISODE_STEPS`] steps (Gymnasium's `TimeLimit`);
//! - reset noise with Gymnasium's distributions and scales ([`ResetNoise`]),
//!   drawn from a caller-supplied RNG, so the noise values (not their
//!   distribution) differ from NumPy's generator.
//!
//! ```
//! use lvrep::env::{Env, EnvId, rng_for_episode};
//! let id: EnvId = "Hopper-v5".parse()?;
//! let mut env = Env::new(id)?;
//! let mut rng = rng_for_episode(7, 0);
//! let mut obs = env.reset(&mut rng);
//! loop {
//!     let step = env.step(&vec![0.0; env.spec().act_dim])?;
//!     obs = step.obs;
//!     if step.terminated || step.truncated { break; }
//! }
//! # let _ = obs;
//! # Ok::<(), lvrep::env::EnvError>(())
//! ```
//!
//! All environments of one id share one compiled model (`Arc<MjModel>`, see
//! [`shared_model`]); each [`Env`] owns its own `MjData`, so envs run on any
//! thread. [`rollout`] runs many episodes in parallel with results that do
//! not depend on the thread count: episode `i` always draws from
//! [`rng_for_episode`]`(seed, i)`.

mod ant;
mod half_cheetah;
mod hopper;
mod mujoco;
pub mod npsum;
pub mod rollout;
mod walker2d;

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};

pub use mujoco::shared_model;
pub use rollout::{EpisodeResult, RolloutConfig, Trajectory, rollout};

/// Gymnasium's `max_episode_steps` for all four environments: the step that
/// reaches it returns `truncated = true`.
pub const MAX_EPISODE_STEPS: u32 = 1000;

/// The environments lvrep simulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EnvId {
    HalfCheetahV5,
    HopperV5,
    Walker2dV5,
    AntV5,
}

impl EnvId {
    /// Every id, in the order error messages list them.
    pub const ALL: [EnvId; 4] = [
        EnvId::HalfCheetahV5,
        EnvId::HopperV5,
        EnvId::Walker2dV5,
        EnvId::AntV5,
    ];

    /// Gymnasium's name, e.g. `Hopper-v5`.
    pub fn name(self) -> &'static str {
        match self {
            EnvId::HalfCheetahV5 => "HalfCheetah-v5",
            EnvId::HopperV5 => "Hopper-v5",
            EnvId::Walker2dV5 => "Walker2d-v5",
            EnvId::AntV5 => "Ant-v5",
        }
    }

    /// The noise Gymnasium's `reset_model` adds to the initial state.
    pub fn reset_noise(self) -> ResetNoise {
        match self {
            EnvId::HalfCheetahV5 => half_cheetah::RESET_NOISE,
            EnvId::HopperV5 => hopper::RESET_NOISE,
            EnvId::Walker2dV5 => walker2d::RESET_NOISE,
            EnvId::AntV5 => ant::RESET_NOISE,
        }
    }

    /// MuJoCo steps per environment step.
    pub fn frame_skip(self) -> usize {
        match self {
            EnvId::HalfCheetahV5 => half_cheetah::FRAME_SKIP,
            EnvId::HopperV5 => hopper::FRAME_SKIP,
            EnvId::Walker2dV5 => walker2d::FRAME_SKIP,
            EnvId::AntV5 => ant::FRAME_SKIP,
        }
    }

    /// Index into per-id tables.
    fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EnvId {
    type Err = EnvError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvId::ALL
            .into_iter()
            .find(|id| id.name() == s)
            .ok_or_else(|| EnvError::UnknownEnv {
                name: s.to_string(),
            })
    }
}

/// One noise distribution, applied independently to each coordinate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Noise {
    /// `uniform(-scale, scale)`: mean 0, variance scale²/3.
    Uniform(f64),
    /// `scale · standard_normal()`: mean 0, variance scale².
    Normal(f64),
}

impl Noise {
    /// Variance of one draw.
    pub fn variance(self) -> f64 {
        match self {
            Noise::Uniform(s) => s * s / 3.0,
            Noise::Normal(s) => s * s,
        }
    }

    /// Adds one draw to each element of `x`.
    fn add_to(self, x: &mut [f64], rng: &mut impl Rng) {
        match self {
            Noise::Uniform(s) => {
                // Uniform::new fails only for an empty or non-finite range;
                // the scales are positive constants.
                let dist = Uniform::new(-s, s).expect("reset noise scale is positive and finite");
                x.iter_mut().for_each(|v| *v += dist.sample(rng));
            }
            Noise::Normal(s) => x.iter_mut().for_each(|v| {
                let z: f64 = StandardNormal.sample(rng);
                *v += s * z
            }),
        }
    }
}

/// Gymnasium's reset noise: `qpos = init_qpos + noise`, `qvel = init_qvel + noise`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResetNoise {
    pub qpos: Noise,
    pub qvel: Noise,
}

/// Shapes and limits of an environment.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    pub id: EnvId,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The actuator control range as float32, which is what actions are clipped to.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    pub max_episode_steps: u32,
    pub nq: usize,
    pub nv: usize,
    /// Seconds of simulated time per environment step (`timestep · frame_skip`).
    pub dt: f64,
}

/// What one [`Env::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Vec<f64>,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// Errors of the environment layer.
#[derive(Debug, Clone, thiserror::Error)]
pub enum EnvError {
    #[error("unknown environment '{name}' (known: {})", EnvId::ALL.map(EnvId::name).join(", "))]
    UnknownEnv { name: String },
    #[error("{env}: action has {got} values, the environment takes {expected}")]
    ActionDim {
        env: EnvId,
        expected: usize,
        got: usize,
    },
    #[error("{env}: {what} has {got} values, the model has {expected}")]
    StateDim {
        env: EnvId,
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{env}: MuJoCo could not load the embedded model: {source}")]
    Model {
        env: EnvId,
        #[source]
        source: mujoco_rs::error::MjModelError,
    },
    #[error("{env}: MuJoCo could not allocate mjData: {source}")]
    Data {
        env: EnvId,
        #[source]
        source: mujoco_rs::error::MjDataError,
    },
}

impl EnvError {
    /// True when the caller's input is at fault (an id, an action or a state
    /// of the wrong shape), false for failures of MuJoCo itself.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            EnvError::UnknownEnv { .. } | EnvError::ActionDim { .. } | EnvError::StateDim { .. }
        )
    }
}

/// The RNG of episode `episode` in a run seeded with `seed`: the stream
/// `seed + episode`, so an episode's noise and policy draws depend only on its
/// index, never on which thread runs it or what ran before.
pub fn rng_for_episode(seed: u64, episode: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed.wrapping_add(episode))
}

/// Where the rewarded velocity is measured, read before and after a step.
type Position = [f64; 2];

/// One environment: its own `MjData` over the shared model of its id.
pub struct Env {
    spec: EnvSpec,
    data: MjData<Arc<MjModel>>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    elapsed_steps: u32,
    /// The clipped action of the current step, kept to avoid an allocation per step.
    action: Vec<f32>,
}

impl Env {
    /// A new environment over the shared model of `id` (compiled on first
    /// use), in the model's initial state (`qpos0`, zero velocity), not reset.
    pub fn new(id: EnvId) -> Result<Env, EnvError> {
        Env::with_model(id, shared_model(id)?)
    }

    /// A new environment over an already loaded model of `id`.
    pub fn with_model(id: EnvId, model: Arc<MjModel>) -> Result<Env, EnvError> {
        let ffi = model.ffi();
        let (nq, nv, nu) = (ffi.nq as usize, ffi.nv as usize, ffi.nu as usize);
        let dt = ffi.opt.timestep * id.frame_skip() as f64;
        let (action_low, action_high) = model
            .actuator_ctrlrange()
            .iter()
            .map(|r| (r[0] as f32, r[1] as f32))
            .unzip();
        let nbody = ffi.nbody as usize;
        let obs_dim = match id {
            EnvId::HalfCheetahV5 => half_cheetah::obs_dim(nq, nv),
            EnvId::HopperV5 => hopper::obs_dim(nq, nv),
            EnvId::Walker2dV5 => walker2d::obs_dim(nq, nv),
            EnvId::AntV5 => ant::obs_dim(nq, nv, nbody),
        };
        let spec = EnvSpec {
            id,
            obs_dim,
            act_dim: nu,
            action_low,
            action_high,
            max_episode_steps: MAX_EPISODE_STEPS,
            nq,
            nv,
            dt,
        };
        let data = MjData::try_new(model).map_err(|source| EnvError::Data { env: id, source })?;
        // Gymnasium's init_qpos/init_qvel: the state of a fresh mjData.
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        Ok(Env {
            spec,
            data,
            init_qpos,
            init_qvel,
            elapsed_steps: 0,
            action: vec![0.0; nu],
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The shared model this environment steps.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The state Gymnasium's reset adds noise to (`init_qpos`, `init_qvel`).
    pub fn init_state(&self) -> (&[f64], &[f64]) {
        (&self.init_qpos, &self.init_qvel)
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The action the last step applied, after clipping.
    pub fn last_action(&self) -> &[f32] {
        &self.action
    }

    /// Steps taken since the last reset or [`Env::set_state`].
    pub fn elapsed_steps(&self) -> u32 {
        self.elapsed_steps
    }

    /// Gymnasium's `reset`: a fresh `mjData`, the initial state plus
    /// [`EnvId::reset_noise`] drawn from `rng` (all of qpos, then all of qvel),
    /// `mj_forward`. Returns the first observation.
    pub fn reset(&mut self, rng: &mut impl Rng) -> Vec<f64> {
        let noise = self.spec.id.reset_noise();
        let mut qpos = self.init_qpos.clone();
        let mut qvel = self.init_qvel.clone();
        noise.qpos.add_to(&mut qpos, rng);
        noise.qvel.add_to(&mut qvel, rng);
        self.load_state(&qpos, &qvel);
        self.observe()
    }

    /// Starts an episode from the given state, as Gymnasium's `reset` followed
    /// by `set_state(qpos, qvel)`: `mj_resetData` (so nothing of the previous
    /// episode, such as the solver's warm start, carries over), the state,
    /// `mj_forward`, step count 0. Returns the observation.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError> {
        let env = self.spec.id;
        for (what, got, expected) in [
            ("qpos", qpos.len(), self.spec.nq),
            ("qvel", qvel.len(), self.spec.nv),
        ] {
            if got != expected {
                return Err(EnvError::StateDim {
                    env,
                    what,
                    expected,
                    got,
                });
            }
        }
        self.load_state(qpos, qvel);
        Ok(self.observe())
    }

    fn load_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.elapsed_steps = 0;
    }

    /// The observation of the current state.
    pub fn observe(&self) -> Vec<f64> {
        let mut obs = Vec::with_capacity(self.spec.obs_dim);
        let d = &self.data;
        match self.spec.id {
            EnvId::HalfCheetahV5 => half_cheetah::observe(d, &mut obs),
            EnvId::HopperV5 => hopper::observe(d, &mut obs),
            EnvId::Walker2dV5 => walker2d::observe(d, &mut obs),
            EnvId::AntV5 => ant::observe(d, &mut obs),
        }
        obs
    }

    /// One environment step: the action clipped to the control range (as
    /// float32), `frame_skip` MuJoCo steps, `mj_rnePostConstraint`, then the
    /// observation, reward and health check of the new state. `truncated` is
    /// set on the [`MAX_EPISODE_STEPS`]-th step since the last reset.
    pub fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let (id, act_dim) = (self.spec.id, self.spec.act_dim);
        if action.len() != act_dim {
            return Err(EnvError::ActionDim {
                env: id,
                expected: act_dim,
                got: action.len(),
            });
        }
        for (i, a) in action.iter().enumerate() {
            // np.clip in float32, as Gymnasium's ClipAction does; NaN stays NaN.
            self.action[i] = a.clamp(self.spec.action_low[i], self.spec.action_high[i]);
        }

        let before = self.position();
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(&self.action) {
            *c = f64::from(a);
        }
        for _ in 0..id.frame_skip() {
            self.data.step();
        }
        // Gymnasium calls this after stepping: it computes cacc, cfrc_int and
        // cfrc_ext, which mj_step leaves stale.
        self.data.rne_post_constraint();
        let after = self.position();

        let d = &self.data;
        let (reward, terminated) = match id {
            EnvId::HalfCheetahV5 => {
                half_cheetah::reward(d, before, after, self.spec.dt, &self.action)
            }
            EnvId::HopperV5 => hopper::reward(d, before, after, self.spec.dt, &self.action),
            EnvId::Walker2dV5 => walker2d::reward(d, before, after, self.spec.dt, &self.action),
            EnvId::AntV5 => ant::reward(d, before, after, self.spec.dt, &self.action),
        };
        self.elapsed_steps = self.elapsed_steps.saturating_add(1);
        let truncated = self.elapsed_steps >= self.spec.max_episode_steps;
        Ok(Step {
            obs: self.observe(),
            reward,
            terminated,
            truncated,
        })
    }

    /// The point whose velocity is rewarded: qpos[0] for the planar walkers,
    /// the torso's body frame (xpos of body 1, as last computed) for Ant.
    fn position(&self) -> Position {
        match self.spec.id {
            EnvId::AntV5 => ant::position(&self.data),
            _ => [self.data.qpos()[0], 0.0],
        }
    }
}

impl fmt::Debug for Env {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The model and mjData are large C structs; the state is what matters.
        f.debug_struct("Env")
            .field("id", &self.spec.id)
            .field("elapsed_steps", &self.elapsed_steps)
            .field("qpos", &self.qpos())
            .field("qvel", &self.qvel())
            .finish_non_exhaustive()
    }
}

/// `data` as the per-environment modules see it.
type Data = MjData<Arc<MjModel>>;

/// Gymnasium's `ctrl_cost_weight * np.sum(np.square(action))` for a float32
/// action: NumPy keeps float32 throughout (a Python float weight does not
/// promote under NEP 50), so the cost is a float32 widened only when it is
/// subtracted from the float64 reward.
fn ctrl_cost(weight: f32, action: &[f32]) -> f32 {
    // On the stack for the action sizes here (at most 8); a heap buffer otherwise.
    let mut stack = [0.0f32; 16];
    let mut heap = Vec::new();
    let squares: &mut [f32] = if action.len() <= stack.len() {
        &mut stack[..action.len()]
    } else {
        heap.resize(action.len(), 0.0);
        &mut heap
    };
    for (s, a) in squares.iter_mut().zip(action) {
        *s = a * a;
    }
    weight * npsum::pairwise_sum_f32(squares)
}

#[cfg(test)]
mod tests;
