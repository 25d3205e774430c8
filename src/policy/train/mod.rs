//! `train`: the penalised policy of LV-Rep (DESIGN.md 2.4, Algorithm 2):
//! soft actor-critic whose twin critics read φ(s,a) of the fitted latent
//! model ([`features`], [`nets`]), with the penalty b reaching the policy's
//! actions by a penalised bootstrap or by model rollouts
//! ([`config::Pessimism`]); or, as baselines, behaviour cloning
//! ([`config::Algo::Bc`]) and SAC with the critics on (s, a)
//! ([`config::Algo::Sac`]). Periodic evaluation in MuJoCo, when the dataset
//! names an environment, gives the learning curve; the result is the
//! policy directory format ([`crate::policy::format`]).
//!
//! Everything random comes from streams of `ChaCha8Rng::seed_from_u64(seed)`
//! (weights, batches, policy noise, feature noise, rollouts), so the same
//! seed and thread count give the same policy bits.
//!
//! By default the latent model is not trained further here
//! (`feature_updates_per_step` = 0): φ is the fitted model's.

pub mod config;
pub mod features;
pub mod latent;
pub mod nets;
pub mod sac;

#[cfg(test)]
mod tests;

use std::borrow::Cow;
use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

pub use config::{Algo, Pessimism, TrainConfig};
use features::{Encoded, FeatureMap};
use nets::{ActorNet, Critics, TunedPrior, ValueNet};
use sac::Sac;

use crate::dataset::{DatasetMeta, Transitions};
use crate::env::{EnvId, EnvSpec};
use crate::model::LatentModel;
use crate::model::elbo::matrix;
use crate::model::normalise::Normaliser;
use crate::penalty::Penalty;
use crate::policy::format::{Activation, PolicyConfig, Tensors};
use crate::policy::{Actor, Policy};
use crate::progress::{NoProgress, Progress, interrupted};
use crate::sim::evaluate::{EvaluateSpec, evaluate};

/// Errors of training.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config field out of range; the message names it.
    #[error("train config: {0}")]
    Config(String),
    /// Inputs that do not fit together (model, penalty, dataset, env).
    #[error("{0}")]
    Inputs(String),
    #[error(transparent)]
    Model(#[from] crate::model::Error),
    #[error(transparent)]
    Sim(#[from] crate::sim::Error),
    #[error(transparent)]
    Penalty(#[from] crate::penalty::Error),
    /// A loss became NaN or infinite.
    #[error("training diverged at step {step}: the {what} is {value} (try lower learning rates)")]
    Diverged {
        step: u64,
        what: &'static str,
        value: f64,
    },
    /// A thread pool could not be built.
    #[error("thread pool: {0}")]
    Threads(String),
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Config(_) | Error::Inputs(_) | Error::Diverged { .. } => true,
            Error::Model(e) => e.is_bad_input(),
            Error::Sim(e) => e.is_bad_input(),
            Error::Penalty(e) => e.is_bad_input(),
            Error::Threads(_) | Error::Interrupted => false,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What `train` reads.
pub struct Inputs<'a> {
    pub data: &'a Transitions,
    pub meta: &'a DatasetMeta,
    /// The latent model and its penalty; required by `lvrep_sac`, unused
    /// by `bc`.
    pub lvrep: Option<(&'a LatentModel, &'a Penalty)>,
}

/// The score of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    pub return_mean: f64,
    pub return_std: f64,
    /// D4RL normalised score of the mean return, if the env has references.
    pub normalized_score: Option<f64>,
}

/// One row of the learning curve: the losses' means since the last row,
/// and the evaluation when one ran at this step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurveRow {
    pub step: u64,
    pub seconds: f64,
    /// Mean over both critics of the TD loss (SAC) or the BC loss.
    pub loss: f64,
    /// SAC only: the actor loss, α, mean Q of the batch, mean b at the
    /// logged and at the policy's actions (the last absent with
    /// `value_expectile` under `awr_temperature`, where nothing reads a
    /// policy action).
    pub actor_loss: Option<f64>,
    pub alpha: Option<f64>,
    pub q_mean: Option<f64>,
    pub b_data: Option<f64>,
    pub b_policy: Option<f64>,
    /// With `feature_updates_per_step` > 0: the latent model's mean ELBO.
    pub latent_elbo: Option<f64>,
    /// With `awr_temperature` > 0: the mean share of a batch's rows that
    /// the advantage weights effectively keep, (Σw)² / (B Σw²) (1: equal
    /// weights; 1/B: one row).
    pub awr_share: Option<f64>,
    pub eval: Option<EvalPoint>,
}

