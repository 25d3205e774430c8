"""Gymnasium's side of benches/env.rs: env steps per second of
`gymnasium.make(ENV)` (Gymnasium 1.4.0 on mujoco 3.17.0) under a random
policy, resetting whenever an episode ends, on one thread.

    python scripts/bench_env.py Hopper-v5 20000 [repeats]

Prints one JSON object: {"env", "steps", "seconds" (best of the repeats),
"steps_per_s", "versions"}.
"""

import json
import sys
import time

import gymnasium as gym
import mujoco
import numpy as np


def run(env, steps, seed):
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        # The random policy: float32 actions in the control range.
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def main():
    env_id = sys.argv[1]
    steps = int(sys.argv[2])
    repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    env = gym.make(env_id)
    run(env, min(steps, 2000), 0)  # warm-up: imports, caches, first-step checker
    best = min(run(env, steps, seed) for seed in range(1, repeats + 1))
    versions = {"gymnasium": gym.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__}
    print(json.dumps({"env": env_id, "steps": steps, "seconds": best, "steps_per_s": steps / best, "versions": versions}))


if __name__ == "__main__":
    main()
