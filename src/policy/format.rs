//! The policy directory: the one on-disk form of a policy, written by
//! `lvrep train` (and by `tests/python/make_policy.py`), read by `collect`
//! and `evaluate`. `docs/policy-format.md` is the reader's version of this.
//!
//! ```text
//! <policy>/config.json         PolicyConfig: format_version 1, sizes, normalisation, action box
//! <policy>/actor.safetensors   float32 tensors, PyTorch names and layout
//! ```
//! Tensor names follow a PyTorch module with `trunk = ModuleList([Linear..])`,
//! `mean = Linear`, `log_std = Linear` (SAC's two heads): `trunk.{i}.weight`
//! of shape `[out, in]` (row-major, as `torch.nn.Linear` stores it),
//! `trunk.{i}.bias` `[out]`, then `mean.weight`, `mean.bias`,
//! `log_std.weight`, `log_std.bias`. No other tensor may be present.
//!
//! The policy's content hash ([`content_hash`]) is the sha256 of the two
//! files' sha256s: `"actor.safetensors\0<hex>\nconfig.json\0<hex>\n"`, which
//! is also what the stage cache computes for a directory holding exactly
//! these two files (`cache::key::hash_path`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::Error;

/// The config file inside a policy directory.
pub const CONFIG_FILE: &str = "config.json";
/// The weights file inside a policy directory.
pub const WEIGHTS_FILE: &str = "actor.safetensors";
/// The `format_version` this lvrep reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// The only network kind of format version 1.
pub const KIND: &str = "tanh_gaussian_mlp";

/// The hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Relu,
    Tanh,
}

impl Activation {
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
        }
    }
}

/// `config.json`: everything needed to rebuild the network and to turn an
/// environment observation into an action, besides the weights.
///
/// The actor maps `obs` to an action by
/// `obs_n = (obs - obs_mean) / obs_std` (float32), the trunk
/// `h = act(W_i h + b_i)`, the heads `mean = W_m h + b_m` and
/// `log_std = clamp(W_s h + b_s, -20, 2)`, then `u = tanh(mean)` (or
/// `tanh(mean + exp(log_std) * eps)` when sampling), scaled from `[-1, 1]`
/// to `[action_low, action_high]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Always [`FORMAT_VERSION`]; a reader refuses versions it does not know.
    pub format_version: u32,
    /// Always [`KIND`].
    pub kind: String,
    /// The environment the policy was made for (`Hopper-v5`), if known.
    /// A policy that names one is refused on any other.
    #[serde(default)]
    pub env: Option<String>,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Widths of the hidden layers, input side first (may be empty: a
    /// linear policy).
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Observation normalisation: `obs_n = (obs - obs_mean) / obs_std`.
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    /// The action box the `tanh` output in `[-1, 1]` is scaled to.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// Free-form notes from whoever wrote the policy (the trainer records
    /// its algorithm, dataset and step here). lvrep never reads it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata: Option<serde_json::Value>,
}

impl PolicyConfig {
    /// A config for `kind = tanh_gaussian_mlp` with the given sizes,
    /// identity normalisation and the box `[low, high]`.
    pub fn new(
        obs_dim: usize,
        hidden: Vec<usize>,
        activation: Activation,
        action_low: Vec<f32>,
        action_high: Vec<f32>,
    ) -> Self {
        PolicyConfig {
            format_version: FORMAT_VERSION,
            kind: KIND.to_string(),
            env: None,
            obs_dim,
            act_dim: action_low.len(),
            hidden,
            activation,
            obs_mean: vec![0.0; obs_dim],
            obs_std: vec![1.0; obs_dim],
            action_low,
            action_high,
            metadata: None,
        }
    }

