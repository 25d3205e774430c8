//! `lvrep train` through the real binary, on a Hopper log that `lvrep
//! collect` wrote: the policy directory it writes is what `lvrep evaluate`
//! reads (and scores exactly as the training's own last evaluation did),
//! the learning curve and its files, the cache, behaviour cloning without a
//! penalty, and bad input (exit code 1, a message naming the problem).

use crate::common;

use std::path::Path;

use common::*;

const PENALTY: &str = "num_features = 32\n";
const TRAIN: &str = "steps = 60\nbatch_size = 64\nactor_hidden = [32]\ncritic_hidden = [32]\neval_every = 30\neval_episodes = 3\nlog_every = 10\nseed = 2\n";

/// collect → ingest → fit → penalty for `env`, as files under `dir`.
fn prepare(dir: &Path, env: &str, name: &str) {
    collect_ingest_fit(dir, env, name);
    std::fs::write(dir.join("penalty.toml"), PENALTY).unwrap();
    std::fs::write(dir.join("train.toml"), TRAIN).unwrap();
    run_ok(
        dir,
        &[
            "penalty",
            "--data",
            &format!("{name}.parquet"),
            "--model",
            &format!("runs/{name}-model"),
            "--config",
            "penalty.toml",
            "--out",
            &format!("runs/{name}-penalty"),
        ],
    );
}

#[test]
fn train_writes_a_policy_that_evaluate_scores_the_same_and_is_cached() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    prepare(dir, "Hopper-v5", "hopper");
    let args = [
        "train",
        "--data",
        "hopper.parquet",
        "--penalty",
        "runs/hopper-penalty",
        "--model",
        "runs/hopper-model",
        "--config",
        "train.toml",
        "--out",
        "runs/policy",
    ];
    let first = run_ok(dir, &args);
    assert_eq!(first["reused"], false);
    let out = dir.join("runs/policy");
    for f in [
        "config.json",
        "actor.safetensors",
        "best/config.json",
        "best/actor.safetensors",
        "train.json",
        "curve.csv",
        "learning_curve.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let report = read_json(&out.join("train.json"));
    let curve = report["curve"].as_array().unwrap();
    let steps: Vec<u64> = curve.iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [10, 20, 30, 40, 50, 60]);
    let evals: Vec<&serde_json::Value> = curve.iter().filter(|r| !r["eval"].is_null()).collect();
    assert_eq!(evals.len(), 2, "evaluations at steps 30 and 60");
    for r in curve {
        assert!(r["loss"].as_f64().unwrap().is_finite());
        assert!(r["b_data"].as_f64().unwrap() >= 0.0 && r["b_policy"].as_f64().unwrap() >= 0.0);
    }
    let csv = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert!(csv.starts_with("step,seconds,loss,"));
    assert_eq!(csv.lines().count(), 1 + curve.len());
    assert_eq!(report["config"]["steps"], 60);
    assert_eq!(report["config"]["gamma"], 0.99, "defaults are written out");

    // `evaluate` reads the policy and, on the training's evaluation seed
    // and episodes, gets the return of the last evaluation exactly.
    let last = report["last"]["eval"]["return_mean"].as_f64().unwrap();
    let e = run_ok(
        dir,
        &[
            "evaluate",
            "--policy",
            "runs/policy",
            "--env",
            "Hopper-v5",
            "--episodes",
            "3",
            "--seed",
            "2",
            "--out",
            "eval.json",
        ],
    );
    assert_eq!(e["result"]["return"]["mean"].as_f64().unwrap(), last);
    let best = report["best"]["eval"]["return_mean"].as_f64().unwrap();
    assert!(best >= last);

    let second = run_ok(dir, &args);
    assert_eq!(second["reused"], true);
    assert_eq!(second["key"], first["key"]);

    // Behaviour cloning needs no penalty.
    let bc = run_ok(
        dir,
        &[
            "train",
            "--algo",
            "bc",
            "--data",
            "hopper.parquet",
            "--config",
            "train.toml",
            "--out",
            "runs/bc",
        ],
    );
    assert_eq!(bc["result"]["algo"], "bc");
    assert!(dir.join("runs/bc/config.json").is_file());
    let bc_report = read_json(&dir.join("runs/bc/train.json"));
    assert!(bc_report["curve"][0]["actor_loss"].is_null());

    // Nor does SAC with the critic on (s, a), which logs its losses.
    let sac = run_ok(
        dir,
        &[
            "train",
            "--algo",
            "sac",
            "--data",
            "hopper.parquet",
            "--config",
            "train.toml",
            "--out",
            "runs/sac",
        ],
    );
    assert_eq!(sac["result"]["algo"], "sac");
    let sac_report = read_json(&dir.join("runs/sac/train.json"));
    for r in sac_report["curve"].as_array().unwrap() {
        assert!(r["actor_loss"].as_f64().unwrap().is_finite());
        assert_eq!(r["b_data"], 0.0);
    }
    assert_ne!(sac["key"], bc["key"]);
}

#[test]
fn bad_input_is_exit_code_1() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    prepare(dir, "Hopper-v5", "hopper");
    prepare(dir, "HalfCheetah-v5", "hc");
    let train = |extra: &[&str]| {
        let mut a = vec!["train", "--config", "train.toml", "--out", "runs/x"];
        a.extend_from_slice(extra);
        run_bad(dir, &a)
    };
    // A penalty (and model) of HalfCheetah on a Hopper dataset.
    let e = train(&["--data", "hopper.parquet", "--penalty", "runs/hc-penalty"]);
    assert!(e.contains("obs_dim 11") && e.contains("obs_dim 17"), "{e}");
    // A model that is not the penalty's.
    let e = train(&[
        "--data",
        "hopper.parquet",
        "--penalty",
        "runs/hopper-penalty",
        "--model",
        "runs/hc-model",
    ]);
    assert!(e.contains("another model"), "{e}");
    // SAC without a penalty.
    let e = train(&["--data", "hopper.parquet"]);
    assert!(e.contains("--penalty is required"), "{e}");
    // A penalty directory missing its report.
    let broken = dir.join("runs/broken");
    std::fs::create_dir_all(&broken).unwrap();
    for f in ["penalty.safetensors", "model.json", "model.safetensors"] {
        std::fs::copy(dir.join("runs/hopper-penalty").join(f), broken.join(f)).unwrap();
    }
    let e = train(&["--data", "hopper.parquet", "--penalty", "runs/broken"]);
    assert!(e.contains("penalty.json"), "{e}");
    // An unknown config key.
    std::fs::write(dir.join("train.toml"), "stepz = 3\n").unwrap();
    let e = train(&[
        "--data",
        "hopper.parquet",
        "--penalty",
        "runs/hopper-penalty",
    ]);
    assert!(e.contains("stepz"), "{e}");
    std::fs::write(dir.join("train.toml"), TRAIN).unwrap();
    // An unknown algorithm.
    let e = train(&["--data", "hopper.parquet", "--algo", "ppo"]);
    assert!(e.contains("ppo"), "{e}");
}
