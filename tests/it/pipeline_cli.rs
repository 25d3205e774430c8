//! `lvrep run` through the real binary: the shipped example pipeline runs,
//! writes its report, and a second run reuses every stage; `--explain` says
//! why a stage is dirty; bad pipeline files are exit code 1. Every shipped
//! pipeline plans, and the offline benchmark's is the one its script makes.

use crate::common;

use std::path::Path;

use common::*;

/// A copy of the example project (pipeline, log, mapping) in a temp dir, so
/// tests can edit it.
fn project(dir: &Path) -> std::path::PathBuf {
    std::fs::create_dir_all(dir.join("pipelines")).unwrap();
    std::fs::create_dir_all(dir.join("datasets")).unwrap();
    for f in ["pendulum-stream.mcap", "pendulum-stream.mapping.toml"] {
        std::fs::copy(
            root().join("datasets").join(f),
            dir.join("datasets").join(f),
        )
        .unwrap();
    }
    let p = dir.join("pipelines/ingest-example.toml");
    std::fs::copy(root().join("pipelines/ingest-example.toml"), &p).unwrap();
    p
}

fn run_json(dir: &Path, args: &[&str]) -> (Vec<serde_json::Value>, String) {
    let res = lvrep(dir)
        .arg("--json")
        .arg("run")
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&res.stderr).to_string();
    assert!(res.status.success(), "run failed: {stderr}");
    let lines = String::from_utf8(res.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (lines, stderr)
}

#[test]
fn example_pipeline_runs_then_reuses() {
    let dir = tempfile::tempdir().unwrap();
    let p = project(dir.path());
    let ps = p.display().to_string();
    let (first, _) = run_json(dir.path(), &[&ps]);
    let stage = first
        .iter()
        .find(|v| v["type"] == "stage")
        .expect("a stage line");
    assert_eq!(stage["name"], "dataset");
    assert_eq!(stage["reused"], false);
    let key = stage["key"].as_str().unwrap().to_string();
    let entry = dir.path().join(".lvrep/cache").join(&key);
    assert!(entry.join("dataset.parquet").exists() && entry.join("record.json").exists());
    let report = first
        .iter()
        .find(|v| v["type"] == "report")
        .expect("a report line");
    let md = std::fs::read_to_string(dir.path().join(report["path"].as_str().unwrap())).unwrap();
    assert!(
        md.contains("dataset (ingest)") && md.contains("episode return"),
        "{md}"
    );
    assert!(
        dir.path()
            .join("reports/ingest-example/metrics.json")
            .exists()
    );
    // The dataset in the cache is what a plain `lvrep ingest` makes.
    let (meta, t) = lvrep::dataset::parquet::load(&entry.join("dataset.parquet")).unwrap();
    assert_eq!(meta.obs_dim, 4);
    assert_eq!(meta.act_dim, 2);
    assert!(t.len() > 1000);
    assert!(
        stage["summary"]["dropped"]["gap_exceeded"]
            .as_u64()
            .unwrap()
            > 0,
        "the demo log has a dropout"
    );

    let (second, _) = run_json(dir.path(), &[&ps]);
    let stage2 = second.iter().find(|v| v["type"] == "stage").unwrap();
    assert_eq!(stage2["reused"], true);
    assert_eq!(stage2["key"], key.as_str());

    // A moved project keeps its cache: the key has no paths in it.
    let moved = dir.path().join("moved");
    std::fs::create_dir_all(&moved).unwrap();
    let p2 = project(&moved);
    let res = lvrep(dir.path())
        .arg("--json")
        .arg("run")
        .arg(&p2)
        .output()
        .unwrap();
    assert!(res.status.success());
    let out = String::from_utf8(res.stdout).unwrap();
    assert!(
        out.contains(&key) && out.contains("\"reused\":true"),
        "{out}"
    );
}

#[test]
fn explain_says_which_config_value_changed() {
    let dir = tempfile::tempdir().unwrap();
    let p = project(dir.path());
    let ps = p.display().to_string();
    run_json(dir.path(), &[&ps]);
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("drop_nonfinite = false", "drop_nonfinite = true");
    std::fs::write(&p, text).unwrap();
    let res = lvrep(dir.path())
        .args(["run", "--explain", &ps])
        .output()
        .unwrap();
    assert!(res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("drop_nonfinite"), "{err}");
    // A changed input is named too.
    let mapping = dir.path().join("datasets/pendulum-stream.mapping.toml");
    let m = std::fs::read_to_string(&mapping)
        .unwrap()
        .replace("max_gap_ms = 50", "max_gap_ms = 40");
    std::fs::write(&mapping, m).unwrap();
    let res = lvrep(dir.path())
        .args(["run", "--explain", &ps])
        .output()
        .unwrap();
    assert!(res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("pendulum-stream.mapping.toml"), "{err}");
}

