#!/usr/bin/env python3
"""Writes the small D4RL and Minari HDF5 files under tests/data/hdf5/ that the
Rust tests of src/dataset/d4rl.rs and src/dataset/minari.rs read.

Run from the repository root with the project's venv (h5py 3.16.0, numpy):

    .venv/bin/python tests/python/make_hdf5_vectors.py

The values are tiny and regular so the tests can state what they expect
directly: D4RL row i has observations [i, 10 + i], actions [100 + i],
rewards i / 2; Minari episode e step i has observations [e, i] (N + 1 of
them), actions [e + i / 10], rewards e * 10 + i. Timestamps are not tracked,
so the files are the same bytes each run.
"""

import json
import os
import sys

import h5py
import numpy as np

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "data", "hdf5")
N = 6


def d4rl_columns(n=N, dtype=np.float32):
    obs = np.array([[i, 10 + i] for i in range(n)], dtype=dtype)
    act = np.array([[100 + i] for i in range(n)], dtype=dtype)
    rew = np.array([i / 2 for i in range(n)], dtype=dtype)
    return obs, act, rew


def new_file(name, **kw):
    return h5py.File(os.path.join(OUT, name), "w", track_order=False, **kw)


def ds(group, name, data, **kw):
    # No timestamps in the object headers, so each run writes the same bytes.
    return group.create_dataset(name, data=data, track_times=False, **kw)


# Episode boundaries shared by the D4RL files: a terminal at row 2, a timeout
# at row 4, and row 5 a trailing episode without any flag.
TERMINALS = np.array([0, 0, 1, 0, 0, 0], dtype=bool)
TIMEOUTS = np.array([0, 0, 0, 0, 1, 0], dtype=bool)


def d4rl_next_obs():
    obs, act, rew = d4rl_columns()
    next_obs = obs + 0.5
    with new_file("d4rl_next_obs.hdf5") as f:
        f.attrs["env"] = "hopper-medium-v2"
        # gzip, as D4RL's own files are written.
        ds(f, "observations", obs, compression="gzip")
        ds(f, "actions", act, compression="gzip")
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS)
        ds(f, "timeouts", TIMEOUTS)
        ds(f, "next_observations", next_obs, compression="gzip")
        # D4RL files carry extra groups (infos/, metadata/): ignored by readers.
        ds(f, "infos/qpos", np.zeros((N, 3), dtype=np.float32))
        ds(f, "metadata/algorithm", np.bytes_(b"SAC"))


