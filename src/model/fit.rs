//! Fitting the latent model: a validation split of whole episodes, Adam on
//! the negative ELBO over seeded minibatches, per-epoch metrics, early
//! stopping on the validation ELBO keeping the best epoch's weights.
//!
//! Every random choice comes from one root seed ([`ModelConfig::seed`]) in
//! separate ChaCha8 streams (split, initialisation, minibatch order,
//! training noise, validation noise), so a fit is a pure function of the
//! data and the config. The validation noise stream is restarted every
//! epoch: each epoch is scored on the same draws, and differences between
//! epochs are the model's, not the noise's. With a second thread each
//! epoch's validation runs beside the next epoch's training, to the same
//! bits (every tensor operation stays on one thread).
//!
//! Minibatches are gathered from the one in-memory [`Transitions`] by a
//! permutation of row indices, normalised on the fly; the dataset is never
//! copied.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::ModelConfig;
use super::elbo::{self, Batch, Latent};
use super::net::{self, Dims, Networks};
use super::normalise::Normaliser;
use super::{Error, LatentModel, Result};
use crate::dataset::{DatasetMeta, Transitions};
use crate::progress::{Progress, Task, interrupted};

/// Rows per forward pass of the validation metrics.
const EVAL_CHUNK: usize = 2048;

/// The ChaCha8 streams of one root seed.
mod stream {
    pub const SPLIT: u64 = 1;
    pub const INIT: u64 = 2;
    pub const ORDER: u64 = 3;
    pub const NOISE: u64 = 4;
    pub const VALIDATION: u64 = 5;
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// Means of the objective's terms over transitions, in nats per
/// transition, normalised units (Δ_n, r_n).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TermMeans {
    /// The objective: `state_ll + reward_weight·reward_ll − kl_weight·kl`.
    pub elbo: f64,
    /// E_q[log p(Δ_n|z)], the reconstruction term.
    pub state_ll: f64,
    /// E_q[log p(r_n|z)].
    pub reward_ll: f64,
    /// KL(q ‖ p).
    pub kl: f64,
}

/// Validation metrics of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValMetrics {
    /// The terms, averaged over `eval_samples` posterior samples.
    pub terms: TermMeans,
    /// log p(s'|s,a) in nats per transition, raw units of s': the
    /// importance-sampled estimate log (1/K) Σ_k p(s'|z_k) p(z_k|s,a) /
    /// q(z_k|s,a,s') with K = `eval_samples` draws from q (a lower bound
    /// that tightens as K grows; K = 1 is the ELBO's state part).
    pub log_likelihood: f64,
    /// Mean over rows and dimensions of (ŝ' − s')², raw units, with ŝ' the
    /// state plus the decoder's mean delta averaged over `eval_samples`
    /// draws of z from the prior (the model's one-step prediction; q is
    /// not used).
    pub next_obs_mse: f64,
    /// Mean of (r̂ − r)², raw units, r̂ as for `next_obs_mse`.
    pub reward_mse: f64,
}

/// The validation next-state MSE of two trivial predictors, raw units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// ŝ' = s.
    pub same_obs_mse: f64,
    /// ŝ' = s + the training split's mean delta.
    pub mean_delta_mse: f64,
}

/// What one epoch did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// 1-based.
    pub epoch: usize,
    /// Optimiser steps so far, over all epochs.
    pub steps: u64,
    /// Means over this epoch's minibatches (weighted by rows).
    pub train: TermMeans,
    /// `None` when `validation_fraction` is 0.
    pub val: Option<ValMetrics>,
    /// Wall-clock seconds of the epoch's training steps alone.
    pub train_seconds: f64,
    /// Wall-clock seconds of the epoch's validation.
    pub val_seconds: f64,
}

/// How the dataset was split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitSummary {
    pub train_episodes: usize,
    pub val_episodes: usize,
    pub train_rows: usize,
    pub val_rows: usize,
    /// The held-out episode ids, ascending.
    pub val_episode_ids: Vec<u32>,
}

/// The result of [`fit`].
#[derive(Debug, Clone)]
pub struct FitOutput {
    /// The best epoch's model (the last one without validation).
    pub model: LatentModel,
    pub epochs: Vec<EpochMetrics>,
    /// 1-based epoch whose weights `model` holds.
    pub best_epoch: usize,
    /// Whether early stopping ended the fit before `epochs`.
    pub stopped_early: bool,
    pub split: SplitSummary,
    /// `None` without validation.
    pub baselines: Option<Baselines>,
}

