//! `lvrep penalty` through the real binary, on a log that `lvrep collect`
//! wrote: b at every transition (read back by pyarrow), b at random actions
//! well above b at the logged ones, the second run served from the cache,
//! ingest → fit → penalty as a pipeline that a second run reuses whole, and
//! bad input (exit code 1, a message naming the problem).

use crate::common;

use std::path::Path;

use common::*;

#[test]
fn penalty_of_a_collected_dataset_is_cached_and_readable() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    collect_ingest_fit(dir, "Hopper-v5", "hopper");
    let args = [
        "penalty",
        "--data",
        "hopper.parquet",
        "--model",
        "runs/hopper-model",
        "--out",
        "runs/penalty",
        "--export-features",
    ];
    let first = run_ok(dir, &args);
    assert_eq!(first["reused"], false);
    let out = dir.join("runs/penalty");
    for f in [
        "penalty.safetensors",
        "penalty.json",
        "penalty.parquet",
        "features.parquet",
        "b_histogram.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let report = read_json(&out.join("penalty.json"));
    let n = report["b"]["count"].as_u64().unwrap();
    assert_eq!(report["penalty"]["count"].as_u64(), Some(n));
    assert!(report["b"]["mean"].as_f64().unwrap() > 0.0);
    // b at random actions of the data's range, beside b at the data's.
    let sep = &report["separation"];
    assert_eq!(&first["result"]["separation"], sep);
    assert!(sep["mean_ratio"].as_f64().unwrap() > 0.0, "{sep}");
    assert!(
        (0.0..=1.0).contains(&sep["fraction_above"].as_f64().unwrap()),
        "{sep}"
    );

    // pyarrow reads b: one finite value per transition, in dataset order.
    let check = std::process::Command::new(python())
        .arg("-c")
        .arg(
            "import sys, math, pyarrow.parquet as pq\n\
             t = pq.read_table(sys.argv[1]); d = pq.read_table(sys.argv[2])\n\
             assert t.column_names == ['episode', 'step', 'b'], t.column_names\n\
             assert t.num_rows == d.num_rows == int(sys.argv[3])\n\
             assert t['episode'].to_pylist() == d['episode'].to_pylist()\n\
             assert t['step'].to_pylist() == d['step'].to_pylist()\n\
             assert all(math.isfinite(x) and x >= 0 for x in t['b'].to_pylist())\n",
        )
        .arg(out.join("penalty.parquet"))
        .arg(dir.join("hopper.parquet"))
        .arg(n.to_string())
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );

    // numpy recomputes b from the exported φ alone: Σ = Σ φφᵀ + λI by a
    // direct sum, b = α φᵀΣ⁻¹φ by a dense solve, against lvrep's b (from
    // its Cholesky factor) to a relative 1e-8.
    let check = std::process::Command::new(python())
        .arg("-c")
        .arg(
            "import sys, numpy as np, pyarrow.parquet as pq\n\
             f = pq.read_table(sys.argv[1]); b = pq.read_table(sys.argv[2])['b'].to_numpy()\n\
             assert f.column_names == ['episode', 'step', 'phi'], f.column_names\n\
             phi = np.array(f['phi'].to_pylist(), dtype=np.float64)\n\
             lam, alpha = float(sys.argv[3]), float(sys.argv[4])\n\
             assert phi.shape == (len(b), int(sys.argv[5])), phi.shape\n\
             s = phi.T @ phi + lam * np.eye(phi.shape[1])\n\
             want = alpha * np.einsum('ij,ij->i', phi, np.linalg.solve(s, phi.T).T)\n\
             err = np.max(np.abs(want - b) / np.maximum(np.abs(want), 1e-300))\n\
             assert err < 1e-8, err\n",
        )
        .arg(out.join("features.parquet"))
        .arg(out.join("penalty.parquet"))
        .arg(report["penalty"]["lambda"].to_string())
        .arg(report["penalty"]["alpha"].to_string())
        .arg(report["penalty"]["num_features"].to_string())
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );

    let second = run_ok(dir, &args);
    assert_eq!(second["reused"], true);
    assert_eq!(second["key"], first["key"]);

    // `penalty query` on the same rows gives the same b, bit for bit.
    let q = run_ok(
        dir,
        &[
            "penalty",
            "query",
            "--penalty",
            "runs/penalty",
            "--data",
            "hopper.parquet",
            "--out",
            "b.parquet",
        ],
    );
    assert_eq!(q["b"], report["b"]);
    let read_b = |p: &Path| {
        let f = std::fs::File::open(p).unwrap();
        let batches = parquet::arrow::arrow_reader::ParquetRecordBatchReader::try_new(f, 1024)
            .unwrap()
            .map(|b| b.unwrap())
            .collect::<Vec<_>>();
        batches
            .iter()
            .flat_map(|b| {
                let col = b.column_by_name("b").unwrap();
                let col = col
                    .as_any()
                    .downcast_ref::<arrow::array::Float64Array>()
                    .unwrap();
                col.values().iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            })
            .collect::<Vec<u64>>()
    };
    assert_eq!(
        read_b(&dir.join("b.parquet")),
        read_b(&out.join("penalty.parquet"))
    );
}

