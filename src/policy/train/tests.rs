//! `train`'s maths against direct computations: the tanh-Gaussian log
//! density, φ and b on tensors against the penalty module's f64 code, the
//! exported actor against the policy format's own forward pass, Polyak
//! averaging; and bit-reproducibility of a whole (short) run.

use std::sync::Mutex;

use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::features::FeatureMap;
use super::nets::{ActorNet, Critics};
use super::*;
use crate::model::LatentKind;
use crate::model::elbo::matrix;
use crate::model::net::read;
use crate::model::tests::{linear_gaussian_with, on_threads, small};
use crate::penalty::{FeatureMode, PenaltyConfig};
use crate::policy::Sampling;

fn cpu() -> Device {
    crate::model::inference_device()
}

fn seeded(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    normals(&mut ChaCha8Rng::seed_from_u64(seed), n)
        .into_iter()
        .map(|x| x * scale)
        .collect()
}

/// log π(a|s) of a tanh-Gaussian against the sum written out in f64:
/// Σ [log N(u; μ, σ) − log(1 − tanh²u)], to 1e-4 relative.
#[test]
fn tanh_gaussian_log_prob_matches_a_direct_computation() {
    let d = cpu();
    let actor = ActorNet::init(5, 3, &[16], &mut ChaCha8Rng::seed_from_u64(1), &d);
    let (b, ad) = (7, 3);
    let obs = matrix(seeded(b * 5, 2, 1.0), b, 5, &d);
    let eps_v = seeded(b * ad, 3, 1.0);
    let eps = matrix(eps_v.clone(), b, ad, &d);
    let (mean, log_std) = actor.heads(obs.clone());
    let (mean, log_std) = (read(mean).unwrap(), read(log_std).unwrap());
    let draw = actor.sample(obs, eps);
    let (a, lp) = (read(draw.action).unwrap(), read(draw.log_prob).unwrap());
    for (r, &got) in lp.iter().enumerate() {
        let mut want = 0.0f64;
        for j in 0..ad {
            let k = r * ad + j;
            let (m, ls, e) = (mean[k] as f64, log_std[k] as f64, eps_v[k] as f64);
            let u = m + ls.exp() * e;
            want += -0.5 * e * e - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
            want -= (1.0 - u.tanh().powi(2)).ln();
            assert!((a[k] as f64 - u.tanh()).abs() < 1e-6);
        }
        let got = got as f64;
        assert!(
            (got - want).abs() < 1e-4 * want.abs().max(1.0),
            "row {r}: {got} vs {want}"
        );
    }
}

/// The exported actor is the policy format's actor: its deterministic
/// action equals `Actor::act` (the Rust reader of `actor.safetensors`) on
/// the same raw observations, to float32 rounding.
#[test]
fn the_exported_actor_acts_as_the_policy_format_reads_it() {
    let d = cpu();
    let net = ActorNet::init(4, 2, &[8, 8], &mut ChaCha8Rng::seed_from_u64(4), &d);
    let mut config = PolicyConfig::new(
        4,
        vec![8, 8],
        Activation::Relu,
        vec![-1.0, -2.0],
        vec![1.0, 0.0],
    );
    config.obs_mean = vec![0.5, -0.5, 1.0, 0.0];
    config.obs_std = vec![2.0, 1.0, 0.5, 1.5];
    let actor = Actor::new(config.clone(), &net.tensors().unwrap()).unwrap();
    let obs = seeded(6 * 4, 5, 2.0);
    let normed: Vec<f32> = obs
        .chunks(4)
        .flat_map(|o| {
            (0..4).map(move |j| (o[j] - [0.5, -0.5, 1.0, 0.0][j]) / [2.0, 1.0, 0.5, 1.5][j])
        })
        .collect();
    let u = read(net.deterministic(matrix(normed, 6, 4, &d))).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for r in 0..6 {
        let o: Vec<f64> = obs[r * 4..(r + 1) * 4].iter().map(|&x| x as f64).collect();
        let mut a = Vec::new();
        actor.act(&o, Sampling::DETERMINISTIC, &mut rng, &mut a);
        // The box [-1, 1] × [-2, 0]: half widths 1, 1; centres 0, -1.
        let want = [u[r * 2], u[r * 2 + 1] - 1.0];
        for j in 0..2 {
            assert!((a[j] - want[j]).abs() < 1e-5, "row {r}: {a:?} vs {want:?}");
        }
    }
}

fn fitted(kind: LatentKind, features: FeatureMode) -> (LatentModel, Penalty, Transitions) {
    let (data, meta) = linear_gaussian_with(20, 40, 5, 0.5);
    let model = crate::model::fit(&data, &meta, &small(kind), &NoProgress)
        .unwrap()
        .model;
    let pc = PenaltyConfig {
        num_features: 32,
        features,
        ..Default::default()
    };
    let (penalty, _) =
        crate::penalty::dataset::fit(&model, &data.obs, &data.action, &pc, &NoProgress).unwrap();
    (model, penalty, data)
}

/// φ and b on tensors equal the penalty module's f64 φ (closed form, or
/// class probabilities) and its b from the Cholesky factor, to 1e-4 of the
/// largest value (float32 against float64).
fn features_match_the_penalty_module(kind: LatentKind) {
    let (model, penalty, data) = fitted(kind, FeatureMode::ClosedForm);
    let d = cpu();
    let f = FeatureMap::new(&model, &penalty, &d).unwrap();
    assert!(!f.needs_noise());
    let n = 50;
    let (od, ad) = (data.obs_dim, data.act_dim);
    let obs = &data.obs[..n * od];
    let act = &data.action[..n * ad];
    let want_phi =
        crate::penalty::dataset::features(&model, penalty.rff.as_ref(), obs, act, 0).unwrap();
    let want_b = penalty.b(want_phi.as_ref()).unwrap();
    let (phi, _) = f.phi(
        matrix(obs.to_vec(), n, od, &d),
        matrix(act.to_vec(), n, ad, &d),
        None,
    );
    let b = read(f.penalty(phi.clone())).unwrap();
    let phi = read(phi).unwrap();
    let m = f.dim();
    let scale = want_phi
        .col_iter()
        .flat_map(|c| c.iter().copied().collect::<Vec<_>>())
        .fold(0.0f64, |a, x| a.max(x.abs()));
    for i in 0..n {
        for j in 0..m {
            let (g, w) = (phi[i * m + j] as f64, want_phi[(i, j)]);
            assert!((g - w).abs() < 1e-4 * scale, "φ[{i}, {j}]: {g} vs {w}");
        }
    }
    let b_scale = want_b.iter().fold(0.0f64, |a, x| a.max(*x));
    for i in 0..n {
        assert!(
            (b[i] as f64 - want_b[i]).abs() < 1e-3 * b_scale,
            "b[{i}]: {} vs {}",
            b[i],
            want_b[i]
        );
    }
}

#[test]
fn features_match_the_penalty_module_gaussian() {
    features_match_the_penalty_module(LatentKind::Gaussian);
}

