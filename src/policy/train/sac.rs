//! One soft actor-critic update (twin critics, target critics, automatic
//! temperature), shared by `train`, whose critics read φ(s,a) and whose
//! targets carry the penalty b, and by `online` (and `train`'s plain
//! `sac`), whose critics read (s, a).
//! What the critics read is a [`CriticInput`]; everything else is the same
//! code. With an expectile critic (IQL's in-sample targets, [`Value`]) the
//! critics read the batch's own actions only.

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::nets::{ActorNet, Critics, LogAlpha, ValueNet};
use super::{Batch, Frame, Result, normals, scalar};
use crate::model::elbo::matrix;
use crate::optim::FusedAdam;

/// What the critics read of (s, a); `Sync`, so that an update may encode
/// on its second thread.
pub trait CriticInput: Sync {
    /// The critic input and r̂ of (obs, raw action), `[B, in]` and `[B, 1]`;
    /// random draws (Monte Carlo features) come from `rng`.
    fn encode(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        rng: &mut ChaCha8Rng,
    ) -> (Tensor<2>, Tensor<2>);

    /// b `[B, 1]` of an encoded input.
    fn penalty(&self, x: Tensor<2>) -> Tensor<2>;
}

/// The critics' input of plain SAC, [s, a] (actions raw): s normalised
/// by the frame when one is given (`train`, whose data gives the
/// statistics), raw otherwise (`online`, which has none when it starts).
pub(crate) struct StateAction(pub Option<Frame>);

impl CriticInput for StateAction {
    fn encode(&self, obs: Tensor<2>, act: Tensor<2>, _: &mut ChaCha8Rng) -> (Tensor<2>, Tensor<2>) {
        let rows = obs.dims()[0];
        let device = obs.device();
        let obs = match &self.0 {
            Some(frame) => frame.norm(obs),
            None => obs,
        };
        (
            Tensor::cat(vec![obs, act], 1),
            Tensor::zeros([rows, 1], &device),
        )
    }

    fn penalty(&self, x: Tensor<2>) -> Tensor<2> {
        Tensor::zeros([x.dims()[0], 1], &x.device())
    }
}

/// The numbers of one update.
#[derive(Debug, Clone, Copy)]
pub struct Hyper {
    pub gamma: f64,
    pub tau: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub alpha_lr: f64,
    pub target_entropy: f64,
    /// How b enters: y = r + `reward_b`·b(s,a) + γ(1−d)(min Q̄(s',a') +
    /// `next_b`·b(s',a') − α log π(a'|s')), and the actor minimises
    /// α log π − Q + `actor_b`·b(s,π(s)). The penalised bootstrap of `train`
    /// is (−β, −β, β); plain SAC is all zeros (b is then only logged).
    pub reward_b: f64,
    pub next_b: f64,
    pub actor_b: f64,
    /// Above 0, TD3+BC's form of the actor's loss: the terms above divided
    /// by the batch's mean |min Q| (no gradient), plus `bc_weight`·mean
    /// (ã − a)² in `[-1, 1]` units, a the batch's action.
    pub bc_weight: f64,
    /// Whether this update also steps the actor and the temperature
    /// (`train`'s `actor_every` skips some).
    pub update_actor: bool,
    /// TD3's target policy smoothing: the std and the clip of the noise
    /// added to a′ in `[-1, 1]` units (std 0: none).
    pub target_noise: f64,
    pub target_noise_clip: f64,
    /// Whether the actor's Q is Q₁ alone (TD3's), not min(Q₁, Q₂).
    pub actor_q1: bool,
    /// Above 0, the actor minimises α log π + mean wᵢ (ãᵢ − aᵢ)² instead
    /// (`train`'s `awr_temperature`, [`advantage_weights`] with
    /// `awr_max_weight`); `actor_b` and `bc_weight` are then unused.
    pub awr_temperature: f64,
    pub awr_max_weight: f64,
    /// With a [`Value`] in the learner: its expectile (`train`'s
    /// `value_expectile`).
    pub value_expectile: f64,
    /// With a [`Value`]: the weight λ of the actor's next action in the
    /// targets, (1−λ) V(s′) + λ (SAC's target) (`train`'s
    /// `policy_target_weight`).
    pub policy_target_weight: f64,
    /// `train`'s `policy_target_gate`: λ scaled per row by min(1, d̄/dᵢ)
    /// of the twin target critics' disagreement (see [`Sac::next_value`]).
    pub policy_target_gate: bool,
}

