//! `online`: a policy learned by acting in a MuJoCo environment. `sac` is
//! plain soft actor-critic (how the behaviour policies of the benchmark
//! datasets are made): the actor, the critic MLP and the update of `train`
//! ([`crate::policy::train::sac`]), with the critics on (s, a) and no
//! penalty. `lvrep` is the paper's Algorithm 1 (`Latent` below): a latent model
//! trained by ELBO on the growing buffer with a target latent network, the
//! critics on its φ, and the UCB bonus b = α φᵀΣ⁻¹φ added to the reward;
//! Σ is recomputed over the whole buffer every `sigma_refresh_every` steps
//! (φ moves with the model, so rank-one updates would mix the features of
//! old models into Σ). A step's ELBO update runs on a second thread while
//! the critics and the actor take theirs on φ of the target latent network
//! as it was before that ELBO update (Algorithm 1 runs the two in turn; here
//! the critic reads the target one step late, when it has moved by τ of an
//! ELBO step), so a step takes about the longer of the two updates, not
//! their sum.
//!
//! The run writes into its output directory:
//! ```text
//! online.json                 the config, the run so far, the final and best scores
//! curve.csv, learning_curve.svg
//! checkpoints/step-NNNNNNNNN/ a policy directory (config.json, actor.safetensors)
//!                             + replay.parquet (every transition so far, the
//!                             dataset schema) + state/ (what a resume reads)
//! policy/, best/              the last and the best-scoring evaluated policy
//! replay.parquet              the whole replay buffer
//! ```
//! A checkpoint ends the episode in flight (its last transition is marked
//! truncated) and the next episode starts from a fresh reset, so a run that
//! resumes from a checkpoint continues exactly as the run that was never
//! stopped: the same seed and thread count give the same bits either way.
//! A checkpoint directory appears whole (written under a temporary name,
//! then renamed); a run killed at any point resumes from the last one.
//!
//! Everything random comes from streams of `ChaCha8Rng::seed_from_u64(seed)`
//! (weights, exploration, resets, batches, policy noise); each network
//! trains on one thread (the latent model on its own), evaluations run
//! their episodes on the caller's rayon pool.

pub mod config;
mod state;

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use config::{OnlineAlgo, OnlineConfig};

use crate::dataset::{DatasetMeta, Row, Transitions};
use crate::env::{Env, EnvError, EnvId, EnvSpec};
use crate::model::elbo::matrix;
use crate::model::net::{Dims, Networks};
use crate::model::{LatentKind, LatentModel, Normaliser};
use crate::penalty::{Penalty, RffParams};
use crate::policy::train::features::FeatureMap;
use crate::policy::train::latent::LatentTrainer;
use crate::policy::train::nets::{ActorNet, Critics};
use crate::policy::train::sac::{Hyper, Sac, StateAction};
use crate::policy::train::{self, EvalPoint, Frame, Snapshot, Table, normals};
use crate::progress::{Progress, interrupted};

/// Errors of an online run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config field out of range; the message names it.
    #[error("online config: {0}")]
    Config(String),
    /// The output directory holds another run (or a damaged one).
    #[error("{}: {msg}", path.display())]
    OutDir { path: PathBuf, msg: String },
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Train(#[from] train::Error),
    #[error(transparent)]
    Dataset(#[from] crate::dataset::Error),
    #[error(transparent)]
    Policy(#[from] crate::policy::Error),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("interrupted")]
    Interrupted,
}

impl Error {
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Config(_) | Error::OutDir { .. } => true,
            Error::Env(e) => e.is_bad_input(),
            Error::Train(e) => e.is_bad_input(),
            Error::Dataset(e) => e.is_bad_input(),
            Error::Policy(e) => e.is_bad_input(),
            Error::Io { .. } | Error::Interrupted => false,
        }
    }

    fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
        move |source| Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The report file.
pub const REPORT_FILE: &str = "online.json";
/// The learning curve as CSV.
pub const CURVE_FILE: &str = "curve.csv";
/// The learning curve as a plot.
pub const PLOT_FILE: &str = "learning_curve.svg";
/// The checkpoints' directory.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// The replay buffer file (at the top and in each checkpoint).
pub const REPLAY_FILE: &str = "replay.parquet";
/// The last policy.
pub const POLICY_DIR: &str = "policy";
/// The best evaluated policy.
pub const BEST_DIR: &str = "best";

/// One row of the learning curve, at every evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineRow {
    /// Environment steps so far.
    pub step: u64,
    /// Seconds of this run's work so far (across resumes).
    pub seconds: f64,
    /// Episodes ended so far.
    pub episodes: u64,
    /// Mean return of the training episodes that ended since the last row.
    pub train_return: Option<f64>,
    /// Means since the last row of the update's losses (absent before
    /// learning starts).
    pub critic_loss: Option<f64>,
    pub actor_loss: Option<f64>,
    pub alpha: Option<f64>,
    pub q_mean: Option<f64>,
    /// `lvrep`: the mean bonus b of the batches and the latent model's mean
    /// ELBO.
    pub bonus: Option<f64>,
    pub latent_elbo: Option<f64>,
    pub eval: EvalPoint,
}

