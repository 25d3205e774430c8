//! The D4RL and Minari readers against the small files in tests/data/hdf5/
//! (written by tests/python/make_hdf5_vectors.py with h5py). The expected
//! values are computed here from the generator's rules: D4RL row i has
//! observations [i, 10 + i], actions [100 + i], rewards i / 2, a terminal at
//! row 2 and a timeout at row 4; Minari episode e step i has observations
//! [e, i], actions [e + i / 10], rewards 10 e + i.

use std::path::{Path, PathBuf};

use lvrep::dataset::{DropCounts, Ingested, ReadOptions, Row, Transitions, d4rl, minari};
use lvrep::progress::NoProgress;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/hdf5")
        .join(name)
}

fn opts(drop_nonfinite: bool) -> ReadOptions {
    ReadOptions {
        drop_nonfinite,
        ..Default::default()
    }
}

fn read_d4rl(name: &str) -> Ingested {
    d4rl::read(&data(name), &opts(false), &NoProgress).unwrap()
}

fn read_minari(name: &str) -> Ingested {
    minari::read(&data(name), &opts(false), &NoProgress).unwrap()
}

/// The error message, checked to be the input's fault and to name the file.
fn d4rl_error(name: &str, drop_nonfinite: bool) -> String {
    let e = d4rl::read(&data(name), &opts(drop_nonfinite), &NoProgress).unwrap_err();
    assert!(e.is_bad_input(), "{e}");
    let msg = e.to_string();
    assert!(msg.starts_with(&data(name).display().to_string()), "{msg}");
    msg
}

fn minari_error(name: &str, drop_nonfinite: bool) -> String {
    let e = minari::read(&data(name), &opts(drop_nonfinite), &NoProgress).unwrap_err();
    assert!(e.is_bad_input(), "{e}");
    let msg = e.to_string();
    assert!(msg.starts_with(&data(name).display().to_string()), "{msg}");
    msg
}

