//! Parity of `lvrep::env` with Gymnasium 1.4.0 itself (Python, in the test
//! venv): the same states and the same float32 actions must give the same
//! observations, rewards, `terminated` and `truncated`, bit for bit.
//!
//! For each environment the Rust side plays seeded random actions (about 9 %
//! of the coordinates outside the control range, to exercise the clipping)
//! in segments: from the model's initial state (qpos0, zero velocity, no
//! noise), from states that `lvrep collect` logged mid-episode, and after each termination or
//! truncation from a fresh Rust reset. Every segment starts both sides from
//! the same qpos/qvel (`set_state`), so no RNG has to match across languages.
//! `tests/python/gym_reference.py` replays the segments through
//! `ClipAction(gymnasium.make(id))`.

use crate::common;

use std::io::Write;
use std::process::{Command, Stdio};

use lvrep::env::{Env, EnvId, Step, rng_for_episode};
use rand::RngExt;
use serde_json::{Value, json};

/// One stretch of steps from a given state.
struct Segment {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    obs0: Vec<f64>,
    actions: Vec<Vec<f32>>,
    steps: Vec<Step>,
}

/// Steps `env` from its current state (which `seg` records) until the
/// episode ends or `max_steps` have been taken.
fn play(
    env: &mut Env,
    rng: &mut rand_chacha::ChaCha8Rng,
    obs0: Vec<f64>,
    max_steps: usize,
) -> Segment {
    let mut seg = Segment {
        qpos: env.qpos().to_vec(),
        qvel: env.qvel().to_vec(),
        obs0,
        actions: Vec::new(),
        steps: Vec::new(),
    };
    let act_dim = env.spec().act_dim;
    while seg.steps.len() < max_steps {
        let action: Vec<f32> = (0..act_dim)
            .map(|_| rng.random_range(-1.1f32..1.1))
            .collect();
        let step = env.step(&action).expect("action of the right size");
        let done = step.terminated || step.truncated;
        seg.actions.push(action);
        seg.steps.push(step);
        if done {
            break;
        }
    }
    seg
}

fn episode_ended(seg: &Segment) -> bool {
    seg.steps
        .last()
        .is_some_and(|s| s.terminated || s.truncated)
}

/// The segments for one environment: at least `min_steps` steps and
/// `min_ends` episode ends (for HalfCheetah, which never terminates, the
/// 1000-step truncation).
fn segments(id: EnvId, min_steps: usize, min_ends: usize) -> Vec<Segment> {
    let mut env = Env::new(id).unwrap();
    let mut rng = rng_for_episode(0x5eed, id as u64);
    let mut out = Vec::new();

    // From the initial state: qpos0, zero velocity, no noise.
    let (qpos0, qvel0) = (env.init_state().0.to_vec(), env.init_state().1.to_vec());
    let obs0 = env.set_state(&qpos0, &qvel0).unwrap();
    let first = play(&mut env, &mut rng, obs0, 1000);

    // States from the `/lvrep/sim_state` topic of a real `lvrep collect`
    // log (random policy) become starts of their own.
    out.push(first);
    for (qpos, qvel) in collect_logged_states(id) {
        let obs0 = env.set_state(&qpos, &qvel).unwrap();
        out.push(play(&mut env, &mut rng, obs0, 150));
    }

    // Fresh resets (Rust's noise) until enough steps and episode ends.
    while out.iter().map(|s| s.steps.len()).sum::<usize>() < min_steps
        || out.iter().filter(|s| episode_ended(s)).count() < min_ends
    {
        let obs0 = env.reset(&mut rng);
        out.push(play(&mut env, &mut rng, obs0, 1000));
    }
    out
}

/// A few (qpos, qvel) states, spread over the steps of two episodes that
/// `lvrep collect --policy random` logs for `id`.
fn collect_logged_states(id: EnvId) -> Vec<(Vec<f64>, Vec<f64>)> {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log.mcap");
    let out = common::lvrep(dir.path())
        .args(["collect", "--env", id.name(), "--policy", "random"])
        .args(["--episodes", "2", "--seed", "7", "--out"])
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "lvrep collect failed for {id}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut states = Vec::new();
    lvrep::io::mcap::read_topics(
        &log,
        &["/lvrep/sim_state"],
        &lvrep::progress::NoProgress,
        |d| {
            let get = |k: &str| d.value.get_path(k).unwrap().to_f64_vec().unwrap();
            states.push((get("qpos"), get("qvel")));
            Ok::<(), lvrep::io::Error>(())
        },
    )
    .unwrap();
    let n = states.len();
    assert!(n >= 10, "{id}: only {n} logged states");
    [1, n / 4, n / 2, 3 * n / 4, n - 1]
        .into_iter()
        .map(|k| states[k].clone())
        .collect()
}