impl Hyper {
    /// `train`'s numbers of config `c` for actions of `act_dim`
    /// dimensions; `bootstrap`: the penalised bootstrap's β (else none).
    pub fn of(c: &super::TrainConfig, act_dim: usize, bootstrap: bool) -> Hyper {
        let beta = if bootstrap { c.penalty_weight } else { 0.0 };
        Hyper {
            gamma: c.gamma,
            tau: c.tau,
            actor_lr: c.actor_lr,
            critic_lr: c.critic_lr,
            alpha_lr: c.alpha_lr,
            target_entropy: c.target_entropy.unwrap_or(-(act_dim as f64)),
            reward_b: -beta,
            next_b: -beta,
            actor_b: beta,
            bc_weight: c.bc_weight,
            update_actor: true,
            target_noise: c.target_noise,
            target_noise_clip: c.target_noise_clip,
            actor_q1: c.actor_q1,
            awr_temperature: c.awr_temperature,
            awr_max_weight: c.awr_max_weight,
            value_expectile: c.value_expectile,
            policy_target_weight: c.policy_target_weight,
            policy_target_gate: c.policy_target_gate,
        }
    }

    /// These numbers at step `s` (from 1) of `train`: the actor is updated
    /// at steps 1, 1 + `actor_every`, ….
    pub fn at(&self, s: u64, c: &super::TrainConfig) -> Hyper {
        Hyper {
            update_actor: (s - 1).is_multiple_of(c.actor_every),
            ..*self
        }
    }
}

/// wᵢ = min(exp(τ (Aᵢ − mean A) / sd(A)), `max`) of advantages `adv`
/// `[B, 1]`: the advantages standardised over the batch (sd floored at
/// 1e-6, so that equal advantages weigh 1 each), no gradient.
pub(crate) fn advantage_weights(adv: Tensor<2>, temperature: f64, max: f64) -> Result<Tensor<2>> {
    let (var, mean) = adv.clone().var_mean(0);
    let sd = scalar(var.sqrt().reshape([1]))?.max(1e-6);
    Ok(((adv - mean) * (temperature / sd))
        .exp()
        .clamp_max(max)
        .detach())
}

/// IQL's expectile loss mean |τ − 1(u < 0)| u² of residuals u `[B, 1]`
/// (target − V): above τ = ½ it weighs the residuals above V more, so that
/// V tends to an upper expectile of the targets.
pub(crate) fn expectile_loss(u: Tensor<2>, tau: f64) -> Tensor<1> {
    let below = u.clone().lower_elem(0.0).float();
    ((below * (1.0 - 2.0 * tau) + tau) * u.square()).mean()
}

/// (Σw)² / (B Σw²) of weights `w` `[B, 1]`: the share of the batch's rows
/// they effectively keep, 1 for equal weights, 1/B for one row alone.
pub(crate) fn effective_share(w: Tensor<2>) -> Result<f64> {
    let rows = w.dims()[0] as f64;
    let sum = scalar(w.clone().sum())?;
    let squares = scalar(w.square().sum())?;
    Ok(sum * sum / (rows * squares))
}

/// TD3's target policy smoothing of actions `a` in `[-1, 1]` units with
/// standard normals `eps`: clip(a + clip(std·ε, ±clip), ±1).
pub(crate) fn smoothed(a: Tensor<2>, eps: Tensor<2>, std: f64, clip: f64) -> Tensor<2> {
    (a + (eps * std).clamp(-clip, clip)).clamp(-1.0, 1.0)
}

