//! Policies: what chooses an action in an environment. Either `random`
//! (uniform in the action box) or a policy directory ([`format`]) holding a
//! tanh-Gaussian MLP actor ([`actor`]), as `lvrep train` writes it. `collect`
//! and `evaluate` take a [`Policy`] built against the environment it will
//! act in ([`Target`]), so a policy for another observation or action size
//! is refused before any episode runs.

pub mod actor;
pub mod format;
pub mod online;
pub mod train;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use rand::{Rng, RngExt};

pub use actor::{Actor, Sampling};
pub use format::{PolicyConfig, PolicyFiles};

/// Errors of loading a policy. Every variant names the file or the policy.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `config.json` is missing a field, has a wrong value or an unknown
    /// version.
    #[error("{}: {msg}", path.display())]
    Config { path: PathBuf, msg: String },
    /// `actor.safetensors` does not decode or does not match the config.
    #[error("{}: {msg}", path.display())]
    Weights { path: PathBuf, msg: String },
    /// The policy does not fit the environment it is asked to act in.
    #[error("policy {policy}: {msg}")]
    Mismatch { policy: String, msg: String },
}

impl Error {
    /// True when the error is the input's fault (a missing, corrupt or
    /// mismatched policy) rather than the system's.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Io { source, .. } => crate::io::is_bad_input_kind(source.kind()),
            Error::Config { .. } | Error::Weights { .. } | Error::Mismatch { .. } => true,
        }
    }
}

/// Where a policy comes from, as a user names it: `random` or a directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PolicySource {
    Random,
    Dir(PathBuf),
}

/// The name that means the random policy.
pub const RANDOM: &str = "random";

impl FromStr for PolicySource {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "" => Err("the policy is empty (use `random` or a policy directory)".into()),
            RANDOM => Ok(PolicySource::Random),
            dir => Ok(PolicySource::Dir(PathBuf::from(dir))),
        }
    }
}

impl fmt::Display for PolicySource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicySource::Random => f.write_str(RANDOM),
            PolicySource::Dir(d) => write!(f, "{}", d.display()),
        }
    }
}

/// The environment a policy is asked to act in: its name, sizes and action
/// box (the caller fills it from `env::EnvSpec`).
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub env: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
}

#[derive(Debug, Clone)]
enum Kind {
    /// Uniform in `[low, high)` per dimension, float32.
    Random {
        low: Vec<f32>,
        high: Vec<f32>,
    },
    Actor(Box<Actor>),
}

/// A policy ready to act in one environment.
#[derive(Debug, Clone)]
pub struct Policy {
    kind: Kind,
    label: String,
    hash: Option<String>,
}

impl Policy {
    /// Loads `source` for `target`: the random policy over the target's
    /// box, or the policy directory, checked against the target's sizes and
    /// (when the config names one) its environment.
    pub fn load(source: &PolicySource, target: &Target) -> Result<Policy, Error> {
        match source {
            PolicySource::Random => Ok(Policy::random(target)),
            PolicySource::Dir(dir) => Policy::from_files(format::load(dir)?, target),
        }
    }

    /// The random policy over `target`'s action box.
    pub fn random(target: &Target) -> Policy {
        Policy {
            kind: Kind::Random {
                low: target.action_low.clone(),
                high: target.action_high.clone(),
            },
            label: RANDOM.to_string(),
            hash: None,
        }
    }

    /// A policy from a directory already read, checked against `target`.
    pub fn from_files(files: PolicyFiles, target: &Target) -> Result<Policy, Error> {
        let label = files.dir.display().to_string();
        let mismatch = |msg: String| Error::Mismatch {
            policy: label.clone(),
            msg,
        };
        let c = &files.config;
        if let Some(env) = &c.env
            && env != &target.env
        {
            return Err(mismatch(format!(
                "it was made for {env}, not {}",
                target.env
            )));
        }
        if c.obs_dim != target.obs_dim {
            return Err(mismatch(format!(
                "it takes observations of {} values, {} gives {}",
                c.obs_dim, target.env, target.obs_dim
            )));
        }
        if c.act_dim != target.act_dim {
            return Err(mismatch(format!(
                "it gives actions of {} values, {} takes {}",
                c.act_dim, target.env, target.act_dim
            )));
        }
        let actor = Actor::new(files.config, &files.tensors).map_err(|msg| Error::Weights {
            path: files.dir.join(format::WEIGHTS_FILE),
            msg,
        })?;
        Ok(Policy {
            kind: Kind::Actor(Box::new(actor)),
            label,
            hash: Some(files.hash),
        })
    }

    /// An actor built in memory (by `train`, for its evaluations), named
    /// `label`, with no content hash.
    pub fn from_actor(actor: Actor, label: &str) -> Policy {
        Policy {
            kind: Kind::Actor(Box::new(actor)),
            label: label.to_string(),
            hash: None,
        }
    }

    /// `random`, or the policy directory as given.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The content hash of the policy directory ([`format::content_hash`]);
    /// `None` for the random policy.
    pub fn hash(&self) -> Option<&str> {
        self.hash.as_deref()
    }

