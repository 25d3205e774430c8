//! Helpers shared by the integration tests: the real binary in a temp dir,
//! fixture paths, the Python peers, and exact comparison with the fixtures'
//! `.expected.json` files.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use assert_cmd::cargo::CommandCargoExt;
use serde_json::Value;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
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