/// Splits the rows into training and validation by whole episodes: a
/// seeded shuffle of the episode ids, the first
/// round(fraction × episodes) (at least 1) held out.
pub(crate) fn split(
    data: &Transitions,
    fraction: f64,
    seed: u64,
) -> Result<(Vec<usize>, Vec<usize>, SplitSummary)> {
    let mut ids: Vec<u32> = data
        .episode
        .iter()
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut held = BTreeSet::new();
    if fraction > 0.0 {
        if ids.len() < 2 {
            return Err(Error::Data(format!(
                "a validation split of whole episodes needs at least 2 episodes, the dataset has {} (set `validation_fraction = 0` to fit without validation)",
                ids.len()
            )));
        }
        let n_val = ((fraction * ids.len() as f64).round() as usize).clamp(1, ids.len() - 1);
        ids.shuffle(&mut rng(seed, stream::SPLIT));
        held.extend(ids[..n_val].iter().copied());
    }
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (i, e) in data.episode.iter().enumerate() {
        if held.contains(e) {
            val.push(i);
        } else {
            train.push(i);
        }
    }
    let summary = SplitSummary {
        train_episodes: ids.len() - held.len(),
        val_episodes: held.len(),
        train_rows: train.len(),
        val_rows: val.len(),
        val_episode_ids: held.into_iter().collect(),
    };
    Ok((train, val, summary))
}

/// The rows `rows` of `data` as a normalised [`Batch`] on `device`.
pub(crate) fn gather(
    data: &Transitions,
    rows: &[usize],
    stats: &Normaliser,
    device: &Device,
) -> Batch {
    let (od, ad) = (data.obs_dim, data.act_dim);
    let n = rows.len();
    let mut obs_act = Vec::with_capacity(n * (od + ad));
    let mut delta = Vec::with_capacity(n * od);
    let mut reward = Vec::with_capacity(n);
    for &i in rows {
        let r = data.row(i);
        stats.push_obs_act(r.obs, r.action, &mut obs_act);
        stats.push_delta(r.obs, r.next_obs, &mut delta);
        reward.push(stats.reward(r.reward));
    }
    Batch {
        obs_act: elbo::matrix(obs_act, n, od + ad, device),
        delta: elbo::matrix(delta, n, od, device),
        reward: elbo::matrix(reward, n, 1, device),
    }
}

/// The training device: `flex` (or CUDA with the `gpu` feature) with
/// autodiff.
fn training_device() -> Device {
    super::inference_device().autodiff()
}

fn check_inputs(data: &Transitions, meta: &DatasetMeta, config: &ModelConfig) -> Result<()> {
    config.validate()?;
    if (data.obs_dim, data.act_dim) != (meta.obs_dim, meta.act_dim) {
        return Err(Error::Data(format!(
            "the transitions have obs_dim {} and act_dim {}, the dataset metadata says obs_dim {} and act_dim {}",
            data.obs_dim, data.act_dim, meta.obs_dim, meta.act_dim
        )));
    }
    if data.obs_dim == 0 {
        return Err(Error::Data("obs_dim is 0".into()));
    }
    let n = data.len();
    let consistent = data.obs.len() == n * data.obs_dim
        && data.next_obs.len() == n * data.obs_dim
        && data.action.len() == n * data.act_dim
        && data.reward.len() == n;
    if !consistent {
        return Err(Error::Data(
            "the columns of the transitions have inconsistent lengths".into(),
        ));
    }
    if n == 0 {
        return Err(Error::Data("the dataset has no transitions".into()));
    }
    Ok(())
}

/// Fits a latent model on `data` (described by `meta`) as `config` says,
/// reporting each epoch's terms to `progress`. The networks train on one
/// thread ([`super::on_one_thread`]).
pub fn fit(
    data: &Transitions,
    meta: &DatasetMeta,
    config: &ModelConfig,
    progress: &dyn Progress,
) -> Result<FitOutput> {
    // The caller's pool, before the fit's own pool of one hides it.
    let helper = super::second_thread(rayon::current_num_threads());
    super::on_one_thread(|| fit_on_this_thread(data, meta, config, progress, helper.as_ref()))
}

/// The training side of a fit, carried from epoch to epoch besides the
/// networks: their optimiser, the minibatch order and the training noise.
struct Training<'a> {
    data: &'a Transitions,
    stats: &'a Normaliser,
    config: &'a ModelConfig,
    dims: Dims,
    device: Device,
    optim: ModuleOptimizer,
    order: Vec<usize>,
    cursor: usize,
    order_rng: ChaCha8Rng,
    noise_rng: ChaCha8Rng,
    batch: usize,
    steps_per_epoch: usize,
    /// Optimiser steps so far, over all epochs.
    steps: u64,
}