/// A trained actor as a policy directory's contents.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub step: u64,
    pub config: PolicyConfig,
    pub tensors: Tensors,
    pub eval: Option<EvalPoint>,
}

/// What `train` returns.
#[derive(Debug, Clone)]
pub struct TrainOutput {
    /// The policy after the last step.
    pub last: Snapshot,
    /// The best-scoring evaluated policy (when evaluations ran).
    pub best: Option<Snapshot>,
    pub curve: Vec<CurveRow>,
    pub updates_per_second: f64,
}

/// Streams of the run's generator.
mod stream {
    pub const INIT: u64 = 1;
    pub const BATCH: u64 = 2;
    pub const NOISE: u64 = 3;
    pub const ROLLOUT: u64 = 4;
    pub const CRITIC_INIT: u64 = 5;
    pub const LATENT: u64 = 6;
    pub const VALUE_INIT: u64 = 7;
}

pub(crate) fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

pub(crate) fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// The action box and observation statistics the policy is made with.
#[derive(Clone)]
pub(crate) struct Frame {
    obs_mean: Tensor<2>,
    obs_std: Tensor<2>,
    /// (high − low)/2 and (high + low)/2, `[1, act_dim]`.
    half: Tensor<2>,
    mid: Tensor<2>,
    pub config: PolicyConfig,
}

impl Frame {
    fn new(
        inputs: &Inputs<'_>,
        env: Option<EnvId>,
        hidden: &[usize],
        device: &Device,
    ) -> Result<Frame> {
        let data = inputs.data;
        let ad = data.act_dim;
        let (low, high) = match env {
            Some(id) => {
                let spec = crate::sim::env_spec(id)?;
                if (spec.obs_dim, spec.act_dim) != (data.obs_dim, ad) {
                    return Err(Error::Inputs(format!(
                        "the dataset has obs_dim {} and act_dim {}, but {id} has {} and {}",
                        data.obs_dim, ad, spec.obs_dim, spec.act_dim
                    )));
                }
                (spec.action_low, spec.action_high)
            }
            None => {
                let mut lo = vec![f32::INFINITY; ad];
                let mut hi = vec![f32::NEG_INFINITY; ad];
                for a in data.action.chunks_exact(ad.max(1)) {
                    for d in 0..ad {
                        lo[d] = lo[d].min(a[d]);
                        hi[d] = hi[d].max(a[d]);
                    }
                }
                for d in 0..ad {
                    if hi[d] <= lo[d] {
                        (lo[d], hi[d]) = (lo[d] - 1.0, lo[d] + 1.0);
                    }
                }
                (lo, hi)
            }
        };
        let all: Vec<usize> = (0..data.len()).collect();
        let stats = Normaliser::from_rows(data, &all);
        let mut config =
            PolicyConfig::new(data.obs_dim, hidden.to_vec(), Activation::Relu, low, high);
        config.env = env.map(|e| e.to_string());
        config.obs_mean = stats.obs_mean;
        config.obs_std = stats.obs_std;
        Ok(Frame::of(config, device))
    }

    /// The frame of a policy acting in `spec`'s environment on raw
    /// observations (identity normalisation), as `online` trains it.
    pub(crate) fn identity(spec: &EnvSpec, hidden: &[usize], device: &Device) -> Frame {
        let mut config = PolicyConfig::new(
            spec.obs_dim,
            hidden.to_vec(),
            Activation::Relu,
            spec.action_low.clone(),
            spec.action_high.clone(),
        );
        config.env = Some(spec.id.to_string());
        Frame::of(config, device)
    }

    fn of(config: PolicyConfig, device: &Device) -> Frame {
        let row = |v| features::row(v, device);
        let half = config
            .action_low
            .iter()
            .zip(&config.action_high)
            .map(|(l, h)| (h - l) / 2.0)
            .collect();
        let mid = config
            .action_low
            .iter()
            .zip(&config.action_high)
            .map(|(l, h)| (h + l) / 2.0)
            .collect();
        Frame {
            obs_mean: row(config.obs_mean.clone()),
            obs_std: row(config.obs_std.clone()),
            half: row(half),
            mid: row(mid),
            config,
        }
    }

    pub(crate) fn norm(&self, obs: Tensor<2>) -> Tensor<2> {
        (obs - self.obs_mean.clone()) / self.obs_std.clone()
    }

