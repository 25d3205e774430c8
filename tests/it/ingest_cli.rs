//! `lvrep ingest` through the real binary on fixtures written by the real
//! Python writers (`datasets/fixtures/`), read back by us and by pyarrow and
//! polars, plus every kind of bad input.

use crate::common;

use std::path::Path;

use common::*;

/// Ingests `input` (with extra args) into a temp dir; returns the dataset
/// path and the `--json` report.
fn ingest_ok(dir: &Path, input: &str, extra: &[&str]) -> (std::path::PathBuf, serde_json::Value) {
    let out = dir.join("out.parquet");
    let res = lvrep(dir)
        .arg("--json")
        .arg("ingest")
        .arg(fixture(input))
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "ingest {input} failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let stdout = String::from_utf8(res.stdout).unwrap();
    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(report["type"], "ingest");
    (out, report["report"].clone())
}

/// The full check of one fixture: values, drops, and the Python readers.
fn check_fixture(input: &str, expected: &str, extra: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let (out, report) = ingest_ok(dir.path(), input, extra);
    let exp = read_json(&fixture(expected));
    assert_dataset_matches(&out, &exp);
    assert_eq!(report["dropped"], exp["dropped"], "{input}: drop counts");
    let py = std::process::Command::new(python())
        .arg(root().join("tests/python/check_parquet.py"))
        .arg(&out)
        .arg(fixture(expected))
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "pyarrow/polars check of {input} failed:\n{}{}",
        String::from_utf8_lossy(&py.stdout),
        String::from_utf8_lossy(&py.stderr)
    );
}

#[test]
fn transition_json_zstd() {
    check_fixture(
        "transition-json-zstd.mcap",
        "transition-json-zstd.expected.json",
        &[],
    );
}

#[test]
fn transition_json_lz4() {
    check_fixture(
        "transition-json-lz4.mcap",
        "transition-json-lz4.expected.json",
        &[],
    );
}

#[test]
fn transition_json_unchunked() {
    check_fixture(
        "transition-json-unchunked.mcap",
        "transition-json-unchunked.expected.json",
        &[],
    );
}

#[test]
fn transition_protobuf() {
    check_fixture(
        "transition-protobuf.mcap",
        "transition-protobuf.expected.json",
        &[],
    );
}

#[test]
fn transition_ros2_cdr() {
    check_fixture("transition-ros2.mcap", "transition-ros2.expected.json", &[]);
}

fn mapping(name: &str) -> String {
    fixture(name).display().to_string()
}

#[test]
fn stream_ros2_with_mapping() {
    let m = mapping("stream-ros2.mapping.toml");
    check_fixture(
        "stream-ros2.mcap",
        "stream-ros2.expected.json",
        &["--mapping", &m],
    );
}

#[test]
fn stream_json_with_mapping() {
    let m = mapping("stream-json.mapping.toml");
    check_fixture(
        "stream-json.mcap",
        "stream-json.expected.json",
        &["--mapping", &m],
    );
}

#[test]
fn stream_json_separate_action_topic() {
    let m = mapping("stream-json-tick.mapping.toml");
    check_fixture(
        "stream-json-tick.mcap",
        "stream-json-tick.expected.json",
        &["--mapping", &m],
    );
}

#[test]
fn d4rl_with_next_observations() {
    check_fixture("d4rl-next.hdf5", "d4rl-next.expected.json", &[]);
}

#[test]
fn d4rl_without_next_observations_drops_episode_ends() {
    check_fixture("d4rl-nonext.hdf5", "d4rl-nonext.expected.json", &[]);
}

#[test]
fn d4rl_float64() {
    check_fixture("d4rl-float64.hdf5", "d4rl-float64.expected.json", &[]);
}

#[test]
fn minari() {
    check_fixture("minari/main_data.hdf5", "minari.expected.json", &[]);
}

#[test]
fn nonfinite_dropped_on_request() {
    check_fixture(
        "bad-nan.mcap",
        "bad-nan.expected.json",
        &["--drop-nonfinite"],
    );
}

