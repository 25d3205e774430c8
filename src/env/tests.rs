//! Unit tests of the environment layer that need no Python: ids, shapes,
//! reset-noise moments, clipping, truncation, bad input and the
//! thread-count independence of rollouts. Parity with Gymnasium itself is in
//! `tests/it/env_parity.rs`.

use rand::RngExt;

use super::*;

fn random_policy(obs: &[f64], rng: &mut ChaCha8Rng, act_dim: usize) -> Vec<f32> {
    let _ = obs;
    (0..act_dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect()
}

#[test]
fn ids_parse_and_print_gymnasium_names() {
    for id in EnvId::ALL {
        assert_eq!(id.to_string().parse::<EnvId>().unwrap(), id);
    }
    assert_eq!("Walker2d-v5".parse::<EnvId>().unwrap(), EnvId::Walker2dV5);
}

#[test]
fn unknown_id_is_bad_input_and_lists_the_known_ones() {
    for name in ["Hopper-v4", "hopper-v5", "", "Humanoid-v5"] {
        let err = name.parse::<EnvId>().unwrap_err();
        assert!(err.is_bad_input(), "{err}");
        let msg = err.to_string();
        assert!(msg.contains(&format!("'{name}'")), "{msg}");
        assert!(
            msg.contains("HalfCheetah-v5, Hopper-v5, Walker2d-v5, Ant-v5"),
            "{msg}"
        );
    }
}

#[test]
fn specs_match_gymnasium() {
    // (obs_dim, act_dim, nq, nv, dt) as Gymnasium 1.4.0 reports them.
    let want = [
        (EnvId::HalfCheetahV5, 17, 6, 9, 9, 0.05),
        (EnvId::HopperV5, 11, 3, 6, 6, 0.008),
        (EnvId::Walker2dV5, 17, 6, 9, 9, 0.008),
        (EnvId::AntV5, 105, 8, 15, 14, 0.05),
    ];
    for (id, obs_dim, act_dim, nq, nv, dt) in want {
        let env = Env::new(id).unwrap();
        let s = env.spec();
        assert_eq!(
            (s.obs_dim, s.act_dim, s.nq, s.nv),
            (obs_dim, act_dim, nq, nv),
            "{id}"
        );
        assert!((s.dt - dt).abs() < 1e-12, "{id}: dt {}", s.dt);
        assert_eq!(s.max_episode_steps, 1000);
        assert_eq!(s.action_low, vec![-1.0; act_dim], "{id}");
        assert_eq!(s.action_high, vec![1.0; act_dim], "{id}");
        assert_eq!(env.observe().len(), obs_dim, "{id}");
        // Gymnasium's init_qvel is zero; init_qpos is the model's qpos0.
        assert!(env.init_state().1.iter().all(|&v| v == 0.0));
        assert_eq!(env.init_state().0, env.model().qpos0());
    }
}

#[test]
fn envs_of_one_id_share_one_model() {
    let a = Env::new(EnvId::HopperV5).unwrap();
    let b = Env::new(EnvId::HopperV5).unwrap();
    assert!(std::ptr::eq(a.model(), b.model()));
    let c = Env::new(EnvId::Walker2dV5).unwrap();
    assert!(!std::ptr::eq(a.model(), c.model()));
}

/// Sample moments of `x`: (mean, variance, kurtosis).
fn moments(x: &[f64]) -> (f64, f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let m4 = x.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / n;
    (mean, var, m4 / (var * var))
}

#[test]
fn reset_noise_has_gymnasium_distributions() {
    const RESETS: u64 = 4000;
    for id in EnvId::ALL {
        let mut env = Env::new(id).unwrap();
        let (init_qpos, init_qvel) = (env.init_state().0.to_vec(), env.init_state().1.to_vec());
        let (nq, nv) = (env.spec().nq, env.spec().nv);
        let mut dq = vec![Vec::new(); nq];
        let mut dv = vec![Vec::new(); nv];
        for i in 0..RESETS {
            let obs = env.reset(&mut rng_for_episode(12345, i));
            assert_eq!(obs, env.observe());
            assert_eq!(env.elapsed_steps(), 0);
            for (j, (q, q0)) in env.qpos().iter().zip(&init_qpos).enumerate() {
                dq[j].push(q - q0);
            }
            for (j, (v, v0)) in env.qvel().iter().zip(&init_qvel).enumerate() {
                dv[j].push(v - v0);
            }
        }
        let noise = id.reset_noise();
        for (what, noise, coords) in [("qpos", noise.qpos, &dq), ("qvel", noise.qvel, &dv)] {
            let want_var = noise.variance();
            // Uniform: kurtosis 1.8 and bounded; normal: kurtosis 3.
            let want_kurtosis = match noise {
                Noise::Uniform(_) => 1.8,
                Noise::Normal(_) => 3.0,
            };
            for (j, x) in coords.iter().enumerate() {
                let (mean, var, kurtosis) = moments(x);
                let ctx = format!(
                    "{id} {what}[{j}]: mean {mean:e} var {var:e} (want {want_var:e}) kurtosis {kurtosis}"
                );
                // Standard errors for 4000 draws: mean sd/63, variance about 2.2 % (uniform) or 2.2 % (normal).
                assert!(
                    mean.abs() < 4.0 * (want_var / RESETS as f64).sqrt(),
                    "{ctx}"
                );
                assert!((var / want_var - 1.0).abs() < 0.1, "{ctx}");
                assert!((kurtosis - want_kurtosis).abs() < 0.35, "{ctx}");
                if let Noise::Uniform(s) = noise {
                    assert!(x.iter().all(|v| v.abs() <= s * (1.0 + 1e-12)), "{ctx}");
                }
            }
        }
    }
}

#[test]
fn reset_draws_depend_only_on_the_rng() {
    let mut a = Env::new(EnvId::AntV5).unwrap();
    let mut b = Env::new(EnvId::AntV5).unwrap();
    // b runs an episode first: the reset must not see any of it.
    b.reset(&mut rng_for_episode(1, 0));
    for _ in 0..20 {
        b.step(&[0.3; 8]).unwrap();
    }
    assert_eq!(
        a.reset(&mut rng_for_episode(9, 3)),
        b.reset(&mut rng_for_episode(9, 3))
    );
    assert_ne!(
        a.reset(&mut rng_for_episode(9, 3)),
        a.reset(&mut rng_for_episode(9, 4))
    );
}

#[test]
fn out_of_range_actions_are_clipped_first() {
    for id in EnvId::ALL {
        let mut env = Env::new(id).unwrap();
        let n = env.spec().act_dim;
        let wild: Vec<f32> = (0..n)
            .map(|i| if i % 2 == 0 { 7.5 } else { -3.0 })
            .collect();
        let clipped: Vec<f32> = (0..n)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let start = env.reset(&mut rng_for_episode(3, 0));
        let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
        let a = env.step(&wild).unwrap();
        assert_eq!(env.last_action(), clipped.as_slice(), "{id}");
        assert_eq!(env.set_state(&qpos, &qvel).unwrap(), start);
        let b = env.step(&clipped).unwrap();
        // The control cost, too, is of the clipped action.
        assert_eq!(a, b, "{id}");
        // A half-way action gives another step: the clip is not a no-op.
        env.set_state(&qpos, &qvel).unwrap();
        let half: Vec<f32> = clipped.iter().map(|a| a / 2.0).collect();
        assert_ne!(env.step(&half).unwrap().reward, b.reward, "{id}");
    }
}

#[test]
fn truncates_at_1000_steps_and_set_state_restarts_the_count() {
    // HalfCheetah never terminates, so only the time limit ends it.
    let mut env = Env::new(EnvId::HalfCheetahV5).unwrap();
    env.reset(&mut rng_for_episode(0, 0));
    for t in 1..=1000u32 {
        let step = env.step(&[0.1, -0.2, 0.3, -0.4, 0.5, -0.6]).unwrap();
        assert!(!step.terminated);
        assert_eq!(step.truncated, t == 1000, "step {t}");
        assert!(step.obs.iter().all(|v| v.is_finite()));
    }
    assert_eq!(env.elapsed_steps(), 1000);
    let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
    env.set_state(&qpos, &qvel).unwrap();
    assert_eq!(env.elapsed_steps(), 0);
    assert!(!env.step(&[0.0; 6]).unwrap().truncated);
}

#[test]
fn hopper_terminates_when_it_falls_and_loses_the_healthy_reward() {
    let mut env = Env::new(EnvId::HopperV5).unwrap();
    env.reset(&mut rng_for_episode(0, 0));
    let action = [1.0f32, -1.0, 1.0];
    // 0.001 · (1 + 1 + 1) in float32, as NumPy computes it.
    let ctrl = f64::from(0.001f64 as f32 * 3.0f32);
    for t in 1..1000 {
        let x_before = env.qpos()[0];
        let step = env.step(&action).unwrap();
        let x_velocity = (env.qpos()[0] - x_before) / env.spec().dt;
        // The healthy reward is that of the state after the step.
        let healthy = if step.terminated { 0.0 } else { 1.0 };
        assert_eq!(step.reward, (x_velocity + healthy) - ctrl, "step {t}");
        if step.terminated {
            return;
        }
    }
    panic!("a Hopper under full constant torque falls within 1000 steps");
}

#[test]
fn wrong_shapes_are_bad_input() {
    let mut env = Env::new(EnvId::HopperV5).unwrap();
    let err = env.step(&[0.0; 2]).unwrap_err();
    assert!(err.is_bad_input());
    assert!(err.to_string().contains("3"), "{err}");
    let err = env.set_state(&[0.0; 5], &[0.0; 6]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::StateDim {
                what: "qpos",
                expected: 6,
                got: 5,
                ..
            }
        ),
        "{err}"
    );
    let err = env.set_state(&[0.0; 6], &[0.0; 7]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::StateDim {
                what: "qvel",
                expected: 6,
                got: 7,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.is_bad_input());
}

fn run(id: EnvId, episodes: std::ops::Range<u64>, threads: usize) -> Vec<EpisodeResult> {
    let config = RolloutConfig {
        env: id,
        episodes,
        seed: 2024,
        record: true,
    };
    let act_dim = Env::new(id).unwrap().spec().act_dim;
    let policy = move |obs: &[f64], rng: &mut ChaCha8Rng| random_policy(obs, rng, act_dim);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| rollout(&config, &policy)).unwrap()
}