#[test]
fn features_match_the_penalty_module_categorical() {
    features_match_the_penalty_module(LatentKind::Categorical);
}

/// The critics' input and r̂ that `f` gives the first `n` rows of `data`.
fn encode_first_rows(f: &FeatureMap, data: &Transitions, n: usize) -> (Tensor<2>, Tensor<2>) {
    use super::sac::CriticInput;
    let (od, ad) = (data.obs_dim, data.act_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    f.encode(
        matrix(data.obs[..n * od].to_vec(), n, od, f.device()),
        matrix(data.action[..n * ad].to_vec(), n, ad, f.device()),
        &mut rng,
    )
}

/// A fitted Gaussian model (closed-form features), its penalty and data,
/// and two feature maps of them: the plain one (φ) and the one `with`
/// makes of it.
fn two_maps(
    with: impl FnOnce(FeatureMap) -> FeatureMap,
) -> (LatentModel, Penalty, Transitions, FeatureMap, FeatureMap) {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let d = cpu();
    let plain = FeatureMap::new(&model, &penalty, &d).unwrap();
    let other = with(FeatureMap::new(&model, &penalty, &d).unwrap());
    (model, penalty, data, plain, other)
}

/// With `critic_latent` the critics' input is [φ, μ] (μ the prior's mean,
/// as the model computes it) and b still φ's: the same as without.
#[test]
fn the_latent_critic_input_is_phi_then_the_prior_mean() {
    use super::sac::CriticInput;
    let (model, _, data, plain, with) = two_maps(|f| f.with_latent(true));
    let (n, od, ad, m) = (30, data.obs_dim, data.act_dim, plain.dim());
    let dz = model.z_dim();
    assert_eq!((plain.critic_dim(), with.critic_dim()), (m, m + dz));
    let (obs, act) = (&data.obs[..n * od], &data.action[..n * ad]);
    let input = |f: &FeatureMap| encode_first_rows(f, &data, n);
    let ((x0, r0), (x1, r1)) = (input(&plain), input(&with));
    assert_eq!(x1.dims(), [n, m + dz]);
    assert_eq!(read(r0).unwrap(), read(r1).unwrap());
    assert_eq!(
        read(plain.penalty(x0.clone())).unwrap(),
        read(CriticInput::penalty(&with, x1.clone())).unwrap()
    );
    let (phi, x1) = (read(x0).unwrap(), read(x1).unwrap());
    let mean = model.prior_gaussian(obs, act).unwrap().mean;
    for i in 0..n {
        assert_eq!(x1[i * (m + dz)..i * (m + dz) + m], phi[i * m..(i + 1) * m]);
        for j in 0..dz {
            let (g, w) = (x1[i * (m + dz) + m + j], mean[i * dz + j]);
            assert!(
                (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                "μ[{i}, {j}]: {g} vs {w}"
            );
        }
    }
}

/// With `critic_state_action` the critics' input is [φ, x], x = (s, a)
/// normalised by the model's normaliser, and b still φ's.
#[test]
fn the_state_action_critic_input_is_phi_then_the_normalised_pair() {
    use super::sac::CriticInput;
    let (model, _, data, plain, with) = two_maps(|f| f.with_state_action(true));
    let (n, od, ad, m) = (30, data.obs_dim, data.act_dim, plain.dim());
    let w = m + od + ad;
    assert_eq!(with.critic_dim(), w);
    let (obs, act) = (&data.obs[..n * od], &data.action[..n * ad]);
    let ((phi, _), (x, _)) = (
        encode_first_rows(&plain, &data, n),
        encode_first_rows(&with, &data, n),
    );
    assert_eq!(
        read(plain.penalty(phi.clone())).unwrap(),
        read(CriticInput::penalty(&with, x.clone())).unwrap()
    );
    let (phi, x) = (read(phi).unwrap(), read(x).unwrap());
    let mut pair = Vec::with_capacity(od + ad);
    for i in 0..n {
        assert_eq!(x[i * w..i * w + m], phi[i * m..(i + 1) * m]);
        pair.clear();
        let (s, a) = (&obs[i * od..(i + 1) * od], &act[i * ad..(i + 1) * ad]);
        model.normaliser().push_obs_act(s, a, &mut pair);
        for (j, &want) in pair.iter().enumerate() {
            let g = x[i * w + m + j];
            assert!(
                (g - want).abs() <= 1e-6 * want.abs().max(1.0),
                "x[{i}, {j}]: {g} vs {want}"
            );
        }
    }
}

/// With `learn_features` the critics' input is [φ, μ, σ²] and b still φ's;
/// critics that start from the penalty's ω and b give the Q of the critics
/// on the fixed φ with the same other weights (float32 rounding apart).
#[test]
fn learned_features_start_as_the_fixed_critics() {
    use super::sac::CriticInput;
    let (model, penalty, data, plain, learned) = two_maps(|f| f.with_learned(true).unwrap());
    let d = cpu();
    let (n, od, ad, m) = (30, data.obs_dim, data.act_dim, plain.dim());
    let dz = model.z_dim();
    assert_eq!(learned.critic_dim(), m + 2 * dz);
    let input = |f: &FeatureMap| encode_first_rows(f, &data, n);
    let ((x0, r0), (x1, r1)) = (input(&plain), input(&learned));
    assert_eq!(x1.dims(), [n, m + 2 * dz]);
    assert_eq!(
        read(plain.penalty(x0.clone())).unwrap(),
        read(CriticInput::penalty(&learned, x1.clone())).unwrap()
    );
    // The moments are the prior's.
    let prior = model
        .prior_gaussian(&data.obs[..n * od], &data.action[..n * ad])
        .unwrap();
    let x1v = read(x1.clone()).unwrap();
    for i in 0..n {
        for j in 0..dz {
            let row = &x1v[i * (m + 2 * dz)..];
            let (mu, var) = (prior.mean[i * dz + j], prior.std[i * dz + j].powi(2));
            assert!((row[m + j] - mu).abs() <= 1e-5 * mu.abs().max(1.0));
            assert!((row[m + dz + j] - var).abs() <= 1e-5 * var.max(1.0));
        }
    }
    let fixed = Critics::on_features(m, &[8], &mut ChaCha8Rng::seed_from_u64(5), &d);
    let start = super::features::learned_start(&penalty.rff.as_ref().unwrap().1, &d);
    let own = Critics::on_learned_features(&start, &[8], &mut ChaCha8Rng::seed_from_u64(5), &d);
    let (a1, a2) = fixed.forward(x0, r0);
    let (b1, b2) = own.forward(x1, r1);
    for (a, b) in [(a1, b1), (a2, b2)] {
        for (x, y) in read(a).unwrap().iter().zip(read(b).unwrap()) {
            assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} vs {y}");
        }
    }
    // Each critic has parameters of its own.
    assert_ne!(
        own.q1.rff.as_ref().unwrap().weight.id,
        own.q2.rff.as_ref().unwrap().weight.id
    );
}

/// Learned features and a tuned prior need random features of a Gaussian
/// latent: a categorical model's map refuses both, naming the field.
#[test]
fn learned_inputs_need_a_gaussian_latent() {
    let (model, penalty, _) = fitted(LatentKind::Categorical, FeatureMode::ClosedForm);
    let map = || FeatureMap::new(&model, &penalty, &cpu()).unwrap();
    for (got, name) in [
        (map().with_learned(true).err(), "learn_features"),
        (map().with_tuned_prior(true).err(), "tune_prior"),
    ] {
        let e = got.expect("refused").to_string();
        assert!(e.contains(name) && e.contains("Gaussian"), "{e}");
    }
}

/// With `tune_prior` the critics' input is [φ, x] (as with
/// `critic_state_action`) and b still φ's; critics holding copies of the
/// model's prior give, at the start, the Q of the critics with learned
/// features on the model's μ and σ² (float32 rounding apart); each has a
/// prior of its own, and the critic's loss reaches it.
#[test]
fn tuned_prior_critics_start_as_the_learned_feature_critics() {
    use super::sac::CriticInput;
    let (model, penalty, data, plain, tuned) = two_maps(|f| f.with_tuned_prior(true).unwrap());
    let d = cpu().autodiff();
    let (n, od, ad, m) = (30, data.obs_dim, data.act_dim, plain.dim());
    assert_eq!(tuned.critic_dim(), m + od + ad);
    let learned = FeatureMap::new(&model, &penalty, &cpu())
        .unwrap()
        .with_learned(true)
        .unwrap();
    let input = |f: &FeatureMap| encode_first_rows(f, &data, n);
    let ((x0, _), (x1, r1), (x2, r2)) = (input(&plain), input(&learned), input(&tuned));
    assert_eq!(
        read(plain.penalty(x0)).unwrap(),
        read(CriticInput::penalty(&tuned, x2.clone())).unwrap()
    );
    assert_eq!(read(r1.clone()).unwrap(), read(r2.clone()).unwrap());
    let start = super::features::learned_start(&penalty.rff.as_ref().unwrap().1, &d);
    let rng = || ChaCha8Rng::seed_from_u64(5);
    let own = Critics::on_learned_features(&start, &[8], &mut rng(), &d);
    let prior = super::nets::TunedPrior::of(&model, &d);
    let with_prior = Critics::on_tuned_prior(&start, &prior, &[8], &mut rng(), &d);
    let on = |x: Tensor<2>| x.to_device(&d);
    let (a1, a2) = own.forward(on(x1), on(r1));
    let (b1, b2) = with_prior.forward(on(x2), on(r2));
    for (a, b) in [(a1, b1.clone()), (a2, b2)] {
        for (x, y) in read(a).unwrap().iter().zip(read(b).unwrap()) {
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "{x} vs {y}");
        }
    }
    let (p1, p2) = (
        with_prior.q1.prior.as_ref().unwrap(),
        with_prior.q2.prior.as_ref().unwrap(),
    );
    assert_ne!(p1.net.layers[0].weight.id, p2.net.layers[0].weight.id);
    let grads = b1.sum().backward();
    let g = read(p1.net.layers[0].weight.grad(&grads).unwrap()).unwrap();
    assert!(g.iter().all(|x| x.is_finite()) && g.iter().any(|x| *x != 0.0));
}