#[test]
fn several_inputs_are_concatenated_with_episodes_renumbered() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("both.parquet");
    let res = lvrep(dir.path())
        .arg("ingest")
        .arg(fixture("transition-json-zstd.mcap"))
        .arg(fixture("d4rl-next.hdf5"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let a = read_json(&fixture("transition-json-zstd.expected.json"));
    let b = read_json(&fixture("d4rl-next.expected.json"));
    let (meta, t) = lvrep::dataset::parquet::load(&out).unwrap();
    let (na, nb) = (
        a["transitions"].as_array().unwrap().len(),
        b["transitions"].as_array().unwrap().len(),
    );
    assert_eq!(t.len(), na + nb);
    let ea = a["episodes"].as_u64().unwrap();
    assert_eq!(meta.episodes, ea + b["episodes"].as_u64().unwrap());
    assert_eq!(
        t.episode[na] as u64, ea,
        "the second input's episodes follow the first's"
    );
    assert_eq!(meta.source.len(), 2);
    assert_eq!(meta.source[1].format, "d4rl");
}

/// A dataset that pyarrow rewrote with its defaults (list items named
/// `element`, nullable fields), columns in reverse order and without
/// lvrep's metadata, ingests to the same transitions.
#[test]
fn a_dataset_rewritten_by_pyarrow_ingests_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let (ours, _) = ingest_ok(dir.path(), "transition-json-zstd.mcap", &[]);
    let foreign = dir.path().join("foreign.parquet");
    let py = std::process::Command::new(python())
        .arg("-c")
        .arg(
            "import sys, pyarrow as pa, pyarrow.parquet as pq\n\
             t = pq.read_table(sys.argv[1])\n\
             t = t.select(t.column_names[::-1]).replace_schema_metadata(None)\n\
             t = t.cast(pa.schema([pa.field(f.name, f.type) for f in t.schema]))\n\
             pq.write_table(t, sys.argv[2])\n\
             s = pq.read_schema(sys.argv[2])\n\
             assert s.field('obs').type.value_field.name == 'element', s\n\
             assert s.field('reward').nullable and s.metadata is None, s\n",
        )
        .arg(&ours)
        .arg(&foreign)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let back = dir.path().join("back.parquet");
    run_ok(
        dir.path(),
        &[
            "ingest",
            foreign.to_str().unwrap(),
            "--out",
            back.to_str().unwrap(),
        ],
    );
    let (_, a) = lvrep::dataset::parquet::load(&ours).unwrap();
    let (_, b) = lvrep::dataset::parquet::load(&back).unwrap();
    assert!(a == b, "pyarrow's rewrite changed the transitions");
}