/// An epoch trained, waiting for its validation.
struct Trained {
    epoch: usize,
    steps: u64,
    train: TermMeans,
    train_seconds: f64,
    snapshot: Networks,
}

impl Training<'_> {
    /// Epoch `epoch`'s training steps of `net`: the networks after them and
    /// the epoch's record; `None` if `stop` is raised first (the last
    /// epoch's validation ended the fit: this one is not kept).
    fn epoch(
        &mut self,
        mut net: Networks,
        epoch: usize,
        stop: &AtomicBool,
        task: &dyn Task,
    ) -> Result<Option<(Networks, Trained)>> {
        let (config, dims) = (self.config, self.dims);
        let t0 = Instant::now();
        let mut sums = [0f64; 4];
        let mut rows_seen = 0usize;
        for step in 0..self.steps_per_epoch {
            if interrupted() {
                return Err(Error::Interrupted);
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            if self.cursor == 0 {
                self.order.shuffle(&mut self.order_rng);
            }
            let end = (self.cursor + self.batch).min(self.order.len());
            let rows = &self.order[self.cursor..end];
            self.cursor = if end == self.order.len() { 0 } else { end };

            let b = gather(self.data, rows, self.stats, &self.device);
            let noise = elbo::draw_noise(config, rows.len(), &mut self.noise_rng);
            let noise = elbo::matrix(noise, rows.len(), dims.z_dim, &self.device);
            let pass = elbo::elbo(&net, &b, noise, config);
            let t = &pass.terms;
            let means = Tensor::cat(
                vec![
                    t.elbo.clone().detach().mean(),
                    t.state_ll.clone().detach().mean(),
                    t.reward_ll.clone().detach().mean(),
                    t.kl.clone().detach().mean(),
                ],
                0,
            );
            let loss = t.elbo.clone().mean().neg();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = self.optim.step(config.lr, net, grads);
            self.steps += 1;

            let means = net::read(means)?;
            if !means[0].is_finite() {
                return Err(Error::Diverged {
                    epoch,
                    step: self.steps,
                    value: means[0] as f64,
                });
            }
            for (s, m) in sums.iter_mut().zip(&means) {
                *s += *m as f64 * rows.len() as f64;
            }
            rows_seen += rows.len();
            if step % 50 == 49 {
                let r = rows_seen as f64;
                task.set_message(format!(
                    "epoch {epoch}/{}: step {}/{} elbo {:.3} recon {:.3} reward {:.3} kl {:.3}",
                    config.epochs,
                    step + 1,
                    self.steps_per_epoch,
                    sums[0] / r,
                    sums[1] / r,
                    sums[2] / r,
                    sums[3] / r
                ));
            }
        }
        let r = rows_seen.max(1) as f64;
        let trained = Trained {
            epoch,
            steps: self.steps,
            train: TermMeans {
                elbo: sums[0] / r,
                state_ll: sums[1] / r,
                reward_ll: sums[2] / r,
                kl: sums[3] / r,
            },
            train_seconds: t0.elapsed().as_secs_f64(),
            snapshot: net.valid(),
        };
        Ok(Some((net, trained)))
    }
}