/// φ_θ = √(2/m) exp(−½ Σⱼ ωᵢⱼ² σⱼ²) cos(Σⱼ ωᵢⱼ μⱼ + bᵢ) for any ω and b,
/// against the sum written out in f64; and the critic's loss reaches ω.
#[test]
fn learned_features_match_a_direct_computation() {
    let d = cpu().autodiff();
    let (n, m, dz) = (5, 7, 4);
    let layer = burn::nn::Linear {
        weight: burn::module::Param::from_tensor(matrix(seeded(dz * m, 11, 0.7), dz, m, &d)),
        bias: Some(burn::module::Param::from_tensor(
            matrix(seeded(m, 12, 2.0), 1, m, &d).reshape([m]),
        )),
    };
    let (w, bias) = (
        read(layer.weight.val()).unwrap(),
        read(layer.bias.as_ref().unwrap().val()).unwrap(),
    );
    let phi = seeded(n * m, 13, 1.0);
    let mu = seeded(n * dz, 14, 1.0);
    let var: Vec<f32> = seeded(n * dz, 15, 0.5).iter().map(|x| x * x).collect();
    let x: Vec<f32> = (0..n)
        .flat_map(|i| {
            [
                &phi[i * m..(i + 1) * m],
                &mu[i * dz..(i + 1) * dz],
                &var[i * dz..(i + 1) * dz],
            ]
            .concat()
        })
        .collect();
    let got = super::nets::learned_features(&layer, matrix(x, n, m + 2 * dz, &d));
    let grads = got.clone().sum().backward();
    let got = read(got).unwrap();
    for i in 0..n {
        for k in 0..m {
            let (mut phase, mut damp) = (bias[k] as f64, 0.0f64);
            for j in 0..dz {
                let wjk = w[j * m + k] as f64;
                phase += wjk * mu[i * dz + j] as f64;
                damp += wjk * wjk * var[i * dz + j] as f64;
            }
            let want = (2.0 / m as f64).sqrt() * (-0.5 * damp).exp() * phase.cos();
            let g = got[i * m + k] as f64;
            assert!((g - want).abs() < 1e-5, "φ_θ[{i}, {k}]: {g} vs {want}");
        }
    }
    let g = read(layer.weight.grad(&grads).unwrap()).unwrap();
    assert!(g.iter().all(|x| x.is_finite()) && g.iter().any(|x| *x != 0.0));
}

/// Monte Carlo φ here has the law of the paper's one-z-per-feature form:
/// averaged over many draws it is the closed form.
#[test]
fn monte_carlo_features_average_to_the_closed_form() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::MonteCarlo);
    let d = cpu();
    let f = FeatureMap::new(&model, &penalty, &d).unwrap();
    assert!(f.needs_noise());
    let (od, ad, m, draws) = (data.obs_dim, data.act_dim, f.dim(), 4000);
    let obs = matrix(data.obs[..od].repeat(draws), draws, od, &d);
    let act = matrix(data.action[..ad].repeat(draws), draws, ad, &d);
    let noise = matrix(seeded(draws * m, 8, 1.0), draws, m, &d);
    let (phi, _) = f.phi(obs, act, Some(noise));
    let mean = read(phi.mean_dim(0)).unwrap();
    let (closed, _) = f.phi(
        matrix(data.obs[..od].to_vec(), 1, od, &d),
        matrix(data.action[..ad].to_vec(), 1, ad, &d),
        None,
    );
    let closed = read(closed).unwrap();
    let se = (2.0 / m as f64).sqrt() / (draws as f64).sqrt();
    for j in 0..m {
        assert!(
            (mean[j] as f64 - closed[j] as f64).abs() < 5.0 * se,
            "feature {j}: {} vs {}",
            mean[j],
            closed[j]
        );
    }
}