    /// `[-1, 1]` units to the raw action box.
    pub(crate) fn raw(&self, u: Tensor<2>) -> Tensor<2> {
        u * self.half.clone() + self.mid.clone()
    }

    /// Raw actions to `[-1, 1]` units (clipped).
    pub(crate) fn unit(&self, a: Tensor<2>) -> Tensor<2> {
        ((a - self.mid.clone()) / self.half.clone()).clamp(-1.0, 1.0)
    }
}

/// A batch of transitions as tensors, raw units; `not_done` = 1 − terminated.
pub(crate) struct Batch {
    pub obs: Tensor<2>,
    pub act: Tensor<2>,
    pub reward: Tensor<2>,
    pub next_obs: Tensor<2>,
    pub not_done: Tensor<2>,
    /// The critic input x `[B, ·]`, r̂ `[B, 1]` and b `[B, 1]` of each
    /// (s, a) row, when the table holds them ([`Table::with_encoded`]).
    pub encoded: Option<[Tensor<2>; 3]>,
}

/// Transitions in flat row-major arrays: the dataset's (borrowed, so the
/// dataset is in memory once), or the model's rollouts (a ring buffer).
#[derive(Default)]
pub(crate) struct Table<'a> {
    obs_dim: usize,
    act_dim: usize,
    obs: Cow<'a, [f32]>,
    act: Cow<'a, [f32]>,
    reward: Cow<'a, [f32]>,
    next_obs: Cow<'a, [f32]>,
    not_done: Cow<'a, [f32]>,
    /// Ring capacity (0: unbounded) and the next slot to overwrite.
    cap: usize,
    head: usize,
    /// Each row's critic input, r̂ and b, when [`Table::with_encoded`]
    /// set them.
    encoded: Option<Encoded>,
}

impl<'a> Table<'a> {
    fn of(data: &'a Transitions) -> Table<'a> {
        Table {
            not_done: Cow::Owned(not_done(&data.terminated)),
            ..Table::view(data, &[])
        }
    }

    /// The dataset's arrays as they are, with `not_done` (1 − terminated,
    /// kept by the caller as the dataset grows).
    pub(crate) fn view(data: &'a Transitions, not_done: &'a [f32]) -> Table<'a> {
        Table {
            obs_dim: data.obs_dim,
            act_dim: data.act_dim,
            obs: Cow::Borrowed(&data.obs),
            act: Cow::Borrowed(&data.action),
            reward: Cow::Borrowed(&data.reward),
            next_obs: Cow::Borrowed(&data.next_obs),
            not_done: Cow::Borrowed(not_done),
            cap: 0,
            head: 0,
            encoded: None,
        }
    }

    /// The table with each row's critic input, r̂ and b
    /// ([`FeatureMap::encode_rows`]), drawn into [`Batch::encoded`]
    /// instead of encoded again every batch.
    fn with_encoded(self, encoded: Encoded) -> Self {
        debug_assert_eq!(encoded.b.len(), self.len());
        Table {
            encoded: Some(encoded),
            ..self
        }
    }

    fn ring(obs_dim: usize, act_dim: usize, cap: usize) -> Table<'static> {
        Table {
            obs_dim,
            act_dim,
            cap,
            ..Default::default()
        }
    }

    fn len(&self) -> usize {
        self.reward.len()
    }

    fn push(&mut self, obs: &[f32], act: &[f32], reward: f32, next_obs: &[f32]) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        if self.cap > 0 && self.len() == self.cap {
            let i = self.head;
            self.obs.to_mut()[i * od..(i + 1) * od].copy_from_slice(obs);
            self.act.to_mut()[i * ad..(i + 1) * ad].copy_from_slice(act);
            self.reward.to_mut()[i] = reward;
            self.next_obs.to_mut()[i * od..(i + 1) * od].copy_from_slice(next_obs);
            self.not_done.to_mut()[i] = 1.0;
            self.head = (i + 1) % self.cap;
        } else {
            self.obs.to_mut().extend_from_slice(obs);
            self.act.to_mut().extend_from_slice(act);
            self.reward.to_mut().push(reward);
            self.next_obs.to_mut().extend_from_slice(next_obs);
            self.not_done.to_mut().push(1.0);
        }
    }

    /// Appends `rows` (uniform with replacement from `rng`) to the flat
    /// arrays of `out`.
    fn draw(&self, rows: usize, rng: &mut ChaCha8Rng, out: &mut [Vec<f32>; 8]) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        for _ in 0..rows {
            let i = rng.random_range(0..self.len());
            out[0].extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            out[1].extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            out[2].push(self.reward[i]);
            out[3].extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            out[4].push(self.not_done[i]);
            if let Some(e) = &self.encoded {
                out[5].extend_from_slice(&e.x[i * e.dim..(i + 1) * e.dim]);
                out[6].push(e.r_hat[i]);
                out[7].push(e.b[i]);
            }
        }
    }
}

