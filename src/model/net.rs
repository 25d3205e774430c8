//! The three networks of the latent variable model as burn modules, their
//! seeded initialisation and their named tensors (the checkpoint's
//! contents):
//!
//! ```text
//! prior       p(z|s,a)     MLP [s_n, a_n]        → hidden… → head
//! posterior   q(z|s,a,s')  MLP [s_n, a_n, Δ_n]   → hidden… → head
//! decoder     p(s'|z), r̂(z): trunk z → hidden… (ReLU after every layer),
//!             `mean` → E[Δ_n | z], `reward` → E[r_n | z],
//!             `log_std` [obs_dim] and `reward_log_std` [1]: learned
//!             per-dimension log standard deviations, not functions of z
//! ```
//! `head` is (μ, log σ) of a diagonal Gaussian (μ first) for LV-Rep-C and
//! the logits of the categoricals (categorical-major: the `classes` logits
//! of categorical 0, then of 1, …) for LV-Rep-D. Hidden layers use ReLU.
//! `s_n`, `a_n`, `Δ_n`, `r_n` are normalised by [`super::Normaliser`].
//!
//! Weights are drawn from our own seeded generator, PyTorch's default for
//! `nn.Linear` (weight and bias uniform in ±1/√fan_in), never from burn's
//! random source (a process-wide generator shared with whatever else runs).

use std::collections::BTreeMap;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, RngExt};

use super::config::ModelConfig;
use super::{Error, Result};

/// The sizes the networks are built for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Size of z as the decoder reads it.
    pub z_dim: usize,
    /// Outputs of the prior and the posterior.
    pub head_dim: usize,
}

impl Dims {
    pub fn new(obs_dim: usize, act_dim: usize, config: &ModelConfig) -> Dims {
        Dims {
            obs_dim,
            act_dim,
            z_dim: config.z_dim(),
            head_dim: config.head_dim(),
        }
    }
}

/// Linear layers; [`Mlp::forward`] puts a ReLU between them.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    /// ReLU after every layer but the last; after the last too when
    /// `relu_last` (a trunk).
    pub fn forward(&self, mut x: Tensor<2>, relu_last: bool) -> Tensor<2> {
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i + 1 < n || relu_last {
                x = relu(x);
            }
        }
        x
    }
}

/// p(s'|z) as a diagonal Gaussian on the normalised delta, and r̂(z).
#[derive(Module, Debug)]
pub struct Decoder {
    pub trunk: Mlp,
    pub mean: Linear,
    pub reward: Linear,
    pub log_std: Param<Tensor<1>>,
    pub reward_log_std: Param<Tensor<1>>,
}

/// What the decoder says about one batch: means and (clamped) log standard
/// deviations, `[B, obs_dim]` and `[B, 1]` (the log-stds broadcast as
/// `[1, ·]`).
pub struct Decoded {
    pub mean: Tensor<2>,
    pub log_std: Tensor<2>,
    pub reward: Tensor<2>,
    pub reward_log_std: Tensor<2>,
}

impl Decoder {
    pub fn forward(&self, z: Tensor<2>, log_std_bounds: (f64, f64)) -> Decoded {
        let h = self.trunk.forward(z, true);
        let (lo, hi) = log_std_bounds;
        Decoded {
            mean: self.mean.forward(h.clone()),
            reward: self.reward.forward(h),
            log_std: self.log_std.val().clamp(lo, hi).unsqueeze_dim(0),
            reward_log_std: self.reward_log_std.val().clamp(lo, hi).unsqueeze_dim(0),
        }
    }
}

/// The whole model's parameters.
#[derive(Module, Debug)]
pub struct Networks {
    pub prior: Mlp,
    pub posterior: Mlp,
    pub decoder: Decoder,
}

/// One tensor of a checkpoint: its PyTorch shape (`[out, in]` for a
/// weight) and values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Named {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

pub(crate) fn uniform_linear(
    rng: &mut impl Rng,
    d_in: usize,
    d_out: usize,
    device: &Device,
) -> Linear {
    let bound = 1.0 / (d_in.max(1) as f32).sqrt();
    let mut draw = || (2.0 * rng.random::<f32>() - 1.0) * bound;
    // burn keeps weights as [in, out]; draw in PyTorch's [out, in] order, so
    // the i-th number drawn is the i-th number of the saved tensor.
    let torch: Vec<f32> = (0..d_in * d_out).map(|_| draw()).collect();
    let bias: Vec<f32> = (0..d_out).map(|_| draw()).collect();
    linear_from(&transpose(&torch, d_out, d_in), &bias, d_in, d_out, device)
}

