//! `lvrep online` through the real binary, on Hopper-v5 with small
//! networks: the checkpoints are policy directories `lvrep evaluate` reads
//! and score as the run's own evaluations did, the replay buffer is a
//! dataset of exactly the steps taken, and a run killed after a checkpoint,
//! or stopped at a checkpoint and continued, ends in the same bits as the
//! run that went straight through. Bad input exits with code 1.

use crate::common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::*;
use lvrep::dataset::parquet::load;

const CONFIG: &str = "start_steps = 100\nbatch_size = 32\nactor_hidden = [16, 16]\ncritic_hidden = [16, 16]\neval_every = 100\neval_episodes = 2\ncheckpoint_every = 100\nseed = 3\n";

/// `online` SAC on Hopper-v5 for `steps` with online.toml, then `extra`.
fn sac_args<'a>(steps: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "online",
        "--env",
        "Hopper-v5",
        "--algo",
        "sac",
        "--steps",
        steps,
        "--config",
        "online.toml",
    ];
    args.extend(extra);
    args
}

fn online(dir: &Path, out: &str, steps: u64) -> serde_json::Value {
    let steps = steps.to_string();
    run_ok(dir, &sac_args(&steps, &["--out", out]))
}

fn checkpoint(dir: &Path, out: &str, step: u64) -> PathBuf {
    dir.join(out).join(format!("checkpoints/step-{step:09}"))
}

/// What must be the same bits between two runs of one config.
fn same_run(dir: &Path, a: &str, b: &str) {
    for f in [
        "policy/actor.safetensors",
        "policy/config.json",
        "best/actor.safetensors",
    ] {
        assert!(
            std::fs::read(dir.join(a).join(f)).unwrap()
                == std::fs::read(dir.join(b).join(f)).unwrap(),
            "{f} differs between {a} and {b}"
        );
    }
    assert_eq!(
        load(&dir.join(a).join("replay.parquet")).unwrap(),
        load(&dir.join(b).join("replay.parquet")).unwrap()
    );
    let evals = |r: &str| -> Vec<serde_json::Value> {
        read_json(&dir.join(r).join("online.json"))["curve"]
            .as_array()
            .unwrap()
            .iter()
            .map(|row| {
                let mut row = row.clone();
                row.as_object_mut().unwrap().remove("seconds");
                row
            })
            .collect()
    };
    assert_eq!(evals(a), evals(b));
}