/// Each epoch's validation runs beside the next epoch's training, on
/// `helper`'s thread if there is one (else first): the training never
/// reads the validation, which only picks the best epoch and may stop the
/// fit, so the fit has the same bits either way; an epoch trained past the
/// one that stops it is dropped.
fn fit_on_this_thread(
    data: &Transitions,
    meta: &DatasetMeta,
    config: &ModelConfig,
    progress: &dyn Progress,
    helper: Option<&rayon::ThreadPool>,
) -> Result<FitOutput> {
    check_inputs(data, meta, config)?;
    let (train_rows, val_rows, split) = split(data, config.validation_fraction, config.seed)?;
    if train_rows.is_empty() {
        return Err(Error::Data("no transitions left for training".into()));
    }
    let stats = Normaliser::from_rows(data, &train_rows);
    if !stats.fits(data.obs_dim, data.act_dim)
        || !stats
            .obs_mean
            .iter()
            .chain(&stats.act_mean)
            .chain(&stats.delta_mean)
            .chain(std::iter::once(&stats.reward_mean))
            .all(|x| x.is_finite())
    {
        return Err(Error::Data(
            "the training rows hold non-finite values (or values too large for float32 statistics)"
                .into(),
        ));
    }
    let dims = Dims::new(data.obs_dim, data.act_dim, config);
    let device = training_device();
    let baselines = (!val_rows.is_empty()).then(|| baselines(data, &val_rows, &stats));
    let batch = config.batch_size.min(train_rows.len());
    let mut net = Some(Networks::init(
        dims,
        &config.hidden,
        &mut rng(config.seed, stream::INIT),
        &device,
    ));
    let mut training = Training {
        data,
        stats: &stats,
        config,
        dims,
        device,
        optim: crate::optim::FusedAdam::of(config).init(),
        steps_per_epoch: config
            .steps_per_epoch
            .unwrap_or_else(|| train_rows.len().div_ceil(batch)),
        order: train_rows,
        cursor: 0,
        order_rng: rng(config.seed, stream::ORDER),
        noise_rng: rng(config.seed, stream::NOISE),
        batch,
        steps: 0,
    };

    let task = progress.task("fit", Some(config.epochs as u64));
    let mut epochs = Vec::new();
    let mut best: Option<(f64, usize, Networks)> = None;
    let mut since_best = 0usize;
    let mut stopped_early = false;
    // Validates an epoch trained, keeps it if it is the best so far;
    // whether it ends the fit (early stopping).
    let mut judge = |t: Trained| -> Result<bool> {
        let t1 = Instant::now();
        let val = if val_rows.is_empty() {
            None
        } else {
            Some(evaluate(&t.snapshot, data, &val_rows, &stats, config)?)
        };
        let val_seconds = t1.elapsed().as_secs_f64();
        let mut msg = format!(
            "epoch {}/{}: elbo {:.3} recon {:.3} reward {:.3} kl {:.3}",
            t.epoch, config.epochs, t.train.elbo, t.train.state_ll, t.train.reward_ll, t.train.kl
        );
        if let (Some(v), Some(b)) = (&val, &baselines) {
            msg += &format!(
                " | val elbo {:.3} loglik {:.3} mse {:.4} (s'=s {:.4}, s'=s+mean {:.4})",
                v.terms.elbo, v.log_likelihood, v.next_obs_mse, b.same_obs_mse, b.mean_delta_mse
            );
        }
        task.set_message(msg);
        task.inc(1);
        epochs.push(EpochMetrics {
            epoch: t.epoch,
            steps: t.steps,
            train: t.train,
            val,
            train_seconds: t.train_seconds,
            val_seconds,
        });
        match &val {
            None => best = Some((f64::NAN, t.epoch, t.snapshot)),
            Some(v) => {
                if best.as_ref().is_none_or(|(b, _, _)| v.terms.elbo > *b) {
                    best = Some((v.terms.elbo, t.epoch, t.snapshot));
                    since_best = 0;
                } else {
                    since_best += 1;
                    if config.early_stopping_patience > 0
                        && since_best >= config.early_stopping_patience
                    {
                        stopped_early = t.epoch < config.epochs;
                        return Ok(true);
                    }
                }
            }
        }
        Ok(false)
    };
    // Round e validates epoch e − 1 and trains epoch e; one more round
    // validates the last.
    let stop = AtomicBool::new(false);
    let mut trained = None;
    for epoch in 1..=config.epochs + 1 {
        // Moved, not cloned, into the training: Adam then updates
        // parameters no other handle shares.
        let current = net.take();
        let (stops, next) = super::both(
            helper,
            || -> Result<bool> {
                let stops = trained.take().map(&mut judge).transpose()? == Some(true);
                stop.store(stops, Ordering::Relaxed);
                Ok(stops)
            },
            || match current {
                Some(n) if epoch <= config.epochs => training.epoch(n, epoch, &stop, &*task),
                _ => Ok(None),
            },
        );
        // A stop comes before anything the dropped epoch met.
        if stops? {
            break;
        }
        match next? {
            Some((n, t)) => (net, trained) = (Some(n), Some(t)),
            None => break,
        }
    }
    task.finish();
    let (_, best_epoch, best_net) = best.ok_or_else(|| Error::Data("no epoch ran".into()))?;
    if !val_rows.is_empty() && best_epoch == config.epochs && config.epochs > 1 {
        tracing::warn!(
            "the validation ELBO was still rising at the last epoch ({}): a larger `epochs` may fit a better model",
            config.epochs
        );
    }
    let model = LatentModel::new(
        config.clone(),
        data.obs_dim,
        data.act_dim,
        meta.env.clone(),
        stats,
        best_net,
    );
    Ok(FitOutput {
        model,
        epochs,
        best_epoch,
        stopped_early,
        split,
        baselines,
    })
}