#[test]
fn inputs_with_different_dimensions_are_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.parquet");
    let m = mapping("stream-json.mapping.toml");
    // Same format, different obs dims: the stream fixture has 5, the transition fixture 3.
    let first = dir.path().join("first.parquet");
    let ok = lvrep(dir.path())
        .args([
            "ingest",
            &fixture("stream-json.mcap").display().to_string(),
            "--mapping",
            &m,
            "--out",
        ])
        .arg(&first)
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let res = lvrep(dir.path())
        .arg("ingest")
        .arg(&first)
        .arg(fixture("transition-json-zstd.mcap"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(res.status.code(), Some(1));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("dimensions") && err.contains("transition-json-zstd.mcap"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Runs a failing ingest and returns stderr; asserts exit code 1, that no
/// output appeared, and that a pre-existing output is untouched.
fn ingest_fails(input: &str, extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let fresh = dir.path().join("fresh.parquet");
    let res = lvrep(dir.path())
        .arg("ingest")
        .arg(fixture(input))
        .args(extra)
        .arg("--out")
        .arg(&fresh)
        .output()
        .unwrap();
    assert_eq!(
        res.status.code(),
        Some(1),
        "exit code for {input}: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(!fresh.exists(), "no output after a failure");
    let existing = dir.path().join("existing.parquet");
    std::fs::write(&existing, b"precious").unwrap();
    let res = lvrep(dir.path())
        .arg("ingest")
        .arg(fixture(input))
        .args(extra)
        .arg("--out")
        .arg(&existing)
        .output()
        .unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert_eq!(
        std::fs::read(&existing).unwrap(),
        b"precious",
        "a pre-existing output is untouched"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n != "existing.parquet")
        .collect();
    assert!(
        leftovers.is_empty(),
        "temporary files left behind: {leftovers:?}"
    );
    String::from_utf8(res.stderr).unwrap()
}

#[test]
fn a_directory_is_bad_input_in_any_format() {
    for format in ["auto", "mcap"] {
        let err = ingest_fails(".", &["--format", format]);
        assert!(err.contains("is a directory"), "{format}: {err}");
    }
}

#[test]
fn truncated_mcap() {
    let err = ingest_fails("bad-truncated.mcap", &[]);
    assert!(
        err.contains("bad-truncated.mcap") && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn nonfinite_value_is_an_error_naming_the_message() {
    let err = ingest_fails("bad-nan.mcap", &[]);
    let info = read_json(&fixture("bad-inputs.json"));
    let idx = info["bad-nan.mcap"]["message_index"].as_u64().unwrap();
    assert!(
        err.contains("bad-nan.mcap") && err.contains("/lvrep/transition"),
        "{err}"
    );
    assert!(
        err.contains(&format!("message {idx}")) && err.contains("non-finite value in `obs`"),
        "{err}"
    );
}

#[test]
fn wrong_array_length_names_the_message() {
    let err = ingest_fails("bad-length.mcap", &[]);
    let info = read_json(&fixture("bad-inputs.json"));
    let idx = info["bad-length.mcap"]["message_index"].as_u64().unwrap();
    assert!(
        err.contains(&format!("message {idx}")) && err.contains("`obs` has 2 values, expected 3"),
        "{err}"
    );
}

#[test]
fn schema_that_does_not_decode() {
    let err = ingest_fails("bad-schema.mcap", &[]);
    assert!(
        err.contains("bad-schema.mcap") && err.contains("FileDescriptorSet"),
        "{err}"
    );
}

#[test]
fn missing_topic_lists_the_topics_present() {
    let err = ingest_fails("transition-json-zstd.mcap", &["--topic", "/nope"]);
    assert!(
        err.contains("topic /nope is not in the file") && err.contains("/lvrep/transition"),
        "{err}"
    );
}

#[test]
fn corrupt_hdf5() {
    let err = ingest_fails("bad-corrupt.hdf5", &["--format", "d4rl"]);
    assert!(err.contains("bad-corrupt.hdf5"), "{err}");
    let err = ingest_fails("bad-corrupt.hdf5", &[]);
    assert!(
        err.contains("bad-corrupt.hdf5") && err.contains("not a recognised dataset"),
        "{err}"
    );
}

#[test]
fn hdf5_missing_key() {
    for extra in [&["--format", "d4rl"][..], &[]] {
        let err = ingest_fails("d4rl-missing-key.hdf5", extra);
        assert!(
            err.contains("d4rl-missing-key.hdf5") && err.contains("`actions`: missing"),
            "{err}"
        );
    }
}

#[test]
fn missing_input_file() {
    let err = ingest_fails("does-not-exist.mcap", &[]);
    assert!(err.contains("does-not-exist.mcap"), "{err}");
}

#[test]
fn bad_mapping_key_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.toml");
    let text = std::fs::read_to_string(fixture("stream-json.mapping.toml")).unwrap()
        + "\n[bogus]\nx = 1\n";
    std::fs::write(&m, text).unwrap();
    let out = dir.path().join("o.parquet");
    let res = lvrep(dir.path())
        .arg("ingest")
        .arg(fixture("stream-json.mcap"))
        .arg("--mapping")
        .arg(&m)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(res.status.code(), Some(1));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("m.toml") && err.contains("bogus"), "{err}");
    assert!(!out.exists());
}

#[test]
fn inspect_reports_counts_and_statistics() {
    let dir = tempfile::tempdir().unwrap();
    let (out, _) = ingest_ok(dir.path(), "transition-json-zstd.mcap", &[]);
    let res = lvrep(dir.path())
        .arg("--json")
        .arg("inspect")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    let i = &v["inspection"];
    let exp = read_json(&fixture("transition-json-zstd.expected.json"));
    let rows = exp["transitions"].as_array().unwrap();
    assert_eq!(i["transitions"].as_u64().unwrap() as usize, rows.len());
    assert_eq!(i["episodes"], exp["episodes"]);
    // Direct computation of the statistics the report shows.
    let rewards: Vec<f64> = rows
        .iter()
        .map(|r| r["reward"].as_f64().unwrap() as f32 as f64)
        .collect();
    let mean = rewards.iter().sum::<f64>() / rewards.len() as f64;
    let var = rewards.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rewards.len() as f64;
    assert!((i["reward"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
    assert!((i["reward"]["std"].as_f64().unwrap() - var.sqrt()).abs() < 1e-9);
    let obs0_max = rows
        .iter()
        .map(|r| r["obs"][0].as_f64().unwrap())
        .fold(f64::MIN, f64::max);
    assert_eq!(i["obs"][0]["max"].as_f64().unwrap(), obs0_max as f32 as f64);
    let mut returns = std::collections::BTreeMap::<u64, f64>::new();
    for (r, &x) in rows.iter().zip(&rewards) {
        *returns.entry(r["episode"].as_u64().unwrap()).or_default() += x;
    }
    let rmax = returns.values().cloned().fold(f64::MIN, f64::max);
    assert!((i["episode_return"]["max"].as_f64().unwrap() - rmax).abs() < 1e-9);
    let terminated = rows
        .iter()
        .filter(|r| r["terminated"].as_bool().unwrap())
        .count();
    assert_eq!(i["terminated"].as_u64().unwrap() as usize, terminated);
    // The human form names the columns.
    let res = lvrep(dir.path()).arg("inspect").arg(&out).output().unwrap();
    let text = String::from_utf8(res.stdout).unwrap();
    assert!(
        text.contains("next_obs") && text.contains("episodes"),
        "{text}"
    );
}

/// `lvrep export` writes a dataset as a log that `ingest` reads back to the
/// same transitions (timestamps and environment included), in every
/// encoding.
#[test]
fn export_then_ingest_gives_the_same_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let log = root().join("datasets/hopper-random.mcap");
    run_ok(
        dir,
        &["ingest", log.to_str().unwrap(), "--out", "a.parquet"],
    );
    let (meta, a) = lvrep::dataset::parquet::load(&dir.join("a.parquet")).unwrap();
    assert_eq!(meta.env.as_deref(), Some("Hopper-v5"));
    for encoding in ["json", "protobuf", "cdr"] {
        let mcap = format!("a-{encoding}.mcap");
        let r = run_ok(
            dir,
            &[
                "export",
                "--data",
                "a.parquet",
                "--encoding",
                encoding,
                "--out",
                &mcap,
            ],
        );
        assert_eq!(r["result"]["transitions"], a.len());
        let back = format!("b-{encoding}.parquet");
        run_ok(dir, &["ingest", &mcap, "--out", &back]);
        let (meta_b, b) = lvrep::dataset::parquet::load(&dir.join(&back)).unwrap();
        assert_eq!(meta_b.env.as_deref(), Some("Hopper-v5"));
        assert!(a == b, "{encoding}: the round trip changed the transitions");
    }
    // Every third episode, whole, renumbered by the ingest that reads it.
    let r = run_ok(
        dir,
        &[
            "export",
            "--data",
            "a.parquet",
            "--episode-stride",
            "3",
            "--out",
            "third.mcap",
        ],
    );
    run_ok(dir, &["ingest", "third.mcap", "--out", "third.parquet"]);
    let (_, b) = lvrep::dataset::parquet::load(&dir.join("third.parquet")).unwrap();
    let kept: Vec<usize> = (0..a.len())
        .filter(|&i| a.row(i).episode % 3 == 0)
        .collect();
    assert!(a.episode_count() > 300 && kept.len() < a.len() / 2);
    assert_eq!(r["result"]["transitions"], kept.len());
    assert_eq!(r["result"]["episodes"], a.episode_count().div_ceil(3));
    assert_eq!(b.len(), kept.len());
    assert_eq!(b.episode_count(), a.episode_count().div_ceil(3));
    for (j, &i) in kept.iter().enumerate() {
        let (x, y) = (a.row(i), b.row(j));
        assert_eq!(y.episode, x.episode / 3, "row {j}");
        assert_eq!(
            (y.step, y.obs, y.action, y.reward, y.next_obs),
            (x.step, x.obs, x.action, x.reward, x.next_obs),
            "row {j}"
        );
        assert_eq!((y.terminated, y.truncated), (x.terminated, x.truncated));
    }
    let e = run_bad(
        dir,
        &[
            "export",
            "--data",
            "a.parquet",
            "--encoding",
            "xml",
            "--out",
            "x.mcap",
        ],
    );
    assert!(e.contains("unknown encoding `xml`"), "{e}");
    let e = run_bad(
        dir,
        &["export", "--data", "missing.parquet", "--out", "x.mcap"],
    );
    assert!(e.contains("missing.parquet: no such dataset file"), "{e}");
}