#[test]
fn bad_pipeline_files_are_exit_code_1() {
    let dir = tempfile::tempdir().unwrap();
    let p = project(dir.path());
    let good = std::fs::read_to_string(&p).unwrap();
    for (edit, needle) in [
        (
            good.replace("format = \"auto\"", "format = \"auto\"\nbogus_key = 3"),
            "bogus_key",
        ),
        (
            good.replace("kind = \"ingest\"", "kind = \"frobnicate\""),
            "frobnicate",
        ),
        (
            good.replace("seed = 0", "seed = 0\nunknown = true"),
            "`pipeline.unknown`",
        ),
        (
            good.replace("pendulum-stream.mcap", "missing.mcap"),
            "missing.mcap",
        ),
    ] {
        std::fs::write(&p, &edit).unwrap();
        let res = lvrep(dir.path()).arg("run").arg(&p).output().unwrap();
        let err = String::from_utf8_lossy(&res.stderr);
        assert_eq!(res.status.code(), Some(1), "{edit}\n{err}");
        // Said once: the line does not repeat a cause it already holds.
        assert_eq!(err.matches(needle).count(), 1, "{needle} in: {err}");
    }
    assert!(
        !dir.path().join(".lvrep/cache").exists() || no_entries(&dir.path().join(".lvrep/cache"))
    );
}

/// Every pipeline shipped in pipelines/ loads and plans: its stage kinds,
/// keys, values and upstreams are ones `lvrep run` accepts.
#[test]
fn shipped_pipelines_plan() {
    let mut planned = Vec::new();
    for entry in std::fs::read_dir(root().join("pipelines")).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        // Both errors name the file.
        let spec = lvrep::pipeline::load(&p).unwrap_or_else(|e| panic!("{e}"));
        let plan =
            lvrep::pipeline::plan(&spec, &lvrep::stages::build).unwrap_or_else(|e| panic!("{e}"));
        assert!(!plan.stages.is_empty(), "{}", p.display());
        planned.push(p.file_name().unwrap().to_string_lossy().into_owned());
    }
    assert!(
        planned.iter().any(|n| n == "offline-hopper-medium.toml"),
        "{planned:?}"
    );
}

/// pipelines/offline-hopper-medium.toml is what the command in its second
/// line prints: the benchmark's own pipeline, not a copy that drifted.
#[test]
fn the_offline_pipeline_is_the_benchmarks() {
    let committed =
        std::fs::read_to_string(root().join("pipelines/offline-hopper-medium.toml")).unwrap();
    let command = committed
        .lines()
        .nth(1)
        .and_then(|l| l.strip_prefix("# scripts/bench_offline.py "))
        .expect("the second line names the command that made the file");
    let out = std::process::Command::new(python())
        .arg(root().join("scripts/bench_offline.py"))
        .args(command.split_whitespace())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        committed,
        "regenerate it with the command in its second line"
    );
}

/// No finished entry (a directory named by a 64-hex key) in the cache.
fn no_entries(cache: &Path) -> bool {
    std::fs::read_dir(cache)
        .unwrap()
        .filter_map(|e| e.ok())
        .all(|e| !(e.path().is_dir() && e.file_name().len() == 64))
}

/// `lvrep regress`: no baseline is an error, `--update` writes one, a rerun
/// within tolerance passes, and a baseline the results moved away from
/// fails with exit code 1, printing old against new.
#[test]
fn regress_checks_results_against_the_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::create_dir_all(dir.join("pipelines")).unwrap();
    std::fs::write(
        dir.join("pipelines/ci-tiny.toml"),
        format!(
            "[pipeline]\nname = \"ci-tiny\"\n[stages.data]\nkind = \"ingest\"\ninputs = [\"{}\"]\n\
             [stages.eval]\nkind = \"evaluate\"\nenv = \"Hopper-v5\"\npolicy = \"random\"\nepisodes = 3\n",
            root().join("datasets/hopper-random.mcap").display()
        ),
    )
    .unwrap();
    let e = run_bad(dir, &["regress"]);
    assert!(e.contains("no baseline for pipeline ci-tiny"), "{e}");
    let out = lvrep(dir).args(["regress", "--update"]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let path = dir.join("reports/baseline/ci-tiny.json");
    let mut base = read_json(&path);
    assert_eq!(base["metrics"]["data.transitions"]["value"], 22474.0);
    assert_eq!(base["metrics"]["data.transitions"]["tolerance"], "exact");
    assert!(base["metrics"]["eval.score"]["value"].is_f64());

    let checks = run_ok(dir, &["regress", "pipelines/ci-tiny.toml"]);
    assert_eq!(checks["type"], "regress");
    assert!(
        checks["checks"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["ok"] == true)
    );

    base["metrics"]["data.transitions"]["value"] = serde_json::json!(22475.0);
    std::fs::write(&path, serde_json::to_string_pretty(&base).unwrap()).unwrap();
    let out = lvrep(dir).arg("regress").output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("data.transitions"))
        .expect("the moved metric's line");
    assert!(
        line.contains("2.247500e4") && line.contains("2.247400e4") && line.contains("MOVED"),
        "{line}"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("ci-tiny (1)") && stderr.contains("--update"),
        "{stderr}"
    );
}