/// 1 − terminated, the bootstrap mask of each row.
pub(crate) fn not_done(terminated: &[bool]) -> Vec<f32> {
    terminated
        .iter()
        .map(|&t| if t { 0.0 } else { 1.0 })
        .collect()
}

/// `real` rows from the dataset and the rest of `size` from the model
/// buffer (all from the dataset while it is empty).
pub(crate) fn batch(
    real: &Table<'_>,
    model: Option<&Table<'_>>,
    size: usize,
    real_rows: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Batch {
    let mut out: [Vec<f32>; 8] = Default::default();
    match model {
        Some(m) if m.len() > 0 => {
            real.draw(real_rows, rng, &mut out);
            m.draw(size - real_rows, rng, &mut out);
        }
        _ => real.draw(size, rng, &mut out),
    }
    let [o, a, r, n, d, x, r_hat, b] = out;
    let (od, ad) = (real.obs_dim, real.act_dim);
    // Rows from a table without encodings leave the batch without them.
    let encoded = real.encoded.as_ref().filter(|_| b.len() == size).map(|e| {
        [
            matrix(x, size, e.dim, device),
            matrix(r_hat, size, 1, device),
            matrix(b, size, 1, device),
        ]
    });
    Batch {
        obs: matrix(o, size, od, device),
        act: matrix(a, size, ad, device),
        reward: matrix(r, size, 1, device),
        next_obs: matrix(n, size, od, device),
        not_done: matrix(d, size, 1, device),
        encoded,
    }
}

pub(crate) fn scalar(t: Tensor<1>) -> Result<f64> {
    Ok(crate::model::net::read(t)?
        .first()
        .map_or(f64::NAN, |&x| f64::from(x)))
}

/// Running means of the logged quantities between curve rows.
#[derive(Default)]
struct Window {
    n: f64,
    sums: [f64; 8],
}

impl Window {
    fn add(&mut self, v: [f64; 8]) {
        self.n += 1.0;
        for (s, x) in self.sums.iter_mut().zip(v) {
            *s += x;
        }
    }

    fn take(&mut self) -> [f64; 8] {
        let n = self.n.max(1.0);
        let out = self.sums.map(|s| s / n);
        *self = Window::default();
        out
    }
}

/// The score of the deterministic actor (`config`, `tensors`) over
/// `episodes` episodes of `env` seeded with `seed`, on `threads` threads.
pub(crate) fn score(
    env: EnvId,
    config: &PolicyConfig,
    tensors: &Tensors,
    episodes: u64,
    seed: u64,
    threads: usize,
) -> Result<EvalPoint> {
    let actor = Actor::new(config.clone(), tensors)
        .map_err(|e| Error::Inputs(format!("the trained actor: {e}")))?;
    let policy = Policy::from_actor(actor, "training");
    let spec = EvaluateSpec {
        env,
        episodes,
        seed,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Threads(e.to_string()))?;
    let r = pool.install(|| evaluate(&spec, &policy, &NoProgress))?;
    Ok(EvalPoint {
        return_mean: r.ret.mean,
        return_std: r.ret.std,
        normalized_score: r.normalized_score.map(|s| s.mean),
    })
}

/// The critics' view of `model` and `penalty`, as `config`'s critic input
/// fields say.
fn feature_map(
    model: &LatentModel,
    penalty: &Penalty,
    config: &TrainConfig,
    device: &Device,
) -> Result<FeatureMap> {
    FeatureMap::new(model, penalty, device)?
        .with_latent(config.critic_latent)
        .with_state_action(config.critic_state_action)
        .with_learned(config.learn_features)?
        .with_tuned_prior(config.tune_prior)
}

/// Trains a policy on `inputs` by `config`. Each tensor operation runs on
/// one thread ([`crate::model::on_one_thread`]); with two or more threads in
/// the caller's rayon pool, each update runs two independent parts of
/// itself at once ([`Sac::on_threads`]), to the same bits. Evaluations in
/// MuJoCo run their episodes on as many threads as the pool has.
pub fn train(
    inputs: &Inputs<'_>,
    config: &TrainConfig,
    progress: &dyn Progress,
) -> Result<TrainOutput> {
    train_with(inputs, config, progress, ENCODE_ONCE_MAX)
}

/// Memory [`train`] may give the dataset rows' φ, r̂ and b, computed once
/// (`Trainer::sac`): 2 GiB, about 700k rows of learned features at the
/// paper's sizes (d_z = m = 256). A larger dataset encodes its rows in
/// every batch, to the same bits.
const ENCODE_ONCE_MAX: usize = 2 << 30;

/// [`train`] with `encode_once_max` bytes for the rows' encodings (0: none
/// kept, every batch encoded anew).
pub(crate) fn train_with(
    inputs: &Inputs<'_>,
    config: &TrainConfig,
    progress: &dyn Progress,
    encode_once_max: usize,
) -> Result<TrainOutput> {
    let eval_threads = rayon::current_num_threads();
    crate::model::on_one_thread(|| {
        train_on_this_thread(inputs, config, progress, eval_threads, encode_once_max)
    })
}

fn train_on_this_thread(
    inputs: &Inputs<'_>,
    config: &TrainConfig,
    progress: &dyn Progress,
    eval_threads: usize,
    encode_once_max: usize,
) -> Result<TrainOutput> {
    config.validate()?;
    let data = inputs.data;
    if data.is_empty() {
        return Err(Error::Inputs("the dataset has no transitions".into()));
    }
    // A dataset of an environment lvrep cannot simulate trains without
    // evaluations.
    let env: Option<EnvId> = inputs.meta.env.as_deref().and_then(|name| {
        let id = name.parse().ok();
        if id.is_none() {
            tracing::warn!("the dataset's environment `{name}` is not one lvrep simulates: no evaluation during training");
        }
        id
    });
    let device = crate::model::inference_device().autodiff();
    let frame = Frame::new(inputs, env, &config.actor_hidden, &device)?;
    let fmap = match (config.algo, inputs.lvrep) {
        (Algo::LvrepSac, Some((model, penalty))) => {
            model.check_dims("the dataset", data.obs_dim, data.act_dim)?;
            Some(feature_map(model, penalty, config, &device)?)
        }
        (Algo::LvrepSac, None) => {
            return Err(Error::Inputs(
                "`lvrep_sac` needs a latent model and its penalty".into(),
            ));
        }
        (Algo::Bc | Algo::Sac, _) => None,
    };
    let mut t = Trainer {
        config,
        frame,
        real: Table::of(data),
        model_buffer: None,
        actor: ActorNet::init(
            data.obs_dim,
            data.act_dim,
            &config.actor_hidden,
            &mut rng(config.seed, stream::INIT),
            &device,
        ),
        batch_rng: rng(config.seed, stream::BATCH),
        noise_rng: rng(config.seed, stream::NOISE),
        device,
        env,
        eval_threads,
        encode_once_max,
    };
    let started = Instant::now();
    let task = progress.task(
        match config.algo {
            Algo::LvrepSac => "train (lv-rep sac)",
            Algo::Bc => "train (bc)",
            Algo::Sac => "train (sac)",
        },
        Some(config.steps),
    );
    let out = match (config.algo, fmap) {
        (Algo::LvrepSac, Some(f)) => {
            let (model, penalty) = inputs.lvrep.expect("lvrep_sac has a model and a penalty");
            t.sac(f, model, penalty, data, &*task, started)
        }
        (Algo::Sac, _) => t.plain_sac(&*task, started),
        _ => t.bc(&*task, started),
    };
    task.finish();
    out
}

struct Trainer<'a> {
    config: &'a TrainConfig,
    frame: Frame,
    real: Table<'a>,
    model_buffer: Option<Table<'static>>,
    actor: ActorNet,
    batch_rng: ChaCha8Rng,
    noise_rng: ChaCha8Rng,
    device: Device,
    env: Option<EnvId>,
    /// The caller's threads: the evaluation episodes run on them all, and
    /// each update on two when there are two ([`Sac::on_threads`]).
    eval_threads: usize,
    /// Bytes the dataset rows' encodings may take ([`train_with`]).
    encode_once_max: usize,
}

