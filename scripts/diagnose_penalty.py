#!/usr/bin/env python3
"""How well does the LV-Rep-C penalty b = φᵀΣ⁻¹φ tell the data's actions
from others? A diagnostic for a fitted model (a `lvrep fit` directory) on a
dataset in lvrep's schema, optionally with a trained policy (a `lvrep train`
directory) whose deterministic actions are scored too.

    .venv/bin/python scripts/diagnose_penalty.py MODEL_DIR DATA.parquet [POLICY_DIR]

It recomputes the prior p(z|s,a) = N(μ, diag σ²) with numpy from
model.safetensors (a ReLU MLP, DESIGN.md 2.1), prints the spread of μ and σ,
then for several kernel length scales ℓ draws m = 256 random features
(ω ~ N(0, I/ℓ²), b ~ U[0, 2π)), builds the closed-form φ (DESIGN.md 2.2) and
Σ = Σ φφᵀ + λI over the dataset, and prints the median b at logged, noisy
(logged + N(0, 0.3²), clipped), uniformly random and policy actions, each
over the median at the logged ones, beside the same for the Rayleigh
quotient b/‖φ‖² (which a shrinking φ cannot lower). The random features are
this script's own draws, not the penalty stage's: it measures the method,
not one stored penalty.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from safetensors.numpy import load_file

# The policy format's forward pass, the numpy one the tests check lvrep's against.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests/python"))
from make_policy import forward as policy_forward  # noqa: E402


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    mdir, data = sys.argv[1], sys.argv[2]
    weights = load_file(f"{mdir}/model.safetensors")
    model = json.load(open(f"{mdir}/model.json"))
    cfg, norm = model["config"], model["normaliser"]
    if cfg["kind"] != "gaussian":
        sys.exit("only LV-Rep-C (a gaussian latent) has random features")
    dz, layers = cfg["latent_dim"], len(cfg["hidden"]) + 1

    def prior(obs, act):
        x = np.concatenate([(obs - norm["obs_mean"]) / norm["obs_std"],
                            (act - norm["act_mean"]) / norm["act_std"]], 1)
        for i in range(layers):
            x = x @ weights[f"prior.layers.{i}.weight"].T + weights[f"prior.layers.{i}.bias"]
            if i + 1 < layers:
                x = np.maximum(x, 0)
        return x[:, :dz], np.clip(x[:, dz:], cfg["log_std_min"], cfg["log_std_max"])

    table = pq.read_table(data)
    col = lambda c: np.stack(table.column(c).to_numpy(zero_copy_only=False)).astype(np.float32)
    obs, act = col("obs"), col("action")
    rng = np.random.default_rng(0)
    actions = {
        "logged": act,
        "noisy": np.clip(act + rng.normal(0, 0.3, act.shape), -1, 1).astype(np.float32),
        "random": rng.uniform(-1, 1, act.shape).astype(np.float32),
    }
    if len(sys.argv) == 4:
        pdir = sys.argv[3]
        actions["policy"] = policy_forward(json.load(open(f"{pdir}/config.json")),
                                           load_file(f"{pdir}/actor.safetensors"), obs)
    latents = {k: prior(obs, a) for k, a in actions.items()}

    mu, log_std = latents["logged"]
    i, j = rng.integers(0, len(mu), (2, 4000))
    print(f"{len(mu)} transitions, d_z = {dz}")
    print("std of μ over the data per dim, quantiles 10/50/90:",
          np.round(np.quantile(mu.std(0), [.1, .5, .9]), 3))
    print("σ per dim (median over rows), quantiles 10/50/90:",
          np.round(np.quantile(np.median(np.exp(log_std), 0), [.1, .5, .9]), 3))
    for k, (m, l) in latents.items():
        print(f"{k:>7}: |a| mean {np.round(np.abs(actions[k]).mean(0), 2)}, median Σσ² "
              f"{np.median(np.exp(2 * l).sum(1)):.1f}, median ‖μ − μ(logged)‖ "
              f"{np.median(np.linalg.norm(m - mu, axis=1)):.2f}")
    print(f"median ‖μᵢ − μⱼ‖ between data rows: {np.median(np.linalg.norm(mu[i] - mu[j], axis=1)):.2f}")

    m = 256
    for ell in [1, 2, 4, 8, 16, 32]:
        omega = rng.normal(0, 1 / ell, (m, dz))
        bias = rng.uniform(0, 2 * np.pi, m)
        phi = {k: np.sqrt(2 / m) * np.exp(-0.5 * (np.exp(2 * l) @ (omega ** 2).T))
               * np.cos(mu_ @ omega.T + bias) for k, (mu_, l) in latents.items()}
        sigma = phi["logged"].T @ phi["logged"]
        for lam in [1.0, 1e-3 * np.trace(sigma) / m]:
            inv = np.linalg.inv(sigma + lam * np.eye(m))
            b = {k: np.einsum("ij,jk,ik->i", p, inv, p) for k, p in phi.items()}
            ray = {k: b[k] / np.maximum((p ** 2).sum(1), 1e-300) for k, p in phi.items()}
            b0, r0 = np.median(b["logged"]), np.median(ray["logged"])
            cells = "  ".join(f"{k} b×{np.median(b[k]) / b0:.2f} R×{np.median(ray[k]) / r0:.2f}"
                              for k in actions if k != "logged")
            print(f"ℓ {ell:>2} λ {lam:.1e}: b(logged) median {b0:.2e}; {cells}")


if __name__ == "__main__":
    main()