    /// Checks everything that can be checked without the weights; the
    /// message says which field is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.format_version != FORMAT_VERSION {
            return Err(format!(
                "format_version {} is not supported (this lvrep reads version {FORMAT_VERSION})",
                self.format_version
            ));
        }
        if self.kind != KIND {
            return Err(format!(
                "kind `{}` is not supported (only `{KIND}`)",
                self.kind
            ));
        }
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err("obs_dim and act_dim must be positive".into());
        }
        if let Some(i) = self.hidden.iter().position(|&h| h == 0) {
            return Err(format!("hidden[{i}] is 0"));
        }
        for (name, v, n) in [
            ("obs_mean", &self.obs_mean, self.obs_dim),
            ("obs_std", &self.obs_std, self.obs_dim),
            ("action_low", &self.action_low, self.act_dim),
            ("action_high", &self.action_high, self.act_dim),
        ] {
            if v.len() != n {
                return Err(format!("{name} has {} values, expected {n}", v.len()));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}[{i}] is not finite"));
            }
        }
        if let Some(i) = self.obs_std.iter().position(|&s| s <= 0.0) {
            return Err(format!("obs_std[{i}] is {} (must be > 0)", self.obs_std[i]));
        }
        if let Some(i) = (0..self.act_dim).find(|&i| self.action_low[i] >= self.action_high[i]) {
            return Err(format!(
                "action_low[{i}] = {} is not below action_high[{i}] = {}",
                self.action_low[i], self.action_high[i]
            ));
        }
        Ok(())
    }

    /// The tensors the weights file must hold, in network order, with their
    /// shapes (`[out, in]` for weights).
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v = Vec::new();
        let mut fan_in = self.obs_dim;
        for (i, &h) in self.hidden.iter().enumerate() {
            v.push((format!("trunk.{i}.weight"), vec![h, fan_in]));
            v.push((format!("trunk.{i}.bias"), vec![h]));
            fan_in = h;
        }
        for head in ["mean", "log_std"] {
            v.push((format!("{head}.weight"), vec![self.act_dim, fan_in]));
            v.push((format!("{head}.bias"), vec![self.act_dim]));
        }
        v
    }
}

/// One float32 tensor in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Named tensors, as in the weights file.
pub type Tensors = BTreeMap<String, Tensor>;

/// A policy directory read from disk and checked: the config matches the
/// weights in every name, shape and dtype.
#[derive(Debug, Clone)]
pub struct PolicyFiles {
    pub dir: PathBuf,
    pub config: PolicyConfig,
    pub tensors: Tensors,
    /// [`content_hash`] of the two files.
    pub hash: String,
}

fn read_file(path: &Path) -> Result<Vec<u8>, Error> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Whether `dir` looks like a policy directory (has a `config.json`).
pub fn is_policy_dir(dir: &Path) -> bool {
    dir.join(CONFIG_FILE).is_file()
}

/// Reads and checks a policy directory.
pub fn load(dir: &Path) -> Result<PolicyFiles, Error> {
    if !dir.is_dir() {
        return Err(Error::Config {
            path: dir.to_path_buf(),
            msg: if dir.exists() {
                "not a policy directory (expected a directory holding config.json and actor.safetensors)".into()
            } else {
                "no such policy directory (use `random` or a directory holding config.json and actor.safetensors)".into()
            },
        });
    }
    let config_path = dir.join(CONFIG_FILE);
    let weights_path = dir.join(WEIGHTS_FILE);
    let config_bytes = read_file(&config_path)?;
    let weights_bytes = read_file(&weights_path)?;
    let config = parse_config(&config_path, &config_bytes)?;
    let tensors = decode_weights(&weights_path, &weights_bytes, &config)?;
    Ok(PolicyFiles {
        dir: dir.to_path_buf(),
        hash: content_hash(&config_bytes, &weights_bytes),
        config,
        tensors,
    })
}

/// Parses and validates `config.json`; `path` names it in errors.
pub fn parse_config(path: &Path, bytes: &[u8]) -> Result<PolicyConfig, Error> {
    let bad = |msg: String| Error::Config {
        path: path.to_path_buf(),
        msg,
    };
    // The version is read first, so a future format fails with a message
    // about its version rather than about a field this lvrep does not know.
    let raw: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| bad(format!("not valid JSON: {e}")))?;
    match raw
        .get("format_version")
        .and_then(serde_json::Value::as_u64)
    {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        Some(v) => {
            return Err(bad(format!(
                "format_version {v} is not supported (this lvrep reads version {FORMAT_VERSION})"
            )));
        }
        None => return Err(bad("no integer `format_version`".into())),
    }
    let config: PolicyConfig = serde_json::from_value(raw).map_err(|e| bad(e.to_string()))?;
    config.validate().map_err(bad)?;
    Ok(config)
}