impl Trainer<'_> {
    fn snapshot(&self, step: u64, tensors: Tensors, eval: Option<EvalPoint>) -> Snapshot {
        Snapshot {
            step,
            config: self.frame.config.clone(),
            tensors,
            eval,
        }
    }

    /// The deterministic policy's score over `eval_episodes` seeded episodes.
    fn evaluate(&self, tensors: &Tensors) -> Result<Option<EvalPoint>> {
        let Some(env) = self.env else { return Ok(None) };
        let c = self.config;
        score(
            env,
            &self.frame.config,
            tensors,
            c.eval_episodes,
            c.seed,
            self.eval_threads,
        )
        .map(Some)
    }

    /// Whether step `s` (1-based) evaluates: every `eval_every`, and the last.
    fn evaluates_at(&self, s: u64) -> bool {
        self.env.is_some()
            && (s == self.config.steps
                || (self.config.eval_every > 0 && s.is_multiple_of(self.config.eval_every)))
    }

    /// Bookkeeping after step `s`: curve rows, evaluation, best snapshot,
    /// progress message.
    #[allow(clippy::too_many_arguments)]
    fn after_step(
        &self,
        s: u64,
        window: &mut Window,
        sac: bool,
        curve: &mut Vec<CurveRow>,
        best: &mut Option<Snapshot>,
        task: &dyn crate::progress::Task,
        started: Instant,
    ) -> Result<()> {
        task.inc(1);
        let log = s.is_multiple_of(self.config.log_every) || s == self.config.steps;
        let eval_now = self.evaluates_at(s);
        if !(log || eval_now) {
            return Ok(());
        }
        // The actor's weights, exported once for the evaluation and, if it
        // is the best so far, the snapshot.
        let tensors = if eval_now {
            Some(self.actor.tensors()?)
        } else {
            None
        };
        let eval = match &tensors {
            Some(t) => self.evaluate(t)?,
            None => None,
        };
        let v = window.take();
        if !v[0].is_finite() {
            return Err(Error::Diverged {
                step: s,
                what: "critic loss",
                value: v[0],
            });
        }
        let some = |x: f64| sac.then_some(x);
        let row = CurveRow {
            step: s,
            seconds: started.elapsed().as_secs_f64(),
            loss: v[0],
            actor_loss: some(v[1]),
            alpha: some(v[2]),
            q_mean: some(v[3]),
            b_data: some(v[4]),
            b_policy: some(v[5]).filter(|b| b.is_finite()),
            latent_elbo: v[6].is_finite().then_some(v[6]),
            awr_share: v[7].is_finite().then_some(v[7]),
            eval,
        };
        let mut msg = if sac {
            format!(
                "step {s}: critic {:.4} actor {:.3} α {:.3} Q {:.2} b(data) {:.4} b(π) {:.4}",
                v[0], v[1], v[2], v[3], v[4], v[5]
            ) + &(if v[6].is_finite() {
                format!(" elbo {:.3}", v[6])
            } else {
                String::new()
            })
        } else {
            format!("step {s}: bc loss {:.5}", v[0])
        };
        if let Some(e) = eval {
            msg += &format!(" | return {:.1}", e.return_mean);
            if let Some(sc) = e.normalized_score {
                msg += &format!(" (score {sc:.1})");
            }
            let better = best
                .as_ref()
                .and_then(|b| b.eval)
                .is_none_or(|b| e.return_mean > b.return_mean);
            if better {
                *best = tensors.map(|t| self.snapshot(s, t, Some(e)));
            }
        }
        task.set_message(msg);
        curve.push(row);
        Ok(())
    }

    fn finish(
        &self,
        curve: Vec<CurveRow>,
        best: Option<Snapshot>,
        started: Instant,
    ) -> Result<TrainOutput> {
        let last_eval = curve.last().and_then(|r| r.eval);
        Ok(TrainOutput {
            last: self.snapshot(self.config.steps, self.actor.tensors()?, last_eval),
            best,
            curve,
            updates_per_second: self.config.steps as f64
                / started.elapsed().as_secs_f64().max(1e-9),
        })
    }

    fn bc(&mut self, task: &dyn crate::progress::Task, started: Instant) -> Result<TrainOutput> {
        let c = self.config;
        let mut opt = crate::optim::FusedAdam::default().init();
        let (mut curve, mut best, mut window) = (Vec::new(), None, Window::default());
        for s in 1..=c.steps {
            if interrupted() {
                return Err(Error::Interrupted);
            }
            let b = batch(
                &self.real,
                None,
                c.batch_size,
                c.batch_size,
                &mut self.batch_rng,
                &self.device,
            );
            let target = self.frame.unit(b.act);
            let pred = self.actor.deterministic(self.frame.norm(b.obs));
            let loss = (pred - target).square().mean();
            let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
            let l = scalar(loss.detach())?;
            self.actor = opt.step(c.actor_lr, self.actor.clone(), grads);
            window.add([l, 0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN, f64::NAN]);
            self.after_step(s, &mut window, false, &mut curve, &mut best, task, started)?;
        }
        self.finish(curve, best, started)
    }

    /// One SAC update on a batch of `real_rows` dataset rows (the rest from
    /// the model buffer).
    fn sac_update(
        &mut self,
        learner: &mut Sac,
        input: &impl sac::CriticInput,
        hp: &sac::Hyper,
        real_rows: usize,
    ) -> Result<sac::Losses> {
        let b = batch(
            &self.real,
            self.model_buffer.as_ref(),
            self.config.batch_size,
            real_rows,
            &mut self.batch_rng,
            &self.device,
        );
        learner.update(
            &mut self.actor,
            &self.frame,
            b,
            input,
            hp,
            &mut self.noise_rng,
            &self.device,
        )
    }

    /// The learner of `critics`, with the expectile critic when the config
    /// asks for it (its weights from their own stream).
    fn learner(&self, critics: Critics) -> Sac {
        let c = self.config;
        let sac = Sac::new(critics, c.init_temperature, &self.device).on_threads(self.eval_threads);
        if c.value_expectile > 0.0 {
            let mut r = rng(c.seed, stream::VALUE_INIT);
            sac.with_value(ValueNet::init(
                self.real.obs_dim,
                &c.critic_hidden,
                &mut r,
                &self.device,
            ))
        } else {
            sac
        }
    }

    /// `sac`: the critics on (s, a), no model, no penalty.
    fn plain_sac(
        &mut self,
        task: &dyn crate::progress::Task,
        started: Instant,
    ) -> Result<TrainOutput> {
        let c = self.config;
        let dim = self.real.obs_dim + self.real.act_dim;
        let critics = Critics::on_input(
            dim,
            &c.critic_hidden,
            &mut rng(c.seed, stream::CRITIC_INIT),
            &self.device,
        );
        let mut learner = self.learner(critics);
        let hp = sac::Hyper::of(c, self.real.act_dim, false);
        let input = sac::StateAction(Some(self.frame.clone()));
        let (mut curve, mut best, mut window) = (Vec::new(), None, Window::default());
        for s in 1..=c.steps {
            if interrupted() {
                return Err(Error::Interrupted);
            }
            let [critic, actor, alpha, q, b_data, b_pi, share] =
                self.sac_update(&mut learner, &input, &hp.at(s, c), c.batch_size)?;
            window.add([critic, actor, alpha, q, b_data, b_pi, f64::NAN, share]);
            self.after_step(s, &mut window, true, &mut curve, &mut best, task, started)?;
        }
        self.finish(curve, best, started)
    }

    fn sac(
        &mut self,
        mut f: FeatureMap,
        model: &LatentModel,
        penalty: &Penalty,
        data: &Transitions,
        task: &dyn crate::progress::Task,
        started: Instant,
    ) -> Result<TrainOutput> {
        let c = self.config;
        let ad = self.real.act_dim;
        let mut critic_rng = rng(c.seed, stream::CRITIC_INIT);
        let learned = penalty
            .rff
            .as_ref()
            .filter(|_| c.learn_features || c.tune_prior);
        let critics = match learned {
            Some((_, p)) => {
                let start = features::learned_start(p, &self.device);
                if c.tune_prior {
                    let prior = TunedPrior::of(model, &self.device);
                    Critics::on_tuned_prior(
                        &start,
                        &prior,
                        &c.critic_hidden,
                        &mut critic_rng,
                        &self.device,
                    )
                } else {
                    Critics::on_learned_features(
                        &start,
                        &c.critic_hidden,
                        &mut critic_rng,
                        &self.device,
                    )
                }
            }
            None => Critics::on_features(
                f.critic_dim(),
                &c.critic_hidden,
                &mut critic_rng,
                &self.device,
            ),
        };
        let mut learner = self.learner(critics);
        let hp = sac::Hyper::of(c, ad, c.pessimism == Pessimism::PenalisedBootstrap);
        let rollouts = c.pessimism == Pessimism::ModelRollouts;
        if rollouts {
            self.model_buffer = Some(Table::ring(self.real.obs_dim, ad, c.model_buffer));
        }
        // A frozen model's closed-form φ, r̂ and b of a dataset row never
        // change: computed once for every row (when they fit in
        // `encode_once_max` bytes), not again in every batch. With model
        // rollouts, whose rows have none, every batch encodes as before.
        if c.feature_updates_per_step == 0
            && !f.needs_noise()
            && !rollouts
            && data.len() * (f.critic_dim() + 2) * 4 <= self.encode_once_max
        {
            let encoded = f.encode_rows(data, c.batch_size)?;
            tracing::debug!("encoded the {} dataset rows once", data.len());
            self.real = std::mem::take(&mut self.real).with_encoded(encoded);
        }
        let mut rollout_rng = rng(c.seed, stream::ROLLOUT);
        let mut latent = (c.feature_updates_per_step > 0)
            .then(|| latent::LatentTrainer::new(model, rng(c.seed, stream::LATENT), &self.device));
        let mut current = penalty.clone();
        let real_rows =
            ((c.batch_size as f64 * c.real_ratio).round() as usize).clamp(0, c.batch_size);
        let (mut curve, mut best, mut window) = (Vec::new(), None, Window::default());
        for s in 1..=c.steps {
            if interrupted() {
                return Err(Error::Interrupted);
            }
            let mut latent_elbo = f64::NAN;
            if let Some(l) = latent.as_mut() {
                latent_elbo =
                    l.update(data, c.feature_updates_per_step, c.batch_size, c.latent_tau)?;
                if s.is_multiple_of(c.penalty_refresh_every) {
                    let m = l.target_model();
                    current = crate::penalty::dataset::refit(
                        &m,
                        &current,
                        &data.obs,
                        &data.action,
                        &NoProgress,
                    )?;
                    f = feature_map(&m, &current, c, &self.device)?;
                } else {
                    f.set_networks(l.target());
                }
            }
            if rollouts && (s - 1) % c.rollout_every == 0 {
                match latent.as_ref() {
                    Some(l) => self.rollout(&f, &l.target_model(), &mut rollout_rng)?,
                    None => self.rollout(&f, model, &mut rollout_rng)?,
                }
            }
            let [critic, actor, alpha, q, b_data, b_pi, share] =
                self.sac_update(&mut learner, &f, &hp.at(s, c), real_rows)?;
            window.add([critic, actor, alpha, q, b_data, b_pi, latent_elbo, share]);
            self.after_step(s, &mut window, true, &mut curve, &mut best, task, started)?;
        }
        self.finish(curve, best, started)
    }

    /// One round of model rollouts: `rollout_batch` dataset states, then
    /// `rollout_horizon` steps of π (sampled) in T̂, each stored with reward
    /// r̂ − β b(s,a). Model transitions never terminate (T̂ has no health
    /// check).
    fn rollout(&mut self, f: &FeatureMap, model: &LatentModel, rng: &mut ChaCha8Rng) -> Result<()> {
        let c = self.config;
        let (od, ad) = (self.real.obs_dim, self.real.act_dim);
        let n = c.rollout_batch;
        let mut obs = Vec::with_capacity(n * od);
        for _ in 0..n {
            let i = rng.random_range(0..self.real.len());
            obs.extend_from_slice(&self.real.obs[i * od..(i + 1) * od]);
        }
        for _ in 0..c.rollout_horizon {
            let o = matrix(obs.clone(), n, od, &self.device);
            let eps = matrix(normals(rng, n * ad), n, ad, &self.device);
            let act = self
                .frame
                .raw(self.actor.sample(self.frame.norm(o.clone()), eps).action)
                .detach();
            let act_v = crate::model::net::read(act.clone())?;
            let (phi, _) = f.phi_drawing(o, act, rng);
            let b = crate::model::net::read(f.penalty(phi).detach())?;
            let step = model.sample(&obs, &act_v, rng)?;
            let buf = self.model_buffer.as_mut().expect("rollouts have a buffer");
            for i in 0..n {
                let r = step.reward[i] - (c.penalty_weight as f32) * b[i];
                buf.push(
                    &obs[i * od..(i + 1) * od],
                    &act_v[i * ad..(i + 1) * ad],
                    r,
                    &step.next_obs[i * od..(i + 1) * od],
                );
            }
            if step.next_obs.iter().any(|x| !x.is_finite()) {
                return Err(Error::Diverged {
                    step: 0,
                    what: "model rollout state",
                    value: f64::NAN,
                });
            }
            obs = step.next_obs;
        }
        Ok(())
    }
}