#[test]
fn online_sac_writes_checkpoints_and_its_replay_and_resumes_to_the_same_bits() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("online.toml"), CONFIG).unwrap();

    // Straight through.
    let r = online(dir, "a", 300);
    assert_eq!(r["steps"], 300);
    assert!(r["resumed_from"].is_null());
    let report = read_json(&dir.join("a/online.json"));
    // `--print-config` resolves the flags and the TOML to the config the
    // run records, and runs nothing.
    let printed = json_line(
        &lvrep(dir)
            .args(sac_args("300", &["--print-config"]))
            .output()
            .unwrap(),
    );
    assert_eq!(printed, report["config"]);
    assert_eq!(printed["batch_size"], 32);
    let curve = report["curve"].as_array().unwrap();
    assert_eq!(
        curve
            .iter()
            .map(|c| c["step"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [100, 200, 300]
    );
    // No update before `start_steps`, updates after.
    assert!(curve[0]["critic_loss"].is_null());
    assert!(curve[1]["critic_loss"].as_f64().unwrap().is_finite());
    for f in [
        "curve.csv",
        "learning_curve.svg",
        "run.json",
        "best/config.json",
    ] {
        assert!(dir.join("a").join(f).exists(), "{f}");
    }
    for (i, step) in [100u64, 200, 300].into_iter().enumerate() {
        let ck = checkpoint(dir, "a", step);
        let (meta, t) = load(&ck.join("replay.parquet")).unwrap();
        // Every step taken, in order, episodes numbered from 0; each
        // checkpoint ends the episode in flight.
        assert_eq!(t.len() as u64, step);
        assert_eq!(meta.env.as_deref(), Some("Hopper-v5"));
        assert_eq!(meta.episodes, t.episode_count());
        assert!(t.terminated[t.len() - 1] || t.truncated[t.len() - 1]);
        for k in 1..t.len() {
            let ended = t.terminated[k - 1] || t.truncated[k - 1];
            if ended {
                assert_eq!((t.episode[k], t.step[k]), (t.episode[k - 1] + 1, 0));
            } else {
                assert_eq!(
                    (t.episode[k], t.step[k]),
                    (t.episode[k - 1], t.step[k - 1] + 1)
                );
                assert_eq!(
                    t.obs[k * 11..(k + 1) * 11],
                    t.next_obs[(k - 1) * 11..k * 11]
                );
            }
        }
        // The checkpoint is a policy directory that evaluate scores as the
        // run did at that step.
        let e = run_ok(
            dir,
            &[
                "evaluate",
                "--policy",
                ck.to_str().unwrap(),
                "--env",
                "Hopper-v5",
                "--episodes",
                "2",
                "--seed",
                "3",
                "--out",
                &format!("eval-{step}.json"),
            ],
        );
        assert_eq!(
            e["result"]["return"]["mean"].as_f64().unwrap(),
            curve[i]["eval"]["return_mean"].as_f64().unwrap()
        );
    }
    // The top-level replay is the whole buffer.
    assert_eq!(load(&dir.join("a/replay.parquet")).unwrap().1.len(), 300);

    // Stopped at a checkpoint, then continued to the same end.
    online(dir, "b", 200);
    let r = online(dir, "b", 300);
    assert_eq!(r["resumed_from"], 200);
    same_run(dir, "a", "b");

    // Killed (SIGKILL, no chance to clean up) after its first checkpoint,
    // then resumed from whatever checkpoint it left.
    let mut child = lvrep(dir)
        .args([
            "online",
            "--env",
            "Hopper-v5",
            "--steps",
            "300",
            "--config",
            "online.toml",
            "--out",
            "c",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let first = checkpoint(dir, "c", 100);
    let deadline = Instant::now() + Duration::from_secs(300);
    while !first.exists() && Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    child.wait().unwrap();
    assert!(first.exists(), "no checkpoint before the kill");
    // Killed mid-run: the summary is written only at the end.
    assert!(
        !dir.join("c/online.json").exists(),
        "the run ended before the kill"
    );
    let r = online(dir, "c", 300);
    assert!(r["resumed_from"].as_u64().unwrap() >= 100);
    same_run(dir, "a", "c");

    // A finished run asked again only rewrites its summary.
    let r = online(dir, "a", 300);
    assert_eq!(r["resumed_from"], 300);
    same_run(dir, "a", "b");
}

#[test]
fn online_bad_input_is_exit_code_1() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("online.toml"), CONFIG).unwrap();
    let base = ["online", "--steps", "20", "--config", "online.toml"];
    let with = |extra: &[&str]| -> Vec<String> {
        base.iter().chain(extra).map(|s| s.to_string()).collect()
    };
    let args = with(&["--env", "Hopper-v9", "--out", "x"]);
    let e = run_bad(dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("unknown environment"), "{e}");
    let args = with(&["--env", "Hopper-v5", "--algo", "td3", "--out", "x"]);
    let e = run_bad(dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("--algo td3"), "{e}");

    std::fs::write(dir.join("zero.toml"), "checkpoint_every = 0\n").unwrap();
    // A bad config fails a run and `--print-config` alike.
    for last in [&["--out", "x"][..], &["--print-config"]] {
        let mut args = vec!["online", "--env", "Hopper-v5", "--config", "zero.toml"];
        args.extend(last);
        let e = run_bad(dir, &args);
        assert!(e.contains("checkpoint_every"), "{e}");
    }
    let e = run_bad(dir, &["online", "--env", "Hopper-v5"]);
    assert!(e.contains("--out"), "{e}");
    assert!(!dir.join("x").exists());
    std::fs::write(dir.join("typo.toml"), "stepz = 3\n").unwrap();
    let e = run_bad(
        dir,
        &[
            "online",
            "--env",
            "Hopper-v5",
            "--config",
            "typo.toml",
            "--out",
            "x",
        ],
    );
    assert!(e.contains("stepz"), "{e}");

    // A directory that is not a run, and a run of another config.
    std::fs::create_dir(dir.join("full")).unwrap();
    std::fs::write(dir.join("full/notes.txt"), "mine").unwrap();
    let args = with(&["--env", "Hopper-v5", "--out", "full"]);
    let e = run_bad(dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("not an online run directory"), "{e}");
    assert_eq!(
        std::fs::read_to_string(dir.join("full/notes.txt")).unwrap(),
        "mine"
    );
    online(dir, "run", 100);
    let e = run_bad(
        dir,
        &[
            "online",
            "--env",
            "Hopper-v5",
            "--steps",
            "100",
            "--seed",
            "4",
            "--config",
            "online.toml",
            "--out",
            "run",
        ],
    );
    assert!(e.contains("another setting (seed)"), "{e}");
    let e = run_bad(
        dir,
        &[
            "online",
            "--env",
            "Walker2d-v5",
            "--steps",
            "100",
            "--config",
            "online.toml",
            "--out",
            "run",
        ],
    );
    assert!(e.contains("env"), "{e}");
    let args = with(&["--env", "Hopper-v5", "--out", "run"]);
    let e = run_bad(dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("up to step 100, past the 20 steps"), "{e}");

    // A directory another run holds (its lock, taken here) is refused, and
    // what a killed run left half-written is cleared by the next one.
    let lock = std::fs::File::open(dir.join("run/run.lock")).unwrap();
    lock.try_lock().unwrap();
    let again = [
        "online",
        "--env",
        "Hopper-v5",
        "--steps",
        "100",
        "--config",
        "online.toml",
        "--out",
        "run",
    ];
    let e = run_bad(dir, &again);
    assert!(e.contains("another `lvrep online` is running"), "{e}");
    drop(lock);
    let stale = dir.join("run/checkpoints/.lvrep-tmp-killed");
    std::fs::create_dir_all(&stale).unwrap();
    run_ok(dir, &again);
    assert!(!stale.exists());
}

/// `--algo lvrep` (the paper's Algorithm 1): the latent model trains from
/// the first learning step (its ELBO and the bonus are on the curve), and a
/// run stopped at a checkpoint and continued is the run that went straight
/// through, the latent model's state and Σ included. The same with critics
/// that learn their random features (`learn_features`: their ω and b are in
/// the checkpoint), which is another run (its actor differs).
#[test]
fn online_lvrep_trains_its_latent_model_and_resumes_to_the_same_bits() {
    let (fixed, learned) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    lvrep_run_resumes(fixed.path(), "");
    lvrep_run_resumes(learned.path(), "learn_features = true\n");
    let actor = |d: &Path| std::fs::read(d.join("a/policy/actor.safetensors")).unwrap();
    assert!(actor(fixed.path()) != actor(learned.path()));
}

fn lvrep_run_resumes(dir: &Path, extra: &str) {
    std::fs::write(
        dir.join("online.toml"),
        format!(
            "{CONFIG}sigma_refresh_every = 30\nfeature_updates_per_step = 2\n{extra}\
             [model]\nhidden = [16]\nlatent_dim = 8\n[penalty]\nnum_features = 16\n"
        ),
    )
    .unwrap();
    let args = |out: &str, steps: &str| -> Vec<String> {
        [
            "online",
            "--env",
            "Hopper-v5",
            "--algo",
            "lvrep",
            "--steps",
            steps,
            "--config",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain(["online.toml".into(), "--out".into(), out.into()])
        .collect()
    };
    let run = |out: &str, steps: &str| {
        let a = args(out, steps);
        run_ok(dir, &a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    run("a", "300");
    let curve = read_json(&dir.join("a/online.json"))["curve"].clone();
    assert!(curve[0]["latent_elbo"].is_null() && curve[0]["bonus"].is_null());
    for row in &curve.as_array().unwrap()[1..] {
        assert!(row["latent_elbo"].as_f64().unwrap().is_finite(), "{row}");
        assert!(row["bonus"].as_f64().unwrap() > 0.0, "{row}");
    }
    run("b", "200");
    let r = run("b", "300");
    assert_eq!(r["resumed_from"], 200);
    same_run(dir, "a", "b");
    // Plain SAC on the same seed is another run.
    let e = run_bad(dir, &sac_args("300", &["--out", "a"]));
    assert!(e.contains("algo"), "{e}");
}