def d4rl_no_next_obs():
    obs, act, rew = d4rl_columns()
    with new_file("d4rl_no_next_obs.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS)
        ds(f, "timeouts", TIMEOUTS)


def d4rl_f64_no_timeouts():
    # float64 columns, rewards of shape (N, 1), terminals as uint8 0/1, no
    # timeouts: episodes end at the terminal of row 2 only, rows 3..5 trail.
    obs, act, rew = d4rl_columns(dtype=np.float64)
    with new_file("d4rl_f64_no_timeouts.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "rewards", rew.reshape(N, 1))
        ds(f, "terminals", TERMINALS.astype(np.uint8))


def d4rl_float_flags_next_obs():
    # Terminals and timeouts stored as float32 0.0/1.0, with next_observations.
    obs, act, rew = d4rl_columns()
    with new_file("d4rl_float_flags.hdf5") as f:
        # numpy bytes: a fixed-length ASCII attribute, unlike h5py's str.
        f.attrs["env_id"] = np.bytes_(b"walker2d-medium-v2")
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS.astype(np.float32))
        ds(f, "timeouts", TIMEOUTS.astype(np.float32))
        ds(f, "next_observations", obs + 0.5)


def d4rl_broken():
    obs, act, rew = d4rl_columns()
    with new_file("d4rl_missing_rewards.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "terminals", TERMINALS)
    with new_file("d4rl_mismatched.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act[:5])
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS)
    with new_file("d4rl_bad_rank.hdf5") as f:
        ds(f, "observations", obs[:, 0])
        ds(f, "actions", act)
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS)
    with new_file("d4rl_bad_flag.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "rewards", rew)
        ds(f, "terminals", np.array([0, 0, 1, 0, 2, 0], dtype=np.int32))


def d4rl_nan():
    # A NaN in observations[1]: without next_observations it is row 1's obs
    # and row 0's next_obs, so two rows are non-finite.
    obs, act, rew = d4rl_columns()
    obs[1, 0] = np.nan
    with new_file("d4rl_nan.hdf5") as f:
        ds(f, "observations", obs)
        ds(f, "actions", act)
        ds(f, "rewards", rew)
        ds(f, "terminals", TERMINALS)
        ds(f, "timeouts", TIMEOUTS)


def minari_episode(f, e, steps, terminated_at_end, obs_dtype=np.float32, chunked=True):
    g = f.create_group(f"episode_{e}")
    g.attrs["id"] = e
    g.attrs["seed"] = 1000 + e
    g.attrs["total_steps"] = steps
    obs = np.array([[e, i] for i in range(steps + 1)], dtype=obs_dtype)
    act = np.array([[e + i / 10] for i in range(steps)], dtype=np.float32).reshape(steps, 1)
    rew = np.array([e * 10 + i for i in range(steps)], dtype=np.float64)
    term = np.zeros(steps, dtype=bool)
    trunc = np.zeros(steps, dtype=bool)
    if steps:
        if terminated_at_end:
            term[-1] = True
        else:
            trunc[-1] = True
    # As minari 0.5 writes them: chunked, resizable along the step axis. Each
    # chunk index costs a few KB, so the files of error cases are contiguous.
    def put(group, name, data):
        if chunked:
            ds(group, name, data, chunks=(4, *data.shape[1:]), maxshape=(None, *data.shape[1:]))
        else:
            ds(group, name, data)

    for name, data in [("observations", obs), ("actions", act), ("rewards", rew),
                       ("terminations", term), ("truncations", trunc)]:
        put(g, name, data)
    put(g.create_group("infos"), "success", np.zeros(steps, dtype=bool))
    return g


ENV_SPEC = {"id": "Hopper-v5", "entry_point": "gymnasium.envs.mujoco.hopper_v5:HopperEnv",
            "max_episode_steps": 1000, "kwargs": {}}


def minari():
    # Minari <= 0.4 kept its metadata (env_spec among it) in root attributes.
    # Episodes are written out of numeric order on purpose.
    with new_file("minari.hdf5") as f:
        f.attrs["env_spec"] = json.dumps(ENV_SPEC)
        f.attrs["dataset_id"] = "mujoco/hopper/test-v0"
        f.attrs["total_episodes"] = 4
        minari_episode(f, 10, 2, terminated_at_end=True)
        minari_episode(f, 0, 3, terminated_at_end=True)
        minari_episode(f, 2, 1, terminated_at_end=False)
        minari_episode(f, 1, 2, terminated_at_end=False, obs_dtype=np.float64)

    # Minari 0.5: the metadata lives in metadata.json beside main_data.hdf5.
    os.makedirs(os.path.join(OUT, "minari_v05"), exist_ok=True)
    with new_file(os.path.join("minari_v05", "main_data.hdf5")) as f:
        minari_episode(f, 0, 2, terminated_at_end=True)
    meta = {"total_episodes": 1, "total_steps": 2, "data_format": "hdf5",
            "env_spec": json.dumps(dict(ENV_SPEC, id="Walker2d-v5")),
            "dataset_id": "mujoco/walker2d/test-v0", "minari_version": "0.5.3"}
    with open(os.path.join(OUT, "minari_v05", "metadata.json"), "w") as f:
        json.dump(meta, f, sort_keys=True)
        f.write("\n")


def minari_broken():
    with new_file("minari_dict_obs.hdf5") as f:
        minari_episode(f, 0, 2, terminated_at_end=True, chunked=False)
        g = f.create_group("episode_1")
        obs = g.create_group("observations")
        ds(obs, "position", np.zeros((3, 2), dtype=np.float32))
        ds(obs, "velocity", np.zeros((3, 2), dtype=np.float32))
        ds(g, "actions", np.zeros((2, 1), dtype=np.float32))
        ds(g, "rewards", np.zeros(2))
        ds(g, "terminations", np.zeros(2, dtype=bool))
        ds(g, "truncations", np.zeros(2, dtype=bool))

    with new_file("minari_mismatch.hdf5") as f:
        minari_episode(f, 0, 2, terminated_at_end=True, chunked=False)
        g = minari_episode(f, 3, 4, terminated_at_end=True, chunked=False)
        del g["actions"]
        ds(g, "actions", np.zeros((3, 1), dtype=np.float32))

    with new_file("minari_nan.hdf5") as f:
        minari_episode(f, 0, 2, terminated_at_end=True, chunked=False)
        g = minari_episode(f, 1, 3, terminated_at_end=True, chunked=False)
        g["rewards"][1] = np.inf


def io_values():
    # For the tests of src/io/hdf5.rs: conversions, flags, shapes, attributes.
    with new_file("io_values.hdf5") as f:
        ds(f, "f64", np.array([1e300, -1e300, np.inf, np.nan, 0.1, 3.5e38]))
        ds(f, "i64", np.array([[2, -5], [7, 0]], dtype=np.int64))
        ds(f, "bools", np.array([True, False, True]))
        ds(f, "u8_flags", np.array([0, 1, 1, 0], dtype=np.uint8))
        ds(f, "bad_flags", np.array([[0, 1], [1, 3]], dtype=np.int16))
        ds(f, "cube", np.zeros((2, 2, 2), dtype=np.float32))
        ds(f, "column", np.zeros((4, 1), dtype=np.float32))
        ds(f, "scalar", np.float32(1.5))
        ds(f, "text", np.array([b"ab", b"cd"]))
        ds(f, "empty", np.zeros((0, 3), dtype=np.float32))
        f.create_group("sub")
        f.attrs["varlen"] = "h\u00e9llo"
        f.attrs["fixed"] = np.bytes_(b"fixed-ascii")
        f.attrs["number"] = 3
        f.attrs["strings"] = ["a", "b"]


def truncated():
    # A D4RL file cut short, as an interrupted download leaves it.
    src = os.path.join(OUT, "d4rl_next_obs.hdf5")
    with open(src, "rb") as f:
        data = f.read()
    with open(os.path.join(OUT, "truncated.hdf5"), "wb") as f:
        f.write(data[: len(data) // 2])


def main():
    if h5py.__version__ != "3.16.0":
        print(f"warning: written with h5py {h5py.__version__}, not 3.16.0", file=sys.stderr)
    os.makedirs(OUT, exist_ok=True)
    d4rl_next_obs()
    d4rl_no_next_obs()
    d4rl_f64_no_timeouts()
    d4rl_float_flags_next_obs()
    d4rl_broken()
    d4rl_nan()
    minari()
    minari_broken()
    io_values()
    truncated()


if __name__ == "__main__":
    main()