fn drops(pairs: &[(&str, u64)]) -> DropCounts {
    pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

fn d4rl_obs(i: usize) -> [f32; 2] {
    [i as f32, 10.0 + i as f32]
}

/// The columns a D4RL file's rows `rows` give, with next states `next(i)`.
fn d4rl_expected(
    rows: &[usize],
    next: impl Fn(usize) -> [f32; 2],
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let obs = rows.iter().flat_map(|&i| d4rl_obs(i)).collect();
    let action = rows.iter().map(|&i| 100.0 + i as f32).collect();
    let reward = rows.iter().map(|&i| i as f32 / 2.0).collect();
    let next_obs = rows.iter().flat_map(|&i| next(i)).collect();
    (obs, action, reward, next_obs)
}

fn assert_d4rl_rows(t: &Transitions, rows: &[usize], next: impl Fn(usize) -> [f32; 2]) {
    let (obs, action, reward, next_obs) = d4rl_expected(rows, next);
    assert_eq!((t.obs_dim, t.act_dim), (2, 1));
    assert_eq!(t.obs, obs);
    assert_eq!(t.action, action);
    assert_eq!(t.reward, reward);
    assert_eq!(t.next_obs, next_obs);
    assert_eq!(t.timestamp_ns, vec![None; rows.len()]);
}

#[test]
fn d4rl_with_next_observations_keeps_every_row() {
    let got = read_d4rl("d4rl_next_obs.hdf5");
    assert_eq!(got.format, "d4rl");
    assert_eq!(got.env.as_deref(), Some("hopper-medium-v2"));
    assert_eq!(got.dropped, drops(&[]));
    let t = &got.transitions;
    assert_d4rl_rows(t, &[0, 1, 2, 3, 4, 5], |i| d4rl_obs(i).map(|x| x + 0.5));
    // Episodes end at the terminal (row 2) and the timeout (row 4); row 5
    // trails without a flag.
    assert_eq!(t.episode, vec![0, 0, 0, 1, 1, 2]);
    assert_eq!(t.step, vec![0, 1, 2, 0, 1, 0]);
    assert_eq!(t.terminated, vec![false, false, true, false, false, false]);
    assert_eq!(t.truncated, vec![false, false, false, false, true, false]);

    let n = got.transitions.normalise();
    assert_eq!(n.episode, vec![0, 0, 0, 1, 1, 2]);
    assert_eq!(n.terminated, vec![false, false, true, false, false, false]);
    // The trailing episode ends where the file does.
    assert_eq!(n.truncated, vec![false, false, false, false, true, true]);
}

#[test]
fn d4rl_flags_stored_as_floats_and_a_fixed_length_env_attribute() {
    let got = read_d4rl("d4rl_float_flags.hdf5");
    assert_eq!(got.env.as_deref(), Some("walker2d-medium-v2"));
    let reference = read_d4rl("d4rl_next_obs.hdf5");
    assert_eq!(got.transitions, reference.transitions);
    assert_eq!(got.dropped, drops(&[]));
}

#[test]
fn d4rl_without_next_observations_drops_each_episodes_last_row() {
    let got = read_d4rl("d4rl_no_next_obs.hdf5");
    assert_eq!(got.env, None);
    // Rows 2 (terminal), 4 (timeout) and 5 (end of file) have no next state.
    assert_eq!(got.dropped, drops(&[("no_next_obs", 3)]));
    let t = &got.transitions;
    assert_d4rl_rows(t, &[0, 1, 3], |i| d4rl_obs(i + 1));
    assert_eq!(t.episode, vec![0, 0, 1]);
    assert_eq!(t.step, vec![0, 1, 0]);
    assert_eq!(t.terminated, vec![false; 3]);
    assert_eq!(t.truncated, vec![false; 3]);

    let n = got.transitions.normalise();
    assert_eq!(n.episode, vec![0, 0, 1]);
    // The terminal went with its row: what is left ends truncated.
    assert_eq!(n.terminated, vec![false; 3]);
    assert_eq!(n.truncated, vec![false, true, true]);
}

#[test]
fn d4rl_float64_with_column_rewards_and_no_timeouts() {
    let got = read_d4rl("d4rl_f64_no_timeouts.hdf5");
    // Only the terminal of row 2 ends an episode; rows 3..5 form the last.
    assert_eq!(got.dropped, drops(&[("no_next_obs", 2)]));
    let t = &got.transitions;
    assert_d4rl_rows(t, &[0, 1, 3, 4], |i| d4rl_obs(i + 1));
    assert_eq!(t.episode, vec![0, 0, 1, 1]);
    assert_eq!(t.step, vec![0, 1, 0, 1]);
    assert_eq!(t.terminated, vec![false; 4]);
    assert_eq!(t.truncated, vec![false; 4]);
}

#[test]
fn d4rl_nonfinite_values_are_an_error_or_counted_drops() {
    // observations[1] holds a NaN: it is row 0's next state, so row 0 fails
    // first, on `next_obs`.
    let msg = d4rl_error("d4rl_nan.hdf5", false);
    assert!(
        msg.ends_with(
            "row 0: non-finite value in `next_obs` (use --drop-nonfinite to drop such steps)"
        ),
        "{msg}"
    );

    let got = d4rl::read(&data("d4rl_nan.hdf5"), &opts(true), &NoProgress).unwrap();
    // Rows 0 and 1 are non-finite; rows 2, 4, 5 end their episodes.
    assert_eq!(got.dropped, drops(&[("no_next_obs", 3), ("nonfinite", 2)]));
    let t = &got.transitions;
    assert_d4rl_rows(t, &[3], |i| d4rl_obs(i + 1));
    assert_eq!((t.episode.clone(), t.step.clone()), (vec![1], vec![0]));
}

#[test]
fn d4rl_bad_layouts_name_the_key() {
    let msg = d4rl_error("d4rl_missing_rewards.hdf5", false);
    assert!(
        msg.ends_with("key `rewards`: missing (the file has: actions, observations, terminals)"),
        "{msg}"
    );
    let msg = d4rl_error("d4rl_mismatched.hdf5", false);
    assert!(
        msg.ends_with("key `actions`: expected 6 rows (as `observations`), found 5"),
        "{msg}"
    );
    let msg = d4rl_error("d4rl_bad_rank.hdf5", false);
    assert!(
        msg.ends_with(
            "key `observations`: expected 2 dimensions (rows × columns), found shape [6]"
        ),
        "{msg}"
    );
    let msg = d4rl_error("d4rl_bad_flag.hdf5", false);
    assert!(
        msg.ends_with("key `terminals`: row 4: 2 is not a flag (0 or 1)"),
        "{msg}"
    );
    // Not a D4RL file: its first missing key is named.
    let msg = d4rl_error("minari.hdf5", false);
    assert!(msg.contains("key `observations`: missing (the file has: episode_0, episode_1, episode_10, episode_2)"), "{msg}");
}

/// The transitions of Minari episodes `(id, steps, terminated_at_end)` as
/// the generator writes them, less the `(episode, step)` pairs in `skip`.
fn minari_expected(episodes: &[(u32, usize, bool)], skip: &[(u32, u32)]) -> Transitions {
    let mut t = Transitions::new(2, 1);
    for &(e, steps, terminated_at_end) in episodes {
        for i in 0..steps {
            if skip.contains(&(e, i as u32)) {
                continue;
            }
            let last = i + 1 == steps;
            t.push(&Row {
                episode: e,
                step: i as u32,
                obs: &[e as f32, i as f32],
                action: &[(e as f64 + i as f64 / 10.0) as f32],
                reward: (e * 10) as f32 + i as f32,
                next_obs: &[e as f32, i as f32 + 1.0],
                terminated: last && terminated_at_end,
                truncated: last && !terminated_at_end,
                timestamp_ns: None,
            });
        }
    }
    t
}

#[test]
fn minari_episodes_in_numeric_order_with_source_ids() {
    let got = read_minari("minari.hdf5");
    assert_eq!(got.format, "minari");
    // From the env_spec root attribute (minari <= 0.4).
    assert_eq!(got.env.as_deref(), Some("Hopper-v5"));
    assert_eq!(got.dropped, drops(&[]));
    // episode_10 after episode_2, though HDF5 lists it before.
    let expected = minari_expected(
        &[(0, 3, true), (1, 2, false), (2, 1, false), (10, 2, true)],
        &[],
    );
    assert_eq!(got.transitions, expected);

    let n = got.transitions.normalise();
    assert_eq!(n.episode, vec![0, 0, 0, 1, 1, 2, 3, 3]);
}

#[test]
fn minari_05_env_from_metadata_json() {
    let got = read_minari("minari_v05/main_data.hdf5");
    assert_eq!(got.env.as_deref(), Some("Walker2d-v5"));
    assert_eq!(got.transitions, minari_expected(&[(0, 2, true)], &[]));
}

#[test]
fn minari_nonfinite_values_are_an_error_or_counted_drops() {
    let msg = minari_error("minari_nan.hdf5", false);
    assert!(msg.ends_with("episode_1 step 1: non-finite value in `reward` (use --drop-nonfinite to drop such steps)"), "{msg}");
    let got = minari::read(&data("minari_nan.hdf5"), &opts(true), &NoProgress).unwrap();
    assert_eq!(got.dropped, drops(&[("nonfinite", 1)]));
    let expected = minari_expected(&[(0, 2, true), (1, 3, true)], &[(1, 1)]);
    assert_eq!(got.transitions, expected);
}

#[test]
fn minari_bad_layouts_name_the_group_and_key() {
    let msg = minari_error("minari_dict_obs.hdf5", false);
    assert!(
        msg.contains("episode_1/observations is a group: a Dict or Tuple observation space, which lvrep does not support"),
        "{msg}"
    );
    let msg = minari_error("minari_mismatch.hdf5", false);
    assert!(
        msg.ends_with("episode_3/actions: expected 4 rows, found 3 (observations has 5)"),
        "{msg}"
    );
    let msg = minari_error("d4rl_next_obs.hdf5", false);
    assert!(
        msg.ends_with("no `episode_<id>` groups: not a Minari main_data.hdf5"),
        "{msg}"
    );
}

#[test]
fn truncated_and_foreign_files_are_bad_input_naming_the_file() {
    for msg in [
        d4rl_error("truncated.hdf5", false),
        minari_error("truncated.hdf5", false),
    ] {
        assert!(
            msg.contains("truncated.hdf5: not a readable HDF5 file"),
            "{msg}"
        );
    }
    let toml = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let e = d4rl::read(&toml, &opts(false), &NoProgress).unwrap_err();
    assert!(e.is_bad_input());
    assert!(
        e.to_string()
            .ends_with("Cargo.toml: not an HDF5 file (bad signature)"),
        "{e}"
    );
    let e = minari::read(&data("no-such-file.hdf5"), &opts(false), &NoProgress).unwrap_err();
    assert!(e.is_bad_input(), "{e}");
}

#[test]
fn sniff_tells_the_layouts_apart() {
    let d4rl_files = [
        "d4rl_next_obs.hdf5",
        "d4rl_no_next_obs.hdf5",
        "d4rl_f64_no_timeouts.hdf5",
        "d4rl_missing_rewards.hdf5",
    ];
    for f in d4rl_files {
        assert!(d4rl::sniff(&data(f)), "{f}");
        assert!(!minari::sniff(&data(f)), "{f}");
    }
    for f in [
        "minari.hdf5",
        "minari_v05/main_data.hdf5",
        "minari_dict_obs.hdf5",
    ] {
        assert!(minari::sniff(&data(f)), "{f}");
        assert!(!d4rl::sniff(&data(f)), "{f}");
    }
    let toml = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    for f in [
        data("truncated.hdf5"),
        data("no-such-file.hdf5"),
        data("io_values.hdf5"),
        toml,
    ] {
        assert!(!d4rl::sniff(&f), "{}", f.display());
        assert!(!minari::sniff(&f), "{}", f.display());
    }
}

/// libhdf5 prints its error stack to stderr unless told not to; the readers
/// must leave only their own message. Checked in a child process, since the
/// stack goes to the process's real stderr.
#[test]
fn libhdf5_error_stack_is_not_printed() {
    const CHILD: &str = "LVREP_TEST_HDF5_STDERR_CHILD";
    if std::env::var_os(CHILD).is_some() {
        // Each of these makes libhdf5 fail inside.
        assert!(d4rl::read(&data("truncated.hdf5"), &opts(false), &NoProgress).is_err());
        assert!(!minari::sniff(&data("truncated.hdf5")));
        assert!(d4rl::read(&data("d4rl_bad_rank.hdf5"), &opts(false), &NoProgress).is_err());
        assert!(minari::read(&data("minari_dict_obs.hdf5"), &opts(false), &NoProgress).is_err());
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "libhdf5_error_stack_is_not_printed",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD, "1")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("HDF5"), "{stderr}");
}