    pub fn is_random(&self) -> bool {
        matches!(self.kind, Kind::Random { .. })
    }

    /// The actor, for a policy loaded from a directory.
    pub fn actor(&self) -> Option<&Actor> {
        match &self.kind {
            Kind::Actor(a) => Some(a),
            Kind::Random { .. } => None,
        }
    }

    /// The action for `obs`, into `out`. The random policy draws `act_dim`
    /// uniform float32s from `rng` and ignores `sampling`; the actor draws
    /// only when `sampling` asks for it ([`Actor::act`]).
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &[f64],
        sampling: Sampling,
        rng: &mut R,
        out: &mut Vec<f32>,
    ) {
        match &self.kind {
            Kind::Random { low, high } => {
                out.clear();
                out.extend(low.iter().zip(high).map(|(&l, &h)| {
                    let u: f32 = rng.random();
                    // u in [0, 1): l + (h - l) * u can round up to h, which
                    // is still inside the (closed) box.
                    (l + (h - l) * u).min(h)
                }));
            }
            Kind::Actor(a) => a.act(obs, sampling, rng, out),
        }
    }
}

/// Where the policy of an upstream stage's output lies: the output
/// directory itself when it holds `config.json`, else its `policy/`.
pub fn policy_dir_in(output: &Path) -> PathBuf {
    if format::is_policy_dir(output) {
        output.to_path_buf()
    } else {
        output.join("policy")
    }
}

#[cfg(test)]
mod tests {
    use super::format::{Activation, Tensor, Tensors};
    use super::*;
    use rand::SeedableRng;

    fn target(env: &str, obs_dim: usize, act_dim: usize) -> Target {
        Target {
            env: env.into(),
            obs_dim,
            act_dim,
            action_low: vec![-0.4; act_dim],
            action_high: vec![0.4; act_dim],
        }
    }

    fn write_policy(dir: &Path, obs_dim: usize, act_dim: usize, env: Option<&str>) {
        let mut config = PolicyConfig::new(
            obs_dim,
            vec![8, 8],
            Activation::Relu,
            vec![-1.0; act_dim],
            vec![1.0; act_dim],
        );
        config.env = env.map(String::from);
        let tensors: Tensors = config
            .tensor_shapes()
            .into_iter()
            .map(|(n, shape)| {
                let len: usize = shape.iter().product();
                let data = (0..len).map(|i| ((i % 7) as f32 - 3.0) / 10.0).collect();
                (n, Tensor { shape, data })
            })
            .collect();
        format::save(dir, &config, &tensors).unwrap();
    }

    #[test]
    fn random_policy_is_uniform_in_the_box_and_seeded() {
        let p = Policy::load(&PolicySource::Random, &target("Hopper-v5", 11, 3)).unwrap();
        assert!(p.is_random());
        assert_eq!(p.hash(), None);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut out = Vec::new();
        let mut all = Vec::new();
        for _ in 0..2000 {
            p.act(&[0.0; 11], Sampling::DETERMINISTIC, &mut rng, &mut out);
            assert_eq!(out.len(), 3);
            all.extend_from_slice(&out);
        }
        assert!(all.iter().all(|a| (-0.4..=0.4).contains(a)));
        let mean = all.iter().map(|&a| f64::from(a)).sum::<f64>() / all.len() as f64;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!(all.iter().any(|&a| a > 0.35) && all.iter().any(|&a| a < -0.35));
    }

    #[test]
    fn a_policy_for_other_sizes_or_another_env_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p");
        write_policy(&p, 11, 3, Some("Hopper-v5"));
        let src = PolicySource::Dir(p.clone());
        let ok = Policy::load(&src, &target("Hopper-v5", 11, 3)).unwrap();
        assert_eq!(ok.hash().map(str::len), Some(64));
        assert_eq!(ok.label(), p.display().to_string());

        let err = Policy::load(&src, &target("Walker2d-v5", 11, 3)).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("it was made for Hopper-v5, not Walker2d-v5"),
            "{err}"
        );

        let q = dir.path().join("q");
        write_policy(&q, 11, 3, None);
        let src = PolicySource::Dir(q);
        let err = Policy::load(&src, &target("Walker2d-v5", 17, 6)).unwrap_err();
        assert!(
            err.to_string()
                .contains("it takes observations of 11 values, Walker2d-v5 gives 17"),
            "{err}"
        );
        let err = Policy::load(&src, &target("X", 11, 2)).unwrap_err();
        assert!(
            err.to_string()
                .contains("it gives actions of 3 values, X takes 2"),
            "{err}"
        );
        assert!(err.is_bad_input());
    }

    #[test]
    fn sources_parse_and_upstream_outputs_are_searched() {
        assert_eq!("random".parse::<PolicySource>(), Ok(PolicySource::Random));
        assert_eq!(
            "runs/p".parse::<PolicySource>(),
            Ok(PolicySource::Dir("runs/p".into()))
        );
        assert!("".parse::<PolicySource>().is_err());
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(policy_dir_in(dir.path()), dir.path().join("policy"));
        std::fs::write(dir.path().join("config.json"), "{}").unwrap();
        assert_eq!(policy_dir_in(dir.path()), dir.path());
    }
}