fn hexes(xs: &[f64]) -> Vec<String> {
    xs.iter().map(|&x| py_hex(x)).collect()
}

/// `float.hex()` format, which Python's `float.fromhex` reads exactly.
fn py_hex(x: f64) -> String {
    if x == 0.0 {
        return if x.is_sign_negative() {
            "-0x0.0p+0".into()
        } else {
            "0x0.0p+0".into()
        };
    }
    assert!(x.is_finite(), "non-finite state value {x}");
    let bits = x.to_bits();
    let sign = if bits >> 63 == 1 { "-" } else { "" };
    let exp = ((bits >> 52) & 0x7ff) as i64;
    let mant = bits & ((1u64 << 52) - 1);
    if exp == 0 {
        format!("{sign}0x0.{mant:013x}p-1022")
    } else {
        format!("{sign}0x1.{mant:013x}p{:+}", exp - 1023)
    }
}

fn from_py_hex(s: &str) -> f64 {
    // Python's float.hex(): [-]0x1.<13 hex digits>p<exp>, or 0x0.0p+0, inf, nan.
    match s {
        "inf" => return f64::INFINITY,
        "-inf" => return f64::NEG_INFINITY,
        "nan" => return f64::NAN,
        _ => {}
    }
    let (neg, rest) = s.strip_prefix('-').map_or((false, s), |r| (true, r));
    let rest = rest
        .strip_prefix("0x")
        .unwrap_or_else(|| panic!("bad hex float {s}"));
    let (mantissa, exp) = rest
        .split_once('p')
        .unwrap_or_else(|| panic!("bad hex float {s}"));
    let exp: i32 = exp
        .parse()
        .unwrap_or_else(|_| panic!("bad exponent in {s}"));
    let (int_part, frac) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    let mut value = u64::from_str_radix(int_part, 16).unwrap() as f64;
    let mut scale = 1.0 / 16.0;
    for c in frac.chars() {
        value += c.to_digit(16).unwrap() as f64 * scale;
        scale /= 16.0;
    }
    // value has at most 53 significant bits, so the sums above are exact.
    let v = value * 2f64.powi(exp);
    if neg { -v } else { v }
}

struct Diff {
    max_obs: f64,
    max_reward: f64,
    mismatches: Vec<String>,
    steps: usize,
    terminations: usize,
    truncations: usize,
}

fn compare(id: EnvId, segs: &[Segment], answer: &Value) -> Diff {
    let got = answer["segments"]
        .as_array()
        .expect("segments in the answer");
    assert_eq!(got.len(), segs.len(), "{id}: segment count");
    let mut d = Diff {
        max_obs: 0.0,
        max_reward: 0.0,
        mismatches: Vec::new(),
        steps: 0,
        terminations: 0,
        truncations: 0,
    };
    let note = |d: &mut Diff, what: String| {
        if d.mismatches.len() < 10 {
            d.mismatches.push(what);
        }
    };
    for (k, (seg, py)) in segs.iter().zip(got).enumerate() {
        let py_obs0: Vec<f64> = py["obs0"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| from_py_hex(v.as_str().unwrap()))
            .collect();
        for (a, b) in seg.obs0.iter().zip(&py_obs0) {
            d.max_obs = d.max_obs.max((a - b).abs());
        }
        if seg
            .obs0
            .iter()
            .map(|x| x.to_bits())
            .ne(py_obs0.iter().map(|x| x.to_bits()))
        {
            note(&mut d, format!("segment {k}: initial obs differ"));
        }
        let py_steps = py["steps"].as_array().unwrap();
        assert_eq!(
            py_steps.len(),
            seg.steps.len(),
            "{id} segment {k}: step count"
        );
        for (t, (r, p)) in seg.steps.iter().zip(py_steps).enumerate() {
            d.steps += 1;
            d.terminations += r.terminated as usize;
            d.truncations += r.truncated as usize;
            let reward = from_py_hex(p["reward"].as_str().unwrap());
            d.max_reward = d.max_reward.max((r.reward - reward).abs());
            if let Some(obs) = p["obs"].as_array() {
                let obs: Vec<f64> = obs
                    .iter()
                    .map(|v| from_py_hex(v.as_str().unwrap()))
                    .collect();
                assert_eq!(obs.len(), r.obs.len(), "{id}: obs size");
                for (a, b) in r.obs.iter().zip(&obs) {
                    d.max_obs = d.max_obs.max((a - b).abs());
                }
                if r.obs
                    .iter()
                    .map(|x| x.to_bits())
                    .ne(obs.iter().map(|x| x.to_bits()))
                {
                    note(&mut d, format!("segment {k} step {t}: obs differ"));
                }
            }
            if r.reward.to_bits() != reward.to_bits() {
                note(
                    &mut d,
                    format!(
                        "segment {k} step {t}: reward {} vs gymnasium {reward}",
                        r.reward
                    ),
                );
            }
            if r.terminated != p["terminated"].as_bool().unwrap() {
                note(
                    &mut d,
                    format!(
                        "segment {k} step {t}: terminated {} vs gymnasium",
                        r.terminated
                    ),
                );
            }
            if r.truncated != p["truncated"].as_bool().unwrap() {
                note(
                    &mut d,
                    format!(
                        "segment {k} step {t}: truncated {} vs gymnasium",
                        r.truncated
                    ),
                );
            }
        }
    }
    d
}