/// What a run returns.
#[derive(Debug, Clone, Serialize)]
pub struct OnlineReport {
    pub env: String,
    pub algo: OnlineAlgo,
    pub steps: u64,
    pub episodes: u64,
    /// The checkpoint step this invocation resumed from.
    pub resumed_from: Option<u64>,
    pub last: EvalPoint,
    pub best_step: u64,
    pub best: EvalPoint,
    /// Environment steps (with their updates) per second of this invocation.
    pub steps_per_second: f64,
    pub curve: Vec<OnlineRow>,
    pub config: OnlineConfig,
}

/// Streams of the run's generator.
mod stream {
    pub const INIT: u64 = 1;
    pub const BATCH: u64 = 2;
    pub const NOISE: u64 = 3;
    pub const CRITIC_INIT: u64 = 5;
    pub const EXPLORE: u64 = 7;
    pub const RESET: u64 = 8;
    pub const LATENT_INIT: u64 = 9;
    pub const LATENT: u64 = 10;
}

/// The size of φ for `config`'s latent model and penalty.
fn feature_dim(config: &OnlineConfig) -> usize {
    match config.model.kind {
        LatentKind::Gaussian => config.penalty.num_features,
        LatentKind::Categorical => config.model.categoricals * config.model.classes,
    }
}

/// The latent model of `lvrep` (Algorithm 1): made when learning starts,
/// its normalisation from the steps taken until then, its Σ over the whole
/// buffer refreshed every `sigma_refresh_every` steps and at checkpoints.
struct Latent {
    trainer: LatentTrainer,
    penalty: Penalty,
    features: FeatureMap,
    /// Whether Σ is of the current target network (refreshed since its
    /// last update), so a checkpoint need not refresh it again.
    current: bool,
    /// The one thread the ELBO steps run on beside the SAC update.
    pool: rayon::ThreadPool,
}

impl Latent {
    fn start(
        c: &OnlineConfig,
        spec: &EnvSpec,
        buffer: &Transitions,
        device: &burn::tensor::Device,
    ) -> Result<Latent> {
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        // The rows before learning: the same at a resume as in the run.
        let first = (c.start_steps as usize + 1).min(buffer.len());
        let rows: Vec<usize> = (0..first).collect();
        let stats = Normaliser::from_rows(buffer, &rows);
        let nets = Networks::init(
            Dims::new(od, ad, &c.model),
            &c.model.hidden,
            &mut train::rng(c.seed, stream::LATENT_INIT),
            &crate::model::inference_device(),
        );
        let model = LatentModel::new(
            c.model.clone(),
            od,
            ad,
            Some(spec.id.to_string()),
            stats,
            nets,
        );
        let mut trainer = LatentTrainer::new(&model, train::rng(c.seed, stream::LATENT), device);
        trainer.online = state::with_ids(trainer.online, state::LATENT_IDS);
        let penalty = crate::penalty::dataset::sigma(
            &model,
            &buffer.obs[..first * od],
            &buffer.action[..first * ad],
            &c.penalty,
            &crate::progress::NoProgress,
        )
        .map_err(train::Error::from)?;
        let features = FeatureMap::new(&model, &penalty, device)?.with_learned(c.learn_features)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .map_err(|e| train::Error::Threads(e.to_string()))?;
        Ok(Latent {
            trainer,
            penalty,
            features,
            current: false,
            pool,
        })
    }

