//! `lvrep collect` and `lvrep evaluate` through the real binary: a
//! collect → ingest round trip in every encoding checked against episodes
//! replayed here through the library, the sim-state topic replayed in the
//! environment, thread-count independence of `evaluate.json`, policies
//! written by Python (`tests/python/make_policy.py`), the evaluate stage in
//! a pipeline, and bad input (exit code 1, a message that says what is
//! wrong).

use crate::common;

use std::path::{Path, PathBuf};

use common::*;
use lvrep::dataset::mcap_log::{SIM_STATE_TOPIC, read_metadata};
use lvrep::env::{Env, EnvId, rng_for_episode};
use lvrep::policy::{Policy, PolicySource, Sampling};

/// Writes a policy directory with `tests/python/make_policy.py`; returns
/// its path and the hash Python computed.
fn make_policy(dir: &Path, name: &str, args: &[&str]) -> (PathBuf, String) {
    let out = dir.join(name);
    let res = std::process::Command::new(python())
        .arg(root().join("tests/python/make_policy.py"))
        .arg(&out)
        .args(args)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "make_policy.py failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let hash = String::from_utf8(res.stdout).unwrap().trim().to_string();
    (out, hash)
}

/// One step as the environment produced it.
#[derive(Debug, PartialEq)]
struct Expected {
    episode: u32,
    step: u32,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    next_obs: Vec<f32>,
    terminated: bool,
    truncated: bool,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
}

/// The episodes `collect` should have logged, replayed here from the seeds
/// with the library's env and policy (one thread, one episode at a time).
fn replay(
    id: EnvId,
    policy: &PolicySource,
    sampling: Sampling,
    seed: u64,
    episodes: u64,
) -> Vec<Expected> {
    let mut env = Env::new(id).unwrap();
    let target = lvrep::sim::target(env.spec());
    let policy = Policy::load(policy, &target).unwrap();
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut out = Vec::new();
    for e in 0..episodes {
        let mut rng = rng_for_episode(seed, e);
        let mut obs = env.reset(&mut rng);
        let mut action = Vec::new();
        for k in 0.. {
            let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
            policy.act(&obs, sampling, &mut rng, &mut action);
            let s = env.step(&action).unwrap();
            out.push(Expected {
                episode: e as u32,
                step: k,
                obs: f32s(&obs),
                action: env.last_action().to_vec(),
                reward: s.reward as f32,
                next_obs: f32s(&s.obs),
                terminated: s.terminated,
                truncated: s.truncated,
                qpos,
                qvel,
            });
            if s.terminated || s.truncated {
                break;
            }
            obs = s.obs;
        }
    }
    out
}

