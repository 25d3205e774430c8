//! The model directory: the one on-disk form of a fitted latent model.
//!
//! ```text
//! <dir>/model.json          ModelFile: format_version 1, dims, config, normalisation
//! <dir>/model.safetensors   float32 tensors, PyTorch names and layout
//! ```
//! Tensor names are the module paths of [`super::net`]:
//! `prior.layers.{i}.weight|bias`, `posterior.layers.{i}.…`,
//! `decoder.trunk.layers.{i}.…`, `decoder.mean.…`, `decoder.reward.…`,
//! `decoder.log_std` `[obs_dim]`, `decoder.reward_log_std` `[1]`. Weights
//! are `[out, in]` as `torch.nn.Linear` stores them (burn's own layout is
//! `[in, out]`; the transpose happens here), so `torch.load_state_dict`
//! of an equivalent PyTorch module reads the file as it is.
//!
//! Saving writes both files to temporary names and renames them into
//! place: a new directory appears whole (a temporary sibling directory,
//! renamed); into an existing directory the weights are renamed first and
//! `model.json` last, and `load` checks every tensor against `model.json`,
//! so a reader never takes a half-written model for a whole one.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use super::config::ModelConfig;
use super::net::{Dims, Named, Networks};
use super::normalise::Normaliser;
use super::{Error, LatentModel, Result};

/// The config file inside a model directory.
pub const CONFIG_FILE: &str = "model.json";
/// The weights file inside a model directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The `format_version` this lvrep reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// What `model.json`'s `kind` says.
pub const KIND: &str = "lvrep_latent_model";

/// `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Always [`FORMAT_VERSION`]; a reader refuses versions it does not know.
    pub format_version: u32,
    /// Always [`KIND`].
    pub kind: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The dataset's environment (`Hopper-v5`), if it named one.
    pub env: Option<String>,
    /// The full config the model was fitted with.
    pub config: ModelConfig,
    pub normaliser: Normaliser,
    /// The lvrep that wrote the file.
    pub lvrep_version: String,
}

fn encode(tensors: &BTreeMap<String, Named>) -> std::result::Result<Vec<u8>, String> {
    crate::io::tensors::encode_f32(
        tensors
            .iter()
            .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice())),
    )
}

fn decode(path: &Path, bytes: &[u8]) -> Result<BTreeMap<String, Named>> {
    let bad = |msg: String| Error::File {
        path: path.to_path_buf(),
        msg,
    };
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| bad(format!("not a readable safetensors file: {e}")))?;
    let mut out = BTreeMap::new();
    for (name, t) in st.tensors() {
        let data = crate::io::tensors::finite_f32(&name, &t).map_err(bad)?;
        out.insert(
            name,
            Named {
                shape: t.shape().to_vec(),
                data,
            },
        );
    }
    Ok(out)
}

/// [`crate::io::write_atomic`] with this module's error.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::io::write_atomic(path, bytes).map_err(|(p, e)| Error::io(&p, e))
}

impl LatentModel {
    /// The `model.json` of this model.
    pub fn model_file(&self) -> ModelFile {
        ModelFile {
            format_version: FORMAT_VERSION,
            kind: KIND.to_string(),
            obs_dim: self.obs_dim(),
            act_dim: self.act_dim(),
            env: self.env().map(str::to_string),
            config: self.config().clone(),
            normaliser: self.normaliser().clone(),
            lvrep_version: crate::VERSION.to_string(),
        }
    }

    /// Writes the model directory `dir` (created if missing; other files
    /// in it are left alone).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let weights_path = dir.join(WEIGHTS_FILE);
        let weights = encode(&self.networks().named_tensors()?).map_err(|msg| Error::File {
            path: weights_path.clone(),
            msg,
        })?;
        let mut json = serde_json::to_vec_pretty(&self.model_file()).map_err(|e| Error::File {
            path: dir.join(CONFIG_FILE),
            msg: e.to_string(),
        })?;
        json.push(b'\n');
        if dir.is_dir() {
            write_atomic(&weights_path, &weights)?;
            return write_atomic(&dir.join(CONFIG_FILE), &json);
        }
        crate::io::create_dir_atomic(dir, &[(WEIGHTS_FILE, &weights), (CONFIG_FILE, &json)])
            .map_err(|(p, e)| Error::io(&p, e))
    }

    /// Reads a model directory written by [`LatentModel::save`]. Errors
    /// name the file: a missing one, a `model.json` that does not parse or
    /// has an unknown version, weights that are corrupt or do not match
    /// the dims and config of `model.json`.
    pub fn load(dir: &Path) -> Result<LatentModel> {
        let json_path = dir.join(CONFIG_FILE);
        let weights_path = dir.join(WEIGHTS_FILE);
        let bad = |path: &Path, msg: String| Error::File {
            path: path.to_path_buf(),
            msg,
        };
        if !dir.is_dir() {
            return Err(bad(
                dir,
                format!(
                    "not a model directory (expected a directory holding {CONFIG_FILE} and {WEIGHTS_FILE})"
                ),
            ));
        }
        let read = |path: &Path| {
            std::fs::read(path).map_err(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    bad(
                        path,
                        "missing (a model directory holds model.json and model.safetensors)".into(),
                    )
                } else {
                    Error::io(path, e)
                }
            })
        };
        let json = read(&json_path)?;
        let file: ModelFile = serde_json::from_slice(&json)
            .map_err(|e| bad(&json_path, format!("not a valid {CONFIG_FILE}: {e}")))?;
        if file.format_version != FORMAT_VERSION {
            return Err(bad(
                &json_path,
                format!(
                    "format_version {} is not one this lvrep reads (it reads {FORMAT_VERSION})",
                    file.format_version
                ),
            ));
        }
        if file.kind != KIND {
            return Err(bad(
                &json_path,
                format!("kind is `{}`, expected `{KIND}`", file.kind),
            ));
        }
        file.config
            .validate()
            .map_err(|e| bad(&json_path, e.to_string()))?;
        if file.obs_dim == 0 || !file.normaliser.fits(file.obs_dim, file.act_dim) {
            return Err(bad(
                &json_path,
                format!(
                    "the normalisation statistics do not fit obs_dim {} and act_dim {} (or hold a non-positive std)",
                    file.obs_dim, file.act_dim
                ),
            ));
        }
        let tensors = decode(&weights_path, &read(&weights_path)?)?;
        let dims = Dims::new(file.obs_dim, file.act_dim, &file.config);
        let device = super::inference_device();
        let net = Networks::from_named(dims, &file.config.hidden, &tensors, &device).map_err(
            |msg| {
                bad(
                    &weights_path,
                    format!(
                        "{msg} ({CONFIG_FILE}: obs_dim {}, act_dim {}, kind {}, z_dim {}, hidden {:?})",
                        file.obs_dim,
                        file.act_dim,
                        file.config.kind.name(),
                        dims.z_dim,
                        file.config.hidden
                    ),
                )
            },
        )?;
        Ok(LatentModel::new(
            file.config,
            file.obs_dim,
            file.act_dim,
            file.env,
            file.normaliser,
            net,
        ))
    }
}
