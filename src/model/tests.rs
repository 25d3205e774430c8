//! Tests of the latent model: the KLs and straight-through sampling against
//! independent computations, fitting on linear-Gaussian dynamics with a
//! known answer, determinism, and the checkpoint round trip.

use std::collections::BTreeMap;

use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::elbo::{self, categorical_kl, gaussian_kl, straight_through};
use super::net;
use super::*;
use crate::dataset::{DatasetMeta, Row, Transitions};
use crate::progress::NoProgress;

fn cpu() -> Device {
    Device::flex()
}

fn t2(v: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), device)
}

fn t3(v: &[f32], dims: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v.to_vec(), dims), device)
}

#[test]
fn gaussian_kl_matches_a_monte_carlo_estimate() {
    let (mq, lq) = ([0.3f64, -1.0, 2.0], [-0.5f64, 0.2, 0.0]);
    let (mp, lp) = ([0.0f64, 0.5, 1.0], [0.1f64, -0.3, 0.4]);
    let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
    let d = cpu();
    let kl = gaussian_kl(
        t2(&f(&mq), 1, 3, &d),
        t2(&f(&lq), 1, 3, &d),
        t2(&f(&mp), 1, 3, &d),
        t2(&f(&lp), 1, 3, &d),
    );
    let analytic = net::read(kl).unwrap()[0] as f64;

    // KL = E_q[log q(z) − log p(z)], z ~ q, in f64 from first principles.
    let log_n = |z: f64, m: f64, ls: f64| {
        let u = (z - m) / ls.exp();
        -0.5 * u * u - ls - 0.5 * (2.0 * std::f64::consts::PI).ln()
    };
    let n = 200_000;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut sum, mut sq) = (0.0, 0.0);
    for _ in 0..n {
        let mut x = 0.0;
        for j in 0..3 {
            let e: f64 = StandardNormal.sample(&mut rng);
            let z = mq[j] + lq[j].exp() * e;
            x += log_n(z, mq[j], lq[j]) - log_n(z, mp[j], lp[j]);
        }
        sum += x;
        sq += x * x;
    }
    let mean = sum / n as f64;
    let se = ((sq / n as f64 - mean * mean) / n as f64).sqrt();
    assert!(
        (analytic - mean).abs() < 4.0 * se,
        "analytic {analytic} vs Monte Carlo {mean} ± {se}"
    );
    // The tolerance is tight enough to see a wrong factor (e.g. a missing ½).
    assert!(
        4.0 * se < 0.05 * analytic,
        "se {se} too loose for {analytic}"
    );
}