/// Collects, ingests, and checks the dataset and the sim-state topic
/// against [`replay`].
fn round_trip(encoding: &str, policy: &str, extra: &[&str], sampling: Sampling) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("logs/hopper.mcap");
    let (seed, episodes) = (11u64, 3u64);
    let mut args = vec![
        "collect",
        "--env",
        "Hopper-v5",
        "--policy",
        policy,
        "--episodes",
        "3",
        "--seed",
        "11",
        "--encoding",
        encoding,
    ];
    args.extend_from_slice(extra);
    let logs = log.display().to_string();
    args.extend(["--out", &logs]);
    let c = run_ok(dir.path(), &args);
    assert_eq!(c["type"], "collect");
    let want = replay(
        EnvId::HopperV5,
        &policy.parse().unwrap(),
        sampling,
        seed,
        episodes,
    );
    assert_eq!(c["report"]["steps"], want.len() as u64);

    let data = dir.path().join("hopper.parquet");
    let ds = data.display().to_string();
    let i = run_ok(dir.path(), &["ingest", &logs, "--out", &ds]);
    assert_eq!(
        i["report"]["meta"]["env"], "Hopper-v5",
        "ingest takes the env from lvrep.collect"
    );
    let (meta, t) = lvrep::dataset::parquet::load(&data).unwrap();
    assert_eq!((meta.obs_dim, meta.act_dim), (11, 3));
    assert_eq!(meta.episodes, episodes);
    assert_eq!(t.len(), want.len(), "{encoding}: transition count");
    let dt_ns = 8_000_000i64; // Hopper: 0.002 s timestep, frame skip 4
    for (n, w) in want.iter().enumerate() {
        let r = t.row(n);
        let ctx = format!("{encoding} row {n}");
        assert_eq!((r.episode, r.step), (w.episode, w.step), "{ctx}");
        assert_eq!(r.obs, w.obs.as_slice(), "{ctx}");
        assert_eq!(r.action, w.action.as_slice(), "{ctx}");
        assert_eq!(r.reward.to_bits(), w.reward.to_bits(), "{ctx}");
        assert_eq!(r.next_obs, w.next_obs.as_slice(), "{ctx}");
        assert_eq!(
            (r.terminated, r.truncated),
            (w.terminated, w.truncated),
            "{ctx}"
        );
        // Episodes end to end on one simulated clock.
        assert_eq!(r.timestamp_ns, Some(n as i64 * dt_ns), "{ctx}");
    }

    // The sim-state topic: the state before every step, bit for bit, and
    // replaying a step from it gives the logged next observation.
    let mut states = Vec::new();
    lvrep::io::mcap::read_topics(
        &log,
        &[SIM_STATE_TOPIC],
        &lvrep::progress::NoProgress,
        |d| {
            states.push((d.log_time, d.value));
            Ok::<(), lvrep::io::Error>(())
        },
    )
    .unwrap();
    assert_eq!(states.len(), want.len());
    let mut env = Env::new(EnvId::HopperV5).unwrap();
    for (n, ((time, v), w)) in states.iter().zip(&want).enumerate() {
        let get = |k: &str| v.get_path(k).unwrap().to_f64_vec().unwrap();
        assert_eq!(*time, n as u64 * dt_ns as u64);
        assert_eq!(
            v.get_path("episode").and_then(|x| x.as_u64()),
            Some(u64::from(w.episode))
        );
        assert_eq!(
            v.get_path("step").and_then(|x| x.as_u64()),
            Some(u64::from(w.step))
        );
        assert_eq!(get("qpos"), w.qpos, "{encoding} state {n}");
        assert_eq!(get("qvel"), w.qvel, "{encoding} state {n}");
        env.set_state(&w.qpos, &w.qvel).unwrap();
        let s = env.step(&w.action).unwrap();
        for (a, b) in s.obs.iter().zip(&w.next_obs) {
            assert!(
                (*a as f32 - b).abs() <= 1e-5 * b.abs().max(1.0),
                "{encoding} replay of step {n}: {a} vs {b}"
            );
        }
    }

    let m = read_metadata(&log)
        .unwrap()
        .expect("an lvrep.collect record");
    assert_eq!(m["env"], "Hopper-v5");
    assert_eq!(m["seed"], "11");
    assert_eq!(m["episodes"], "3");
    assert_eq!(m["encoding"], encoding);
    assert_eq!(m["lvrep_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(m["policy"], policy);
}

#[test]
fn collect_ingest_round_trip_json() {
    round_trip("json", "random", &[], Sampling::default());
}

#[test]
fn collect_ingest_round_trip_protobuf() {
    round_trip("protobuf", "random", &[], Sampling::default());
}

#[test]
fn collect_ingest_round_trip_cdr() {
    round_trip("cdr", "random", &[], Sampling::default());
}

#[test]
fn collect_with_a_python_policy_noise_and_sampling() {
    let dir = tempfile::tempdir().unwrap();
    let (p, hash) = make_policy(
        dir.path(),
        "policy",
        &[
            "--obs-dim",
            "11",
            "--act-dim",
            "3",
            "--hidden",
            "32,32",
            "--env",
            "Hopper-v5",
            "--seed",
            "4",
        ],
    );
    let ps = p.display().to_string();
    let sampling = Sampling {
        stochastic: true,
        noise: 0.25,
    };
    round_trip(
        "protobuf",
        &ps,
        &["--noise", "0.25", "--stochastic"],
        sampling,
    );
    let log = dir.path().join("x.mcap");
    let logs = log.display().to_string();
    run_ok(
        dir.path(),
        &[
            "collect",
            "--env",
            "Hopper-v5",
            "--policy",
            &ps,
            "--episodes",
            "1",
            "--out",
            &logs,
        ],
    );
    assert_eq!(read_metadata(&log).unwrap().unwrap()["policy_hash"], hash);
}

#[test]
fn forward_pass_matches_numpy() {
    let dir = tempfile::tempdir().unwrap();
    let refs = dir.path().join("ref.json");
    let refs_s = refs.display().to_string();
    for (name, act) in [("relu", "relu"), ("tanh", "tanh")] {
        let (p, hash) = make_policy(
            dir.path(),
            name,
            &[
                "--obs-dim",
                "5",
                "--act-dim",
                "2",
                "--hidden",
                "16,8",
                "--activation",
                act,
                "--low=-0.5,-2",
                "--high=1.5,2",
                "--obs-mean",
                "0.5",
                "--obs-std",
                "1,2,3,0.5,4",
                "--reference",
                "20",
                &refs_s,
            ],
        );
        let files = lvrep::policy::format::load(&p).unwrap();
        assert_eq!(files.hash, hash, "the hash Python computes from the doc");
        let r = read_json(&refs);
        assert_eq!(r["hash"], hash.as_str());
        let actor = lvrep::policy::Actor::new(files.config, &files.tensors).unwrap();
        let mut rng = rng_for_episode(0, 0);
        let mut out = Vec::new();
        for (obs, want) in r["obs"]
            .as_array()
            .unwrap()
            .iter()
            .zip(r["actions"].as_array().unwrap())
        {
            let obs: Vec<f64> = obs
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            actor.act(&obs, Sampling::DETERMINISTIC, &mut rng, &mut out);
            for (a, w) in out.iter().zip(want.as_array().unwrap()) {
                let w = w.as_f64().unwrap() as f32;
                assert!(
                    (a - w).abs() <= 2e-6 * w.abs().max(1.0),
                    "{name}: {a} vs numpy {w}"
                );
            }
        }
    }
}

/// `lvrep evaluate` with a private cache and `RAYON_NUM_THREADS`; returns
/// the bytes of evaluate.json and the JSON line.
fn evaluate_with_threads(
    threads: usize,
    policy: &str,
    work: &Path,
) -> (Vec<u8>, serde_json::Value) {
    let dir = tempfile::tempdir_in(work).unwrap();
    let out = dir.path().join("evaluate.json");
    let res = lvrep(dir.path())
        .env("RAYON_NUM_THREADS", threads.to_string())
        .args([
            "--json",
            "evaluate",
            "--policy",
            policy,
            "--env",
            "Hopper-v5",
            "--episodes",
            "12",
            "--seed",
            "3",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8(res.stdout).unwrap().trim()).unwrap();
    (std::fs::read(&out).unwrap(), line)
}

#[test]
fn evaluate_json_is_the_same_on_one_and_two_threads() {
    let work = tempfile::tempdir().unwrap();
    let (p, hash) = make_policy(
        work.path(),
        "policy",
        &[
            "--obs-dim",
            "11",
            "--act-dim",
            "3",
            "--hidden",
            "64,64",
            "--seed",
            "9",
        ],
    );
    let ps = p.display().to_string();
    for policy in ["random", ps.as_str()] {
        let (one, line) = evaluate_with_threads(1, policy, work.path());
        let (two, _) = evaluate_with_threads(2, policy, work.path());
        assert_eq!(
            one, two,
            "{policy}: evaluate.json differs between 1 and 2 threads"
        );
        let r: serde_json::Value = serde_json::from_slice(&one).unwrap();
        assert_eq!(line["result"], r);
        assert_eq!(r["episodes"], 12);
        assert_eq!(r["returns"].as_array().unwrap().len(), 12);
        let rets: Vec<f64> = r["returns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let mean = rets.iter().sum::<f64>() / 12.0;
        assert!((r["return"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        let score = 100.0 * (mean + 20.272305) / (3234.3 + 20.272305);
        assert!((r["normalized_score"]["mean"].as_f64().unwrap() - score).abs() < 1e-9);
        if policy == "random" {
            assert_eq!(r["policy"], "random");
            assert!(r["policy_hash"].is_null());
        } else {
            assert_eq!(r["policy"], "tanh_gaussian_mlp");
            assert_eq!(r["policy_hash"], hash.as_str());
        }
    }
}

#[test]
fn evaluate_is_cached_and_prints_the_score() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "evaluate",
        "--policy",
        "random",
        "--env",
        "HalfCheetah-v5",
        "--episodes",
        "2",
    ];
    let first = lvrep(dir.path()).args(args).output().unwrap();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let text = String::from_utf8(first.stdout).unwrap();
    assert!(
        text.starts_with("HalfCheetah-v5: policy random, 2 episodes, seed 0\n"),
        "{text}"
    );
    assert!(text.contains("D4RL normalised score"), "{text}");
    assert!(text.contains("of 2 terminated"), "{text}");
    assert!(text.trim_end().ends_with("wrote evaluate.json"), "{text}");
    let r = read_json(&dir.path().join("evaluate.json"));
    // HalfCheetah never terminates: both episodes run to the time limit.
    assert_eq!(r["lengths"], serde_json::json!([1000, 1000]));
    let again = lvrep(dir.path()).args(args).output().unwrap();
    assert!(
        String::from_utf8(again.stdout)
            .unwrap()
            .contains("wrote evaluate.json (cached)")
    );
}

#[test]
fn evaluate_stage_in_a_pipeline_reports_with_a_histogram() {
    let dir = tempfile::tempdir().unwrap();
    let (_, hash) = make_policy(
        dir.path(),
        "runs/policy",
        &[
            "--obs-dim",
            "11",
            "--act-dim",
            "3",
            "--hidden",
            "16",
            "--env",
            "Hopper-v5",
        ],
    );
    std::fs::create_dir_all(dir.path().join("pipelines")).unwrap();
    let p = dir.path().join("pipelines/eval.toml");
    std::fs::write(
        &p,
        "[pipeline]\nseed = 5\n\n[stages.random]\nkind = \"evaluate\"\nenv = \"Hopper-v5\"\npolicy = \"random\"\nepisodes = 3\n\n\
         [stages.trained]\nkind = \"evaluate\"\nenv = \"Hopper-v5\"\npolicy = \"../runs/policy\"\nepisodes = 3\n",
    )
    .unwrap();
    let ps = p.display().to_string();
    let res = lvrep(dir.path())
        .args(["--json", "run", &ps])
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(res.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let stages: Vec<&serde_json::Value> = lines.iter().filter(|l| l["type"] == "stage").collect();
    assert_eq!(stages.len(), 2);
    assert_eq!(
        stages[0]["summary"]["seed"], 5,
        "the pipeline seed is the default"
    );
    assert_eq!(stages[1]["summary"]["policy_hash"], hash.as_str());
    let entry = PathBuf::from(stages[1]["dir"].as_str().unwrap());
    assert!(entry.join("evaluate.json").is_file() && entry.join("returns.svg").is_file());
    let report_dir = dir.path().join("reports/eval");
    let md = std::fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert!(md.contains("## trained (evaluate)"), "{md}");
    assert!(md.contains("| return mean | std | min | max |"), "{md}");
    assert!(
        md.contains("![return histogram](trained-returns.svg)"),
        "{md}"
    );
    let svg = std::fs::read_to_string(report_dir.join("trained-returns.svg")).unwrap();
    assert!(svg.starts_with("<svg"));

    // A changed policy file makes only its stage dirty.
    let cfg = dir.path().join("runs/policy/config.json");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("\"seed\": 0", "\"seed\": 1");
    std::fs::write(&cfg, text).unwrap();
    let res = lvrep(dir.path())
        .args(["--json", "run", &ps])
        .output()
        .unwrap();
    assert!(res.status.success());
    let reused: Vec<bool> = String::from_utf8(res.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["type"] == "stage")
        .map(|l| l["reused"].as_bool().unwrap())
        .collect();
    assert_eq!(reused, [true, false]);
}

#[test]
fn bad_input_is_exit_code_1_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("x.mcap").display().to_string();

    // Unknown environment id, for both commands.
    let e = run_bad(
        d,
        &[
            "collect",
            "--env",
            "Hopper-v4",
            "--policy",
            "random",
            "--out",
            &out,
        ],
    );
    assert!(
        e.contains("unknown environment 'Hopper-v4'") && e.contains("Hopper-v5"),
        "{e}"
    );
    let e = run_bad(d, &["evaluate", "--env", "hopper", "--policy", "random"]);
    assert!(e.contains("unknown environment 'hopper'"), "{e}");

    // A policy for another observation size (Hopper's 11 on Walker2d's 17).
    let (p, _) = make_policy(
        d,
        "hopper-policy",
        &["--obs-dim", "11", "--act-dim", "3", "--hidden", "8"],
    );
    let ps = p.display().to_string();
    let e = run_bad(d, &["evaluate", "--env", "Walker2d-v5", "--policy", &ps]);
    assert!(
        e.contains("it takes observations of 11 values, Walker2d-v5 gives 17"),
        "{e}"
    );
    let e = run_bad(
        d,
        &[
            "collect",
            "--env",
            "Walker2d-v5",
            "--policy",
            &ps,
            "--out",
            &out,
        ],
    );
    assert!(e.contains("Walker2d-v5 gives 17"), "{e}");
    // The right observation size but the wrong action size.
    let (q, _) = make_policy(
        d,
        "act-policy",
        &["--obs-dim", "11", "--act-dim", "2", "--hidden", "8"],
    );
    let e = run_bad(
        d,
        &[
            "evaluate",
            "--env",
            "Hopper-v5",
            "--policy",
            &q.display().to_string(),
        ],
    );
    assert!(
        e.contains("it gives actions of 2 values, Hopper-v5 takes 3"),
        "{e}"
    );
    // A policy made for another environment.
    let (w, _) = make_policy(
        d,
        "ant-policy",
        &["--obs-dim", "11", "--act-dim", "3", "--env", "Ant-v5"],
    );
    let e = run_bad(
        d,
        &[
            "evaluate",
            "--env",
            "Hopper-v5",
            "--policy",
            &w.display().to_string(),
        ],
    );
    assert!(e.contains("it was made for Ant-v5, not Hopper-v5"), "{e}");

    // A corrupt (truncated) weights file, and one that is not safetensors.
    let weights = p.join("actor.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let e = run_bad(d, &["evaluate", "--env", "Hopper-v5", "--policy", &ps]);
    assert!(
        e.contains("actor.safetensors: not a readable safetensors file"),
        "{e}"
    );
    std::fs::write(&weights, b"not a tensor file").unwrap();
    let e = run_bad(
        d,
        &[
            "collect",
            "--env",
            "Hopper-v5",
            "--policy",
            &ps,
            "--out",
            &out,
        ],
    );
    assert!(
        e.contains("actor.safetensors: not a readable safetensors file"),
        "{e}"
    );

    // A missing directory, noise on the random policy, a bad encoding.
    let e = run_bad(
        d,
        &["evaluate", "--env", "Hopper-v5", "--policy", "runs/none"],
    );
    assert!(e.contains("no such policy directory"), "{e}");
    for (extra, want) in [
        (["--noise", "0.1"], "`random` is already uniform"),
        (["--encoding", "ros"], "unknown encoding `ros`"),
        (["--episodes", "0"], "at least 1"),
    ] {
        let mut args = vec!["collect", "--env", "Hopper-v5", "--policy", "random"];
        args.extend(extra);
        args.extend(["--out", out.as_str()]);
        let e = run_bad(d, &args);
        assert!(e.contains(want), "{e}");
    }
    // Nothing was written by any of them.
    assert!(!d.join("x.mcap").exists());
    assert!(!d.join("evaluate.json").exists());
}

#[test]
fn collect_output_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = |threads: &str| {
        let out = dir.path().join(format!("t{threads}.mcap"));
        let res = lvrep(dir.path())
            .env("RAYON_NUM_THREADS", threads)
            .args([
                "collect",
                "--env",
                "Walker2d-v5",
                "--policy",
                "random",
                "--episodes",
                "9",
                "--encoding",
                "cdr",
            ])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        std::fs::read(&out).unwrap()
    };
    assert_eq!(bytes("1"), bytes("2"));
}
