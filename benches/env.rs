//! Environment throughput, env steps per second under a random policy, for
//! each of the four environments, in the same run:
//! - lvrep's `rollout` on rayon pools of 1 and 2 threads,
//! - the bare physics: the same episodes replayed as `mj_resetData`, state,
//!   `mj_forward`, then per step `ctrl` and `frame_skip` × `mj_step`, with no
//!   observation, reward or RNG (the limit any wrapper can reach),
//! - Gymnasium's env (`scripts/bench_env.py`, one Python thread).
//!
//! Writes `reports/bench/env.json` with the ratios against the aims: ≥ 1.5×
//! Gymnasium on one thread, within 10 % of the bare loop, ≥ 1.8× from 1 to 2
//! threads. `LVREP_BENCH_ENV_STEPS` sets the steps per measurement (default
//! 20,000); each timing is the best of 3.

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use lvrep::env::{EnvId, EpisodeResult, RolloutConfig, rollout, shared_model};
use mujoco_rs::prelude::MjData;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

const REPEATS: usize = 3;
const SEED: u64 = 1;

fn python() -> PathBuf {
    std::env::var_os("LVREP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"))
}

fn random_policy(act_dim: usize) -> impl Fn(&[f64], &mut ChaCha8Rng) -> Vec<f32> + Sync {
    move |_obs, rng| (0..act_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Seconds for the rollout of `episodes` on a pool of `threads` (best of REPEATS).
fn time_rollout(id: EnvId, episodes: u64, threads: usize, act_dim: usize) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool");
    let config = RolloutConfig { env: id, episodes: 0..episodes, seed: SEED, record: false };
    let policy = random_policy(act_dim);
    (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            let results = pool.install(|| rollout(&config, &policy)).expect("rollout");
            std::hint::black_box(results);
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Seconds for the bare MuJoCo loop over the same episodes (best of REPEATS).
fn time_bare(id: EnvId, episodes: &[EpisodeResult]) -> f64 {
    let model = shared_model(id).expect("model");
    let mut data = MjData::new(Arc::clone(&model));
    let frame_skip = id.frame_skip();
    (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            for ep in episodes {
                let t = ep.trajectory.as_ref().expect("recorded");
                data.reset();
                data.qpos_mut().copy_from_slice(&t.init_qpos);
                data.qvel_mut().copy_from_slice(&t.init_qvel);
                data.forward();
                for action in t.actions.chunks(t.act_dim) {
                    for (c, &a) in data.ctrl_mut().iter_mut().zip(action) {
                        *c = f64::from(a);
                    }
                    for _ in 0..frame_skip {
                        data.step();
                    }
                }
            }
            std::hint::black_box(data.qpos()[0]);
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn gymnasium(id: EnvId, steps: u64) -> Value {
    let mut cmd = Command::new(python());
    cmd.arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_env.py"))
        .arg(id.name())
        .arg(steps.to_string())
        .arg(REPEATS.to_string());
    // Set on some machines for old OpenBLAS builds; they slow a current NumPy.
    cmd.env_remove("OPENBLAS_CORETYPE").env_remove("OPENBLAS_L2_SIZE");
    let out = cmd.output().expect("run python");
    assert!(out.status.success(), "bench_env.py failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("JSON from bench_env.py")
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().to_string()
}

fn main() {
    let target: u64 = std::env::var("LVREP_BENCH_ENV_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let load_before = loadavg();
    let mut report = serde_json::Map::new();
    let mut versions = Value::Null;
    for id in EnvId::ALL {
        let act_dim = lvrep::env::Env::new(id).expect("env").spec().act_dim;
        // Enough episodes for `target` steps, recorded once (untimed) so the
        // bare loop replays exactly the physics the rollouts do.
        let mut episodes = 0u64;
        let mut recorded: Vec<EpisodeResult> = Vec::new();
        while recorded.iter().map(|r| u64::from(r.length)).sum::<u64>() < target {
            let config = RolloutConfig { env: id, episodes: episodes..episodes + 8, seed: SEED, record: true };
            recorded.extend(rollout(&config, &random_policy(act_dim)).expect("rollout"));
            episodes += 8;
        }
        // Trim to the first episodes reaching the target.
        let mut total = 0u64;
        let mut keep = 0;
        for r in &recorded {
            total += u64::from(r.length);
            keep += 1;
            if total >= target {
                break;
            }
        }
        recorded.truncate(keep);
        let steps = total as f64;
        let episodes = keep as u64;

        let t1 = time_rollout(id, episodes, 1, act_dim);
        let t2 = time_rollout(id, episodes, 2, act_dim);
        let bare = time_bare(id, &recorded);
        let gym = gymnasium(id, total);
        let gym_sps = gym["steps_per_s"].as_f64().expect("steps_per_s");

        let (sps1, sps2, bare_sps) = (steps / t1, steps / t2, steps / bare);
        let vs_gym = sps1 / gym_sps;
        let of_bare = sps1 / bare_sps;
        let scaling = sps2 / sps1;
        println!(
            "{id:15} steps {total:6}  rust 1t {sps1:8.0}/s  2t {sps2:8.0}/s (×{scaling:.2})  bare mj_step {bare_sps:8.0}/s ({:.1} %)  gymnasium {gym_sps:8.0}/s (rust ×{vs_gym:.2})",
            100.0 * of_bare
        );
        report.insert(
            id.name().to_string(),
            json!({
                "steps": total,
                "episodes": episodes,
                "rust_1_thread_steps_per_s": sps1,
                "rust_2_threads_steps_per_s": sps2,
                "bare_mj_step_steps_per_s": bare_sps,
                "gymnasium_steps_per_s": gym_sps,
                "ratio_vs_gymnasium": vs_gym,
                "fraction_of_bare": of_bare,
                "scaling_1_to_2_threads": scaling,
                "aims": {
                    "vs_gymnasium_at_least_1_5": vs_gym >= 1.5,
                    "within_10_percent_of_bare": of_bare >= 0.9,
                    "scaling_at_least_1_8": scaling >= 1.8,
                },
            }),
        );
        versions = gym["versions"].clone();
    }
    let out = json!({
        "bench": "env",
        "policy": "uniform random float32 actions in the control range",
        "timing": format!("best of {REPEATS}; same episodes (seed {SEED}) for rust 1t, 2t and bare"),
        "machine": { "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0), "loadavg_before": load_before, "loadavg_after": loadavg() },
        "python": versions,
        "envs": report,
    });
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reports/bench");
    std::fs::create_dir_all(&dir).expect("reports/bench");
    let path = dir.join("env.json");
    std::fs::write(&path, serde_json::to_string_pretty(&out).expect("json") + "\n").expect("write env.json");
    println!("wrote {}", path.display());
}