/// `x` as `[rows, cols]` row-major, transposed.
pub(crate) fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = x[r * cols + c];
        }
    }
    out
}

/// A layer from burn-layout `[in, out]` weights.
pub(crate) fn linear_from(
    w: &[f32],
    b: &[f32],
    d_in: usize,
    d_out: usize,
    device: &Device,
) -> Linear {
    Linear {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(w.to_vec(), [d_in, d_out]),
            device,
        )),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b.to_vec(), [d_out]),
            device,
        ))),
    }
}

/// Widths of a stack from `d_in` through `hidden` to `d_out` (None: a
/// trunk, which ends at the last hidden width).
/// Puts a linear layer's tensors into `out` in PyTorch's layout:
/// `{name}.weight` `[out, in]` and `{name}.bias` `[out]`.
pub(crate) fn put_linear(out: &mut BTreeMap<String, Named>, name: &str, l: &Linear) -> Result<()> {
    let [d_in, d_out] = l.weight.val().dims();
    let w = read(l.weight.val())?;
    out.insert(
        format!("{name}.weight"),
        Named {
            shape: vec![d_out, d_in],
            data: transpose(&w, d_in, d_out),
        },
    );
    if let Some(b) = &l.bias {
        out.insert(
            format!("{name}.bias"),
            Named {
                shape: vec![d_out],
                data: read(b.val())?,
            },
        );
    }
    Ok(())
}

pub(crate) fn widths(d_in: usize, hidden: &[usize], d_out: Option<usize>) -> Vec<usize> {
    let mut w = vec![d_in];
    w.extend_from_slice(hidden);
    w.extend(d_out);
    w
}

pub(crate) fn mlp(rng: &mut impl Rng, widths: &[usize], device: &Device) -> Mlp {
    Mlp {
        layers: widths
            .windows(2)
            .map(|w| uniform_linear(rng, w[0], w[1], device))
            .collect(),
    }
}

impl Networks {
    /// Fresh networks for `dims`, drawn from `rng` in a fixed order (prior,
    /// posterior, decoder trunk, decoder heads).
    pub fn init(dims: Dims, hidden: &[usize], rng: &mut impl Rng, device: &Device) -> Networks {
        let sa = dims.obs_dim + dims.act_dim;
        let prior = mlp(rng, &widths(sa, hidden, Some(dims.head_dim)), device);
        let posterior = mlp(
            rng,
            &widths(sa + dims.obs_dim, hidden, Some(dims.head_dim)),
            device,
        );
        let trunk_widths = widths(dims.z_dim, hidden, None);
        let trunk = mlp(rng, &trunk_widths, device);
        let h = *trunk_widths.last().unwrap_or(&dims.z_dim);
        let mean = uniform_linear(rng, h, dims.obs_dim, device);
        let reward = uniform_linear(rng, h, 1, device);
        let zeros = |n: usize| Param::from_tensor(Tensor::<1>::zeros([n], device));
        Networks {
            prior,
            posterior,
            decoder: Decoder {
                trunk,
                mean,
                reward,
                log_std: zeros(dims.obs_dim),
                reward_log_std: zeros(1),
            },
        }
    }

    /// Every parameter by its checkpoint name (`prior.layers.0.weight`,
    /// `decoder.trunk.layers.1.bias`, `decoder.log_std`, …), weights in
    /// PyTorch's `[out, in]` layout.
    pub fn named_tensors(&self) -> Result<BTreeMap<String, Named>> {
        let mut out = BTreeMap::new();
        for (name, m) in [
            ("prior", &self.prior),
            ("posterior", &self.posterior),
            ("decoder.trunk", &self.decoder.trunk),
        ] {
            for (i, l) in m.layers.iter().enumerate() {
                put_linear(&mut out, &format!("{name}.layers.{i}"), l)?;
            }
        }
        put_linear(&mut out, "decoder.mean", &self.decoder.mean)?;
        put_linear(&mut out, "decoder.reward", &self.decoder.reward)?;
        for (name, p) in [
            ("decoder.log_std", &self.decoder.log_std),
            ("decoder.reward_log_std", &self.decoder.reward_log_std),
        ] {
            let t = p.val();
            out.insert(
                name.to_string(),
                Named {
                    shape: t.dims().to_vec(),
                    data: read(t)?,
                },
            );
        }
        Ok(out)
    }