/// Decodes the weights file and checks it against the config: exactly the
/// tensors of [`PolicyConfig::tensor_shapes`], float32, finite.
pub fn decode_weights(path: &Path, bytes: &[u8], config: &PolicyConfig) -> Result<Tensors, Error> {
    let bad = |msg: String| Error::Weights {
        path: path.to_path_buf(),
        msg,
    };
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| bad(format!("not a readable safetensors file: {e}")))?;
    let expected = config.tensor_shapes();
    let mut names: Vec<&str> = st.names();
    names.sort_unstable();
    if let Some(extra) = names
        .iter()
        .find(|n| !expected.iter().any(|(e, _)| e == *n))
    {
        return Err(bad(format!(
            "unexpected tensor `{extra}` (a {KIND} with hidden {:?} has {})",
            config.hidden,
            expected
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let mut out = Tensors::new();
    for (name, shape) in expected {
        let t = st
            .tensor(&name)
            .map_err(|_| bad(format!("tensor `{name}` is missing")))?;
        if t.shape() != shape.as_slice() {
            return Err(bad(format!(
                "tensor `{name}` has shape {:?}, expected {shape:?} (config.json: obs_dim {}, act_dim {}, hidden {:?})",
                t.shape(),
                config.obs_dim,
                config.act_dim,
                config.hidden
            )));
        }
        let data = crate::io::tensors::finite_f32(&name, &t).map_err(bad)?;
        out.insert(name, Tensor { shape, data });
    }
    Ok(out)
}

/// The safetensors bytes of `tensors` (float32, little-endian, sorted by
/// name as the format requires), with `format: pt` metadata as PyTorch's
/// `save_file` writes it.
pub fn encode_weights(tensors: &Tensors) -> Result<Vec<u8>, String> {
    crate::io::tensors::encode_f32(
        tensors
            .iter()
            .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice())),
    )
}

/// Writes a policy directory at `dir` (which must not exist yet): both files
/// into a temporary sibling directory, then one rename, so a reader never
/// sees half a policy. Returns the content hash.
pub fn save(dir: &Path, config: &PolicyConfig, tensors: &Tensors) -> Result<String, Error> {
    let (config_bytes, weights) = encode(dir, config, tensors)?;
    crate::io::create_dir_atomic(
        dir,
        &[(CONFIG_FILE, &config_bytes), (WEIGHTS_FILE, &weights)],
    )
    .map_err(|(path, source)| Error::Io { path, source })?;
    Ok(content_hash(&config_bytes, &weights))
}

/// Writes the two files of a policy into the existing directory `dir` (one
/// being assembled under a temporary name, which its caller renames).
pub fn write_into(dir: &Path, config: &PolicyConfig, tensors: &Tensors) -> Result<(), Error> {
    let (config_bytes, weights) = encode(dir, config, tensors)?;
    for (name, bytes) in [(CONFIG_FILE, config_bytes), (WEIGHTS_FILE, weights)] {
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|source| Error::Io { path, source })?;
    }
    Ok(())
}

/// The bytes of `config.json` and `actor.safetensors` of a policy to be
/// written into `dir` (named in errors), checked as [`load`] would check
/// them.
pub fn encode(
    dir: &Path,
    config: &PolicyConfig,
    tensors: &Tensors,
) -> Result<(Vec<u8>, Vec<u8>), Error> {
    config.validate().map_err(|msg| Error::Config {
        path: dir.join(CONFIG_FILE),
        msg,
    })?;
    let weights_path = dir.join(WEIGHTS_FILE);
    let weights = encode_weights(tensors).map_err(|msg| Error::Weights {
        path: weights_path.clone(),
        msg,
    })?;
    // The weights must read back against the config, or the directory
    // would be one that `load` refuses.
    decode_weights(&weights_path, &weights, config)?;
    let mut config_bytes = serde_json::to_vec_pretty(config).map_err(|e| Error::Config {
        path: dir.join(CONFIG_FILE),
        msg: e.to_string(),
    })?;
    config_bytes.push(b'\n');
    Ok((config_bytes, weights))
}

/// The policy's content hash: hex sha256 of
/// `"actor.safetensors\0" + sha256(weights) + "\n" + "config.json\0" + sha256(config) + "\n"`
/// (file names in byte order, hex digests), the same scheme the stage cache
/// uses for directories.
pub fn content_hash(config_bytes: &[u8], weights_bytes: &[u8]) -> String {
    let mut files = [
        (CONFIG_FILE, Sha256::digest(config_bytes)),
        (WEIGHTS_FILE, Sha256::digest(weights_bytes)),
    ];
    files.sort_by(|a, b| a.0.cmp(b.0));
    let mut h = Sha256::new();
    for (name, digest) in files {
        h.update(name.as_bytes());
        h.update([0u8]);
        h.update(hex(&digest).as_bytes());
        h.update(b"\n");
    }
    hex(&h.finalize())
}

fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> (PolicyConfig, Tensors) {
        let config = PolicyConfig::new(
            3,
            vec![4],
            Activation::Relu,
            vec![-1.0, -2.0],
            vec![1.0, 2.0],
        );
        let tensors = config
            .tensor_shapes()
            .into_iter()
            .enumerate()
            .map(|(k, (name, shape))| {
                let n: usize = shape.iter().product();
                let data = (0..n).map(|i| (i as f32 - k as f32) / 8.0).collect();
                (name, Tensor { shape, data })
            })
            .collect();
        (config, tensors)
    }

    #[test]
    fn save_then_load_gives_the_same_policy_and_the_cache_hash() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nested/policy");
        let (config, tensors) = tiny();
        let hash = save(&p, &config, &tensors).unwrap();
        let files = load(&p).unwrap();
        assert_eq!(files.config, config);
        assert_eq!(files.tensors, tensors);
        assert_eq!(files.hash, hash);
        // The policy hash is the cache's hash of the directory.
        let mut memo = crate::cache::key::HashMemo::default();
        let cache_hash =
            crate::cache::key::hash_path(&p, &mut memo, &crate::progress::NoProgress).unwrap();
        assert_eq!(hash, cache_hash);
        // Nothing else is left beside it.
        let names: Vec<_> = std::fs::read_dir(dir.path().join("nested"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["policy"]);
        // An existing directory is not overwritten.
        assert!(matches!(save(&p, &config, &tensors), Err(Error::Io { .. })));
    }

    #[test]
    fn config_errors_name_the_field() {
        let (config, _) = tiny();
        type Edit = Box<dyn Fn(&mut PolicyConfig)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|c| c.format_version = 2), "format_version 2"),
            (Box::new(|c| c.kind = "mlp".into()), "kind `mlp`"),
            (Box::new(|c| c.obs_std[1] = 0.0), "obs_std[1]"),
            (
                Box::new(|c| c.obs_mean.pop().map(drop).unwrap_or(())),
                "obs_mean has 2 values",
            ),
            (Box::new(|c| c.action_low[0] = 1.0), "action_low[0]"),
            (
                Box::new(|c| c.action_high[1] = f32::NAN),
                "action_high[1] is not finite",
            ),
            (Box::new(|c| c.hidden = vec![0]), "hidden[0] is 0"),
        ];
        for (edit, want) in cases {
            let mut c = config.clone();
            edit(&mut c);
            let msg = c.validate().expect_err(want);
            assert!(msg.contains(want), "{want}: {msg}");
        }
    }

    #[test]
    fn parse_reads_the_version_before_anything_else() {
        let p = Path::new("p/config.json");
        let err = parse_config(p, br#"{"format_version": 7, "new_field": 1}"#).unwrap_err();
        assert!(
            err.to_string()
                .contains("format_version 7 is not supported"),
            "{err}"
        );
        let err = parse_config(p, br#"{"kind": "x"}"#).unwrap_err();
        assert!(
            err.to_string().contains("no integer `format_version`"),
            "{err}"
        );
        let err = parse_config(p, b"{").unwrap_err();
        assert!(
            err.to_string().starts_with("p/config.json: not valid JSON"),
            "{err}"
        );
        let (config, _) = tiny();
        let mut v = serde_json::to_value(&config).unwrap();
        v["hiden"] = serde_json::json!([3]);
        let err = parse_config(p, v.to_string().as_bytes()).unwrap_err();
        assert!(err.to_string().contains("unknown field `hiden`"), "{err}");
        assert!(err.is_bad_input());
    }

    #[test]
    fn weights_are_checked_against_the_config() {
        let (config, tensors) = tiny();
        let p = Path::new("w.safetensors");
        let bytes = encode_weights(&tensors).unwrap();
        assert_eq!(decode_weights(p, &bytes, &config).unwrap(), tensors);

        let mut wrong = config.clone();
        wrong.hidden = vec![5];
        let err = decode_weights(p, &bytes, &wrong).unwrap_err().to_string();
        assert!(
            err.contains("`trunk.0.weight` has shape [4, 3], expected [5, 3]"),
            "{err}"
        );

        let mut extra = tensors.clone();
        extra.insert(
            "value.weight".into(),
            Tensor {
                shape: vec![1],
                data: vec![0.0],
            },
        );
        let err = decode_weights(p, &encode_weights(&extra).unwrap(), &config)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unexpected tensor `value.weight`"), "{err}");

        let mut missing = tensors.clone();
        missing.remove("log_std.bias");
        let err = decode_weights(p, &encode_weights(&missing).unwrap(), &config)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`log_std.bias` is missing"), "{err}");

        let mut nan = tensors.clone();
        nan.get_mut("mean.bias").unwrap().data[1] = f32::NAN;
        let err = decode_weights(p, &encode_weights(&nan).unwrap(), &config)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`mean.bias` holds a non-finite value at flat index 1"),
            "{err}"
        );

        let err = decode_weights(p, &bytes[..bytes.len() - 3], &config)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("w.safetensors: not a readable safetensors file"),
            "{err}"
        );
        let err = decode_weights(p, b"garbage", &config)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a readable safetensors file"), "{err}");
    }

    #[test]
    fn load_names_what_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        let err = load(&dir.path().join("none")).unwrap_err().to_string();
        assert!(err.contains("no such policy directory"), "{err}");
        let err = load(dir.path()).unwrap_err();
        assert!(err.to_string().contains("config.json"), "{err}");
        assert!(err.is_bad_input());
    }
}