    /// Σ (so b) from the target network's φ over the whole buffer.
    fn refresh(&mut self, buffer: &Transitions, device: &burn::tensor::Device) -> Result<()> {
        let m = self.trainer.target_model();
        self.penalty = crate::penalty::dataset::refit(
            &m,
            &self.penalty,
            &buffer.obs,
            &buffer.action,
            &crate::progress::NoProgress,
        )
        .map_err(train::Error::from)?;
        self.features =
            FeatureMap::new(&m, &self.penalty, device)?.with_learned(self.features.learned())?;
        self.current = true;
        Ok(())
    }
}

/// The generators a checkpoint saves (their position in their stream).
struct Rngs {
    explore: ChaCha8Rng,
    reset: ChaCha8Rng,
    batch: ChaCha8Rng,
    noise: ChaCha8Rng,
}

impl Rngs {
    fn new(seed: u64) -> Rngs {
        Rngs {
            explore: train::rng(seed, stream::EXPLORE),
            reset: train::rng(seed, stream::RESET),
            batch: train::rng(seed, stream::BATCH),
            noise: train::rng(seed, stream::NOISE),
        }
    }
}

/// Running means of the losses between curve rows.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Window {
    n: u64,
    /// Critic loss, actor loss, α, mean Q, mean b, latent ELBO (NaN for
    /// `sac`).
    sums: [f64; 6],
    returns: Vec<f64>,
}

/// Everything a run holds between steps.
struct Run<'a> {
    config: &'a OnlineConfig,
    spec: EnvSpec,
    frame: Frame,
    actor: ActorNet,
    sac: Sac,
    hp: Hyper,
    /// `lvrep`, once learning has started.
    latent: Option<Latent>,
    buffer: Transitions,
    not_done: Vec<f32>,
    rngs: Rngs,
    step: u64,
    episode: u32,
    episode_step: u32,
    episode_return: f64,
    window: Window,
    curve: Vec<OnlineRow>,
    best: Option<Snapshot>,
    /// Seconds of work before this invocation (from the checkpoint).
    seconds_before: f64,
    device: burn::tensor::Device,
    eval_threads: usize,
}

/// Runs (or resumes) `config` on `env` into `out`. A directory holding a
/// run of another config is refused; one holding this run resumes from its
/// last checkpoint (and a finished one only rewrites its summary files).
pub fn run(
    env: EnvId,
    config: &OnlineConfig,
    out: &Path,
    progress: &dyn Progress,
) -> Result<OnlineReport> {
    config.validate()?;
    let eval_threads = rayon::current_num_threads();
    crate::model::on_one_thread(|| run_on_this_thread(env, config, out, progress, eval_threads))
}