#[test]
fn penalty_runs_in_a_pipeline_and_is_reused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    run_ok(
        dir,
        &[
            "collect",
            "--env",
            "Hopper-v5",
            "--policy",
            "random",
            "--episodes",
            "20",
            "--out",
            "log.mcap",
        ],
    );
    std::fs::write(
        dir.join("p.toml"),
        "[pipeline]\nname = \"pen\"\nseed = 0\n\n\
         [stages.dataset]\nkind = \"ingest\"\ninputs = [\"log.mcap\"]\n\n\
         [stages.model]\nkind = \"fit\"\ndata = { stage = \"dataset\" }\n\
         [stages.model.model]\nhidden = [16]\nlatent_dim = 2\nepochs = 2\neval_samples = 1\n\n\
         [stages.penalty]\nkind = \"penalty\"\ndata = { stage = \"dataset\" }\nmodel = { stage = \"model\" }\n\
         [stages.penalty.penalty]\nnum_features = 64\nlambda = 0.5\n",
    )
    .unwrap();
    let run = |dir: &Path| {
        let out = lvrep(dir).args(["run", "p.toml"]).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr)
    };
    let first = run(dir);
    assert!(first.contains("penalty (penalty): ran"), "{first}");
    let report = std::fs::read_to_string(dir.join("reports/pen/report.md")).unwrap();
    assert!(report.contains("## penalty (penalty)"), "{report}");
    assert!(report.contains("b_histogram.svg"), "{report}");
    let second = run(dir);
    for stage in ["dataset (ingest)", "model (fit)", "penalty (penalty)"] {
        assert!(second.contains(&format!("{stage}: reused")), "{second}");
    }
}

#[test]
fn bad_input_is_exit_code_1() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    collect_ingest_fit(dir, "Hopper-v5", "hopper");
    run_ok(
        dir,
        &[
            "collect",
            "--env",
            "HalfCheetah-v5",
            "--policy",
            "random",
            "--episodes",
            "1",
            "--out",
            "hc.mcap",
        ],
    );
    run_ok(dir, &["ingest", "hc.mcap", "--out", "hc.parquet"]);
    std::fs::write(dir.join("bad.toml"), "lamda = 2.0\n").unwrap();
    let cases: [(&[&str], &str); 4] = [
        // A model whose dims do not match the data.
        (
            &["--data", "hc.parquet", "--model", "runs/hopper-model"],
            "obs_dim",
        ),
        // A missing model directory.
        (
            &["--data", "hopper.parquet", "--model", "runs/none"],
            "no such model directory",
        ),
        // An unknown config key.
        (
            &[
                "--data",
                "hopper.parquet",
                "--model",
                "runs/hopper-model",
                "--config",
                "bad.toml",
            ],
            "lamda",
        ),
        // Not a dataset.
        (
            &["--data", "hc.mcap", "--model", "runs/hopper-model"],
            "hc.mcap",
        ),
    ];
    for (args, want) in cases {
        let out = lvrep(dir)
            .arg("penalty")
            .args(args)
            .args(["--out", "runs/p"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    assert!(!dir.join("runs/p").exists());

    // A query on data whose dims differ from the penalty's model.
    run_ok(
        dir,
        &[
            "penalty",
            "--data",
            "hopper.parquet",
            "--model",
            "runs/hopper-model",
            "--out",
            "runs/pen",
        ],
    );
    let out = lvrep(dir)
        .args([
            "penalty",
            "query",
            "--penalty",
            "runs/pen",
            "--data",
            "hc.parquet",
            "--out",
            "b.parquet",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("obs_dim"), "{err}");
    assert!(!dir.join("b.parquet").exists());
}

/// On a log of one policy's actions (a seeded random-weight policy from
/// `tests/python/make_policy.py`, small noise), uniformly random actions at
/// the same states are far from the data: their mean b must be well above
/// the logged actions' mean b.
#[test]
fn random_actions_get_a_larger_penalty_than_the_logged_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let made = std::process::Command::new(python())
        .arg(root().join("tests/python/make_policy.py"))
        .arg(dir.join("pol"))
        .args([
            "--obs-dim",
            "11",
            "--act-dim",
            "3",
            "--hidden",
            "32",
            "--seed",
            "1",
        ])
        .args(["--env", "Hopper-v5"])
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    run_ok(
        dir,
        &[
            "collect",
            "--env",
            "Hopper-v5",
            "--policy",
            "pol",
            "--episodes",
            "40",
            "--noise",
            "0.05",
            "--out",
            "pol.mcap",
        ],
    );
    run_ok(dir, &["ingest", "pol.mcap", "--out", "pol.parquet"]);
    std::fs::write(dir.join("fit.toml"), FIT).unwrap();
    run_ok(
        dir,
        &[
            "fit",
            "--data",
            "pol.parquet",
            "--config",
            "fit.toml",
            "--out",
            "model",
        ],
    );
    let logged = run_ok(
        dir,
        &[
            "penalty",
            "--data",
            "pol.parquet",
            "--model",
            "model",
            "--out",
            "pen",
        ],
    );

    // The same states with uniform actions in the action box [-1, 1]³.
    let (meta, mut t) = lvrep::dataset::parquet::load(&dir.join("pol.parquet")).unwrap();
    let mut x = 0.37f32;
    for a in t.action.iter_mut() {
        x = (x * 7.31 + 0.417).fract();
        *a = 2.0 * x - 1.0;
    }
    let n = t.len();
    lvrep::dataset::parquet::write(&dir.join("rand.parquet"), &meta, t).unwrap();
    let random = run_ok(
        dir,
        &[
            "penalty",
            "query",
            "--penalty",
            "pen",
            "--data",
            "rand.parquet",
            "--out",
            "b.parquet",
        ],
    );
    let b_logged = logged["result"]["b"]["mean"].as_f64().unwrap();
    let b_random = random["b"]["mean"].as_f64().unwrap();
    println!("{n} transitions: mean b logged {b_logged:.3e}, random {b_random:.3e}");
    assert!(
        b_random > 3.0 * b_logged,
        "b at random actions ({b_random}) must be well above b at logged ones ({b_logged})"
    );
}
