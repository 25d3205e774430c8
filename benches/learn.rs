//! Learning throughput against PyTorch and numpy on CPU, same machine, same
//! run, same thread count (`scripts/bench_learn.py` is the peer):
//! - ELBO steps/s of LV-Rep-C at the paper's sizes (hidden 256, 256; z of
//!   256; batch 256; obs 17, action 6 as HalfCheetah), through `model::fit`;
//! - LV-Rep SAC updates/s (penalised bootstrap, φ of m = 256 closed-form
//!   random features, actor (256, 256), critics (256, 256, 1), batch 256)
//!   through `policy::train::train`;
//! - Σ = Σ φφᵀ over 1M rows at m = 256 in float64 (8192-row chunks) through
//!   `penalty::Accumulator`, against numpy's `S += X.T @ X`.
//!
//! Writes `reports/bench/learn.json` with the ratios against the aims (≥ 1×
//! PyTorch for the networks, ≥ 1× numpy for Σ). `LVREP_BENCH_LEARN_STEPS`
//! sets the steps per measurement (default 200); each rate is the best of 3.
//! The PyTorch venv is `.venv-bench/` (`scripts/setup-bench-python.sh`).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use faer::Mat;
use lvrep::dataset::{DatasetMeta, Row, Transitions};
use lvrep::model::ModelConfig;
use lvrep::penalty::{Accumulator, PenaltyConfig};
use lvrep::policy::train::{Inputs, TrainConfig, train};
use lvrep::progress::NoProgress;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

const OBS: usize = 17;
const ACT: usize = 6;
const ROUNDS: usize = 3;

fn dataset() -> (Transitions, DatasetMeta) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut t = Transitions::new(OBS, ACT);
    let mut n =
        |k: usize| -> Vec<f32> { (0..k).map(|_| StandardNormal.sample(&mut rng)).collect() };
    for e in 0..128u32 {
        for s in 0..100u32 {
            let (obs, next) = (n(OBS), n(OBS));
            let act: Vec<f32> = n(ACT).into_iter().map(|x: f32| x.tanh()).collect();
            let reward = n(1)[0];
            t.push(&Row {
                episode: e,
                step: s,
                obs: &obs,
                action: &act,
                reward,
                next_obs: &next,
                terminated: false,
                truncated: s == 99,
                timestamp_ns: None,
            });
        }
    }
    let meta = DatasetMeta {
        obs_dim: OBS,
        act_dim: ACT,
        env: None,
        source: vec![],
        episodes: 128,
        transitions: t.len() as u64,
        lvrep_version: lvrep::VERSION.into(),
    };
    (t, meta)
}

fn main() {
    let steps: usize = std::env::var("LVREP_BENCH_LEARN_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let threads = rayon::current_num_threads();
    let (data, meta) = dataset();

    // ELBO steps/s: one epoch of `steps` steps per fit; the first fit warms up.
    let fit_config = ModelConfig {
        hidden: vec![256, 256],
        latent_dim: 256,
        batch_size: 256,
        epochs: 1,
        steps_per_epoch: Some(steps),
        validation_fraction: 0.0,
        ..Default::default()
    };
    let mut elbo: f64 = 0.0;
    let mut model = None;
    for round in 0..=ROUNDS {
        let out = lvrep::model::fit(&data, &meta, &fit_config, &NoProgress).expect("fit");
        if round > 0 {
            elbo = elbo.max(steps as f64 / out.epochs[0].train_seconds);
        }
        model = Some(out.model);
    }
    let model = model.expect("a model");
    eprintln!("lvrep: {elbo:.1} ELBO steps/s");

    // SAC updates/s.
    let (penalty, _) = lvrep::penalty::dataset::fit(
        &model,
        &data.obs,
        &data.action,
        &PenaltyConfig::default(),
        &NoProgress,
    )
    .expect("penalty");
    let inputs = Inputs {
        data: &data,
        meta: &meta,
        lvrep: Some((&model, &penalty)),
    };
    let train_config = TrainConfig {
        steps: steps as u64,
        log_every: steps as u64,
        eval_every: 0,
        ..Default::default()
    };
    let mut sac: f64 = 0.0;
    for round in 0..=ROUNDS {
        let out = train(&inputs, &train_config, &NoProgress).expect("train");
        if round > 0 {
            sac = sac.max(out.updates_per_second);
        }
    }
    eprintln!("lvrep: {sac:.1} SAC updates/s");

    // Σ over 1M rows, the same 8192-row block added again and again.
    let (rows, chunk, m) = (1_000_000usize, 8192usize, 256usize);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let block = Mat::from_fn(chunk, m, |_, _| {
        let x: f64 = StandardNormal.sample(&mut rng);
        x
    });
    let mut sigma = f64::INFINITY;
    for _ in 0..ROUNDS {
        let t0 = Instant::now();
        let mut acc = Accumulator::new(m);
        let mut done = 0;
        while done < rows {
            let k = chunk.min(rows - done);
            acc.add(block.as_ref().subrows(0, k)).expect("add");
            done += k;
        }
        std::hint::black_box(acc.gram());
        sigma = sigma.min(t0.elapsed().as_secs_f64());
    }
    eprintln!("lvrep: Σ of 1M × 256 in {sigma:.3} s");

    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let python = std::env::var_os("LVREP_BENCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".venv-bench/bin/python"));
    let out = Command::new(&python)
        .arg(root.join("scripts/bench_learn.py"))
        .arg(threads.to_string())
        .arg(steps.to_string())
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (run scripts/setup-bench-python.sh)",
                python.display()
            )
        });
    assert!(
        out.status.success(),
        "bench_learn.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let peer: Value = serde_json::from_slice(&out.stdout).expect("the peer's JSON");
    let ratio = |a: f64, b: f64| (a / b * 1000.0).round() / 1000.0;
    let torch_elbo = peer["elbo_steps_per_s"].as_f64().expect("elbo");
    let torch_sac = peer["sac_updates_per_s"].as_f64().expect("sac");
    let numpy_sigma = peer["sigma_seconds"].as_f64().expect("sigma");
    let report = json!({
        "what": "LV-Rep learning throughput on CPU against PyTorch and numpy, same machine, same run, same thread count",
        "threads": threads,
        "lvrep_learner_threads": 1,
        "method": "both sides get the same threads; lvrep's fit and train compute the networks on one of them (model::on_one_thread, measured faster than two at these sizes), torch uses all; Σ: both use all",
        "steps_per_measurement": steps,
        "peer": { "torch": peer["torch_version"], "numpy": peer["numpy_version"] },
        "elbo_steps_per_s": { "lvrep": elbo, "torch": torch_elbo, "ratio": ratio(elbo, torch_elbo), "aim": 1.0 },
        "sac_updates_per_s": { "lvrep": sac, "torch": torch_sac, "ratio": ratio(sac, torch_sac), "aim": 1.0 },
        "sigma_1m_x_256_seconds": { "lvrep": sigma, "numpy": numpy_sigma, "speedup": ratio(numpy_sigma, sigma), "aim": 1.0 },
    });
    let path = root.join("reports/bench/learn.json");
    let text = serde_json::to_string_pretty(&report).expect("json") + "\n";
    std::fs::write(&path, &text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    println!("{text}");
}