fn baselines(data: &Transitions, rows: &[usize], stats: &Normaliser) -> Baselines {
    let (mut same, mut mean, mut n) = (0f64, 0f64, 0f64);
    for &i in rows {
        let r = data.row(i);
        for d in 0..data.obs_dim {
            let delta = r.next_obs[d] as f64 - r.obs[d] as f64;
            same += delta * delta;
            let e = delta - stats.delta_mean[d] as f64;
            mean += e * e;
            n += 1.0;
        }
    }
    Baselines {
        same_obs_mse: same / n.max(1.0),
        mean_delta_mse: mean / n.max(1.0),
    }
}

/// The validation metrics of `net` (without autodiff) on `rows`.
pub(crate) fn evaluate(
    net: &Networks,
    data: &Transitions,
    rows: &[usize],
    stats: &Normaliser,
    config: &ModelConfig,
) -> Result<ValMetrics> {
    let device = super::inference_device();
    let net = net.clone().to_device(&device);
    let mut noise_rng = rng(config.seed, stream::VALIDATION);
    let k = config.eval_samples;
    let od = data.obs_dim;
    let z_dim = config.z_dim();
    let bounds = (config.log_std_min, config.log_std_max);
    let mut sums = [0f64; 4];
    let (mut loglik, mut sq_obs, mut sq_rew) = (0f64, 0f64, 0f64);
    for chunk in rows.chunks(EVAL_CHUNK) {
        let b = chunk.len();
        let batch = gather(data, chunk, stats, &device);
        let prior = elbo::prior(&net, batch.obs_act.clone(), config);
        let post_in = Tensor::cat(vec![batch.obs_act.clone(), batch.delta.clone()], 1);
        let posterior = Latent::from_head(net.posterior.forward(post_in, false), config);
        let mut log_w = vec![Vec::with_capacity(k); b];
        let mut pred_delta = vec![0f64; b * od];
        let mut pred_reward = vec![0f64; b];
        for _ in 0..k {
            let noise = elbo::draw_noise(config, b, &mut noise_rng);
            let z = posterior.rsample(elbo::matrix(noise, b, z_dim, &device));
            let t = elbo::terms_at(&net, &batch, &prior, &posterior, z.clone(), config);
            let w = t.state_ll.clone() + prior.log_prob(z.clone()) - posterior.log_prob(z);
            for (s, v) in sums.iter_mut().zip([t.elbo, t.state_ll, t.reward_ll, t.kl]) {
                *s += net::read(v)?.iter().map(|&x| x as f64).sum::<f64>();
            }
            for (lw, x) in log_w.iter_mut().zip(net::read(w)?) {
                lw.push(x as f64);
            }
            let noise = elbo::draw_noise(config, b, &mut noise_rng);
            let z = prior.rsample(elbo::matrix(noise, b, z_dim, &device));
            let dec = net.decoder.forward(z, bounds);
            for (p, x) in pred_delta.iter_mut().zip(net::read(dec.mean)?) {
                *p += x as f64;
            }
            for (p, x) in pred_reward.iter_mut().zip(net::read(dec.reward)?) {
                *p += x as f64;
            }
        }
        let ln_k = (k as f64).ln();
        for lw in &log_w {
            let m = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            loglik += m + lw.iter().map(|x| (x - m).exp()).sum::<f64>().ln() - ln_k;
        }
        for (j, &i) in chunk.iter().enumerate() {
            let r = data.row(i);
            for d in 0..od {
                let dn = pred_delta[j * od + d] / k as f64;
                let pred =
                    r.obs[d] as f64 + stats.delta_mean[d] as f64 + stats.delta_std[d] as f64 * dn;
                let e = pred - r.next_obs[d] as f64;
                sq_obs += e * e;
            }
            let pr = stats.reward_mean as f64 + stats.reward_std as f64 * pred_reward[j] / k as f64;
            let e = pr - r.reward as f64;
            sq_rew += e * e;
        }
    }
    let n = rows.len().max(1) as f64;
    let nk = n * k as f64;
    Ok(ValMetrics {
        terms: TermMeans {
            elbo: sums[0] / nk,
            state_ll: sums[1] / nk,
            reward_ll: sums[2] / nk,
            kl: sums[3] / nk,
        },
        log_likelihood: loglik / n - stats.log_delta_scale(),
        next_obs_mse: sq_obs / (n * od as f64),
        reward_mse: sq_rew / n,
    })
}
