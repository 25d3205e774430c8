//! The tanh-Gaussian MLP actor of SAC, forward pass only: an MLP trunk on
//! the normalised observation, a mean head and a log-std head, `tanh`, and
//! a scaling into the action box. Matrix-vector products go through faer,
//! always sequential (`Par::Seq`), so an action does not depend on how many
//! threads the process has.
//!
//! `log_std` is clamped to `[LOG_STD_MIN, LOG_STD_MAX]` = `[-20, 2]`, the
//! bounds of the SAC reference implementations (rlkit, CleanRL, CORL), so
//! a sampled action never uses a degenerate or exploding scale.

use faer::col::{ColMut, ColRef};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::format::{PolicyConfig, Tensor, Tensors};

/// Lower clamp of the log-std head (SAC's).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the log-std head (SAC's).
pub const LOG_STD_MAX: f32 = 2.0;

/// One affine layer `y = W x + b`, `W` of shape `[out, in]`.
#[derive(Debug, Clone)]
struct Linear {
    w: Mat<f32>,
    b: Vec<f32>,
}

impl Linear {
    /// From PyTorch's row-major `[out, in]` weight and `[out]` bias.
    fn new(weight: &Tensor, bias: &Tensor) -> Linear {
        let (out, inp) = (weight.shape[0], weight.shape[1]);
        Linear {
            w: Mat::from_fn(out, inp, |i, j| weight.data[i * inp + j]),
            b: bias.data.clone(),
        }
    }

    fn apply(&self, x: &[f32], y: &mut Vec<f32>) {
        y.clear();
        y.resize(self.b.len(), 0.0);
        matmul(
            ColMut::from_slice_mut(y),
            Accum::Replace,
            self.w.as_ref(),
            ColRef::from_slice(x),
            1.0f32,
            Par::Seq,
        );
        for (v, b) in y.iter_mut().zip(&self.b) {
            *v += b;
        }
    }
}

/// How an action is drawn from the policy.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sampling {
    /// Sample `tanh(mean + std * eps)` instead of taking `tanh(mean)`.
    pub stochastic: bool,
    /// Standard deviation of Gaussian noise added to the `tanh` output (in
    /// the normalised `[-1, 1]` action units, so it means the same for any
    /// action box), clipped back into `[-1, 1]`. 0 adds none.
    pub noise: f32,
}

impl Sampling {
    /// The deterministic action `tanh(mean)`, what `evaluate` uses.
    pub const DETERMINISTIC: Sampling = Sampling {
        stochastic: false,
        noise: 0.0,
    };

    /// Whether an action draws from the RNG.
    pub fn draws(&self) -> bool {
        self.stochastic || self.noise > 0.0
    }
}

/// The two heads' output for one observation, before `tanh`.
#[derive(Debug, Clone, PartialEq)]
pub struct Heads {
    pub mean: Vec<f32>,
    /// Clamped to `[LOG_STD_MIN, LOG_STD_MAX]`.
    pub log_std: Vec<f32>,
}

/// The actor network with its normalisation and action box.
#[derive(Debug, Clone)]
pub struct Actor {
    config: PolicyConfig,
    trunk: Vec<Linear>,
    mean: Linear,
    log_std: Linear,
    /// `(high - low) / 2` and `(high + low) / 2` per action dimension.
    scale: Vec<f32>,
    offset: Vec<f32>,
}

