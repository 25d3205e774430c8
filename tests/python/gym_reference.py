"""Gymnasium 1.4.0's MuJoCo environments as the reference for tests/env_parity.rs.

Reads one JSON request on stdin and prints one JSON answer on stdout.

Request:
    {"env": "Hopper-v5",
     "segments": [{"qpos": [...], "qvel": [...],      # state to start from
                   "actions": [[...], ...]}, ...]}     # float32 rows, as hex

Each segment starts a new episode: `env.reset()` followed by
`env.unwrapped.set_state(qpos, qvel)` (so no RNG has to match Rust's), then
steps through the actions with `gymnasium.make(env)` wrapped in
`ClipAction`, which is what lvrep's `Env::step` does. Floats travel as
`float.hex()` strings both ways, so nothing is lost to decimal printing;
actions are float32 values written as float64 hex (exact).

Answer:
    {"segments": [{"obs0": [...], "steps": [{"obs": [...], "reward": "...",
                   "terminated": bool, "truncated": bool}, ...]}, ...],
     "versions": {...}}
"""

import json
import sys

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import ClipAction


def hexes(a):
    return [float(x).hex() for x in np.asarray(a, dtype=np.float64).ravel()]


def floats(xs, dtype):
    return np.array([float.fromhex(x) for x in xs], dtype=dtype)


def main():
    req = json.load(sys.stdin)
    env = ClipAction(gym.make(req["env"]))
    out = []
    for seg in req["segments"]:
        env.reset(seed=0)
        base = env.unwrapped
        qpos = floats(seg["qpos"], np.float64)
        qvel = floats(seg["qvel"], np.float64)
        base.set_state(qpos, qvel)
        obs0 = base._get_obs()
        steps = []
        for row in seg["actions"]:
            # float32 values, exactly as the Rust side feeds them.
            action = floats(row, np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            steps.append(
                {
                    "obs": hexes(obs),
                    "reward": float(reward).hex(),
                    "terminated": bool(terminated),
                    "truncated": bool(truncated),
                }
            )
        out.append({"obs0": hexes(obs0), "steps": steps})
    versions = {"gymnasium": gym.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__}
    json.dump({"segments": out, "versions": versions}, sys.stdout)


if __name__ == "__main__":
    main()
