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
//! 20,000); each timing is the best of 5 interleaved rounds.

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use lvrep::env::{EnvId, EpisodeResult, RolloutConfig, rollout, shared_model};
use mujoco_rs::prelude::{MjData, MjModel};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

const REPEATS: usize = 5;
const SEED: u64 = 1;

fn python() -> PathBuf {
    std::env::var_os("LVREP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"))
}

fn random_policy(act_dim: usize) -> impl Fn(&[f64], &mut ChaCha8Rng) -> Vec<f32> + Sync {
    move |_obs, rng| {
        (0..act_dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect()
    }
}

/// Seconds for one rollout of `config` on `pool`.
fn time_rollout(pool: &rayon::ThreadPool, config: &RolloutConfig, act_dim: usize) -> f64 {
    let policy = random_policy(act_dim);
    let start = Instant::now();
    let results = pool.install(|| rollout(config, &policy)).expect("rollout");
    std::hint::black_box(results);
    start.elapsed().as_secs_f64()
}

/// Seconds for one pass of the bare MuJoCo loop over the recorded episodes;
/// with `rne`, plus the `mj_rnePostConstraint` per env step that Gymnasium's
/// semantics add, to show how much of any gap that call is.
fn time_bare(
    data: &mut MjData<Arc<MjModel>>,
    frame_skip: usize,
    episodes: &[EpisodeResult],
    rne: bool,
) -> f64 {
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
            if rne {
                data.rne_post_constraint();
            }
        }
    }
    std::hint::black_box(data.qpos()[0]);
    start.elapsed().as_secs_f64()
}

fn gymnasium(id: EnvId, steps: u64) -> Value {
    let mut cmd = Command::new(python());
    cmd.arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_env.py"))
        .arg(id.name())
        .arg(steps.to_string())
        .arg("1");
    // MuJoCo's Python bindings append warnings to MUJOCO_LOG.TXT in the
    // working directory.
    let cwd = tempfile::tempdir().expect("a temp dir");
    cmd.current_dir(cwd.path());
    // Set on some machines for old OpenBLAS builds; they slow a current NumPy.
    cmd.env_remove("OPENBLAS_CORETYPE")
        .env_remove("OPENBLAS_L2_SIZE");
    let out = cmd.output().expect("run python");
    assert!(
        out.status.success(),
        "bench_env.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from bench_env.py")
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .trim()
        .to_string()
}

fn main() {
    let target: u64 = std::env::var("LVREP_BENCH_ENV_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000);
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
            let config = RolloutConfig {
                env: id,
                episodes: episodes..episodes + 8,
                seed: SEED,
                record: true,
            };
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

        // Rounds interleave the five measurements, so that a change in the
        // machine's load (others compile here) hits all of them alike; each
        // keeps its best round.
        let config = RolloutConfig {
            env: id,
            episodes: 0..episodes,
            seed: SEED,
            record: false,
        };
        let pools = [1, 2].map(|n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .expect("a rayon pool")
        });
        let mut data = MjData::new(shared_model(id).expect("model"));
        let inf = f64::INFINITY;
        let (mut t1, mut t2, mut bare, mut bare_rne, mut gym_s) = (inf, inf, inf, inf, inf);
        let mut gym = Value::Null;
        for _ in 0..REPEATS {
            t1 = f64::min(t1, time_rollout(&pools[0], &config, act_dim));
            t2 = f64::min(t2, time_rollout(&pools[1], &config, act_dim));
            bare = f64::min(
                bare,
                time_bare(&mut data, id.frame_skip(), &recorded, false),
            );
            bare_rne = f64::min(
                bare_rne,
                time_bare(&mut data, id.frame_skip(), &recorded, true),
            );
            let g = gymnasium(id, total);
            let seconds = g["seconds"].as_f64().expect("seconds");
            if seconds < gym_s {
                gym_s = seconds;
                gym = g;
            }
        }
        let gym_sps = gym["steps_per_s"].as_f64().expect("steps_per_s");

        let (sps1, sps2, bare_sps, bare_rne_sps) =
            (steps / t1, steps / t2, steps / bare, steps / bare_rne);
        let vs_gym = sps1 / gym_sps;
        let of_bare = sps1 / bare_sps;
        let scaling = sps2 / sps1;
        println!(
            "{id:15} steps {total:6}  rust 1t {sps1:8.0}/s  2t {sps2:8.0}/s (×{scaling:.2})  bare mj_step {bare_sps:8.0}/s ({:.1} %, +rne {bare_rne_sps:8.0}/s)  gymnasium {gym_sps:8.0}/s (rust ×{vs_gym:.2})",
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
                "bare_mj_step_and_rne_post_constraint_steps_per_s": bare_rne_sps,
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
        "timing": format!("best of {REPEATS} interleaved rounds; the same episodes (seed {SEED}) for rust 1t, 2t and the bare loops"),
        "machine": { "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0), "loadavg_before": load_before, "loadavg_after": loadavg() },
        "python": versions,
        "envs": report,
    });
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reports/bench");
    std::fs::create_dir_all(&dir).expect("reports/bench");
    let path = dir.join("env.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&out).expect("json") + "\n",
    )
    .expect("write env.json");
    println!("wrote {}", path.display());
}