#[test]
fn soft_update_is_a_polyak_average() {
    let d = cpu();
    let a = Critics::on_features(6, &[4], &mut ChaCha8Rng::seed_from_u64(1), &d);
    let b = Critics::on_features(6, &[4], &mut ChaCha8Rng::seed_from_u64(2), &d);
    let w = |c: &Critics| read(c.q1.mlp.layers[0].weight.val()).unwrap();
    let (wa, wb) = (w(&a), w(&b));
    let mixed = a.soft_update(&b, 0.25);
    for ((m, x), y) in w(&mixed).iter().zip(&wa).zip(&wb) {
        assert!((m - (0.75 * x + 0.25 * y)).abs() < 1e-6);
    }
    // Learned random features are averaged too.
    let start = |seed| burn::nn::Linear {
        weight: burn::module::Param::from_tensor(matrix(seeded(3 * 6, seed, 1.0), 3, 6, &d)),
        bias: None,
    };
    let a = Critics::on_learned_features(&start(1), &[4], &mut ChaCha8Rng::seed_from_u64(1), &d);
    let b = Critics::on_learned_features(&start(2), &[4], &mut ChaCha8Rng::seed_from_u64(2), &d);
    let w = |c: &Critics| read(c.q2.rff.as_ref().unwrap().weight.val()).unwrap();
    let (wa, wb) = (w(&a), w(&b));
    for ((m, x), y) in w(&a.soft_update(&b, 0.25)).iter().zip(&wa).zip(&wb) {
        assert!((m - (0.75 * x + 0.25 * y)).abs() < 1e-6);
    }
}

fn tiny_config(algo: Algo, pessimism: Pessimism, seed: u64) -> TrainConfig {
    TrainConfig {
        algo,
        pessimism,
        steps: 12,
        batch_size: 32,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        rollout_batch: 20,
        rollout_every: 5,
        log_every: 4,
        seed,
        ..Default::default()
    }
}

/// The metadata of [`fitted`]'s data, naming no simulated env (so nothing
/// is evaluated).
fn no_env_meta(data: &Transitions) -> DatasetMeta {
    DatasetMeta {
        obs_dim: 3,
        act_dim: 2,
        env: None,
        source: vec![],
        episodes: 20,
        transitions: data.len() as u64,
        lvrep_version: crate::VERSION.into(),
    }
}

/// `train`'s inputs of `data` with a latent model and its penalty.
fn lvrep_inputs<'a>(
    data: &'a Transitions,
    meta: &'a DatasetMeta,
    model: &'a LatentModel,
    penalty: &'a Penalty,
) -> Inputs<'a> {
    Inputs {
        data,
        meta,
        lvrep: Some((model, penalty)),
    }
}

