//! Adam in one pass per parameter tensor: burn's `Adam` (no weight decay,
//! no AMSGrad) with its element-wise operations fused into a single loop,
//! in burn's order and precision, so the same bits, and its state recorded
//! as burn's `AdamState`, so optimiser records load either way.
//!
//! burn's step runs about ten tensor operations per parameter, each a pass
//! over the whole tensor into freshly allocated memory; on the CPU backend
//! that was a fifth of an online LV-Rep step (reports/benchmarks/online-notes.md).

use burn::optim::{AdamState, AdaptiveMomentumState, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// Adam's constants, as `burn::optim::AdamConfig` takes them.
#[derive(Debug, Clone, Copy)]
pub struct FusedAdam {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
}

/// PyTorch's defaults (burn's own ε is 1e-5).
impl Default for FusedAdam {
    fn default() -> Self {
        FusedAdam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        }
    }
}

impl FusedAdam {
    /// The latent model's Adam, from its config.
    pub fn of(c: &crate::model::config::ModelConfig) -> FusedAdam {
        FusedAdam {
            beta_1: c.adam_beta1 as f32,
            beta_2: c.adam_beta2 as f32,
            epsilon: c.adam_eps as f32,
        }
    }

    /// The optimiser for a whole module.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("Adam's parameters, gradients and moments are f32")
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: f64,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdamState<D>>,
    ) -> (Tensor<D>, Option<AdamState<D>>) {
        let (device, shape) = (tensor.device(), tensor.shape());
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let mut param = values(tensor);
        let g = values(grad);
        // burn's first step starts the moments at g·(1 − β) (not 0·β + …,
        // which differs on −0).
        let (time, mut m, mut v, first) = match state {
            Some(s) => (
                s.momentum.time + 1,
                values(s.momentum.moment_1),
                values(s.momentum.moment_2),
                false,
            ),
            None => (1, vec![0.0; g.len()], vec![0.0; g.len()], true),
        };
        let t = time as i32;
        let bias_correction2_sqrt = (1.0 - b2.powi(t)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - b1.powi(t));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        for (((p, &g), m), v) in param.iter_mut().zip(&g).zip(&mut m).zip(&mut v) {
            if first {
                *m = g * f1;
                *v = (g * g) * f2;
            } else {
                *m = *m * b1 + g * f1;
                *v = *v * b2 + (g * g) * f2;
            }
            let update = (*m * combined) / (v.sqrt() + eps);
            *p -= update * lr;
        }
        let tensor =
            |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let state = AdamState::new(AdaptiveMomentumState::new(time, tensor(m), tensor(v)));
        (tensor(param), Some(state))
    }

    fn to_device<const D: usize>(mut state: AdamState<D>, device: &Device) -> AdamState<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamConfig, GradientsParams, OptimizerRecord};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn device() -> Device {
        Device::flex().autodiff()
    }

    fn bits(m: &Linear) -> Vec<u32> {
        let mut out = values(m.weight.val());
        out.extend(values(m.bias.as_ref().expect("a bias").val()));
        out.into_iter().map(f32::to_bits).collect()
    }

    /// A step on a loss whose gradients include exact zeros (a ReLU), on a
    /// batch drawn from `seed`.
    fn step(opt: &mut ModuleOptimizer, m: Linear, seed: u64) -> Linear {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<f32> = (0..16 * 7)
            .map(|_| 3.0 * Distribution::<f32>::sample(&StandardNormal, &mut rng))
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(x, [16, 7]), &device());
        let loss = burn::tensor::activation::relu(m.forward(x))
            .powi_scalar(2)
            .mean();
        let grads = GradientsParams::from_grads(loss.backward(), &m);
        opt.step(3e-3, m, grads)
    }

    /// The fused step gives burn's Adam's parameters to the bit over many
    /// steps, and each loads the other's optimiser record and goes on as
    /// the other would.
    #[test]
    fn fused_adam_is_burns_adam_to_the_bit() {
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        let burns = || {
            AdamConfig::new()
                .with_beta_1(b1)
                .with_beta_2(b2)
                .with_epsilon(eps)
                .init()
        };
        let fused = || {
            FusedAdam {
                beta_1: b1,
                beta_2: b2,
                epsilon: eps,
            }
            .init()
        };
        let (mut a, mut b) = (burns(), fused());
        let layer = LinearConfig::new(7, 5).init(&device());
        let (mut ma, mut mb) = (layer.clone(), layer);
        for s in 0..30 {
            ma = step(&mut a, ma, s);
            mb = step(&mut b, mb, s);
            assert_eq!(bits(&ma), bits(&mb), "step {s}");
        }
        // Records cross over: burn's into the fused and back.
        let dir = tempfile::tempdir().unwrap();
        let (pa, pb) = (dir.path().join("a.bpk"), dir.path().join("b.bpk"));
        a.to_record().save(&pa).unwrap();
        b.to_record().save(&pb).unwrap();
        let mut a2 = burns().load_record(OptimizerRecord::load(&pb).unwrap());
        let mut b2 = fused().load_record(OptimizerRecord::load(&pa).unwrap());
        let (mut ma2, mut mb2) = (ma.clone(), mb.clone());
        for s in 30..40 {
            ma = step(&mut a, ma, s);
            mb2 = step(&mut b2, mb2, s);
            ma2 = step(&mut a2, ma2, s);
            assert_eq!(bits(&ma), bits(&mb2), "step {s}, fused from burn's record");
            assert_eq!(
                bits(&ma),
                bits(&ma2),
                "step {s}, burn's from the fused record"
            );
        }
    }
}
