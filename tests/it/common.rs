//! Helpers shared by the integration tests: the real binary in a temp dir,
//! fixture paths, the Python peers, and exact comparison with the fixtures'
//! `.expected.json` files.

use std::path::{Path, PathBuf};
use std::process::Command;

use assert_cmd::cargo::CommandCargoExt;
use serde_json::Value;

/// The package root, read at run time (cargo sets it for tests): a test
/// binary in a target dir shared between checkouts may have been compiled in
/// another one.
pub fn root() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}

pub fn fixture(name: &str) -> PathBuf {
    root().join("datasets/fixtures").join(name)
}

/// `lvrep` with a private cache dir and no progress bars.
pub fn lvrep(cwd: &Path) -> Command {
    let mut c = Command::cargo_bin("lvrep").expect("the lvrep binary is built");
    c.current_dir(cwd)
        .env("LVREP_CACHE_DIR", cwd.join(".lvrep/cache"))
        .env_remove("RUST_LOG")
        .arg("--no-progress");
    c
}

/// The Python of the test venv (`make setup-python`). A missing venv fails
/// the test: the Python peers are part of what the tests check.
pub fn python() -> PathBuf {
    let p = std::env::var_os("LVREP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "{} not found: run `make setup-python` (or set LVREP_PYTHON)",
        p.display()
    );
    p
}

/// The last stdout line of a successful run, as JSON (the `--json` result).
pub fn json_line(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "lvrep failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout.clone()).unwrap();
    serde_json::from_str(stdout.lines().last().expect("a JSON line")).unwrap()
}

/// `lvrep --json ARGS` in `dir`, which must succeed; its result line.
pub fn run_ok(dir: &Path, args: &[&str]) -> Value {
    json_line(&lvrep(dir).arg("--json").args(args).output().unwrap())
}

/// `lvrep ARGS` in `dir`, which must exit with code 1; its stderr.
pub fn run_bad(dir: &Path, args: &[&str]) -> String {
    let res = lvrep(dir).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&res.stderr).to_string();
    assert_eq!(res.status.code(), Some(1), "lvrep {args:?}: {stderr}");
    stderr
}

pub fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

/// Asserts that the dataset file holds exactly the expected transitions
/// (float32 values bit for bit) and reports the expected drops.
pub fn assert_dataset_matches(dataset: &Path, expected: &Value) {
    let (meta, t) = lvrep::dataset::parquet::load(dataset).expect("dataset reads back");
    assert_eq!(meta.obs_dim as u64, expected["obs_dim"].as_u64().unwrap());
    assert_eq!(meta.act_dim as u64, expected["act_dim"].as_u64().unwrap());
    let rows = expected["transitions"].as_array().unwrap();
    assert_eq!(t.len(), rows.len(), "transition count");
    assert_eq!(meta.transitions as usize, rows.len());
    assert_eq!(
        meta.episodes,
        expected["episodes"].as_u64().unwrap(),
        "episode count"
    );
    for (i, e) in rows.iter().enumerate() {
        let r = t.row(i);
        let ctx = format!("row {i}: expected {e}, got {r:?}");
        assert_eq!(r.episode as u64, e["episode"].as_u64().unwrap(), "{ctx}");
        assert_eq!(r.step as u64, e["step"].as_u64().unwrap(), "{ctx}");
        assert_eq!(r.obs, f32s(&e["obs"]).as_slice(), "{ctx}");
        assert_eq!(r.action, f32s(&e["action"]).as_slice(), "{ctx}");
        assert_eq!(r.reward, e["reward"].as_f64().unwrap() as f32, "{ctx}");
        assert_eq!(r.next_obs, f32s(&e["next_obs"]).as_slice(), "{ctx}");
        assert_eq!(r.terminated, e["terminated"].as_bool().unwrap(), "{ctx}");
        assert_eq!(r.truncated, e["truncated"].as_bool().unwrap(), "{ctx}");
        assert_eq!(r.timestamp_ns, e["timestamp_ns"].as_i64(), "{ctx}");
    }
}

/// The latent model config of the collect → ingest → fit chain: small, for a test.
pub const FIT: &str = "hidden = [32, 32]\nlatent_dim = 4\nepochs = 8\nbatch_size = 64\nlr = 3e-3\neval_samples = 1\nseed = 3\n";

/// `lvrep collect` (30 random episodes of `env`) → `ingest` → `fit` in
/// `dir`: `{name}.mcap`, `{name}.parquet`, `runs/{name}-model`.
pub fn collect_ingest_fit(dir: &Path, env: &str, name: &str) {
    run_ok(
        dir,
        &[
            "collect",
            "--env",
            env,
            "--policy",
            "random",
            "--episodes",
            "30",
            "--seed",
            "1",
            "--out",
            &format!("{name}.mcap"),
        ],
    );
    run_ok(
        dir,
        &[
            "ingest",
            &format!("{name}.mcap"),
            "--out",
            &format!("{name}.parquet"),
        ],
    );
    std::fs::write(dir.join("fit.toml"), FIT).unwrap();
    run_ok(
        dir,
        &[
            "fit",
            "--data",
            &format!("{name}.parquet"),
            "--config",
            "fit.toml",
            "--out",
            &format!("runs/{name}-model"),
        ],
    );
}
