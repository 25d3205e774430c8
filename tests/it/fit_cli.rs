//! `lvrep fit` through the real binary: a model directory that the library
//! loads, the second run served from the cache, the fit stage in a
//! pipeline, and bad input (exit code 1, a message naming the problem).

use crate::common;

use std::path::Path;

use common::*;
use lvrep::dataset::{DatasetMeta, Row, Transitions};
use lvrep::model::LatentModel;

/// A small dataset of s' = 0.9 s + 0.5 a (s, a ∈ R²) over 8 episodes.
fn write_dataset(path: &Path) {
    let mut t = Transitions::new(2, 2);
    let mut x = 0.1f32;
    let mut next = || {
        // A fixed pseudo-random sequence in [-1, 1] (no RNG needed).
        x = (x * 7.31 + 0.417).fract();
        2.0 * x - 1.0
    };
    for e in 0..8u32 {
        let mut s = [next(), next()];
        for step in 0..25u32 {
            let a = [next(), next()];
            let n = [0.9 * s[0] + 0.5 * a[0], 0.9 * s[1] + 0.5 * a[1]];
            t.push(&Row {
                episode: e,
                step,
                obs: &s,
                action: &a,
                reward: s[0],
                next_obs: &n,
                terminated: false,
                truncated: step == 24,
                timestamp_ns: None,
            });
            s = n;
        }
    }
    let meta = DatasetMeta {
        obs_dim: 2,
        act_dim: 2,
        env: None,
        source: vec![],
        episodes: 8,
        transitions: t.len() as u64,
        lvrep_version: lvrep::VERSION.into(),
    };
    lvrep::dataset::parquet::write(path, &meta, t).unwrap();
}

const CONFIG: &str =
    "hidden = [8]\nlatent_dim = 2\nepochs = 2\nbatch_size = 32\neval_samples = 1\n";

#[test]
fn fit_writes_a_loadable_model_and_is_cached() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write_dataset(&dir.join("d.parquet"));
    std::fs::write(dir.join("fit.toml"), CONFIG).unwrap();
    let args = [
        "--json",
        "fit",
        "--data",
        "d.parquet",
        "--config",
        "fit.toml",
        "--out",
        "runs/model",
    ];
    let out = lvrep(dir).args(args).output().unwrap();
    let first = json_line(&out);
    assert_eq!(first["type"], "fit");
    assert_eq!(first["reused"], false);
    assert_eq!(first["result"]["epochs"], 2);
    // A fit whose best epoch is its last says that more epochs may help.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.contains("still rising at the last epoch (2)"),
        first["result"]["best_epoch"] == 2,
        "{stderr}"
    );
    let model = LatentModel::load(&dir.join("runs/model")).unwrap();
    assert_eq!((model.obs_dim(), model.act_dim()), (2, 2));
    assert_eq!(model.config().hidden, vec![8]);
    let report = read_json(&dir.join("runs/model/fit.json"));
    assert_eq!(report["epochs"].as_array().unwrap().len(), 2);

    let second = json_line(&lvrep(dir).args(args).output().unwrap());
    assert_eq!(second["reused"], true);
    assert_eq!(second["key"], first["key"]);

    // The human form names the baselines.
    let out = lvrep(dir).args(&args[1..]).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("s'=s") && text.contains("(cached)"), "{text}");
}

#[test]
fn fit_stage_in_a_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write_dataset(&dir.join("d.parquet"));
    let pipeline = format!(
        "[pipeline]\nname = \"p\"\nseed = 0\n\n[stages.model]\nkind = \"fit\"\ndata = \"d.parquet\"\n\n[stages.model.model]\n{CONFIG}"
    );
    std::fs::write(dir.join("p.toml"), pipeline).unwrap();
    let out = lvrep(dir).args(["run", "p.toml"]).output().unwrap();
    assert!(
        out.status.success(),
        "lvrep run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bad_input_is_exit_code_1() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write_dataset(&dir.join("d.parquet"));
    std::fs::write(dir.join("bad.toml"), "latent_dims = 3\n").unwrap();
    let run = |args: &[&str]| {
        let out = lvrep(dir).args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        stderr
    };
    let e = run(&[
        "fit",
        "--data",
        "d.parquet",
        "--config",
        "bad.toml",
        "--out",
        "m",
    ]);
    assert!(e.contains("bad.toml") && e.contains("latent_dims"), "{e}");
    let e = run(&["fit", "--data", "nope.parquet", "--out", "m"]);
    assert!(e.contains("nope.parquet"), "{e}");
    std::fs::write(dir.join("lr.toml"), "lr = -1.0\n").unwrap();
    let e = run(&[
        "fit",
        "--data",
        "d.parquet",
        "--config",
        "lr.toml",
        "--out",
        "m",
    ]);
    assert!(e.contains("`lr`"), "{e}");
}