fn run_on_this_thread(
    id: EnvId,
    config: &OnlineConfig,
    out: &Path,
    progress: &dyn Progress,
    eval_threads: usize,
) -> Result<OnlineReport> {
    let _lock = state::claim(out, id, config)?;
    let device = crate::model::inference_device().autodiff();
    let spec = crate::sim::env_spec(id).map_err(train::Error::from)?;
    let mut run = Run::new(&spec, config, device, eval_threads)?;
    let resumed_from = match state::latest(out)? {
        Some(dir) => {
            state::load(&dir, &mut run)?;
            Some(run.step)
        }
        None => None,
    };
    let mut env = Env::new(id)?;
    // The observation of the episode in flight; none at the start, after
    // an episode's end and after a checkpoint: the next step resets first.
    let mut obs: Option<Vec<f64>> = None;
    let algo = match config.algo {
        OnlineAlgo::Sac => "sac",
        OnlineAlgo::Lvrep => "lv-rep",
    };
    let task = progress.task(&format!("online {id} ({algo})"), Some(config.steps));
    task.inc(run.step);
    if let Some(s) = resumed_from {
        tracing::info!("resuming {} from the checkpoint at step {s}", out.display());
    }
    let started = Instant::now();
    let first = run.step;
    while run.step < config.steps {
        if interrupted() {
            return Err(Error::Interrupted);
        }
        let o = match obs.take() {
            Some(o) => o,
            None => env.reset(&mut run.rngs.reset),
        };
        obs = run.env_step(&mut env, o)?;
        if run.step > config.start_steps {
            for _ in 0..config.updates_per_step {
                run.update()?;
            }
        }
        let s = run.step;
        if s.is_multiple_of(config.eval_every) || s == config.steps {
            let row = run.evaluate(started)?;
            task.set_message(format!(
                "step {s}: return {:.1}{} | train {} | critic {}",
                row.eval.return_mean,
                row.eval
                    .normalized_score
                    .map_or(String::new(), |x| format!(" (score {x:.1})")),
                row.train_return.map_or("–".into(), |r| format!("{r:.1}")),
                row.critic_loss.map_or("–".into(), |l| format!("{l:.3}")),
            ));
        }
        if s.is_multiple_of(config.checkpoint_every) || s == config.steps {
            if run.episode_step > 0 {
                // The checkpoint ends the episode in flight (module docs).
                run.end_episode(true);
                obs = None;
            }
            // Σ is refreshed at a checkpoint, so a resume recomputes it
            // from the saved target network and buffer, to the bit.
            if let Some(l) = run.latent.as_mut().filter(|l| !l.current) {
                l.refresh(&run.buffer, &run.device)?;
            }
            let elapsed = run.seconds_before + started.elapsed().as_secs_f64();
            state::save(out, &run, elapsed)?;
        }
        task.inc(1);
    }
    task.finish();
    let steps_per_second = (run.step - first) as f64 / started.elapsed().as_secs_f64().max(1e-9);
    let report = run.report(id, resumed_from, steps_per_second)?;
    state::finish(out, &run, &report)?;
    Ok(report)
}