#[test]
fn rollouts_do_not_depend_on_the_thread_count() {
    for id in [EnvId::HopperV5, EnvId::AntV5] {
        let one = run(id, 0..12, 1);
        let two = run(id, 0..12, 2);
        assert_eq!(one, two, "{id}");
        assert_eq!(
            one.iter().map(|r| r.episode).collect::<Vec<_>>(),
            (0..12).collect::<Vec<_>>()
        );
        // Different episodes are different draws.
        assert_ne!(one[0].ret, one[1].ret);
        // A shard of the run is the same episodes as in the whole run.
        assert_eq!(run(id, 5..9, 2), one[5..9].to_vec(), "{id}");
        for r in &one {
            let t = r.trajectory.as_ref().unwrap();
            let n = r.length as usize;
            assert_eq!(
                (t.obs.len(), t.actions.len(), t.rewards.len()),
                ((n + 1) * t.obs_dim, n * t.act_dim, n)
            );
            assert_eq!(t.rewards.iter().sum::<f64>(), r.ret);
            assert!(r.terminated || r.truncated);
            assert_eq!(r.truncated, r.length == 1000);
        }
    }
}

#[test]
fn a_trajectory_replays_from_its_reset_state() {
    let results = run(EnvId::Walker2dV5, 3..4, 1);
    let t = results[0].trajectory.as_ref().unwrap();
    let mut env = Env::new(EnvId::Walker2dV5).unwrap();
    let obs0 = env.set_state(&t.init_qpos, &t.init_qvel).unwrap();
    assert_eq!(obs0, t.obs[..t.obs_dim]);
    for (i, action) in t.actions.chunks(t.act_dim).enumerate() {
        let step = env.step(action).unwrap();
        assert_eq!(step.reward, t.rewards[i]);
        assert_eq!(step.obs, t.obs[(i + 1) * t.obs_dim..][..t.obs_dim]);
    }
}

#[test]
fn a_bad_policy_stops_the_rollout_with_bad_input() {
    let config = RolloutConfig {
        env: EnvId::HopperV5,
        episodes: 0..4,
        seed: 0,
        record: false,
    };
    let err = rollout(&config, &|_: &[f64], _: &mut ChaCha8Rng| vec![0.0f32; 5]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::ActionDim {
                expected: 3,
                got: 5,
                ..
            }
        ),
        "{err}"
    );
}