fn parity(id: EnvId, min_ends: usize) {
    check(id, 1200, min_ends, false);
}

/// Plays at least `min_steps` steps and `min_ends` episode ends on both
/// sides and asserts they agree; `rewards_only` leaves the observations out
/// of the comparison (and of the JSON), for long runs.
fn check(id: EnvId, min_steps: usize, min_ends: usize, rewards_only: bool) {
    let segs = segments(id, min_steps, min_ends);
    let request = json!({
        "env": id.name(),
        "rewards_only": rewards_only,
        "segments": segs.iter().map(|s| json!({
            "qpos": hexes(&s.qpos),
            "qvel": hexes(&s.qvel),
            "actions": s.actions.iter().map(|a| a.iter().map(|&x| py_hex(f64::from(x))).collect::<Vec<_>>()).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    });
    let script = common::root().join("tests/python/gym_reference.py");
    // MuJoCo's Python bindings append compiler warnings to MUJOCO_LOG.TXT
    // in the working directory: keep that out of the checkout.
    let cwd = tempfile::tempdir().unwrap();
    let mut child = Command::new(common::python())
        .arg(&script)
        .current_dir(cwd.path())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python starts");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(request.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "gym_reference.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let answer: Value = serde_json::from_slice(&out.stdout).expect("JSON from gym_reference.py");

    let d = compare(id, &segs, &answer);
    println!(
        "{id}: {} segments, {} steps, {} terminated, {} truncated; max |Δobs| = {:e}, max |Δreward| = {:e} ({})",
        segs.len(),
        d.steps,
        d.terminations,
        d.truncations,
        d.max_obs,
        d.max_reward,
        answer["versions"]
    );
    assert!(
        d.mismatches.is_empty(),
        "{id}: Rust and Gymnasium differ (max |Δobs| = {:e}, max |Δreward| = {:e}):\n{}",
        d.max_obs,
        d.max_reward,
        d.mismatches.join("\n")
    );
    assert!(d.steps >= min_steps.min(1000));
    assert!(
        d.terminations + d.truncations >= min_ends,
        "{id}: too few episode ends to check them"
    );
}

#[test]
fn half_cheetah_matches_gymnasium() {
    // Never terminates: the episode end checked is the 1000-step truncation.
    parity(EnvId::HalfCheetahV5, 1);
}

#[test]
fn hopper_matches_gymnasium() {
    parity(EnvId::HopperV5, 5);
}

#[test]
fn walker2d_matches_gymnasium() {
    parity(EnvId::Walker2dV5, 5);
}

#[test]
fn ant_matches_gymnasium() {
    parity(EnvId::AntV5, 1);
}

/// Ant's contact cost sums 84 squared forces; NumPy's pairwise order and a
/// left-to-right sum give a different reward in about 1 step in 5000 (most
/// forces are clipped to ±1 or zero), too rare for the run above. This one
/// is long enough to catch the order, and compares rewards only.
#[test]
fn ant_rewards_match_gymnasium_over_a_long_run() {
    check(EnvId::AntV5, 30_000, 1, true);
}

#[test]
fn hex_floats_round_trip() {
    for x in [
        0.0,
        -0.0,
        1.0,
        -2.5,
        0.1,
        1e-300,
        5e-324,
        f64::MAX,
        -123.456e7,
    ] {
        let back = from_py_hex(&py_hex(x));
        assert_eq!(back.to_bits(), x.to_bits(), "{x} via {}", py_hex(x));
    }
}