#[test]
fn categorical_kl_matches_a_direct_sum() {
    let (b, k, c) = (2, 3, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut logits = || {
        (0..b * k * c)
            .map(|_| 3.0 * (rng.random::<f32>() - 0.5))
            .collect::<Vec<f32>>()
    };
    let (q, p) = (logits(), logits());
    let d = cpu();
    let kl = net::read(categorical_kl(t3(&q, [b, k, c], &d), t3(&p, [b, k, c], &d))).unwrap();
    let softmax = |v: &[f32]| {
        let m = v.iter().fold(f64::NEG_INFINITY, |a, &x| a.max(x as f64));
        let e: Vec<f64> = v.iter().map(|&x| (x as f64 - m).exp()).collect();
        let s: f64 = e.iter().sum();
        e.into_iter().map(|x| x / s).collect::<Vec<f64>>()
    };
    assert_eq!(kl.len(), b);
    for (row, &got) in kl.iter().enumerate() {
        let mut direct = 0.0;
        for cat in 0..k {
            let at = (row * k + cat) * c;
            let (pq, pp) = (softmax(&q[at..at + c]), softmax(&p[at..at + c]));
            direct += pq
                .iter()
                .zip(&pp)
                .map(|(a, b)| a * (a.ln() - b.ln()))
                .sum::<f64>();
        }
        assert!(
            (got as f64 - direct).abs() < 1e-5,
            "row {row}: {got} vs {direct}"
        );
        assert!(direct > 0.01);
    }
}

#[test]
fn straight_through_is_one_hot_forward_and_softmax_backward() {
    let d = cpu().autodiff();
    let logits_v = [0.5f32, -1.0, 2.0, 0.0];
    let gumbel_v = [1.5f32, 0.0, -0.2, 0.1]; // logits + g: [2.0, -1.0, 1.8, 0.1] -> class 0
    let w = [1.0f32, -2.0, 0.5, 3.0];
    let logits = t3(&logits_v, [1, 1, 4], &d).require_grad();
    let z = straight_through(logits.clone(), t3(&gumbel_v, [1, 1, 4], &d));
    let zv = net::read(z.clone().detach()).unwrap();
    assert_eq!(
        zv,
        vec![1.0, 0.0, 0.0, 0.0],
        "forward must be exactly one-hot"
    );

    let loss = (z * t3(&w, [1, 1, 4], &d)).sum();
    let grads = loss.backward();
    let g = net::read(logits.grad(&grads).unwrap()).unwrap();
    // d/dl_i Σ_j softmax(l)_j w_j = p_i (w_i − Σ_j p_j w_j).
    let e: Vec<f64> = logits_v.iter().map(|&x| (x as f64).exp()).collect();
    let s: f64 = e.iter().sum();
    let p: Vec<f64> = e.iter().map(|x| x / s).collect();
    let pw: f64 = p.iter().zip(&w).map(|(a, &b)| a * b as f64).sum();
    for i in 0..4 {
        let want = p[i] * (w[i] as f64 - pw);
        assert!(
            (g[i] as f64 - want).abs() < 1e-6,
            "grad {i}: {} vs {want}",
            g[i]
        );
    }
}

/// Episodes of s' = A s + B a + 0.05 ε with s ∈ R³, a ∈ R², a ~ U[-1, 1],
/// reward r = s·c + 0.1 a₀: a model that reads (s, a) predicts s' to the
/// noise; s' = s and s' = s + mean delta cannot.
fn linear_gaussian(episodes: u32, steps: u32, seed: u64) -> (Transitions, DatasetMeta) {
    linear_gaussian_with(episodes, steps, seed, 1.0)
}

/// Linear-Gaussian dynamics under uniform actions in
/// `[-action_scale, action_scale]²` (also the penalty tests' data).
pub(crate) fn linear_gaussian_with(
    episodes: u32,
    steps: u32,
    seed: u64,
    action_scale: f32,
) -> (Transitions, DatasetMeta) {
    let a = [[0.8f32, 0.3, 0.0], [-0.3, 0.8, 0.1], [0.0, -0.1, 0.9]];
    let b = [[0.5f32, 0.0], [0.0, 0.5], [0.3, -0.3]];
    let c = [1.0f32, -0.5, 0.25];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::new(3, 2);
    for e in 0..episodes {
        let mut s: Vec<f32> = (0..3).map(|_| StandardNormal.sample(&mut rng)).collect();
        for step in 0..steps {
            let act: Vec<f32> = (0..2)
                .map(|_| action_scale * (2.0 * rng.random::<f32>() - 1.0))
                .collect();
            let next: Vec<f32> = (0..3)
                .map(|i| {
                    let n: f32 = StandardNormal.sample(&mut rng);
                    (0..3).map(|j| a[i][j] * s[j]).sum::<f32>()
                        + (0..2).map(|j| b[i][j] * act[j]).sum::<f32>()
                        + 0.05 * n
                })
                .collect();
            let reward = (0..3).map(|j| c[j] * s[j]).sum::<f32>() + 0.1 * act[0];
            t.push(&Row {
                episode: e,
                step,
                obs: &s,
                action: &act,
                reward,
                next_obs: &next,
                terminated: false,
                truncated: step + 1 == steps,
                timestamp_ns: None,
            });
            s = next;
        }
    }
    let meta = DatasetMeta {
        obs_dim: 3,
        act_dim: 2,
        env: Some("LinearGaussian".into()),
        source: vec![],
        episodes: episodes as u64,
        transitions: t.len() as u64,
        lvrep_version: crate::VERSION.into(),
    };
    (t, meta)
}

pub(crate) fn small(kind: LatentKind) -> ModelConfig {
    ModelConfig {
        kind,
        latent_dim: 4,
        categoricals: 8,
        classes: 8,
        hidden: vec![32, 32],
        lr: 3e-3,
        batch_size: 64,
        epochs: 12,
        eval_samples: 4,
        early_stopping_patience: 0,
        seed: 11,
        ..Default::default()
    }
}

fn fits_linear_dynamics(kind: LatentKind) {
    let (data, meta) = linear_gaussian(60, 50, 3);
    let config = small(kind);
    let t0 = std::time::Instant::now();
    let out = fit(&data, &meta, &config, &NoProgress).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let first = &out.epochs[0];
    let last = out.epochs.last().unwrap();
    let best = &out.epochs[out.best_epoch - 1];
    let val = best.val.unwrap();
    let base = out.baselines.unwrap();
    eprintln!(
        "{kind:?}: {} epochs, {} steps in {secs:.1} s; train elbo {:.3} -> {:.3}; best epoch {} val mse {:.5} (s'=s {:.5}, s'=s+mean {:.5}) loglik {:.3} reward mse {:.5}",
        out.epochs.len(),
        last.steps,
        first.train.elbo,
        last.train.elbo,
        out.best_epoch,
        val.next_obs_mse,
        base.same_obs_mse,
        base.mean_delta_mse,
        val.log_likelihood,
        val.reward_mse,
    );
    assert_eq!(out.split.val_episodes, 6);
    assert_eq!(out.split.train_rows + out.split.val_rows, data.len());
    assert!(
        last.train.elbo > first.train.elbo + 1.0,
        "the training ELBO must rise: {} -> {}",
        first.train.elbo,
        last.train.elbo
    );
    assert!(
        val.next_obs_mse < 0.5 * base.same_obs_mse.min(base.mean_delta_mse),
        "val mse {} must beat s'=s ({}) and s'=s+mean ({})",
        val.next_obs_mse,
        base.same_obs_mse,
        base.mean_delta_mse
    );
}

#[test]
fn fits_linear_gaussian_dynamics_gaussian_latent() {
    fits_linear_dynamics(LatentKind::Gaussian);
}

#[test]
fn fits_linear_gaussian_dynamics_categorical_latent() {
    fits_linear_dynamics(LatentKind::Categorical);
}

fn tiny(kind: LatentKind) -> ModelConfig {
    ModelConfig {
        epochs: 2,
        hidden: vec![16],
        ..small(kind)
    }
}

fn tensors_of(m: &LatentModel) -> BTreeMap<String, net::Named> {
    m.networks().named_tensors().unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn same_seed_gives_identical_bits_and_another_seed_does_not() {
    let (data, meta) = linear_gaussian(10, 30, 5);
    for kind in [LatentKind::Gaussian, LatentKind::Categorical] {
        let config = tiny(kind);
        let a = fit(&data, &meta, &config, &NoProgress).unwrap();
        let b = fit(&data, &meta, &config, &NoProgress).unwrap();
        let (ta, tb) = (tensors_of(&a.model), tensors_of(&b.model));
        for (name, x) in &ta {
            assert_eq!(bits(&x.data), bits(&tb[name].data), "{kind:?} {name}");
        }
        let strip = |e: &EpochMetrics| (e.train, e.val, e.steps);
        assert_eq!(
            a.epochs.iter().map(strip).collect::<Vec<_>>(),
            b.epochs.iter().map(strip).collect::<Vec<_>>()
        );
        let other = ModelConfig { seed: 12, ..config };
        let c = fit(&data, &meta, &other, &NoProgress).unwrap();
        let tc = tensors_of(&c.model);
        assert_ne!(
            bits(&ta["prior.layers.0.weight"].data),
            bits(&tc["prior.layers.0.weight"].data)
        );
    }
}

#[test]
fn save_then_load_predicts_the_same_bits() {
    let (data, meta) = linear_gaussian(8, 20, 9);
    let obs = &data.obs[..10 * 3];
    let act = &data.action[..10 * 2];
    for kind in [LatentKind::Gaussian, LatentKind::Categorical] {
        let model = fit(&data, &meta, &tiny(kind), &NoProgress).unwrap().model;
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("model");
        model.save(&dir).unwrap();
        let back = LatentModel::load(&dir).unwrap();
        assert_eq!(back.model_file(), model.model_file());
        assert_eq!(back.env(), Some("LinearGaussian"));

        let sample = |m: &LatentModel| {
            m.sample(obs, act, &mut ChaCha8Rng::seed_from_u64(4))
                .unwrap()
        };
        let (s1, s2) = (sample(&model), sample(&back));
        assert_eq!(bits(&s1.next_obs), bits(&s2.next_obs));
        assert_eq!(bits(&s1.reward), bits(&s2.reward));
        assert_eq!(s1.next_obs.len(), 30);
        assert_eq!(
            bits(&model.predict_mode(obs, act).unwrap()),
            bits(&back.predict_mode(obs, act).unwrap())
        );
        match kind {
            LatentKind::Gaussian => {
                let (p1, p2) = (
                    model.prior_gaussian(obs, act).unwrap(),
                    back.prior_gaussian(obs, act).unwrap(),
                );
                assert_eq!(p1.mean.len(), 10 * 4);
                assert_eq!(bits(&p1.mean), bits(&p2.mean));
                assert_eq!(bits(&p1.std), bits(&p2.std));
                assert!(p1.std.iter().all(|&s| s > 0.0));
                assert!(matches!(
                    model.prior_probs(obs, act),
                    Err(Error::WrongKind { .. })
                ));
            }
            LatentKind::Categorical => {
                let (p1, p2) = (
                    model.prior_probs(obs, act).unwrap(),
                    back.prior_probs(obs, act).unwrap(),
                );
                assert_eq!(p1.len(), 10 * 64);
                assert_eq!(bits(&p1), bits(&p2));
                for group in p1.chunks(8) {
                    assert!((group.iter().sum::<f32>() - 1.0).abs() < 1e-5);
                }
            }
        }
        // Readable names, PyTorch layout: [out, in].
        let st_bytes = std::fs::read(dir.join(checkpoint::WEIGHTS_FILE)).unwrap();
        let st = safetensors::SafeTensors::deserialize(&st_bytes).unwrap();
        assert_eq!(
            st.tensor("prior.layers.0.weight").unwrap().shape(),
            &[16, 5]
        );
        assert_eq!(st.tensor("decoder.log_std").unwrap().shape(), &[3]);
        // Saving again into the existing directory replaces both files.
        back.save(&dir).unwrap();
        LatentModel::load(&dir).unwrap();
    }
}

#[test]
fn load_refuses_missing_corrupt_and_mismatched_files() {
    let (data, meta) = linear_gaussian(4, 10, 2);
    let model = fit(&data, &meta, &tiny(LatentKind::Gaussian), &NoProgress)
        .unwrap()
        .model;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    model.save(&dir).unwrap();

    // A dataset of other dimensions: the error names both.
    let loaded = LatentModel::load(&dir).unwrap();
    let e = loaded.check_dims("data.parquet", 17, 6).unwrap_err();
    let msg = e.to_string();
    assert!(e.is_bad_input());
    for part in [
        "data.parquet",
        "obs_dim 17",
        "act_dim 6",
        "obs_dim 3",
        "act_dim 2",
    ] {
        assert!(msg.contains(part), "{msg}");
    }
    loaded.check_dims("data.parquet", 3, 2).unwrap();
    let e = loaded.sample(&[0.0; 4], &[0.0; 2], &mut ChaCha8Rng::seed_from_u64(0));
    assert!(matches!(e, Err(Error::Shape(_))));

    let weights = dir.join(checkpoint::WEIGHTS_FILE);
    let json = dir.join(checkpoint::CONFIG_FILE);
    let good_weights = std::fs::read(&weights).unwrap();
    let good_json = std::fs::read_to_string(&json).unwrap();
    let load_err = || {
        let e = LatentModel::load(&dir).unwrap_err();
        assert!(e.is_bad_input(), "{e}");
        e.to_string()
    };

    std::fs::write(&weights, &good_weights[..good_weights.len() / 2]).unwrap();
    let m = load_err();
    assert!(
        m.contains("model.safetensors") && m.contains("not a readable"),
        "{m}"
    );

    std::fs::remove_file(&weights).unwrap();
    let m = load_err();
    assert!(
        m.contains("model.safetensors") && m.contains("missing"),
        "{m}"
    );
    std::fs::write(&weights, &good_weights).unwrap();

    // model.json says obs_dim 4: the weights no longer fit.
    let mut file: checkpoint::ModelFile = serde_json::from_str(&good_json).unwrap();
    file.obs_dim = 4;
    file.normaliser.obs_mean.push(0.0);
    file.normaliser.obs_std.push(1.0);
    file.normaliser.delta_mean.push(0.0);
    file.normaliser.delta_std.push(1.0);
    std::fs::write(&json, serde_json::to_string(&file).unwrap()).unwrap();
    let m = load_err();
    assert!(
        m.contains("model.safetensors")
            && m.contains("prior.layers.0.weight")
            && m.contains("obs_dim 4"),
        "{m}"
    );

    std::fs::write(&json, "{ not json").unwrap();
    let m = load_err();
    assert!(m.contains("model.json") && m.contains("not a valid"), "{m}");

    std::fs::write(
        &json,
        good_json.replace("\"format_version\": 1", "\"format_version\": 9"),
    )
    .unwrap();
    let m = load_err();
    assert!(m.contains("format_version 9"), "{m}");

    let m = LatentModel::load(&tmp.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(m.contains("not a model directory"), "{m}");
}

#[test]
fn fit_refuses_bad_data() {
    let (data, mut meta) = linear_gaussian(1, 10, 2);
    let config = tiny(LatentKind::Gaussian);
    let e = fit(&data, &meta, &config, &NoProgress).unwrap_err();
    assert!(e.to_string().contains("at least 2 episodes"), "{e}");
    assert!(e.is_bad_input());
    // Without validation one episode is enough.
    let no_val = ModelConfig {
        validation_fraction: 0.0,
        epochs: 1,
        ..config.clone()
    };
    let out = fit(&data, &meta, &no_val, &NoProgress).unwrap();
    assert!(out.baselines.is_none() && out.epochs[0].val.is_none());
    meta.obs_dim = 4;
    let e = fit(&data, &meta, &config, &NoProgress).unwrap_err();
    assert!(e.to_string().contains("obs_dim 4"), "{e}");
    let bad = ModelConfig {
        batch_size: 0,
        ..config
    };
    assert!(matches!(
        fit(&data, &meta, &bad, &NoProgress),
        Err(Error::Config(_))
    ));
}

/// A fit that stops early on `linear_gaussian(10, 20, 8)`: a learning
/// rate this high makes the validation ELBO wander, so patience 1 stops
/// the fit before its 30 epochs.
fn wandering() -> ModelConfig {
    ModelConfig {
        epochs: 30,
        early_stopping_patience: 1,
        lr: 3e-2,
        hidden: vec![16],
        ..small(LatentKind::Gaussian)
    }
}

/// `f` on a rayon pool of `threads` threads.
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}

#[test]
fn early_stopping_keeps_the_best_epoch() {
    let (data, meta) = linear_gaussian(10, 20, 8);
    let config = wandering();
    let out = fit(&data, &meta, &config, &NoProgress).unwrap();
    let vals: Vec<f64> = out
        .epochs
        .iter()
        .map(|e| e.val.unwrap().terms.elbo)
        .collect();
    let best = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(vals[out.best_epoch - 1], best);
    assert!(out.stopped_early, "{vals:?}");
    assert_eq!(out.epochs.len(), out.best_epoch + 1);
    // The returned model is the best epoch's: its validation ELBO is the best.
    let (_, val_rows, _) =
        super::fit::split(&data, config.validation_fraction, config.seed).unwrap();
    let v = super::fit::evaluate(
        out.model.networks(),
        &data,
        &val_rows,
        out.model.normaliser(),
        &config,
    )
    .unwrap();
    assert_eq!(v.terms.elbo, best);
}

/// A fit on two threads (each epoch's validation beside the next epoch's
/// training) gives the bits of one: the model's files, every epoch's
/// metrics but the seconds, the best epoch, whether it stopped early; with
/// early stopping too, where the epoch trained past the stop is dropped.
#[test]
fn a_fit_on_two_threads_gives_the_bits_of_one() {
    let (data, meta) = linear_gaussian(10, 20, 8);
    let plain = |kind| ModelConfig {
        epochs: 3,
        ..small(kind)
    };
    for config in [
        wandering(),
        plain(LatentKind::Gaussian),
        plain(LatentKind::Categorical),
    ] {
        let on = |threads| on_threads(threads, || fit(&data, &meta, &config, &NoProgress).unwrap());
        let (one, two) = (on(1), on(2));
        let files = |o: &FitOutput| {
            let tmp = tempfile::tempdir().unwrap();
            o.model.save(tmp.path()).unwrap();
            let mut files: Vec<_> = std::fs::read_dir(tmp.path())
                .unwrap()
                .map(|e| {
                    let e = e.unwrap();
                    (e.file_name(), std::fs::read(e.path()).unwrap())
                })
                .collect();
            files.sort();
            files
        };
        assert_eq!(files(&one), files(&two), "{:?}", config.kind);
        let metrics = |o: &FitOutput| {
            o.epochs
                .iter()
                .map(|e| fit::EpochMetrics {
                    train_seconds: 0.0,
                    val_seconds: 0.0,
                    ..e.clone()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(metrics(&one), metrics(&two));
        assert_eq!(
            (one.best_epoch, one.stopped_early),
            (two.best_epoch, two.stopped_early)
        );
        assert_eq!(one.stopped_early, config.early_stopping_patience > 0);
    }
}

#[test]
fn noise_is_standard() {
    let c = ModelConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let v = elbo::draw_noise(&c, 100, &mut rng);
    let m = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    assert!(m.abs() < 0.02, "{m}");
    let c = ModelConfig {
        kind: LatentKind::Categorical,
        ..c
    };
    // Standard Gumbel: mean is the Euler–Mascheroni constant.
    let v = elbo::draw_noise(&c, 200, &mut rng);
    let m = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    assert!((m - 0.5772).abs() < 0.02, "{m}");
    assert!(v.iter().all(|x| x.is_finite()));
}

#[test]
fn the_model_can_be_shared_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<LatentModel>();
}

/// `both` runs its second job on the helper's thread, a pool of one, while
/// the first runs here; without a helper both run here, first then second.
#[test]
fn both_runs_the_second_job_beside_the_first() {
    let here = std::thread::current().id();
    let job = || (std::thread::current().id(), rayon::current_num_threads());
    let helper = second_thread(2).expect("a second thread at two");
    let (a, b) = on_one_thread(|| both(Some(&helper), job, job));
    assert_eq!(a.1, 1);
    assert_eq!(b.1, 1);
    assert_ne!(a.0, b.0);
    let (a, b) = both(None, job, job);
    assert_eq!((a.0, b.0), (here, here));
    assert!(second_thread(1).is_none());
}
