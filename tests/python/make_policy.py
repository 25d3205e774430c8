#!/usr/bin/env python3
"""Write an lvrep policy directory with seeded random weights, using only
numpy and the `safetensors` package: the proof that the format
(docs/policy-format.md) is written and read from Python as well as by lvrep.

    make_policy.py OUT --obs-dim 11 --act-dim 3 [--hidden 64,64] [--seed 0]
                   [--env Hopper-v5] [--activation relu|tanh]
                   [--low -1] [--high 1] [--obs-mean 0.1] [--obs-std 2]
                   [--reference N REF.json]

OUT must not exist. Weights are PyTorch `nn.Linear`'s default initialisation
(uniform in +-1/sqrt(fan_in)), drawn from numpy's PCG64 seeded with --seed.
`--reference N REF.json` also writes N observations and the deterministic
action numpy computes for each (float32 throughout, the forward pass of
docs/policy-format.md), so a test can compare lvrep's forward pass with it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

FORMAT_VERSION = 1
KIND = "tanh_gaussian_mlp"
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def tensor_shapes(obs_dim: int, act_dim: int, hidden: list[int]) -> list[tuple[str, tuple[int, ...]]]:
    shapes = []
    fan_in = obs_dim
    for i, h in enumerate(hidden):
        shapes += [(f"trunk.{i}.weight", (h, fan_in)), (f"trunk.{i}.bias", (h,))]
        fan_in = h
    for head in ("mean", "log_std"):
        shapes += [(f"{head}.weight", (act_dim, fan_in)), (f"{head}.bias", (act_dim,))]
    return shapes


def forward(config: dict, tensors: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
    """The deterministic action for a batch of observations, in float32."""
    f = np.float32
    h = (obs.astype(f) - np.asarray(config["obs_mean"], f)) / np.asarray(config["obs_std"], f)
    act = {"relu": lambda x: np.maximum(x, f(0)), "tanh": np.tanh}[config["activation"]]
    for i in range(len(config["hidden"])):
        h = act(h @ tensors[f"trunk.{i}.weight"].T + tensors[f"trunk.{i}.bias"])
    mean = h @ tensors["mean.weight"].T + tensors["mean.bias"]
    log_std = np.clip(h @ tensors["log_std.weight"].T + tensors["log_std.bias"], LOG_STD_MIN, LOG_STD_MAX)
    assert log_std.dtype == f
    low, high = np.asarray(config["action_low"], f), np.asarray(config["action_high"], f)
    return np.tanh(mean) * ((high - low) / f(2)) + (high + low) / f(2)


def content_hash(directory: Path) -> str:
    """docs/policy-format.md: sha256 over "name\\0<sha256 hex>\\n" per file, names sorted."""
    h = hashlib.sha256()
    for name in sorted(["config.json", "actor.safetensors"]):
        h.update(name.encode() + b"\0" + hashlib.sha256((directory / name).read_bytes()).hexdigest().encode() + b"\n")
    return h.hexdigest()


def per_dim(values: list[float], n: int, name: str) -> list[float]:
    if len(values) == 1:
        return values * n
    if len(values) != n:
        sys.exit(f"{name}: give 1 or {n} values, not {len(values)}")
    return values


def floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",")]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("--obs-dim", type=int, required=True)
    p.add_argument("--act-dim", type=int, required=True)
    p.add_argument("--hidden", default="64,64", help="comma-separated widths ('' for none)")
    p.add_argument("--activation", default="relu", choices=["relu", "tanh"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env", default=None)
    p.add_argument("--low", type=floats, default=[-1.0])
    p.add_argument("--high", type=floats, default=[1.0])
    p.add_argument("--obs-mean", type=floats, default=[0.0])
    p.add_argument("--obs-std", type=floats, default=[1.0])
    p.add_argument("--reference", nargs=2, metavar=("N", "REF_JSON"))
    a = p.parse_args()

    hidden = [int(x) for x in a.hidden.split(",") if x]
    rng = np.random.default_rng(a.seed)
    tensors: dict[str, np.ndarray] = {}
    for name, shape in tensor_shapes(a.obs_dim, a.act_dim, hidden):
        fan_in = shape[1] if len(shape) == 2 else tensors[name.replace(".bias", ".weight")].shape[1]
        bound = 1.0 / np.sqrt(fan_in)
        tensors[name] = rng.uniform(-bound, bound, size=shape).astype(np.float32)

    config = {
        "format_version": FORMAT_VERSION,
        "kind": KIND,
        "env": a.env,
        "obs_dim": a.obs_dim,
        "act_dim": a.act_dim,
        "hidden": hidden,
        "activation": a.activation,
        "obs_mean": per_dim(a.obs_mean, a.obs_dim, "--obs-mean"),
        "obs_std": per_dim(a.obs_std, a.obs_dim, "--obs-std"),
        "action_low": per_dim(a.low, a.act_dim, "--low"),
        "action_high": per_dim(a.high, a.act_dim, "--high"),
        "metadata": {"made_by": "tests/python/make_policy.py", "seed": a.seed},
    }
    if a.out.exists():
        sys.exit(f"{a.out} exists")
    a.out.mkdir(parents=True)
    (a.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    save_file(tensors, str(a.out / "actor.safetensors"), metadata={"format": "pt"})

    # Read back through the same package: names, shapes, dtypes, values.
    back = load_file(str(a.out / "actor.safetensors"))
    assert sorted(back) == sorted(tensors)
    for k, v in tensors.items():
        assert back[k].dtype == np.float32 and np.array_equal(back[k], v), k

    if a.reference:
        n, ref_path = int(a.reference[0]), Path(a.reference[1])
        obs = rng.normal(0.0, 2.0, size=(n, a.obs_dim))
        actions = forward(config, tensors, obs)
        ref = {
            "hash": content_hash(a.out),
            "obs": obs.tolist(),
            "actions": actions.astype(float).tolist(),
        }
        ref_path.write_text(json.dumps(ref) + "\n")
    print(content_hash(a.out))


if __name__ == "__main__":
    main()