impl Actor {
    /// Builds the actor from a validated config and the tensors that
    /// [`super::format::decode_weights`] checked against it.
    pub fn new(config: PolicyConfig, tensors: &Tensors) -> Result<Actor, String> {
        let get = |name: String| {
            tensors
                .get(&name)
                .ok_or_else(|| format!("tensor `{name}` is missing"))
        };
        let expected = config.tensor_shapes();
        for (name, shape) in &expected {
            let t = get(name.clone())?;
            if &t.shape != shape || t.data.len() != shape.iter().product::<usize>() {
                return Err(format!(
                    "tensor `{name}` has shape {:?}, expected {shape:?}",
                    t.shape
                ));
            }
        }
        let layer = |prefix: &str| -> Result<Linear, String> {
            Ok(Linear::new(
                get(format!("{prefix}.weight"))?,
                get(format!("{prefix}.bias"))?,
            ))
        };
        let trunk = (0..config.hidden.len())
            .map(|i| layer(&format!("trunk.{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let scale = (0..config.act_dim)
            .map(|i| (config.action_high[i] - config.action_low[i]) / 2.0)
            .collect();
        let offset = (0..config.act_dim)
            .map(|i| (config.action_high[i] + config.action_low[i]) / 2.0)
            .collect();
        Ok(Actor {
            mean: layer("mean")?,
            log_std: layer("log_std")?,
            trunk,
            scale,
            offset,
            config,
        })
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The heads for one (raw, unnormalised) observation of `obs_dim` values.
    pub fn heads(&self, obs: &[f64]) -> Heads {
        let c = &self.config;
        let mut h: Vec<f32> = obs
            .iter()
            .zip(c.obs_mean.iter().zip(&c.obs_std))
            .map(|(&o, (&m, &s))| (o as f32 - m) / s)
            .collect();
        let mut next = Vec::new();
        for layer in &self.trunk {
            layer.apply(&h, &mut next);
            for v in &mut next {
                *v = c.activation.apply(*v);
            }
            std::mem::swap(&mut h, &mut next);
        }
        let mut mean = Vec::new();
        let mut log_std = Vec::new();
        self.mean.apply(&h, &mut mean);
        self.log_std.apply(&h, &mut log_std);
        for v in &mut log_std {
            *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
        Heads { mean, log_std }
    }

    /// The action for `obs`, written into `out` (`act_dim` values in the
    /// action box). Draws from `rng` only when `sampling` says so: first
    /// `act_dim` standard normals for the stochastic sample, then `act_dim`
    /// for the noise.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &[f64],
        sampling: Sampling,
        rng: &mut R,
        out: &mut Vec<f32>,
    ) {
        let Heads { mean, log_std } = self.heads(obs);
        out.clear();
        out.extend(mean.iter().zip(&log_std).map(|(&m, &ls)| {
            if sampling.stochastic {
                let eps: f32 = StandardNormal.sample(rng);
                (m + ls.exp() * eps).tanh()
            } else {
                m.tanh()
            }
        }));
        if sampling.noise > 0.0 {
            for u in out.iter_mut() {
                let eps: f32 = StandardNormal.sample(rng);
                *u = (*u + sampling.noise * eps).clamp(-1.0, 1.0);
            }
        }
        for ((u, s), o) in out.iter_mut().zip(&self.scale).zip(&self.offset) {
            *u = *u * s + o;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::format::Activation;
    use rand::SeedableRng;

    /// A 2-in, 2-hidden, 1-out actor with weights small enough to follow by
    /// hand.
    fn hand_made(activation: Activation) -> Actor {
        let mut config = PolicyConfig::new(2, vec![2], activation, vec![-2.0], vec![4.0]);
        config.obs_mean = vec![1.0, 0.0];
        config.obs_std = vec![2.0, 0.5];
        let t = |shape: Vec<usize>, data: Vec<f32>| Tensor { shape, data };
        let tensors = Tensors::from([
            (
                "trunk.0.weight".into(),
                t(vec![2, 2], vec![1.0, 2.0, -1.0, 0.5]),
            ),
            ("trunk.0.bias".into(), t(vec![2], vec![0.0, -3.0])),
            ("mean.weight".into(), t(vec![1, 2], vec![0.5, -0.25])),
            ("mean.bias".into(), t(vec![1], vec![0.125])),
            ("log_std.weight".into(), t(vec![1, 2], vec![100.0, 0.0])),
            ("log_std.bias".into(), t(vec![1], vec![0.0])),
        ]);
        Actor::new(config, &tensors).unwrap()
    }

    #[test]
    fn forward_pass_follows_the_documented_formula() {
        let a = hand_made(Activation::Relu);
        // obs (3, 1) -> normalised (1, 2); trunk: [1 + 4, -1 + 1 - 3] = [5, -3]
        // -> relu [5, 0]; mean = 2.5 + 0.125; log_std = 500 clamped to 2.
        let h = a.heads(&[3.0, 1.0]);
        assert_eq!(h.mean, [2.625]);
        assert_eq!(h.log_std, [LOG_STD_MAX]);
        let mut out = Vec::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        a.act(&[3.0, 1.0], Sampling::DETERMINISTIC, &mut rng, &mut out);
        assert_eq!(out, [2.625f32.tanh() * 3.0 + 1.0]);

        let t = hand_made(Activation::Tanh);
        let h = t.heads(&[3.0, 1.0]);
        let want = 0.5 * 5f32.tanh() - 0.25 * (-3f32).tanh() + 0.125;
        assert!((h.mean[0] - want).abs() < 1e-6, "{h:?} vs {want}");
    }

    #[test]
    fn sampling_stays_in_the_box_and_is_seeded() {
        let a = hand_made(Activation::Relu);
        let s = Sampling {
            stochastic: true,
            noise: 0.5,
        };
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut out = Vec::new();
            (0..200)
                .map(|i| {
                    a.act(&[i as f64 / 50.0 - 2.0, 0.3], s, &mut rng, &mut out);
                    out[0]
                })
                .collect::<Vec<f32>>()
        };
        let x = draw(1);
        assert_eq!(x, draw(1));
        assert_ne!(x, draw(2));
        assert!(x.iter().all(|v| (-2.0..=4.0).contains(v)), "{x:?}");
        // The deterministic action draws nothing and ignores the RNG.
        let mut out = Vec::new();
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        a.act(&[0.1, 0.2], Sampling::DETERMINISTIC, &mut r1, &mut out);
        let first = out.clone();
        a.act(&[0.1, 0.2], Sampling::DETERMINISTIC, &mut r2, &mut out);
        assert_eq!(first, out);
    }
}