fn bits(s: &Snapshot) -> Vec<(String, Vec<u32>)> {
    s.tensors
        .iter()
        .map(|(k, t)| (k.clone(), t.data.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

/// The same seed gives the same policy bits (every algorithm and mode);
/// another seed does not. The dataset names no simulated env, so nothing
/// is evaluated, and the curve has a row every `log_every` steps.
#[test]
fn the_same_seed_gives_the_same_policy_bits() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::MonteCarlo);
    let meta = no_env_meta(&data);
    let inputs = lvrep_inputs(&data, &meta, &model, &penalty);
    for (algo, p, k, learn_features) in [
        (Algo::Bc, Pessimism::PenalisedBootstrap, 0, false),
        (Algo::Sac, Pessimism::PenalisedBootstrap, 0, false),
        (Algo::LvrepSac, Pessimism::PenalisedBootstrap, 0, false),
        (Algo::LvrepSac, Pessimism::PenalisedBootstrap, 2, true),
        (Algo::LvrepSac, Pessimism::ModelRollouts, 0, false),
        (Algo::LvrepSac, Pessimism::ModelRollouts, 2, false),
    ] {
        let config = |seed| TrainConfig {
            feature_updates_per_step: k,
            learn_features,
            penalty_refresh_every: 5,
            ..tiny_config(algo, p, seed)
        };
        let run = |seed| train(&inputs, &config(seed), &NoProgress).unwrap();
        let (a, b, c) = (run(3), run(3), run(4));
        assert_eq!(bits(&a.last), bits(&b.last), "{algo:?} {p:?}");
        assert_ne!(bits(&a.last), bits(&c.last), "{algo:?} {p:?}");
        assert_eq!(
            a.curve.iter().map(|r| r.step).collect::<Vec<_>>(),
            [4, 8, 12]
        );
        assert!(a.best.is_none() && a.curve.iter().all(|r| r.eval.is_none()));
        assert!(a.curve.iter().all(|r| r.loss.is_finite()));
        if algo == Algo::LvrepSac {
            assert!(a.curve.iter().all(|r| r.b_data.is_some_and(|b| b >= 0.0)));
        }
        assert_eq!(
            a.curve.iter().all(|r| r.actor_loss.is_some()),
            algo != Algo::Bc
        );
        assert_eq!(
            a.curve
                .iter()
                .all(|r| r.latent_elbo.is_some_and(f64::is_finite)),
            k > 0 && algo == Algo::LvrepSac,
            "the latent ELBO is logged exactly when the model trains"
        );
    }
}

/// An update on two threads ([`sac::Sac::on_threads`]: the critics' step
/// beside the policy's draw, then the actor's step beside the expectile
/// critic's) gives the bits and the logged numbers of one thread, for each
/// actor and critic the update has: Monte Carlo features, so that the
/// second thread draws noise; a policy delay, so that some updates skip
/// the actor; and `+sa+v7` on closed-form features, whose dataset rows are
/// encoded once (the batches carry their encodings), as the benchmark's.
#[test]
fn two_threads_give_the_bits_of_one() {
    let monte_carlo = fitted(LatentKind::Gaussian, FeatureMode::MonteCarlo);
    let closed_form = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let base = || TrainConfig {
        actor_every: 2,
        ..tiny_config(Algo::LvrepSac, Pessimism::PenalisedBootstrap, 7)
    };
    let v7 = || TrainConfig {
        critic_state_action: true,
        bc_weight: 0.4,
        value_expectile: 0.7,
        ..base()
    };
    for (what, (model, penalty, data), config) in [
        ("lvrep_sac", &monte_carlo, base()),
        ("+sa+v7", &monte_carlo, v7()),
        ("+sa+v7, rows encoded once", &closed_form, v7()),
        (
            "weighted, Q baseline",
            &monte_carlo,
            TrainConfig {
                awr_temperature: 1.0,
                ..base()
            },
        ),
        (
            "weighted, V baseline",
            &monte_carlo,
            TrainConfig {
                awr_temperature: 1.0,
                value_expectile: 0.7,
                ..base()
            },
        ),
        (
            "sac",
            &monte_carlo,
            TrainConfig {
                algo: Algo::Sac,
                ..base()
            },
        ),
    ] {
        let meta = no_env_meta(data);
        let inputs = lvrep_inputs(data, &meta, model, penalty);
        let on = |threads| on_threads(threads, || train(&inputs, &config, &NoProgress).unwrap());
        let (one, two) = (on(1), on(2));
        assert_eq!(bits(&one.last), bits(&two.last), "{what}");
        // Every logged number but the wall time.
        let logged = |o: &TrainOutput| {
            o.curve
                .iter()
                .map(|r| {
                    format!(
                        "{:?}",
                        CurveRow {
                            seconds: 0.0,
                            ..r.clone()
                        }
                    )
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(logged(&one), logged(&two), "{what}");
    }
}

/// A batch drawn from a table with its rows' encodings carries, for each
/// of its rows, the x, r̂ and b that encoding the batch gives, bit for bit.
#[test]
fn a_batch_draws_the_encodings_of_its_rows() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let device = cpu().autodiff();
    let f = FeatureMap::new(&model, &penalty, &device)
        .unwrap()
        .with_learned(true)
        .unwrap();
    let table = Table::of(&data).with_encoded(f.encode_rows(&data, 48).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..3 {
        let b = batch(&table, None, 48, 48, &mut rng, &device);
        let [x, r_hat, b_data] = b.encoded.expect("the table has encodings");
        let (want_x, want_r) = sac::CriticInput::encode(&f, b.obs, b.act, &mut rng);
        let want_b = sac::CriticInput::penalty(&f, want_x.clone());
        let bits = |t: Tensor<2>| {
            read(t)
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(x), bits(want_x));
        assert_eq!(bits(r_hat), bits(want_r));
        assert_eq!(bits(b_data), bits(want_b));
    }
}

/// The dataset rows' φ, r̂ and b computed once give the policy, and every
/// logged number, of encoding them in every batch, bit for bit: each
/// critic input (φ; [φ, z̄]; [φ, μ, σ²]; [φ, x]) and both latents, with a batch
/// size that leaves a short last chunk (800 rows, 48 a batch).
#[test]
fn encoding_the_rows_once_changes_no_bit() {
    for kind in [LatentKind::Gaussian, LatentKind::Categorical] {
        let (model, penalty, data) = fitted(kind, FeatureMode::ClosedForm);
        let meta = no_env_meta(&data);
        let inputs = lvrep_inputs(&data, &meta, &model, &penalty);
        let gaussian = kind == LatentKind::Gaussian;
        for (critic_latent, critic_state_action, learn_features) in [
            (false, false, false),
            (true, false, false),
            (false, true, false),
            (false, false, gaussian),
        ] {
            let config = TrainConfig {
                batch_size: 48,
                critic_latent,
                critic_state_action,
                learn_features,
                ..tiny_config(Algo::LvrepSac, Pessimism::PenalisedBootstrap, 5)
            };
            let run = |max| train_with(&inputs, &config, &NoProgress, max).unwrap();
            let (once, per_batch) = (run(ENCODE_ONCE_MAX), run(0));
            let what = format!(
                "{kind:?} latent {critic_latent} (s, a) {critic_state_action} learned {learn_features}"
            );
            assert_eq!(bits(&once.last), bits(&per_batch.last), "{what}");
            let logged = |o: &TrainOutput| {
                o.curve
                    .iter()
                    .map(|r| {
                        format!(
                            "{:?}",
                            (
                                r.loss,
                                r.actor_loss,
                                r.alpha,
                                r.q_mean,
                                r.b_data,
                                r.b_policy
                            )
                        )
                    })
                    .collect::<Vec<_>>()
            };
            assert_eq!(logged(&once), logged(&per_batch), "{what}");
        }
    }
}

#[test]
fn sac_without_a_penalty_and_a_mismatched_penalty_are_refused() {
    let (_, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let (_, meta) = linear_gaussian_with(1, 2, 0, 1.0);
    let no = Inputs {
        data: &data,
        meta: &meta,
        lvrep: None,
    };
    let e = train(
        &no,
        &tiny_config(Algo::LvrepSac, Pessimism::PenalisedBootstrap, 0),
        &NoProgress,
    )
    .unwrap_err();
    assert!(e.to_string().contains("needs a latent model"), "{e}");
    // A categorical model with the Gaussian model's penalty.
    let (cat, _, _) = fitted(LatentKind::Categorical, FeatureMode::ClosedForm);
    let e = FeatureMap::new(&cat, &penalty, &cpu()).err().unwrap();
    assert!(
        e.to_string()
            .contains("was not built for this categorical model"),
        "{e}"
    );
}

/// Σ recomputed from an unchanged model is the penalty's own Σ, bit for bit
/// (same features, same chunks, same order); a moved target network gives
/// another.
#[test]
fn refreshing_the_penalty_from_the_same_model_changes_nothing() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::MonteCarlo);
    let again =
        crate::penalty::dataset::refit(&model, &penalty, &data.obs, &data.action, &NoProgress)
            .unwrap();
    assert_eq!(again, penalty);
    let mut t = latent::LatentTrainer::new(&model, ChaCha8Rng::seed_from_u64(1), &cpu().autodiff());
    t.update(&data, 3, 32, 0.5).unwrap();
    let moved = crate::penalty::dataset::refit(
        &t.target_model(),
        &penalty,
        &data.obs,
        &data.action,
        &NoProgress,
    )
    .unwrap();
    assert_ne!(moved.factor, penalty.factor);
    assert_eq!(moved.rff, penalty.rff);
}

/// `bc_weight` pulls the policy to the logged actions: after the same
/// steps from the same seed, the deterministic actions are much nearer the
/// data's with it than without it (mean squared distance in action units).
#[test]
fn the_behaviour_term_pulls_the_policy_to_the_data() {
    let (model, penalty, mut data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    // A behaviour policy the data can show: a = (0.4 sin s₀, −0.3).
    for i in 0..data.len() {
        let s0 = data.obs[i * 3];
        data.action[i * 2] = 0.4 * s0.sin();
        data.action[i * 2 + 1] = -0.3;
    }
    let meta = no_env_meta(&data);
    let inputs = lvrep_inputs(&data, &meta, &model, &penalty);
    let distance = |bc_weight: f64| {
        let config = TrainConfig {
            steps: 300,
            log_every: 100,
            actor_lr: 3e-3,
            bc_weight,
            ..tiny_config(Algo::LvrepSac, Pessimism::PenalisedBootstrap, 1)
        };
        let out = train(&inputs, &config, &NoProgress).unwrap();
        let actor = Actor::new(out.last.config.clone(), &out.last.tensors).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (mut sum, mut a) = (0.0, Vec::new());
        for i in 0..data.len() {
            let row = data.row(i);
            let o: Vec<f64> = row.obs.iter().map(|&x| f64::from(x)).collect();
            actor.act(&o, Sampling::DETERMINISTIC, &mut rng, &mut a);
            sum += a
                .iter()
                .zip(row.action)
                .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
                .sum::<f64>();
        }
        sum / data.len() as f64
    };
    let (without, with) = (distance(0.0), distance(10.0));
    println!("mean squared distance to the logged actions: {without:.4} without, {with:.4} with");
    assert!(with < 0.5 * without, "{with} vs {without}");
}

/// TD3's target smoothing against a direct computation.
#[test]
fn target_smoothing_clips_the_noise_then_the_action() {
    let device = cpu();
    let a = [0.9f32, -0.2, 0.0, -0.95];
    let eps = [1.0f32, -3.0, 0.1, -0.4];
    let (std, clip) = (0.2, 0.5);
    let got = read(super::sac::smoothed(
        matrix(a.to_vec(), 2, 2, &device),
        matrix(eps.to_vec(), 2, 2, &device),
        std,
        clip,
    ))
    .unwrap();
    let want: Vec<f32> = a
        .iter()
        .zip(eps)
        .map(|(&a, e)| (a + (0.2 * e).clamp(-0.5, 0.5)).clamp(-1.0, 1.0))
        .collect();
    assert_eq!(got.len(), 4);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-6, "{got:?} against {want:?}");
    }
    // Both clips act: 0.9 + 0.2 → 1, −3·0.2 → −0.5, −0.95 − 0.08 → −1.
    for (w, x) in want.iter().zip([1.0, -0.7, 0.02, -1.0]) {
        assert!((w - x).abs() < 1e-6, "{want:?}");
    }
}

/// With `actor_every` past the last step only step 1 updates the actor:
/// its bits after 12 steps are those after 1. The target smoothing enters
/// the update (other bits), for both SAC algorithms.
#[test]
fn actor_every_delays_the_actor_and_target_noise_enters() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let meta = no_env_meta(&data);
    let inputs = lvrep_inputs(&data, &meta, &model, &penalty);
    for algo in [Algo::Sac, Algo::LvrepSac] {
        let run = |steps, actor_every, target_noise| {
            let config = TrainConfig {
                steps,
                log_every: 1,
                actor_every,
                target_noise,
                ..tiny_config(algo, Pessimism::PenalisedBootstrap, 3)
            };
            let out = train(&inputs, &config, &NoProgress).unwrap();
            assert!(
                out.curve
                    .iter()
                    .all(|r| r.actor_loss.is_some_and(f64::is_finite))
            );
            bits(&out.last)
        };
        let once = run(1, 1, 0.0);
        assert_eq!(run(12, 13, 0.0), once, "{algo:?}");
        assert_ne!(run(12, 1, 0.0), once, "{algo:?}");
        assert_ne!(run(12, 1, 0.2), run(12, 1, 0.0), "{algo:?}");
    }
}

/// The advantage-weighted actor (`sac` and `lvrep_sac`): the same seed
/// gives the same bits, another does not, and every curve row logs the
/// weights' effective share of the batch, in (0, 1]; without it, none.
/// Under the expectile critic as well, which changes the result and logs
/// no b at the policy's actions (it reads none); and the expectile critic
/// changes the Q-term actor's result too.
#[test]
fn the_advantage_weighted_actor_repeats_and_logs_its_weights_share() {
    let (model, penalty, data) = fitted(LatentKind::Gaussian, FeatureMode::ClosedForm);
    let meta = no_env_meta(&data);
    let inputs = lvrep_inputs(&data, &meta, &model, &penalty);
    for algo in [Algo::Sac, Algo::LvrepSac] {
        let run = |seed, awr_temperature, value_expectile| {
            let config = TrainConfig {
                awr_temperature,
                value_expectile,
                ..tiny_config(algo, Pessimism::PenalisedBootstrap, seed)
            };
            train(&inputs, &config, &NoProgress).unwrap()
        };
        for expectile in [0.0, 0.7] {
            let (a, b, c) = (
                run(3, 1.0, expectile),
                run(3, 1.0, expectile),
                run(4, 1.0, expectile),
            );
            assert_eq!(bits(&a.last), bits(&b.last), "{algo:?}");
            assert_ne!(bits(&a.last), bits(&c.last), "{algo:?}");
            assert!(
                a.curve
                    .iter()
                    .all(|r| r.awr_share.is_some_and(|x| x > 0.0 && x <= 1.0)
                        && r.b_data.is_some_and(f64::is_finite)
                        && r.b_policy.is_some() == (expectile == 0.0)),
                "{algo:?}: {:?}",
                a.curve
            );
        }
        assert_ne!(
            bits(&run(3, 1.0, 0.7).last),
            bits(&run(3, 1.0, 0.0).last),
            "{algo:?}"
        );
        let q_term = run(3, 0.0, 0.0);
        assert!(q_term.curve.iter().all(|r| r.awr_share.is_none()));
        assert_ne!(bits(&run(3, 0.0, 0.7).last), bits(&q_term.last), "{algo:?}");
    }
}

/// The frame of an actor with one hidden layer of 16 on `od` observations
/// and `ad` actions in [−1, 1] (so raw actions are unit actions).
fn unit_frame(od: usize, ad: usize, d: &Device) -> Frame {
    Frame::of(
        PolicyConfig::new(
            od,
            vec![16],
            Activation::Relu,
            vec![-1.0; ad],
            vec![1.0; ad],
        ),
        d,
    )
}

/// A batch of `rows` rows of states `obs` and logged actions `act` (row
/// major), each its own next state, reward 0, not done.
fn still_batch(obs: &[f32], act: &[f32], rows: usize, d: &Device) -> Batch {
    let (od, ad) = (obs.len() / rows, act.len() / rows);
    Batch {
        obs: matrix(obs.to_vec(), rows, od, d),
        act: matrix(act.to_vec(), rows, ad, d),
        reward: matrix(vec![0.0; rows], rows, 1, d),
        next_obs: matrix(obs.to_vec(), rows, od, d),
        not_done: matrix(vec![1.0; rows], rows, 1, d),
        encoded: None,
    }
}

/// SAC's numbers for a unit test's update of actions of `ad` dimensions:
/// `train`'s defaults, so no penalty, no behaviour term, no target
/// smoothing.
fn hyper(ad: usize) -> sac::Hyper {
    sac::Hyper::of(&TrainConfig::default(), ad, false)
}

/// The advantage weights against a direct computation: exp(τ (A − mean A)
/// / sd(A)) with the batch's (unbiased) sd, capped; equal advantages
/// weigh 1. And the share of the rows that weights keep.
#[test]
fn advantage_weights_are_capped_exponentials_of_scaled_advantages() {
    let d = cpu();
    let adv = [0.5f32, -1.0, 2.0, 0.0, 3.0];
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / n;
    let var = adv
        .iter()
        .map(|&a| (f64::from(a) - mean).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    let (tau, max) = (2.0, 5.0);
    let w = sac::advantage_weights(matrix(adv.to_vec(), adv.len(), 1, &d), tau, max).unwrap();
    let got = read(w).unwrap();
    for (&a, &g) in adv.iter().zip(&got) {
        let want = (tau * (f64::from(a) - mean) / var.sqrt()).exp().min(max);
        assert!(
            (f64::from(g) - want).abs() < 1e-5 * want.max(1.0),
            "{a}: {g} against {want}"
        );
    }
    assert!(got.contains(&5.0), "the cap binds: {got:?}");
    let flat = sac::advantage_weights(matrix(vec![1.5; 4], 4, 1, &d), tau, max).unwrap();
    assert_eq!(read(flat).unwrap(), vec![1.0; 4]);
    // Their effective share of the rows, (Σw)² / (B Σw²).
    let share = |w: Vec<f32>| sac::effective_share(matrix(w.clone(), w.len(), 1, &d)).unwrap();
    assert_eq!(share(vec![2.0; 4]), 1.0);
    assert_eq!(share(vec![1.0, 0.0, 0.0, 0.0]), 0.25);
    assert!((share(vec![3.0, 1.0]) - 0.8).abs() < 1e-12);
}

/// The expectile loss against a direct computation, and its minimiser
/// over a constant V: the τ-expectile of the targets (found by bisection
/// of Σ |τ − 1(q < v)| (q − v) = 0), above their mean for τ > ½.
#[test]
fn the_expectile_loss_weighs_residuals_above_by_tau() {
    let d = cpu();
    let u = [0.5f32, -1.0, 2.0, 0.0, -3.0];
    let tau = 0.7;
    let want = u
        .iter()
        .map(|&x| {
            let x = f64::from(x);
            (if x < 0.0 { 1.0 - tau } else { tau }) * x * x
        })
        .sum::<f64>()
        / u.len() as f64;
    let got = sac::expectile_loss(matrix(u.to_vec(), u.len(), 1, &d), tau);
    assert!((scalar(got).unwrap() - want).abs() < 1e-6);
}

/// Under the expectile critic no critic reads a policy action: every (s,
/// a) the critics' input encodes is a logged one. Fixed critics (no
/// learning rate) leave V to converge to the τ-expectile of min Q(s, aᵢ)
/// over the logged actions of its one state.
#[test]
fn the_expectile_critic_reads_logged_actions_only_and_fits_the_expectile() {
    /// [`sac::StateAction`] that keeps every action it encodes.
    struct Recorded(Mutex<Vec<Vec<f32>>>);
    impl sac::CriticInput for Recorded {
        fn encode(
            &self,
            obs: Tensor<2>,
            act: Tensor<2>,
            rng: &mut ChaCha8Rng,
        ) -> (Tensor<2>, Tensor<2>) {
            self.0.lock().unwrap().push(read(act.clone()).unwrap());
            sac::StateAction(None).encode(obs, act, rng)
        }
        fn penalty(&self, x: Tensor<2>) -> Tensor<2> {
            sac::StateAction(None).penalty(x)
        }
    }
    let d = cpu().autodiff();
    let (od, ad, rows) = (3, 2, 32);
    let frame = unit_frame(od, ad, &d);
    let obs: Vec<f32> = (0..rows).flat_map(|_| [0.3f32, -0.2, 0.1]).collect();
    let act = seeded(rows * ad, 2, 0.9);
    let critics = Critics::on_input(od + ad, &[16], &mut ChaCha8Rng::seed_from_u64(5), &d);
    let q = read(critics.min(
        Tensor::cat(
            vec![
                matrix(obs.clone(), rows, od, &d),
                matrix(act.clone(), rows, ad, &d),
            ],
            1,
        ),
        matrix(vec![0.0; rows], rows, 1, &d),
    ))
    .unwrap();
    let tau = 0.8;
    let (mut lo, mut hi) = (-10.0f64, 10.0);
    for _ in 0..100 {
        let v = (lo + hi) / 2.0;
        let g: f64 = q
            .iter()
            .map(|&q| {
                let r = f64::from(q) - v;
                (if r < 0.0 { 1.0 - tau } else { tau }) * r
            })
            .sum();
        if g > 0.0 { lo = v } else { hi = v }
    }
    let mean = q.iter().map(|&q| f64::from(q)).sum::<f64>() / rows as f64;
    assert!(lo > mean + 1e-3, "the expectile {lo} above the mean {mean}");
    let input = Recorded(Mutex::new(Vec::new()));
    let mut sac = Sac::new(critics.clone(), 1e-3, &d).with_value(ValueNet::init(
        od,
        &[16],
        &mut ChaCha8Rng::seed_from_u64(8),
        &d,
    ));
    // V learns at critic_lr; the test holds the critics fixed by putting
    // them back after each update.
    let hp = sac::Hyper {
        critic_lr: 1e-2,
        awr_temperature: 1.0,
        value_expectile: tau,
        ..hyper(ad)
    };
    let mut actor = ActorNet::init(od, ad, &[16], &mut ChaCha8Rng::seed_from_u64(6), &d);
    let mut noise = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..1500 {
        let b = still_batch(&obs, &act, rows, &d);
        sac.update(&mut actor, &frame, b, &input, &hp, &mut noise, &d)
            .expect("an update");
        sac.critics = critics.clone();
        sac.target = critics.frozen();
    }
    for a in input.0.lock().unwrap().iter() {
        assert_eq!(a, &act, "a critic read an action not logged");
    }
    let v = read(
        sac.value
            .as_ref()
            .expect("a value")
            .net
            .forward(frame.norm(matrix(obs[..od].to_vec(), 1, od, &d))),
    )
    .unwrap()[0];
    assert!(
        (f64::from(v) - lo).abs() < 0.01 * lo.abs().max(1.0),
        "V {v} against the expectile {lo}"
    );
}

/// With `awr_temperature` the actor reweights the logged actions by their
/// advantage: one state logged with two actions, fixed critics (no
/// learning rate) that prefer one of them. A high temperature draws the
/// actor's action to the preferred one, a low one leaves it at their mean,
/// and τ = 1 puts it at the weighted mean the weights give.
#[test]
fn the_advantage_weighted_actor_moves_to_the_better_logged_action() {
    let d = cpu().autodiff();
    let (od, ad, rows) = (3, 2, 32);
    let frame = unit_frame(od, ad, &d);
    let obs: Vec<f32> = (0..rows).flat_map(|_| [0.3f32, -0.2, 0.1]).collect();
    let act: Vec<f32> = (0..rows)
        .flat_map(|i| if i % 2 == 0 { [0.5f32; 2] } else { [-0.5; 2] })
        .collect();
    let critics = Critics::on_input(od + ad, &[16], &mut ChaCha8Rng::seed_from_u64(5), &d);
    let input = sac::StateAction(None);
    // Which of the two logged actions the fixed critics prefer.
    let q_at = |a: f32| {
        let x = matrix(vec![0.3, -0.2, 0.1, a, a], 1, od + ad, &d);
        read(critics.min(x, matrix(vec![0.0], 1, 1, &d))).unwrap()[0]
    };
    let better = if q_at(0.5) > q_at(-0.5) { 0.5 } else { -0.5 };
    let run = |temperature: f64| {
        let mut sac = Sac::new(critics.clone(), 1e-3, &d);
        let mut actor = ActorNet::init(od, ad, &[16], &mut ChaCha8Rng::seed_from_u64(6), &d);
        let hp = sac::Hyper {
            actor_lr: 1e-2,
            critic_lr: 0.0,
            alpha_lr: 0.0,
            awr_temperature: temperature,
            ..hyper(ad)
        };
        let mut noise = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..400 {
            let b = still_batch(&obs, &act, rows, &d);
            sac.update(&mut actor, &frame, b, &input, &hp, &mut noise, &d)
                .expect("an update");
        }
        read(actor.deterministic(frame.norm(matrix(obs[..od].to_vec(), 1, od, &d)))).unwrap()
    };
    for a in run(5.0) {
        assert!(
            (a - better).abs() < 0.02,
            "{a} against the better action {better}"
        );
    }
    for a in run(1e-6) {
        assert!(a.abs() < 0.02, "{a} against the actions' mean 0");
    }
    // At τ = 1 the standardised advantages are ±√((n−1)/n) (half the rows
    // each), so the weighted mean of ±0.5 is 0.5·tanh(√((n−1)/n)).
    let z = ((rows - 1) as f32 / rows as f32).sqrt();
    for a in run(1.0) {
        let want = better * z.tanh();
        assert!(
            (a - want).abs() < 0.02,
            "{a} against the weighted mean {want}"
        );
    }
}

/// With `actor_q1` the actor follows Q₁ alone (TD3's): where Q₂ lies far
/// above Q₁, so that min(Q₁, Q₂) is Q₁, the actor's bits after an update
/// are those of the min; where Q₂ lies far below, they are not.
#[test]
fn the_actor_on_q1_follows_q1_alone() {
    let d = cpu().autodiff();
    let (od, ad, rows) = (3, 2, 32);
    let frame = unit_frame(od, ad, &d);
    let run = |shift: f32, actor_q1: bool| {
        let mut critics = Critics::on_input(od + ad, &[16], &mut ChaCha8Rng::seed_from_u64(5), &d);
        let last = critics.q2.mlp.layers.last_mut().expect("a layer");
        let bias = last.bias.take().expect("a bias").val();
        last.bias = Some(burn::module::Param::from_tensor((bias + shift).detach()));
        let mut sac = Sac::new(critics, 0.1, &d);
        let mut actor = ActorNet::init(od, ad, &[16], &mut ChaCha8Rng::seed_from_u64(6), &d);
        let b = Batch {
            obs: matrix(seeded(rows * od, 1, 1.0), rows, od, &d),
            act: matrix(seeded(rows * ad, 2, 0.5), rows, ad, &d),
            reward: matrix(seeded(rows, 3, 1.0), rows, 1, &d),
            next_obs: matrix(seeded(rows * od, 4, 1.0), rows, od, &d),
            not_done: matrix(vec![1.0; rows], rows, 1, &d),
            encoded: None,
        };
        let hp = sac::Hyper {
            bc_weight: 0.4,
            actor_q1,
            ..hyper(ad)
        };
        let mut noise = ChaCha8Rng::seed_from_u64(7);
        let input = sac::StateAction(None);
        sac.update(&mut actor, &frame, b, &input, &hp, &mut noise, &d)
            .expect("an update");
        actor.tensors().expect("the actor")
    };
    assert_eq!(run(1e3, true), run(1e3, false));
    assert_ne!(run(-1e3, true), run(-1e3, false));
}

/// The critics' targets under `policy_target_weight` λ against their two
/// ends: at λ = 0 V(s′) itself, at λ = 1 the bits of SAC's targets (no
/// expectile critic; the same noise), between them (1−λ) of the one plus
/// λ of the other, here with b in both the targets and the mix.
#[test]
fn the_policy_target_weight_mixes_v_with_sacs_target() {
    struct Penalised;
    impl sac::CriticInput for Penalised {
        fn encode(
            &self,
            obs: Tensor<2>,
            act: Tensor<2>,
            rng: &mut ChaCha8Rng,
        ) -> (Tensor<2>, Tensor<2>) {
            sac::StateAction(None).encode(obs, act, rng)
        }
        fn penalty(&self, x: Tensor<2>) -> Tensor<2> {
            x.square().sum_dim(1)
        }
    }
    let d = cpu().autodiff();
    let (od, ad, rows) = (3, 2, 16);
    let frame = unit_frame(od, ad, &d);
    let critics = Critics::on_input(od + ad, &[16], &mut ChaCha8Rng::seed_from_u64(5), &d);
    let net = ValueNet::init(od, &[16], &mut ChaCha8Rng::seed_from_u64(8), &d);
    let plain = Sac::new(critics.clone(), 0.2, &d);
    let with_v = Sac::new(critics, 0.2, &d).with_value(net.clone());
    let actor = ActorNet::init(od, ad, &[16], &mut ChaCha8Rng::seed_from_u64(6), &d);
    let next_obs = matrix(seeded(rows * od, 4, 1.0), rows, od, &d);
    let gated = |sac: &Sac, policy_target_weight, data_spread| {
        let hp = sac::Hyper {
            value_expectile: 0.7,
            policy_target_weight,
            target_noise: 0.2,
            next_b: -0.3,
            ..hyper(ad)
        };
        let mut noise = ChaCha8Rng::seed_from_u64(7);
        let v = sac.next_value(
            &actor,
            &frame,
            next_obs.clone(),
            ad,
            &Penalised,
            &hp,
            data_spread,
            &mut noise,
            &d,
        );
        read(v).expect("v")
    };
    let v = |sac: &Sac, policy_target_weight| gated(sac, policy_target_weight, None);
    let sac_target = v(&plain, 0.0);
    assert_eq!(v(&with_v, 1.0), sac_target);
    let v_next = read(net.forward(frame.norm(next_obs.clone()))).expect("V");
    assert_eq!(v(&with_v, 0.0), v_next);
    assert_ne!(v_next, sac_target);
    let lambda = 0.3;
    let close = |m: f64, want: f64| {
        assert!(
            (m - want).abs() < 1e-5 * want.abs().max(1.0),
            "{m} against {want}"
        )
    };
    let mixed = v(&with_v, lambda);
    for ((m, v), p) in mixed.iter().zip(&v_next).zip(&sac_target) {
        close(
            f64::from(*m),
            (1.0 - lambda) * f64::from(*v) + lambda * f64::from(*p),
        );
    }

    // The gate: at d̄ = 0 V(s′) itself; at a d̄ above every row's dᵢ the
    // ungated mix; between them each row's weight λ·min(1, d̄/dᵢ), so
    // that where it is below λ at both of two d̄ it scales with d̄.
    assert_eq!(gated(&with_v, lambda, Some(0.0)), v_next);
    for (m, want) in gated(&with_v, lambda, Some(1e30)).iter().zip(&mixed) {
        close(f64::from(*m), f64::from(*want));
    }
    let weight = |d_data| -> Vec<f64> {
        let m = gated(&with_v, lambda, Some(d_data));
        m.iter()
            .zip(&v_next)
            .zip(&sac_target)
            .map(|((m, v), p)| f64::from(m - v) / f64::from(p - v))
            .collect()
    };
    let (low, high) = (weight(1e-3), weight(2e-3));
    let mut scaled = 0;
    for (l, h) in low.iter().zip(&high) {
        assert!(*l >= -1e-4 && *h <= lambda + 1e-4 && l <= h, "{l} {h}");
        if *h < 0.9 * lambda {
            close(*h, 2.0 * l);
            scaled += 1;
        }
    }
    assert!(scaled > 0, "no row below the cap: {high:?}");
}