impl<'a> Run<'a> {
    fn new(
        spec: &EnvSpec,
        config: &'a OnlineConfig,
        device: burn::tensor::Device,
        eval_threads: usize,
    ) -> Result<Run<'a>> {
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let frame = Frame::identity(spec, &config.actor_hidden, &device);
        let actor = state::with_ids(
            ActorNet::init(
                od,
                ad,
                &config.actor_hidden,
                &mut train::rng(config.seed, stream::INIT),
                &device,
            ),
            state::ACTOR_IDS,
        );
        let mut critic_rng = train::rng(config.seed, stream::CRITIC_INIT);
        let h = &config.critic_hidden;
        let critics = state::with_ids(
            match config.algo {
                OnlineAlgo::Sac => Critics::on_input(od + ad, h, &mut critic_rng, &device),
                OnlineAlgo::Lvrep if config.learn_features => {
                    // The random features the penalty will draw when
                    // learning starts (they depend on the config alone).
                    let p = RffParams::from_config(&config.penalty, config.model.z_dim())
                        .map_err(train::Error::from)?;
                    let start = train::features::learned_start(&p, &device);
                    Critics::on_learned_features(&start, h, &mut critic_rng, &device)
                }
                OnlineAlgo::Lvrep => {
                    Critics::on_features(feature_dim(config), h, &mut critic_rng, &device)
                }
            },
            state::CRITIC_IDS,
        );
        let mut sac = Sac::new(critics, config.init_temperature, &device);
        sac.log_alpha = state::with_ids(sac.log_alpha, state::ALPHA_IDS);
        let hp = Hyper {
            gamma: config.gamma,
            tau: config.tau,
            actor_lr: config.actor_lr,
            critic_lr: config.critic_lr,
            alpha_lr: config.alpha_lr,
            target_entropy: config.target_entropy.unwrap_or(-(ad as f64)),
            // The UCB bonus of `lvrep` enters the reward only; plain SAC
            // has none.
            reward_b: match config.algo {
                OnlineAlgo::Sac => 0.0,
                OnlineAlgo::Lvrep => config.bonus_weight,
            },
            next_b: 0.0,
            actor_b: 0.0,
            bc_weight: 0.0,
            update_actor: true,
            target_noise: 0.0,
            target_noise_clip: 0.0,
            actor_q1: false,
            awr_temperature: 0.0,
            awr_max_weight: 100.0,
            value_expectile: 0.0,
            policy_target_weight: 0.0,
            policy_target_gate: false,
        };
        // The buffer keeps every step; sized up front for up to 2^20 of them.
        let rows = config.steps.min(1 << 20) as usize;
        Ok(Run {
            config,
            spec: spec.clone(),
            frame,
            actor,
            sac,
            hp,
            latent: None,
            buffer: Transitions::with_capacity(od, ad, rows),
            not_done: Vec::with_capacity(rows),
            rngs: Rngs::new(config.seed),
            step: 0,
            episode: 0,
            episode_step: 0,
            episode_return: 0.0,
            window: Window::default(),
            curve: Vec::new(),
            best: None,
            seconds_before: 0.0,
            device,
            eval_threads,
        })
    }

    /// The action at `obs`: uniform in the box before `start_steps`, then a
    /// draw of π.
    fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        let (low, high) = (&self.spec.action_low, &self.spec.action_high);
        if self.step < self.config.start_steps {
            return Ok(low
                .iter()
                .zip(high)
                .map(|(&l, &h)| self.rngs.explore.random_range(l..=h))
                .collect());
        }
        let ad = self.spec.act_dim;
        let o = matrix(obs.to_vec(), 1, obs.len(), &self.device);
        let eps = matrix(normals(&mut self.rngs.explore, ad), 1, ad, &self.device);
        let u = self.actor.sample(self.frame.norm(o), eps).action.detach();
        Ok(crate::model::net::read(self.frame.raw(u)).map_err(train::Error::from)?)
    }

    /// One environment step from `obs` into the buffer; returns the next
    /// observation, or none when the episode ended.
    fn env_step(&mut self, env: &mut Env, obs: Vec<f64>) -> Result<Option<Vec<f64>>> {
        let o: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
        let action = self.act(&o)?;
        let s = env.step(&action)?;
        let next: Vec<f32> = s.obs.iter().map(|&x| x as f32).collect();
        let dt_ns = (self.spec.dt * 1e9).round() as i64;
        self.buffer.push(&Row {
            episode: self.episode,
            step: self.episode_step,
            obs: &o,
            action: &action,
            reward: s.reward as f32,
            next_obs: &next,
            terminated: s.terminated,
            truncated: s.truncated && !s.terminated,
            timestamp_ns: Some(self.step as i64 * dt_ns),
        });
        self.not_done.extend(train::not_done(&[s.terminated]));
        self.step += 1;
        self.episode_step += 1;
        self.episode_return += s.reward;
        if s.terminated || s.truncated {
            self.end_episode(false);
            return Ok(None);
        }
        Ok(Some(s.obs))
    }

    /// Closes the current episode; `truncate` marks its last transition
    /// truncated (a checkpoint's cut).
    fn end_episode(&mut self, truncate: bool) {
        if truncate && let Some(t) = self.buffer.truncated.last_mut() {
            *t = true;
        }
        self.window.returns.push(self.episode_return);
        self.episode += 1;
        self.episode_step = 0;
        self.episode_return = 0.0;
    }

    fn update(&mut self) -> Result<()> {
        let c = self.config;
        if c.algo == OnlineAlgo::Lvrep && self.latent.is_none() {
            self.latent = Some(Latent::start(c, &self.spec, &self.buffer, &self.device)?);
        }
        let table = Table::view(&self.buffer, &self.not_done);
        let b = train::batch(
            &table,
            None,
            c.batch_size,
            c.batch_size,
            &mut self.rngs.batch,
            &self.device,
        );
        let (actor, sac, frame, hp, noise, device, buffer) = (
            &mut self.actor,
            &mut self.sac,
            &self.frame,
            &self.hp,
            &mut self.rngs.noise,
            &self.device,
            &self.buffer,
        );
        let (losses, elbo) = match self.latent.as_mut() {
            None => (
                sac.update(actor, frame, b, &StateAction(None), hp, noise, device)?,
                f64::NAN,
            ),
            Some(l) => {
                // The ELBO step on its own thread while the critics and the
                // actor take theirs on φ of the target network as it was
                // before it (module docs).
                let (trainer, features) = (&mut l.trainer, &l.features);
                let mut elbo = None;
                let losses = l.pool.in_place_scope(|scope| {
                    scope.spawn(|_| {
                        elbo = Some(trainer.update(
                            buffer,
                            c.feature_updates_per_step,
                            c.batch_size,
                            c.latent_tau,
                        ))
                    });
                    sac.update(actor, frame, b, features, hp, noise, device)
                })?;
                let elbo = elbo.expect("the scope waits for the ELBO step")?;
                if (self.step - c.start_steps).is_multiple_of(c.sigma_refresh_every) {
                    l.refresh(buffer, device)?;
                } else {
                    l.features.set_networks(l.trainer.target());
                    l.current = false;
                }
                (losses, elbo)
            }
        };
        let [critic, actor_l, alpha, q, bonus, _, _] = losses;
        if !critic.is_finite() {
            return Err(train::Error::Diverged {
                step: self.step,
                what: "critic loss",
                value: critic,
            }
            .into());
        }
        self.window.n += 1;
        for (s, x) in self
            .window
            .sums
            .iter_mut()
            .zip([critic, actor_l, alpha, q, bonus, elbo])
        {
            *s += x;
        }
        Ok(())
    }

    /// Evaluates the deterministic policy and adds the curve row.
    fn evaluate(&mut self, started: Instant) -> Result<OnlineRow> {
        let tensors = self.actor.tensors()?;
        let eval = train::score(
            self.spec.id,
            &self.frame.config,
            &tensors,
            self.config.eval_episodes,
            self.config.seed,
            self.eval_threads,
        )?;
        let w = std::mem::take(&mut self.window);
        let mean = |i: usize| (w.n > 0).then(|| w.sums[i] / w.n as f64);
        let lvrep = self.config.algo == OnlineAlgo::Lvrep;
        let row = OnlineRow {
            step: self.step,
            seconds: self.seconds_before + started.elapsed().as_secs_f64(),
            episodes: u64::from(self.episode),
            train_return: (!w.returns.is_empty())
                .then(|| w.returns.iter().sum::<f64>() / w.returns.len() as f64),
            critic_loss: mean(0),
            actor_loss: mean(1),
            alpha: mean(2),
            q_mean: mean(3),
            bonus: mean(4).filter(|_| lvrep),
            latent_elbo: mean(5).filter(|_| lvrep),
            eval,
        };
        let better = self
            .best
            .as_ref()
            .and_then(|b| b.eval)
            .is_none_or(|b| eval.return_mean > b.return_mean);
        if better {
            self.best = Some(Snapshot {
                step: self.step,
                config: self.frame.config.clone(),
                tensors,
                eval: Some(eval),
            });
        }
        self.curve.push(row.clone());
        Ok(row)
    }

    /// The replay buffer's dataset metadata.
    fn meta(&self) -> DatasetMeta {
        DatasetMeta {
            obs_dim: self.spec.obs_dim,
            act_dim: self.spec.act_dim,
            env: Some(self.spec.id.to_string()),
            source: vec![crate::dataset::schema::Source {
                path: format!(
                    "lvrep online --env {} --seed {}",
                    self.spec.id, self.config.seed
                ),
                sha256: String::new(),
                format: "lvrep_online".into(),
            }],
            episodes: u64::from(self.episode),
            transitions: self.buffer.len() as u64,
            lvrep_version: crate::VERSION.to_string(),
        }
    }

    fn report(
        &self,
        id: EnvId,
        resumed_from: Option<u64>,
        steps_per_second: f64,
    ) -> Result<OnlineReport> {
        let (Some(last), Some(best)) = (self.curve.last(), self.best.as_ref()) else {
            return Err(Error::OutDir {
                path: PathBuf::from(CHECKPOINTS_DIR),
                msg: "the run has no evaluation".into(),
            });
        };
        Ok(OnlineReport {
            env: id.to_string(),
            algo: self.config.algo,
            steps: self.step,
            episodes: u64::from(self.episode),
            resumed_from,
            last: last.eval,
            best_step: best.step,
            best: best.eval.unwrap_or(last.eval),
            steps_per_second,
            curve: self.curve.clone(),
            config: self.config.clone(),
        })
    }
}

#[cfg(test)]
mod tests;