/// Per task: the total announced, the sum of increments, whether finished.
type TaskLog = std::sync::Arc<std::sync::Mutex<Vec<(Option<u64>, u64, bool)>>>;

#[derive(Default)]
struct Recorder {
    log: TaskLog,
}

struct RecorderTask {
    log: TaskLog,
    index: usize,
}

impl lvrep::progress::Progress for Recorder {
    fn task(&self, _: &str, total: Option<u64>) -> Box<dyn lvrep::progress::Task> {
        let mut log = self.log.lock().unwrap();
        log.push((total, 0, false));
        Box::new(RecorderTask {
            log: self.log.clone(),
            index: log.len() - 1,
        })
    }
}

impl lvrep::progress::Task for RecorderTask {
    fn inc(&self, n: u64) {
        self.log.lock().unwrap()[self.index].1 += n;
    }
    fn set_message(&self, _: String) {}
    fn finish(&self) {
        self.log.lock().unwrap()[self.index].2 = true;
    }
}

#[test]
fn progress_counts_rows() {
    let p = Recorder::default();
    d4rl::read(&data("d4rl_no_next_obs.hdf5"), &opts(false), &p).unwrap();
    minari::read(&data("minari.hdf5"), &opts(false), &p).unwrap();
    // D4RL counts file rows (dropped ones too), Minari steps.
    assert_eq!(
        *p.log.lock().unwrap(),
        vec![(Some(6), 6, true), (Some(8), 8, true)]
    );
}