    /// Networks for `dims` and `hidden` from named tensors, which must be
    /// exactly the ones [`Networks::named_tensors`] gives for those sizes.
    /// The error message names the offending tensor.
    pub fn from_named(
        dims: Dims,
        hidden: &[usize],
        tensors: &BTreeMap<String, Named>,
        device: &Device,
    ) -> std::result::Result<Networks, String> {
        let mut used = 0usize;
        let mut take = |name: &str, shape: &[usize]| -> std::result::Result<Vec<f32>, String> {
            let t = tensors
                .get(name)
                .ok_or_else(|| format!("tensor `{name}` is missing"))?;
            if t.shape != shape {
                return Err(format!(
                    "tensor `{name}` has shape {:?}, the config needs {shape:?}",
                    t.shape
                ));
            }
            used += 1;
            Ok(t.data.clone())
        };
        let mut linear = |name: &str, d_in: usize, d_out: usize| {
            let w = take(&format!("{name}.weight"), &[d_out, d_in])?;
            let b = take(&format!("{name}.bias"), &[d_out])?;
            Ok::<_, String>(linear_from(
                &transpose(&w, d_out, d_in),
                &b,
                d_in,
                d_out,
                device,
            ))
        };
        let mut stack = |name: &str, widths: &[usize]| -> std::result::Result<Mlp, String> {
            let layers = widths
                .windows(2)
                .enumerate()
                .map(|(i, w)| linear(&format!("{name}.layers.{i}"), w[0], w[1]))
                .collect::<std::result::Result<Vec<_>, String>>()?;
            Ok(Mlp { layers })
        };
        let sa = dims.obs_dim + dims.act_dim;
        let prior = stack("prior", &widths(sa, hidden, Some(dims.head_dim)))?;
        let posterior = stack(
            "posterior",
            &widths(sa + dims.obs_dim, hidden, Some(dims.head_dim)),
        )?;
        let trunk_widths = widths(dims.z_dim, hidden, None);
        let trunk = stack("decoder.trunk", &trunk_widths)?;
        let h = *trunk_widths.last().unwrap_or(&dims.z_dim);
        let mean = linear("decoder.mean", h, dims.obs_dim)?;
        let reward = linear("decoder.reward", h, 1)?;
        let mut vector = |name: &str, n: usize| {
            let v = take(name, &[n])?;
            Ok::<_, String>(Param::from_tensor(Tensor::<1>::from_data(
                TensorData::new(v, [n]),
                device,
            )))
        };
        let log_std = vector("decoder.log_std", dims.obs_dim)?;
        let reward_log_std = vector("decoder.reward_log_std", 1)?;
        if used != tensors.len() {
            let expected = Networks::expected_names(hidden.len());
            let extra: Vec<&String> = tensors
                .keys()
                .filter(|k| !expected.contains(k.as_str()))
                .collect();
            return Err(format!("unexpected tensors {extra:?}"));
        }
        Ok(Networks {
            prior,
            posterior,
            decoder: Decoder {
                trunk,
                mean,
                reward,
                log_std,
                reward_log_std,
            },
        })
    }

    fn expected_names(hidden_layers: usize) -> std::collections::BTreeSet<String> {
        let mut names = std::collections::BTreeSet::new();
        let mut lin = |n: String| {
            names.insert(format!("{n}.weight"));
            names.insert(format!("{n}.bias"));
        };
        for (stack, layers) in [
            ("prior", hidden_layers + 1),
            ("posterior", hidden_layers + 1),
            ("decoder.trunk", hidden_layers),
        ] {
            for i in 0..layers {
                lin(format!("{stack}.layers.{i}"));
            }
        }
        lin("decoder.mean".into());
        lin("decoder.reward".into());
        names.insert("decoder.log_std".into());
        names.insert("decoder.reward_log_std".into());
        names
    }
}

/// A tensor's values, row-major.
pub fn read<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| Error::Backend(format!("reading a tensor: {e:?}")))
}
