//! The README's main job, `lvrep run pipelines/quickstart.toml`, end to
//! end on the shipped Hopper log (in a copy of the project): every stage
//! runs, the latent model's ELBO rises and its validation error beats the
//! trivial baselines, the LV-Rep policy's D4RL score is above both the random policy's
//! and the behaviour-cloning baseline's, the report shows the scores, the
//! learning curves and the penalty histogram, and a second run reuses
//! every stage.

use crate::common;

use std::path::Path;

use common::*;

fn run(dir: &Path, pipeline: &Path) -> Vec<serde_json::Value> {
    let res = lvrep(dir)
        .arg("--json")
        .arg("run")
        .arg(pipeline)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "quickstart failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    String::from_utf8(res.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn quickstart_trains_a_policy_better_than_random_and_bc_then_reuses_everything() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for sub in ["pipelines", "datasets"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    std::fs::copy(
        root().join("datasets/hopper-random.mcap"),
        dir.join("datasets/hopper-random.mcap"),
    )
    .unwrap();
    let p = dir.join("pipelines/quickstart.toml");
    std::fs::copy(root().join("pipelines/quickstart.toml"), &p).unwrap();

    let first = run(dir, &p);
    let stages: Vec<&serde_json::Value> = first.iter().filter(|v| v["type"] == "stage").collect();
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    for want in [
        "dataset",
        "model",
        "penalty",
        "policy",
        "bc",
        "eval_policy",
        "eval_bc",
        "eval_random",
    ] {
        assert!(names.contains(&want), "stage {want} missing from {names:?}");
    }
    assert!(stages.iter().all(|s| s["reused"] == false));

    // The latent model on the collected log: the ELBO rises over the
    // epochs, and the validation next-state error beats both trivial
    // baselines (s' = s and s' = s + the mean step).
    let model_key = stages.iter().find(|s| s["name"] == "model").unwrap()["key"]
        .as_str()
        .unwrap();
    let fit = read_json(&dir.join(".lvrep/cache").join(model_key).join("fit.json"));
    let elbo: Vec<f64> = fit["epochs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["train"]["elbo"].as_f64().unwrap())
        .collect();
    assert!(
        elbo.last().unwrap() > &(elbo[0] + 1.0),
        "the ELBO must rise: {elbo:?}"
    );
    let best = &fit["epochs"][fit["best_epoch"].as_u64().unwrap() as usize - 1];
    let mse = best["val"]["next_obs_mse"].as_f64().unwrap();
    let base = &fit["baselines"];
    let floor = base["same_obs_mse"]
        .as_f64()
        .unwrap()
        .min(base["mean_delta_mse"].as_f64().unwrap());
    eprintln!(
        "fit: elbo {:.2} -> {:.2}, val next-state mse {mse:.4} (baselines {base})",
        elbo[0],
        elbo.last().unwrap()
    );
    assert!(mse < floor, "val mse {mse} must beat the baselines {base}");

    let metrics = read_json(&dir.join("reports/quickstart/metrics.json"));
    let score = |stage: &str| {
        metrics["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == stage)
            .and_then(|s| s["summary"]["normalized_score"]["mean"].as_f64())
            .unwrap_or_else(|| panic!("no score for {stage}"))
    };
    let (lvrep_score, bc, random) = (score("eval_policy"), score("eval_bc"), score("eval_random"));
    eprintln!("D4RL score: lv-rep {lvrep_score:.2}, bc {bc:.2}, random {random:.2}");
    assert!(
        lvrep_score > bc && lvrep_score > random,
        "lv-rep {lvrep_score}, bc {bc}, random {random}"
    );

    let report = std::fs::read_to_string(dir.join("reports/quickstart/report.md")).unwrap();
    for want in [
        "## Scores",
        "policy-learning_curve.svg",
        "bc-learning_curve.svg",
        "penalty-b_histogram.svg",
        "eval_policy-returns.svg",
    ] {
        assert!(report.contains(want), "the report lacks {want}");
        if want.ends_with(".svg") {
            assert!(
                dir.join("reports/quickstart").join(want).is_file(),
                "{want} missing"
            );
        }
    }

    let second = run(dir, &p);
    let again: Vec<&serde_json::Value> = second.iter().filter(|v| v["type"] == "stage").collect();
    assert_eq!(again.len(), stages.len());
    assert!(again.iter().all(|s| s["reused"] == true), "{again:?}");
}