/// The means of one update: critic loss (per critic), actor loss, α after
/// the update, mean Q₁ of the batch, mean b at the batch's and at the
/// policy's actions (NaN with the expectile critic under the
/// advantage-weighted actor, where nothing reads a policy action),
/// and with the advantage-weighted actor the share of the batch's rows
/// its weights effectively keep ([`effective_share`]; NaN without).
pub type Losses = [f64; 7];

/// IQL's state-value critic: V(s) fitted by [`expectile_loss`] to
/// min Q̄(s, a) of the target critics at the batch's own actions. With it
/// the critics' targets are y = r + `reward_b`·b(s,a) + γ(1−d) V(s′)
/// (`next_b` unused) and the advantage-weighted actor's baseline is V(s),
/// so that no critic reads a policy action; the Q-term actor still reads
/// Q (and b) at π(s).
pub struct Value {
    pub net: ValueNet,
    pub opt: ModuleOptimizer,
}

impl Value {
    /// One expectile step of V(s) (`obs_n`, normalised) towards min Q̄ of
    /// the `target` critics at the batch's own actions (input `x`, `r_hat`);
    /// returns that min Q̄, for the weighted actor's advantage.
    fn step(
        &mut self,
        target: &Critics,
        x: Tensor<2>,
        r_hat: Tensor<2>,
        obs_n: Tensor<2>,
        hp: &Hyper,
    ) -> Tensor<2> {
        let q = target.min(x, r_hat).detach();
        let u = q.clone() - self.net.forward(obs_n);
        let loss = expectile_loss(u, hp.value_expectile);
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        self.net = self.opt.step(hp.critic_lr, self.net.clone(), grads);
        q
    }
}

/// What the actor's loss reads besides the policy's draw at s, computed
/// beside the critics' step.
// One a step, moved once: its size does not matter.
#[allow(clippy::large_enum_variant)]
enum Reads {
    /// The policy's actions encoded: the critic input, r̂ and b.
    Encoded(Tensor<2>, Tensor<2>, Tensor<2>),
    /// IQL's advantage terms min Q̄(s,a) and V(s), when the weighted actor
    /// under the expectile critic reads no policy action.
    Value(Tensor<2>, Tensor<2>),
}

/// The learner's state besides the actor: critics, their targets, log α and
/// the three Adam optimisers; the expectile critic, if any.
pub struct Sac {
    pub critics: Critics,
    pub target: Critics,
    pub log_alpha: LogAlpha,
    pub actor_opt: ModuleOptimizer,
    pub critic_opt: ModuleOptimizer,
    pub alpha_opt: ModuleOptimizer,
    pub value: Option<Value>,
    /// The second thread of [`crate::model::both`], if any (the same bits
    /// with or without).
    helper: Option<rayon::ThreadPool>,
    /// The last update's [`Losses`]; an update that skips the actor reports
    /// the actor's numbers from the last one that did not.
    last: Losses,
}

impl Sac {
    pub fn new(critics: Critics, init_temperature: f64, device: &Device) -> Sac {
        Sac {
            target: critics.frozen(),
            critics,
            log_alpha: LogAlpha::new(init_temperature, device),
            actor_opt: FusedAdam::default().init(),
            critic_opt: FusedAdam::default().init(),
            alpha_opt: FusedAdam::default().init(),
            value: None,
            helper: None,
            last: [f64::NAN; 7],
        }
    }

    /// This learner with the expectile critic `net` (its own Adam).
    pub fn with_value(self, net: ValueNet) -> Sac {
        Sac {
            value: Some(Value {
                net,
                opt: FusedAdam::default().init(),
            }),
            ..self
        }
    }

    /// This learner with a second thread for each update when `threads`
    /// (the caller's pool size) gives one ([`crate::model::second_thread`]).
    pub fn on_threads(self, threads: usize) -> Sac {
        Sac {
            helper: crate::model::second_thread(threads),
            ..self
        }
    }

    /// v of the critics' targets y = r − β b(s,a) + γ(1−d) v, no
    /// gradient, at next states `next_obs` (raw): V(s′) of the expectile
    /// critic; SAC's value of π's a′ at s′ (the target critics, b and the
    /// entropy term: min Q̄(s′,a′) − β b(s′,a′) − α log π(a′|s′)) without
    /// one; with one and `policy_target_weight` λ > 0, (1−λ) V(s′) + λ
    /// times SAC's, λ per row λ·min(1, d̄/dᵢ) where `data_spread` is d̄
    /// (the target critics' mean |Q̄₁ − Q̄₂| at the data's (s, a)) and dᵢ
    /// the same at (s′ᵢ, a′ᵢ). SAC's draws its noise from `noise`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn next_value(
        &self,
        actor: &ActorNet,
        frame: &Frame,
        next_obs: Tensor<2>,
        ad: usize,
        input: &impl CriticInput,
        hp: &Hyper,
        data_spread: Option<f64>,
        noise: &mut ChaCha8Rng,
        device: &Device,
    ) -> Tensor<2> {
        let rows = next_obs.dims()[0];
        let policy_value = |noise: &mut ChaCha8Rng| {
            let alpha = self.log_alpha.value.val().exp().detach().reshape([1, 1]);
            let e = matrix(normals(noise, rows * ad), rows, ad, device);
            let next = actor.sample(frame.norm(next_obs.clone()), e);
            let (mut next_a, next_logp) = (next.action.detach(), next.log_prob.detach());
            if hp.target_noise > 0.0 {
                let eps = matrix(normals(noise, rows * ad), rows, ad, device);
                next_a = smoothed(next_a, eps, hp.target_noise, hp.target_noise_clip);
            }
            let (x_n, r_n) = input.encode(next_obs.clone(), frame.raw(next_a), noise);
            let (x_n, r_n) = (x_n.detach(), r_n.detach());
            let (q1, q2) = self.target.forward(x_n.clone(), r_n);
            // The gate min(1, d̄/dᵢ), only where there is a d̄.
            let gate = data_spread.map(|d_data| {
                ((q1.clone() - q2.clone()).abs().clamp_min(1e-12).recip() * d_data).clamp_max(1.0)
            });
            let v = q1.min_pair(q2) - alpha * next_logp;
            let v = if hp.next_b == 0.0 {
                v
            } else {
                v + input.penalty(x_n) * hp.next_b
            };
            (v, gate)
        };
        let Some(value) = &self.value else {
            return policy_value(noise).0;
        };
        let v = value.net.forward(frame.norm(next_obs.clone())).detach();
        match hp.policy_target_weight {
            w if w > 0.0 => match policy_value(noise) {
                (q, None) => v * (1.0 - w) + q * w,
                (q, Some(gate)) => v.clone() + (q - v) * (gate * w),
            },
            _ => v,
        }
    }

    /// One update of the critics, the actor and α on `b`, then the targets.
    /// The policy noise and the input's draws come from `noise`, in a fixed
    /// order, so the same generator state gives the same update.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn update(
        &mut self,
        actor: &mut ActorNet,
        frame: &Frame,
        b: Batch,
        input: &impl CriticInput,
        hp: &Hyper,
        noise: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Losses> {
        let rows = b.obs.dims()[0];
        let ad = b.act.dims()[1];
        let alpha = self.log_alpha.value.val().exp().detach().reshape([1, 1]);

        let logged = b.act.clone();
        let mut encoded = b.encoded;
        let mut encode_data = |noise: &mut ChaCha8Rng| match encoded.take() {
            Some([x, r_hat, b_data]) => (x, r_hat, b_data),
            None => {
                let (x, r_hat) = input.encode(b.obs.clone(), b.act.clone(), noise);
                let (x, r_hat) = (x.detach(), r_hat.detach());
                let b_data = input.penalty(x.clone()).detach();
                (x, r_hat, b_data)
            }
        };
        // The gate's d̄ reads the data's input first; without the gate the
        // data's draws follow the next action's, as they always have.
        let early = hp.policy_target_gate.then(|| encode_data(noise));
        let data_spread = match &early {
            Some((x, r_hat, _)) => {
                let (q1, q2) = self.target.forward(x.clone(), r_hat.clone());
                Some(scalar((q1 - q2).abs().mean())?)
            }
            None => None,
        };
        let v = self.next_value(
            actor,
            frame,
            b.next_obs,
            ad,
            input,
            hp,
            data_spread,
            noise,
            device,
        );
        let (x, r_hat, b_data) = match early {
            Some(data) => data,
            None => encode_data(noise),
        };
        let mut reward = b.reward;
        if hp.reward_b != 0.0 {
            reward = reward + b_data.clone() * hp.reward_b;
        }
        let y = (reward + b.not_done * v * hp.gamma).detach();

        // Two rounds, each of two parts that read nothing the other
        // changes, the second part on the helper thread if there is one:
        // the critics' step beside the policy's draw at s, then the actor's
        // step beside the expectile critic's. The weighted actor reads V's
        // new advantage, and an update without the actor has no second
        // round: V's step then joins the first.
        let obs_n = frame.norm(b.obs.clone());
        let weighted = hp.awr_temperature > 0.0;
        let data_input = weighted.then(|| (x.clone(), r_hat.clone()));
        let mut value_input = self.value.is_some().then(|| (x.clone(), r_hat.clone()));
        let value_first = weighted || !hp.update_actor;
        let actor_ref = &*actor;
        let (critic_step, policy) = crate::model::both(
            self.helper.as_ref(),
            || -> Result<(f64, f64)> {
                let (q1, q2) = self.critics.forward(x, r_hat);
                let q_mean = scalar(q1.clone().detach().mean())?;
                let critic_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
                let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
                let critic_l = scalar(critic_loss.detach())? / 2.0;
                self.critics = self
                    .critic_opt
                    .step(hp.critic_lr, self.critics.clone(), grads);
                Ok((q_mean, critic_l))
            },
            || {
                let q_bar = match (self.value.as_mut(), value_first) {
                    (Some(value), true) => value_input
                        .take()
                        .map(|(x, r_hat)| value.step(&self.target, x, r_hat, obs_n.clone(), hp)),
                    _ => None,
                };
                hp.update_actor.then(|| {
                    let e = matrix(normals(noise, rows * ad), rows, ad, device);
                    let draw = actor_ref.sample(obs_n.clone(), e);
                    let reads = match (self.value.as_ref(), q_bar) {
                        (Some(value), Some(q_bar)) if weighted => {
                            Reads::Value(q_bar, value.net.forward(obs_n.clone()))
                        }
                        _ => {
                            // Detached for the weighted actor, which takes
                            // no gradient through Q.
                            let a = draw.action.clone();
                            let a = if weighted { a.detach() } else { a };
                            let (x_pi, r_pi) = input.encode(b.obs, frame.raw(a), noise);
                            let b_pi = input.penalty(x_pi.clone());
                            Reads::Encoded(x_pi, r_pi, b_pi)
                        }
                    };
                    (draw, reads)
                })
            },
        );
        let (q_mean, critic_l) = critic_step?;

        // Actor and temperature, unless this update skips them.
        let (actor_step, ()) = crate::model::both(
            self.helper.as_ref().filter(|_| value_input.is_some()),
            || -> Result<[f64; 4]> {
                let Some((draw, reads)) = policy else {
                    let [_, actor_l, alpha_v, _, _, b_pi, share] = self.last;
                    return Ok([actor_l, alpha_v, b_pi, share]);
                };
                let frozen = self.critics.frozen();
                let q = |x: Tensor<2>, r: Tensor<2>| {
                    if hp.actor_q1 {
                        frozen.first(x, r)
                    } else {
                        frozen.min(x, r)
                    }
                };
                // The weighted behaviour term of an advantage (no gradient
                // through Q).
                let weighted_loss = |q_data: Tensor<2>, baseline: Tensor<2>| -> Result<_> {
                    let adv = (q_data - baseline).detach();
                    let w = advantage_weights(adv, hp.awr_temperature, hp.awr_max_weight)?;
                    let share = effective_share(w.clone())?;
                    let bc = (draw.action.clone() - frame.unit(logged.clone()))
                        .square()
                        .mean_dim(1);
                    let loss = (alpha.clone() * draw.log_prob.clone()).mean() + (w * bc).mean();
                    Ok((loss, share))
                };
                let (actor_loss, b_pi, share) = match (reads, data_input) {
                    // IQL's advantage min Q̄(s,a) − V(s).
                    (Reads::Value(q_data, baseline), _) => {
                        let (loss, share) = weighted_loss(q_data, baseline)?;
                        (loss, None, share)
                    }
                    // The advantage Q(s,a) − Q(s,π(s)).
                    (Reads::Encoded(x_pi, r_pi, b_pi), Some((x, r_hat))) => {
                        let (loss, share) = weighted_loss(q(x, r_hat), q(x_pi, r_pi))?;
                        (loss, Some(b_pi), share)
                    }
                    (Reads::Encoded(x_pi, r_pi, b_pi), None) => {
                        let q_pi = q(x_pi, r_pi);
                        let mut actor_loss = alpha.clone() * draw.log_prob.clone() - q_pi.clone();
                        if hp.actor_b != 0.0 {
                            actor_loss = actor_loss + b_pi.clone() * hp.actor_b;
                        }
                        let mut actor_loss = actor_loss.mean();
                        if hp.bc_weight > 0.0 {
                            let scale = 1.0 / scalar(q_pi.detach().abs().mean())?.max(1e-6);
                            let bc = (draw.action.clone() - frame.unit(logged)).square().mean();
                            actor_loss = actor_loss * scale + bc * hp.bc_weight;
                        }
                        (actor_loss, Some(b_pi), f64::NAN)
                    }
                };
                let grads = GradientsParams::from_grads(actor_loss.backward(), &*actor);
                let actor_l = scalar(actor_loss.detach())?;
                *actor = self.actor_opt.step(hp.actor_lr, actor.clone(), grads);

                let logp = draw.log_prob.detach();
                let alpha_loss = (self.log_alpha.value.val().reshape([1, 1])
                    * (logp + hp.target_entropy))
                    .mean()
                    .neg();
                let grads = GradientsParams::from_grads(alpha_loss.backward(), &self.log_alpha);
                self.log_alpha = self
                    .alpha_opt
                    .step(hp.alpha_lr, self.log_alpha.clone(), grads);
                Ok([
                    actor_l,
                    scalar(self.log_alpha.value.val().exp().detach())?,
                    match b_pi {
                        Some(b_pi) => scalar(b_pi.detach().mean())?,
                        None => f64::NAN,
                    },
                    share,
                ])
            },
            || {
                if let (Some(value), Some((x, r_hat))) = (self.value.as_mut(), value_input) {
                    value.step(&self.target, x, r_hat, obs_n, hp);
                }
            },
        );
        let [actor_l, alpha_v, b_pi, share] = actor_step?;

        self.target = self.target.clone().soft_update(&self.critics, hp.tau);
        self.last = [
            critic_l,
            actor_l,
            alpha_v,
            q_mean,
            scalar(b_data.mean())?,
            b_pi,
            share,
        ];
        Ok(self.last)
    }
}
