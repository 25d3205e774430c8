#!/usr/bin/env python3
"""The offline benchmark: LV-Rep (lvrep) against d3rlpy's IQL, CQL and TD3+BC on
the datasets of the suite (datasets/*.parquet, read with pyarrow), the same
number of policy gradient steps for every algorithm, each policy evaluated in
gymnasium 1.4.0 (lvrep's environments are bit-identical to it).

    .venv-offline/bin/python scripts/bench_offline.py \\
        --datasets hopper-medium,halfcheetah-medium-replay --algos iql,cql,td3plusbc,lvrep \\
        --seeds 0,1,2 --steps 100000
    .venv-offline/bin/python scripts/bench_offline.py --table   # only rewrite the report

A dataset named NAME-large is the suite's large version of NAME
(datasets/large/NAME.parquet, ≥ 200k transitions, made on demand by
`scripts/datasets.py --size large --only NAME`); its runs stay in the table
on a machine without that file.

Every run (algorithm, dataset, seed) is cached as
reports/benchmarks/runs/<algo>/<dataset>/seed-<seed>.json (committed, so the
table fills across sittings); a run whose file holds the same settings and
the same dataset (the SHA-256 of its contents) is not run again, and the table leaves out
runs on another version of their dataset. A d3rlpy run keeps a checkpoint
every `--checkpoint-every` steps (1000 by default where it divides
`--eval-every`, so that a stop loses little of a slow CQL run) in
runs/offline-bench/<algo>-<dataset>-seed<seed>/ (weights, optimizers,
random states; not committed) and a stopped run starts again from it,
to the same bits as a run without a stop (scripts/check-bench-resume.sh
checks this); its run file then lists the
steps it was resumed at (`resumed_at`), and its wall time counts the work
the checkpoints kept, not steps redone after the stop. lvrep's runs start
afresh. The report,
reports/benchmarks/offline.md, gives the D4RL normalised score (mean ± std
over seeds) of the last policy per dataset and algorithm, the average row,
the wall time per run, each LV-Rep variant's wall time over the fastest
d3rlpy peer's, the same ratio in CPU time (user + system of the run's
process, `cpu_seconds` in the run file: lvrep's child process, d3rlpy's
training and evaluation; it does not count the time a run waits for a
core while other jobs run, but the machine's own speed still moves it, so
the run file also names the processor it finished on, `processor`, and the
CPU ratios pair only runs on one kind of processor; an lvrep run file also
has each stage's wall time, `stage_seconds`; what made a run, `code`, is
written by `code` below), and learning curves
(reports/benchmarks/curves/<dataset>.svg, matplotlib).

Peer settings: d3rlpy 2.8.1's algorithms with the hyperparameters of its
D4RL reproduction scripts (written out below, in PEERS); every network on
`--threads` torch threads. lvrep: the pipeline of pipelines/quickstart.toml's
shape at the paper's sizes (LVREP_PIPELINES below), every stage run afresh
(a temporary cache) so its wall time counts them all. `lvrep-bc`: lvrep's
behaviour-cloning baseline at the same budget (LVREP_PIPELINES), a reference for
what the data's own actions score (not a peer in the speed ratio). `lvrep+bc`:
LV-Rep with TD3+BC's behaviour term in its actor's loss (`bc_weight`, not in
the paper) at ℓ = 16 (LVREP_PIPELINES). `lvrep+bc+lf`: `lvrep+bc` with the
KL term weighted 0.01 and critics that learn their random features
(`learn_features`). `lvrep+bc1+lf+t0`: `lvrep+bc+lf` with the temperature
held near 0 and `bc_weight` 1.0. `lvrep+td3bc+lf`: the pair's model, penalty
and learned features under `lvrep-td3bc`'s settings (below). `lvrep+td3bc+sa`:
the pair's model and penalty under the same settings, the critic on [φ, s, a]
(`critic_state_action`); `lvrep+td3bc+sa+p0` the same with β = 0
(`penalty_weight`), its ablation; `+sa+f71` with the fit's budget in steps
(`steps_per_epoch` 71); `+sa+q1` with the actor on Q₁ alone (`actor_q1`,
TD3's); `+sa+z64` with a 64-dim latent (`latent_dim`) and ℓ = 8;
`+sa+v7` with IQL's in-sample critic under the same actor
(`value_expectile` 0.7), the setting the report leads with (HEADLINE);
`+sa+v9` the same at τ = 0.9; `+sa+v7+p0` with β = 0 (its ablation);
`+sa+v7+pt5` with the critics' targets half V(s′), half `+sa`'s at the
actor's next action (`policy_target_weight` 0.5), `+sa+v7+pt25` a quarter
(0.25), `+sa+v7+pt1g` all of it where the twin target critics agree at
the actor's next action as well as at the data, less where they do not
(`policy_target_gate`); `+sa+v7+bc2` with the behaviour term halved
(`bc_weight` 0.2, TD3+BC's α = 5);
`+sa+v7+m128` the same with 128 random features (`num_features`),
`+sa+v7+m128+f71` that with `+f71`'s fit,
and `+sa+v7+m128+f71+b128` that with 128 transitions a train step
(`batch_size`; the peers' 256).
`lvrep+awr+sa`: `+sa` with the actor's Q and behaviour terms replaced by
an advantage-weighted behaviour term (`awr_temperature` 1), IQL's form
of the actor.
`lvrep+td3bc+tp`: the pair under the same settings, each critic with its
own copy of the fitted prior network and learned random features, both
trained by the critic's loss (`tune_prior`). `sac+bc`: lvrep's SAC with
the same actor loss but the critic on (s, a) (`train` with
`algo = "sac"`), the control for what the critic on φ changes.
`sac+bc1+t0`: the same control for `lvrep+bc1+lf+t0` (its actor's
settings, the critic on (s, a)). `lvrep-td3bc`:
lvrep's SAC set up as TD3+BC (LVREP_PIPELINES), the check of lvrep's actor and
critic machinery against d3rlpy's TD3+BC (not a peer in the speed ratio);
`lvrep-td3bc+q1` the same with the actor on Q₁ alone, as d3rlpy's;
`lvrep-awr` the same with `lvrep+awr+sa`'s advantage-weighted actor;
`lvrep-iql` lvrep's IQL (`lvrep+iql+sa`'s training without a model), the
check of its expectile critic against d3rlpy's IQL.
"""

import argparse
import functools
import hashlib
import json
import os
import pickle
import random
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from provenance import lvrep_code, lvrep_exe, processor

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "reports/benchmarks"
# D4RL's reference returns (DESIGN.md 2.5).
REFS = {"halfcheetah": (-280.178953, 12135.0), "hopper": (-20.272305, 3234.3),
        "walker2d": (1.629008, 4592.3), "ant": (-325.6, 3879.7)}


def score(env, ret):
    lo, hi = REFS[env.split("-")[0].lower()]
    return 100.0 * (ret - lo) / (hi - lo)


def content_sha256(path):
    """SHA-256 of a dataset's contents: each column's name, Arrow type and
    values in row order (not the file's bytes, which a Parquet writer
    setting changes while the transitions stay the same)."""
    t = pq.read_table(path)
    h = hashlib.sha256()
    for field, col in zip(t.schema, t.columns):
        h.update(f"{field.name}:{field.type}\n".encode())
        a = col.combine_chunks()
        if pa.types.is_fixed_size_list(a.type):
            a = a.flatten()
        h.update(np.ascontiguousarray(a.to_numpy(zero_copy_only=False)).tobytes())
    return h.hexdigest()


def large_of(name):
    """NAME for a dataset named NAME-large (the suite's large version of
    NAME), else None."""
    return name.removesuffix("-large") if name.endswith("-large") else None


def dataset_file(name, ext="parquet"):
    """A dataset's file: datasets/NAME.ext, or datasets/large/NAME.ext for
    NAME-large (not committed)."""
    base = large_of(name)
    return ROOT / "datasets" / (f"{name}.{ext}" if base is None else f"large/{base}.{ext}")


@functools.cache
def dataset_sha256(name):
    """The dataset's content hash: a run is only reused on the same data.
    None where the file is absent (a large dataset not made on this
    machine): its runs are then reported as recorded."""
    path = dataset_file(name)
    return content_sha256(path) if path.exists() else None


def load(name):
    """The dataset as numpy arrays, and its environment."""
    path = dataset_file(name)
    t = pq.read_table(path)
    meta = json.loads(pq.read_metadata(path).metadata[b"lvrep.dataset"])
    col = lambda c: np.stack(t.column(c).to_numpy(zero_copy_only=False)).astype(np.float32)
    return meta["env"], {
        "obs": col("obs"), "action": col("action"),
        "reward": t.column("reward").to_numpy().astype(np.float32),
        "terminated": t.column("terminated").to_numpy(zero_copy_only=False),
        "truncated": t.column("truncated").to_numpy(zero_copy_only=False),
    }


def evaluate(env_id, act, episodes, seed):
    """Mean and std return of the deterministic policy `act` over `episodes`
    episodes, episode i reset with seed + i."""
    import gymnasium as gym
    env = gym.make(env_id)
    rets = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, ret = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            ret += r
            done = term or trunc
        rets.append(ret)
    return float(np.mean(rets)), float(np.std(rets))


def peers():
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import ReturnBasedRewardScaler, StandardObservationScaler
    return {
        "iql": lambda: d3rlpy.algos.IQLConfig(
            actor_learning_rate=3e-4, critic_learning_rate=3e-4, batch_size=256,
            weight_temp=3.0, max_weight=100.0, expectile=0.7,
            reward_scaler=ReturnBasedRewardScaler(multiplier=1000.0)),
        "cql": lambda: d3rlpy.algos.CQLConfig(
            actor_learning_rate=1e-4, critic_learning_rate=3e-4, temp_learning_rate=1e-4,
            actor_encoder_factory=VectorEncoderFactory([256, 256, 256]),
            critic_encoder_factory=VectorEncoderFactory([256, 256, 256]),
            batch_size=256, n_action_samples=10, alpha_learning_rate=0.0,
            conservative_weight=10.0),
        "td3plusbc": lambda: d3rlpy.algos.TD3PlusBCConfig(
            actor_learning_rate=3e-4, critic_learning_rate=3e-4, batch_size=256,
            target_smoothing_sigma=0.2, target_smoothing_clip=0.5, alpha=2.5,
            update_actor_interval=2, observation_scaler=StandardObservationScaler()),
    }


def checkpoint_dir(algo, dataset, seed):
    """Where a d3rlpy run keeps its checkpoints (not committed)."""
    return ROOT / "runs/offline-bench" / f"{algo}-{dataset}-seed{seed}"


def save_checkpoint(ck, key, learner, at, curve, resumed_at):
    """The run at `at` (its step and the wall and CPU seconds it has taken):
    weights and optimizers (d3rlpy's `save_model`), the gradient step, the
    numpy, torch and Python random states, the curve so far and the steps
    it was resumed at, in ck/step-N/, whose `state.json` is written last (a
    directory without it is not resumed from); older checkpoints are
    removed."""
    import torch
    d = ck / f"step-{at['step']:08d}"
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    learner.save_model(str(d / "model.pt"))
    with open(d / "rng.pkl", "wb") as f:
        pickle.dump({"numpy": np.random.get_state(), "torch": torch.get_rng_state(),
                     "python": random.getstate()}, f)
    (d / "state.json").write_text(json.dumps({
        "key": key, "grad_step": learner.grad_step, "curve": curve,
        "resumed_at": resumed_at, "at": at}, indent=1))
    for old in ck.glob("step-*"):
        if old != d:
            shutil.rmtree(old)


def load_checkpoint(ck, key):
    """The last complete checkpoint in `ck` made with `key` (the settings
    and the dataset's hash), or None."""
    for d in sorted(ck.glob("step-*"), reverse=True):
        f = d / "state.json"
        if f.exists() and (state := json.loads(f.read_text()))["key"] == key:
            return d, state
    return None


def run_peer(algo, dataset, seed, a, key):
    """A d3rlpy run, evaluated every `eval_every` steps; checkpointed every
    `checkpoint_every` steps and resumed from the last checkpoint (the same
    bits as a run without a stop: the random states travel with the
    weights, and d3rlpy's epochs, one a checkpoint here, only group its
    steps for logging)."""
    import logging
    import structlog
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR))
    import d3rlpy
    import torch
    torch.set_num_threads(a.threads)
    d3rlpy.seed(seed)
    env_id, d = load(dataset)
    mdp = d3rlpy.dataset.MDPDataset(
        observations=d["obs"], actions=d["action"], rewards=d["reward"],
        terminals=d["terminated"].astype(np.float32), timeouts=d["truncated"].astype(np.float32))
    learner = peers()[algo]().create(device="cpu:0")
    ck = checkpoint_dir(algo, dataset, seed)
    curve, done, before, cpu_before, resumed_at = [], 0, 0.0, 0.0, []
    if resumed := load_checkpoint(ck, key):
        path, state = resumed
        learner.build_with_dataset(mdp)
        learner.load_model(str(path / "model.pt"))
        learner.set_grad_step(state["grad_step"])
        with open(path / "rng.pkl", "rb") as f:
            rng = pickle.load(f)
        np.random.set_state(rng["numpy"])
        torch.set_rng_state(rng["torch"])
        random.setstate(rng["python"])
        curve = state["curve"]
        # Checkpoints made before `at` existed were made at an evaluation.
        point = state["at"] if "at" in state else curve[-1]
        before = point["seconds"]
        cpu_before = point.get("cpu_seconds", float("nan"))
        done = point["step"]
        resumed_at = state.get("resumed_at", []) + [done]
        print(f"  resumed at step {done} ({path})", flush=True)
    start = time.perf_counter() - before
    cpu_start = time.process_time() - cpu_before
    act = lambda o: learner.predict(np.asarray(o, dtype=np.float32)[None])[0]
    for epoch, _ in learner.fitter(
            mdp, n_steps=a.steps - done, n_steps_per_epoch=a.checkpoint_every, show_progress=False,
            logger_adapter=d3rlpy.logging.NoopAdapterFactory(), save_interval=10**9):
        step = done + epoch * a.checkpoint_every
        evaluated = step % a.eval_every == 0
        if evaluated:
            m, s = evaluate(env_id, act, a.episodes, seed)
        at = {"step": step, "seconds": time.perf_counter() - start,
              "cpu_seconds": time.process_time() - cpu_start}
        if evaluated:
            curve.append(at | {"return_mean": m, "return_std": s, "score": score(env_id, m)})
        save_checkpoint(ck, key, learner, at, curve, resumed_at)
    return env_id, curve, time.perf_counter() - start, curve[-1]["cpu_seconds"], resumed_at


PIPELINE_HEAD = """
[pipeline]
name = "{name}"
seed = {seed}
[stages.dataset]
kind = "ingest"
inputs = ["{parquet}"]
"""
TRAIN_BUDGET = """steps = {steps}
eval_every = {eval_every}
eval_episodes = {episodes}
"""
# lvrep's pipelines as format strings: LV-Rep (fit, penalty, train), and
# lvrep's behaviour-cloning baseline (`train --algo bc`) at the same budget,
# the reference for what the data's own actions are worth.
LV_REP = PIPELINE_HEAD + """[stages.model]
kind = "fit"
data = {{ stage = "dataset" }}
[stages.penalty]
kind = "penalty"
data = {{ stage = "dataset" }}
model = {{ stage = "model" }}
{penalty}[stages.policy]
kind = "train"
data = {{ stage = "dataset" }}
penalty = {{ stage = "penalty" }}
[stages.policy.train]
{train}""" + TRAIN_BUDGET
# The pair's fit and penalty (KL weight 0.01, ℓ = 16), its training
# fields left to fill.
PAIR = (LV_REP.replace("[stages.penalty]\n", "[stages.model.model]\nkl_weight = 0.01\n[stages.penalty]\n")
        .replace("{penalty}", "[stages.penalty.penalty]\nlength_scale = 16.0\n"))
# Training fields the settings share: the temperature held near 0 (a nearly
# deterministic actor, as TD3+BC's), and TD3's policy delay and target
# smoothing (TD3+BC's 2, 0.2 and clip 0.5).
T0 = "init_temperature = 0.001\nalpha_lr = 1e-12\n"
TD3 = "actor_every = 2\ntarget_noise = 0.2\ntarget_noise_clip = 0.5\n"
# TD3's actor loss, on Q₁ alone (min(Q₁, Q₂) otherwise, SAC's).
Q1 = "actor_q1 = true\n"
# lvrep's TD3+BC without a model (`lvrep-td3bc`, below): SAC with the
# critic on (s, a), TD3+BC's behaviour term and the settings above.
TD3BC = 'algo = "sac"\nbc_weight = 0.4\n' + T0 + TD3
# The training fields `lvrep+td3bc+sa` (below) and its variants share,
# and its pipeline, which the variants change in one place each.
SA = "bc_weight = 0.4\ncritic_state_action = true\n"
PAIR_SA = PAIR.replace("{train}", SA + T0 + TD3)
# The advantage-weighted actor (`lvrep+awr+sa`, `lvrep-awr`, below).
AWR = "awr_temperature = 1.0\n"
# IQL's in-sample training (`lvrep+iql+sa`, `lvrep-iql`, below): that
# actor under the expectile critic at IQL's τ = 0.7, the actor updated at
# every step (IQL's), the temperature near 0.
IQL = AWR + "value_expectile = 0.7\n" + T0


def after(pipeline, anchor, fields):
    """`pipeline` with `fields` inserted after `anchor`, which must occur in
    it exactly once: a variant whose anchor is gone or doubled fails here
    instead of running as a copy of the setting it was made from."""
    if pipeline.count(anchor) != 1:
        raise ValueError(f"{anchor!r} occurs {pipeline.count(anchor)} times, not once")
    return pipeline.replace(anchor, anchor + fields)


def fit_with(pipeline, model):
    """A pair `pipeline` (the pair's fit) with `model`'s fields added to its fit."""
    return after(pipeline, "kl_weight = 0.01\n", model)


def sa_train_with(pipeline, fields):
    """A `+sa` `pipeline` (its train fields start with `SA`) with `fields`
    added to its train stage."""
    return after(pipeline, SA, fields)


# `+sa+f71`'s fit budget (below): 71 minibatches an epoch.
F71 = "steps_per_epoch = 71\n"
# `+sa+v7` (below), and it with m = 128 random features.
V7 = sa_train_with(PAIR_SA, "value_expectile = 0.7\n")
V7_M128 = after(V7, "length_scale = 16.0\n", "num_features = 128\n")
# `+sa+v7+m128+f71` (below): both time levers together.
V7_M128_F71 = fit_with(V7_M128, F71)


def train_only(fields):
    """A pipeline of lvrep's `train` alone (no model, no penalty) with `fields`."""
    return PIPELINE_HEAD + """[stages.policy]
kind = "train"
data = {{ stage = "dataset" }}
[stages.policy.train]
""" + fields + TRAIN_BUDGET


LVREP_PIPELINES = {
    "lvrep": LV_REP.replace("{penalty}", "").replace("{train}", ""),
    # LV-Rep with TD3+BC's behaviour term in the actor's loss (`bc_weight`
    # 0.4 = TD3+BC's α 2.5; not in the paper) and the random features'
    # length scale at √d_z = 16, where the closed-form φ of the 256-dim
    # latent does not vanish (offline-notes.md).
    "lvrep+bc": LV_REP.replace("{penalty}", "[stages.penalty.penalty]\nlength_scale = 16.0\n")
                      .replace("{train}", "bc_weight = 0.4\n"),
    # `lvrep+bc` with the two changes that made online LV-Rep keep up with
    # SAC (online-notes.md): the KL term weighted 0.01 in the fit, and
    # critics that learn their random features from the prior's moments.
    "lvrep+bc+lf": PAIR.replace("{train}", "bc_weight = 0.4\nlearn_features = true\n"),
    # `lvrep+bc+lf` with a nearly deterministic actor and the behaviour
    # term at TD3+BC's α = 1 (`bc_weight` 1.0): the probes of
    # offline-notes.md (eleventh and twelfth sittings).
    "lvrep+bc1+lf+t0": PAIR.replace("{train}", "bc_weight = 1.0\nlearn_features = true\n" + T0),
    # The pair (`lvrep+bc+lf`'s fit, penalty and learned features) under
    # `lvrep-td3bc`'s actor and critic settings: LV-Rep as TD3+BC is set up.
    "lvrep+td3bc+lf": PAIR.replace("{train}", "bc_weight = 0.4\nlearn_features = true\n" + T0 + TD3),
    # The pair's model and penalty under the same settings, the critics on
    # [φ, s, a] (not the paper's critic): what the penalty adds to a critic
    # whose basis holds (s, a).
    "lvrep+td3bc+sa": PAIR_SA,
    # Its ablation: the same with the penalty's weight β at 0 (φ still in
    # the critics' input, b in neither targets nor actor).
    "lvrep+td3bc+sa+p0": PAIR.replace("{train}", SA + "penalty_weight = 0.0\n" + T0 + TD3),
    # `lvrep+td3bc+sa` with the fit's budget in steps, not passes over
    # the data: 71 minibatches an epoch (one pass over a 20k-transition
    # dataset's training rows), so 50 epochs are at most 3,550 steps on any
    # dataset.
    "lvrep+td3bc+sa+f71": fit_with(PAIR_SA, F71),
    # `+sa` with the actor's Q term on Q₁ alone (`actor_q1`), as TD3 and
    # d3rlpy's TD3+BC have it, not min(Q₁, Q₂).
    "lvrep+td3bc+sa+q1": after(PAIR_SA, TD3, Q1),
    # `+sa` with a 64-dim latent (the paper's ablation of 256 against 64
    # and 128) and the random features' length scale at √64 = 8, as `+sa`'s
    # 16 is √256: the fit's networks and the critics' φ cheaper to compute.
    "lvrep+td3bc+sa+z64": fit_with(PAIR_SA, "latent_dim = 64\n").replace(
        "length_scale = 16.0\n", "length_scale = 8.0\n"),
    # `+sa` with the advantage-weighted actor (`awr_temperature` 1, the
    # advantage standardised over its batch; not the paper's actor) in
    # place of TD3+BC's Q term and behaviour term: IQL's and AWAC's form of
    # the actor, which only reweights the logged actions.
    "lvrep+awr+sa": PAIR_SA.replace("bc_weight = 0.4\n", AWR),
    # `+sa` with its critics learning in-sample (IQL's expectile critic,
    # `value_expectile` 0.7: targets r − β b(s,a) + γ V(s′)), the actor
    # still TD3+BC's, on Q and b at π(s).
    "lvrep+td3bc+sa+v7": V7,
    # `+sa+v7` at τ = 0.9 (IQL's AntMaze expectile): V nearer the best
    # logged action's value, for data whose actions are mostly poor
    # (halfcheetah-random, where τ = 0.7 ends at 2.5; seed 0 ends there at
    # 0.9 too).
    "lvrep+td3bc+sa+v9": V7.replace("value_expectile = 0.7\n", "value_expectile = 0.9\n"),
    # `+sa+v7`'s ablation: the penalty's weight β at 0 (φ still in the
    # critics' input, b in neither the targets nor the actor), as `+sa+p0`
    # is `+sa`'s.
    "lvrep+td3bc+sa+v7+p0": sa_train_with(V7, "penalty_weight = 0.0\n"),
    # `+sa+v7` with the critics' targets half in-sample, half `+sa`'s
    # (`policy_target_weight` 0.5: (V(s′) + min Q̄(s′,a′) − β b(s′,a′))/2,
    # a′ the actor's smoothed next action): between `+v7`, which stays at
    # 2.5 on halfcheetah-random, and `+sa`, which gets 8.2 there and
    # collapses on walker2d-expert.
    "lvrep+td3bc+sa+v7+pt5": sa_train_with(V7, "policy_target_weight = 0.5\n"),
    # The same a quarter at the actor's next action (`policy_target_weight`
    # 0.25): `+pt5` lifts halfcheetah-random but falls in the second half
    # of its walker2d-medium-replay runs, where `+v7` holds.
    "lvrep+td3bc+sa+v7+pt25": sa_train_with(V7, "policy_target_weight = 0.25\n"),
    # `+sa+v7` with the critics' targets at the actor's next action
    # (`policy_target_weight` 1, `+sa`'s) row by row as far as the twin
    # target critics agree there as well as at the data, V(s′) where they
    # do not (`policy_target_gate`: weight min(1, d̄/dᵢ)): `+sa`'s targets
    # where the data covers the actor's actions (halfcheetah-random,
    # where `+sa` gets 8.2 and `+v7` 2.5), `+v7`'s where it does not.
    "lvrep+td3bc+sa+v7+pt1g": sa_train_with(V7, "policy_target_weight = 1.0\npolicy_target_gate = true\n"),
    # `+sa+v7` with the behaviour term at half its weight (`bc_weight`
    # 0.2, TD3+BC's α = 5): on halfcheetah-random `+v7`'s last policy
    # scores what a zero action does (2.5 against 2.3), the behaviour
    # term pulling π(s) to the uniform actions' mean and the in-sample
    # Q's action gradient too weak to pull it away.
    "lvrep+td3bc+sa+v7+bc2": V7.replace(SA, SA.replace("bc_weight = 0.4", "bc_weight = 0.2")),
    # `+sa+v7` with m = 128 random features (`num_features`; φ's length, so
    # the critics' input) in place of d_z = 256: the train step's cheaper
    # φ, b and critics, the fit unchanged.
    "lvrep+td3bc+sa+v7+m128": V7_M128,
    # `+sa+v7+m128` with `+sa+f71`'s fit (71 minibatches an epoch): both
    # time levers together, the fit at most 3,550 steps on any dataset.
    "lvrep+td3bc+sa+v7+m128+f71": V7_M128_F71,
    # `+sa+v7+m128+f71` with 128 transitions a train step (`batch_size`;
    # the peers' 256): the same number of gradient steps at half the
    # arithmetic, the probe of whether the train step's batch is a time
    # lever that keeps the score.
    "lvrep+td3bc+sa+v7+m128+f71+b128": sa_train_with(V7_M128_F71, "batch_size = 128\n"),
    # The pair's model and penalty under IQL's training: the critics on
    # [φ, s, a] at the data's actions only, their targets r − β b(s,a) +
    # γ V(s′) with V the expectile critic, the advantage-weighted actor on
    # min Q̄(s,a) − V(s). No φ of a policy action is computed.
    "lvrep+iql+sa": PAIR.replace("{train}", "critic_state_action = true\n" + IQL),
    # The pair under the same settings, each critic with its own copy of
    # the fitted prior network and learned random features, both trained
    # by the critic's loss (`tune_prior`): the ELBO's representation
    # fine-tuned for Q.
    "lvrep+td3bc+tp": PAIR.replace("{train}", "bc_weight = 0.4\ntune_prior = true\n" + T0 + TD3),
    "lvrep-bc": train_only('algo = "bc"\n'),
    # The control for φ: `lvrep+bc`'s actor loss and SAC, the critic on
    # (s, a) instead of φ.
    "sac+bc": train_only('algo = "sac"\nbc_weight = 0.4\n'),
    # The same control for `lvrep+bc1+lf+t0`: its actor's settings, the
    # critic on (s, a).
    "sac+bc1+t0": train_only('algo = "sac"\nbc_weight = 1.0\n' + T0),
    # lvrep's own TD3+BC, as near d3rlpy's as `train` comes: the critic on
    # (s, a), the behaviour term at TD3+BC's α = 2.5 (`bc_weight` 0.4), the
    # temperature near 0, TD3's delay and smoothing. The actor stays
    # tanh-Gaussian (d3rlpy's is deterministic).
    "lvrep-td3bc": train_only(TD3BC),
    # The same with the actor on Q₁ alone (`actor_q1`), as d3rlpy's.
    "lvrep-td3bc+q1": train_only(TD3BC + Q1),
    # `lvrep+awr+sa`'s actor without a model: the control for what the
    # critic on φ does to the advantage-weighted actor.
    "lvrep-awr": train_only(TD3BC.replace("bc_weight = 0.4\n", AWR)),
    # `lvrep+iql+sa`'s training without a model: lvrep's IQL, the critic
    # on (s, a).
    "lvrep-iql": train_only('algo = "sac"\n' + IQL),
}


# The LV-Rep pipelines among them, those that fit a model (the others are
# lvrep's baselines).
LV_REP_VARIANTS = [al for al, p in LVREP_PIPELINES.items() if 'kind = "fit"' in p]


def pipeline(algo, seed, a, name, parquet):
    """lvrep's pipeline `name` for `algo` on the dataset at `parquet` with
    the budget of `a`."""
    return LVREP_PIPELINES[algo].format(name=name, seed=seed, parquet=parquet, steps=a.steps,
                                        eval_every=a.eval_every, episodes=a.episodes)


def code(algo):
    """What ran a run, so that runs made by different versions can be told
    apart: for lvrep its binary and checkout (`provenance.lvrep_code`), for a
    d3rlpy peer the versions of d3rlpy and PyTorch."""
    if algo not in LVREP_PIPELINES:
        import d3rlpy
        import torch
        return {"d3rlpy": d3rlpy.__version__, "torch": torch.__version__}
    return lvrep_code()


def run_lvrep(algo, dataset, seed, a):
    exe = lvrep_exe()
    parquet = dataset_file(dataset)
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "bench.toml"
        p.write_text(pipeline(algo, seed, a, f"bench-{algo}-{dataset}-{seed}", parquet))
        start, cpu_start = time.perf_counter(), children_cpu()
        # A fresh cache, so the wall time always counts fit and penalty.
        out = subprocess.run([str(exe), "--json", "--no-progress", "--cache-dir",
                              str(Path(tmp) / "cache"), "run", str(p),
                              "--report-dir", str(Path(tmp) / "report")],
                             capture_output=True, text=True,
                             env={**os.environ, "RAYON_NUM_THREADS": str(a.threads)})
        wall, cpu = time.perf_counter() - start, children_cpu() - cpu_start
        if out.returncode != 0:
            sys.exit(f"lvrep failed on {dataset} seed {seed}:\n{out.stderr}")
        stages = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
        policy = next(s for s in stages if s.get("name") == "policy")
        report = json.loads((Path(policy["dir"]) / "train.json").read_text())
    env_id = next(s for s in stages if s.get("name") == "dataset")["summary"]["env"]
    curve = [{"step": r["step"], "seconds": r["seconds"], "return_mean": r["eval"]["return_mean"],
              "return_std": r["eval"]["return_std"], "score": r["eval"]["normalized_score"]}
             for r in report["curve"] if r.get("eval")]
    # Each stage's own wall time, by the stage's name, as `lvrep run` reports it.
    stage_seconds = {s["name"]: s["seconds"] for s in stages if "seconds" in s}
    return env_id, curve, wall, cpu, stage_seconds


def children_cpu():
    """User and system CPU seconds of this process's finished children."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def fastest_peer(seconds):
    """(algorithm, seconds) of the d3rlpy peer with the least of `seconds`
    (algorithm → mean seconds of its runs), or None without one."""
    peers = {al: t for al, t in seconds.items() if al not in LVREP_PIPELINES}
    return min(peers.items(), key=lambda p: p[1]) if peers else None


# The LV-Rep setting the report leads with (the best average over the
# fifteen datasets of the settings run unchanged on all of them, three
# seeds each; offline-notes.md says how it was chosen), beside the paper's
# own settings (`lvrep`). Every other lvrep algorithm, `lvrep+td3bc+sa`
# (the headline before it) included, is a probe or a control, in a table
# of its own.
HEADLINE = ["lvrep+td3bc+sa+v7", "lvrep"]
# The comment under the first lines of a pipeline that `--pipeline` prints.
PIPELINE_DOC = """
# A whole lvrep run of the offline benchmark (fit, penalty, then train with
# its evaluations): the pipeline the benchmark runs, but for its name and
# the dataset's path. Run it with `lvrep run` (the benchmark sets
# RAYON_NUM_THREADS=1), or point `inputs` at another dataset to run the
# same setting on that. README.md says what each field does,
# reports/benchmarks/offline-notes.md how the setting scored.
"""


@functools.cache
def zero_action_score(env_id, episodes):
    """The score of the policy whose action is always 0 (the robot does
    nothing), evaluated as a run's last policy is (seed 0): the floor a
    policy must clear to have learned to move, near which the random
    datasets' scores sit."""
    import gymnasium as gym
    dim = gym.make(env_id).action_space.shape[0]
    m, _ = evaluate(env_id, lambda _: np.zeros(dim), episodes, 0)
    return score(env_id, m)


def final_scores(rows, ds, al):
    """The last policy's score of each run of `al` on `ds` (none: [])."""
    return [r["final"]["score"] for r in rows[ds].get(al, [])]


def scores(rows, algos, small, peers):
    """The score table of `algos`: a row per dataset, the average over
    `small` where an algorithm has them all, and the average over the
    datasets of each d3rlpy peer in `peers` that lacks some (an
    algorithm without one of them gets "–"), so that a peer or a probe
    run on fewer datasets still has an average to compare."""
    md = ["| dataset | behaviour | zero action | " + " | ".join(algos) + " |",
          "|---|---|---|" + "---|" * len(algos)]
    per_algo = {al: {} for al in algos}  # dataset → mean score
    covered = {al: [ds for ds in small if al in rows[ds]] for al in peers}
    for ds in sorted(rows):
        cells = []
        for al in algos:
            runs = rows[ds].get(al, [])
            if not runs:
                cells.append("–")
                continue
            s = final_scores(rows, ds, al)
            w = np.mean([r["wall_seconds"] for r in runs])
            per_algo[al][ds] = np.mean(s)
            cells.append(f"{np.mean(s):.1f} ± {np.std(s):.1f} [{len(s)}], {w:.0f} s")
        manifest = dataset_file(ds, "manifest.json")
        behaviour = (f"{json.loads(manifest.read_text())['normalized_score']:.1f}"
                     if manifest.exists() else "–")
        episodes = {r["settings"]["episodes"] for runs in rows[ds].values() for r in runs}
        env_id = next(iter(rows[ds].values()))[0]["env"]
        zero = (f"{zero_action_score(env_id, episodes.pop()):.1f}" if len(episodes) == 1 else "–")
        md.append(f"| {ds} | {behaviour} | {zero} | " + " | ".join(cells) + " |")

    def average(datasets):
        return " | ".join(f"{np.mean([per_algo[al][ds] for ds in datasets]):.1f}"
                          if all(ds in per_algo[al] for ds in datasets) else "–" for al in algos)
    md.append(f"| average | | | {average(small)} |")
    # And over the datasets of each d3rlpy peer that lacks some, the most
    # covered first.
    seen = []
    for peer in sorted(peers, key=lambda al: -len(covered[al])):
        cover = covered[peer]
        if cover and len(cover) < len(small) and cover not in seen:
            seen.append(cover)
            names = ", ".join(cover) if len(cover) <= 3 else f"the {len(cover)} datasets"
            md.append(f"| average of {names} {peer} has | | | {average(cover)} |")
    return md


def against_best(rows, ours, small, peers):
    """The lines comparing `ours` with the best d3rlpy peer of each of
    `small` (the peer with the highest mean score there): the difference of
    the means and its 95% interval by Welch's t (sample variances, Welch–
    Satterthwaite degrees of freedom), so a gap the seeds' spread cannot
    tell from zero reads apart from one it can. Datasets where either side
    has fewer than two runs are left out of the interval."""
    from scipy import stats

    def welch(samples):
        """Half the 95% interval of a sum of independent means, one per
        sample in `samples` (each of two or more values), by Welch's t."""
        v = [np.var(s, ddof=1) / len(s) for s in samples]
        if sum(v) == 0:
            return 0.0
        dof = sum(v) ** 2 / sum(vi ** 2 / (len(s) - 1) for vi, s in zip(v, samples))
        return stats.t.ppf(0.975, dof) * np.sqrt(sum(v))

    md = [f"| dataset | {ours} | best peer | difference | 95% interval | reading |",
          "|---|---|---|---|---|---|"]
    counts = {}
    for ds in small:
        mine = final_scores(rows, ds, ours)
        theirs = {al: final_scores(rows, ds, al) for al in peers if al in rows[ds]}
        if not mine or not theirs:
            continue
        best = max(theirs, key=lambda al: np.mean(theirs[al]))
        other = theirs[best]
        diff = np.mean(mine) - np.mean(other)
        interval, reading = "–", "above" if diff >= 0 else "below"
        if len(mine) >= 2 and len(other) >= 2:
            half = welch([mine, other])
            interval = f"{diff - half:+.1f} to {diff + half:+.1f}"
            if abs(diff) <= half:
                reading += ", within the interval"
        else:
            reading += ", one run"
        counts[reading] = counts.get(reading, 0) + 1
        md.append(f"| {ds} | {np.mean(mine):.1f} [{len(mine)}] | {best} {np.mean(other):.1f} "
                  f"[{len(other)}] | {diff:+.1f} | {interval} | {reading} |")
    total = sum(counts.values())
    summary = "; ".join(f"{reading} on {n}" for reading, n in sorted(counts.items()))
    md += ["", f"Of {total} datasets: {summary}. \"Within the interval\": the 95% interval "
           "of the difference holds 0, so these seeds do not tell the two apart. The best "
           "peer is chosen by its mean on each dataset, which favours the peer whose seeds "
           "ran high, so the differences lean against LV-Rep."]
    # The average over the datasets against each peer that has them all,
    # two runs or more on each: the mean of the per-dataset differences,
    # its interval from the sum of their variances.
    for peer in peers:
        pairs = [(final_scores(rows, ds, ours), final_scores(rows, ds, peer)) for ds in small]
        if all(len(m) >= 2 and len(t) >= 2 for m, t in pairs):
            diff = np.mean([np.mean(m) - np.mean(t) for m, t in pairs])
            half = welch([s for pair in pairs for s in pair]) / len(pairs)
            md += ["", f"Average over the {len(pairs)} datasets against {peer}: {diff:+.1f}, "
                   f"95% interval {diff - half:+.1f} to {diff + half:+.1f}."]
    return md


def over_fastest(seconds, lv_rep, text):
    """`text(algorithm, ratio, peer)` for each of `lv_rep` in `seconds`
    (algorithm → mean seconds), its ratio over the fastest d3rlpy peer's,
    joined by commas; None without one of each."""
    ours = [al for al in lv_rep if al in seconds]
    fastest = fastest_peer(seconds)
    if not ours or fastest is None:
        return None
    peer, t = fastest
    return ", ".join(text(al, seconds[al] / t, peer) for al in ours)


def times(rows, lv_rep):
    """The paragraphs of the wall and CPU time of each of `lv_rep` over the
    fastest d3rlpy peer's, per dataset where both ran; the CPU times only
    between runs that finished on one kind of processor."""
    ratios = []
    for ds in sorted(rows):
        wall = {al: np.mean([r["wall_seconds"] for r in runs]) for al, runs in rows[ds].items()}
        if text := over_fastest(wall, lv_rep, lambda al, ratio, peer: f"{al} {ratio:.1f}×"):
            ratios.append(f"{ds}: {text}")
    md = []
    if ratios:
        md += ["", "Wall time over the fastest d3rlpy peer's (above 1: LV-Rep is slower; runs "
               "of every machine and load together, where the CPU times below pair runs by "
               "processor): "
               + "; ".join(ratios) + "."]
    by_processor = cpu_ratios(rows, lv_rep)
    if by_processor:
        md += ["", "CPU time (user + system, all threads: without the time a run waits for a core, "
               "though the machine's own speed and load still move it) over that of the fastest "
               "d3rlpy peer run on the same kind of processor (`processor` in the run file; "
               "runs from before 2026-12-22 do not name theirs and are paired as one group, "
               "though they ran on more than one kind of machine), with the number of runs "
               "of each:", ""]
        md += [f"- {name}: " + "; ".join(parts) + "." for name, parts in by_processor]
    return md


def cpu_ratios(rows, lv_rep):
    """[(processor, [ratio text per dataset])]: the CPU time of each of
    `lv_rep` over the fastest d3rlpy peer's, from the runs that recorded it
    and finished on that processor; the runs that do not name one last."""
    groups = {}  # processor → dataset → algorithm → CPU seconds of its runs
    for ds, by_algo in rows.items():
        for al, runs in by_algo.items():
            for r in runs:
                if "cpu_seconds" in r:
                    groups.setdefault(r.get("processor"), {}).setdefault(ds, {}) \
                        .setdefault(al, []).append(r["cpu_seconds"])
    out = []
    for name in sorted(groups, key=lambda n: (n is None, n or "")):
        parts = []
        for ds, algos in sorted(groups[name].items()):
            cpu = {al: np.mean(t) for al, t in algos.items()}
            text = over_fastest(cpu, lv_rep, lambda al, ratio, peer: (
                f"{al} {ratio:.2f}× ({cpu[al]:.0f} s against {peer}'s {cpu[peer]:.0f} s, "
                f"{len(algos[al])} and {len(algos[peer])} runs)"))
            if text:
                parts.append(f"{ds}: {text}")
        if parts:
            out.append((name or "processor not recorded", parts))
    return out


def table(a):
    rows = {}
    report = a.results / "offline.md"
    stale = 0
    for f in sorted((a.results / "runs").glob("*/*/seed-*.json")):
        r = json.loads(f.read_text())
        sha = dataset_sha256(r["dataset"])
        if sha is not None and r.get("dataset_sha256") != sha:
            stale += 1
            continue
        rows.setdefault(r["dataset"], {}).setdefault(r["algo"], []).append(r)
    if stale:
        print(f"left out {stale} runs made on another version of their dataset", file=sys.stderr)
    algos = sorted({al for d in rows.values() for al in d})
    peers = [al for al in algos if al not in LVREP_PIPELINES]
    headline = [al for al in HEADLINE if al in algos]
    probes = [al for al in algos if al in LVREP_PIPELINES and al not in HEADLINE]
    settings = sorted({json.dumps(r["settings"], sort_keys=True)
                       for d in rows.values() for runs in d.values() for r in runs})
    # A large version repeats its small dataset: the averages leave it out.
    small = [ds for ds in sorted(rows) if large_of(ds) is None]
    md = ["# Offline benchmark: LV-Rep against d3rlpy", "",
          "D4RL normalised score of the last policy, mean ± std over seeds (seeds in brackets);",
          "wall time per run in seconds (training and its evaluations; lvrep's includes `fit` and",
          "`penalty`). `behaviour` is the dataset's own score (its manifest); `zero action` the",
          "score of a policy whose action is always 0, evaluated as a seed-0 run's policies are. Made by",
          "`scripts/bench_offline.py` (how each algorithm is set up is written there); every run",
          "is in `reports/benchmarks/runs/`. Settings of the runs in these tables:", ""]
    md += [f"- `{st}`" for st in settings]
    md += ["", "## LV-Rep against d3rlpy's IQL, CQL and TD3+BC", "",
           f"LV-Rep as the report leads with it (`{HEADLINE[0]}`) and with the paper's settings "
           f"(`{HEADLINE[1]}`); `offline-notes.md` says what each is and how the first was chosen.", ""]
    md += scores(rows, peers + headline, small, peers)
    if len(small) < len(rows):
        md += ["", "The averages leave out the large versions (`-large`), which repeat a dataset "
               "above at ten times its size."]
    if headline:
        md += ["", f"### `{headline[0]}` against the best peer, with the seeds' spread", ""]
        md += against_best(rows, headline[0], small, peers)
    md += times(rows, headline)
    if probes:
        md += ["", "## lvrep's other settings and controls", "",
               "The probes behind the choice above and lvrep's own baselines (no model: "
               "`lvrep-*`, `sac+*`), with TD3+BC, the peer they are closest to, for reference.", ""]
        md += scores(rows, [al for al in ["td3plusbc"] if al in peers] + probes, small, peers)
        md += times(rows, [al for al in probes if al in LV_REP_VARIANTS])
    md += ["", "Learning curves (normalised score of the evaluations during training, mean over seeds):", ""]
    curves = a.results / "curves"
    curves.mkdir(parents=True, exist_ok=True)
    import matplotlib
    matplotlib.use("Agg")
    # Fixed ids and no date: an SVG changes only when its curves do.
    matplotlib.rcParams["svg.hashsalt"] = "lvrep"
    import matplotlib.pyplot as plt
    for ds in sorted(rows):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for al, runs in sorted(rows[ds].items()):
            steps = [p["step"] for p in runs[0]["curve"]]
            ys = [np.mean([r["curve"][i]["score"] for r in runs if len(r["curve"]) > i])
                  for i in range(len(steps))]
            ax.plot(steps, ys, label=al)
        ax.set(title=ds, xlabel="gradient step", ylabel="D4RL normalised score")
        ax.legend()
        fig.tight_layout()
        fig.savefig(curves / f"{ds}.svg", metadata={"Date": None})
        plt.close(fig)
        md.append(f"![{ds}](curves/{ds}.svg)")
    # What was measured and what it means, written by hand beside the runs.
    notes = a.results / "offline-notes.md"
    if notes.exists():
        md += ["", notes.read_text().rstrip()]
    report.write_text("\n".join(md) + "\n")
    print(report.read_text())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", default="hopper-medium")
    ap.add_argument("--algos", default="iql,cql,td3plusbc,lvrep")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--eval-every", type=int, default=5000)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--checkpoint-every", type=int,
                    help="steps between a d3rlpy run's checkpoints; divides --eval-every "
                         "(default 1000 where it does, else --eval-every; does not change "
                         "a run's results)")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--table", action="store_true", help="only rewrite the report")
    ap.add_argument("--rerun", action="store_true",
                    help="run again (and replace) runs already cached with these settings")
    ap.add_argument("--results", type=Path, default=RESULTS,
                    help="where runs/, offline.md and curves/ go (default reports/benchmarks)")
    ap.add_argument("--pipeline", metavar="ALGO", choices=sorted(LVREP_PIPELINES),
                    help="print lvrep's pipeline for ALGO on the first of --datasets at the first "
                         "of --seeds, its dataset's path relative to pipelines/, "
                         "and run nothing")
    a = ap.parse_args()
    if a.eval_every < 1 or a.steps % a.eval_every:
        ap.error(f"--eval-every {a.eval_every} must divide --steps {a.steps}")
    if a.checkpoint_every is None:
        a.checkpoint_every = 1000 if a.eval_every % 1000 == 0 else a.eval_every
    if a.checkpoint_every < 1 or a.eval_every % a.checkpoint_every:
        ap.error(f"--checkpoint-every {a.checkpoint_every} must divide --eval-every {a.eval_every}")
    if a.pipeline:
        ds, seed = a.datasets.split(",")[0], int(a.seeds.split(",")[0])
        print(f"# `{a.pipeline}` of scripts/bench_offline.py on {ds}, seed {seed}, made by\n"
              f"# scripts/bench_offline.py --pipeline {a.pipeline} --datasets {ds} --seeds {seed} "
              f"--steps {a.steps} --eval-every {a.eval_every} --episodes {a.episodes}"
              + PIPELINE_DOC + pipeline(a.pipeline, seed, a, f"offline-{ds}",
                                        f"../{dataset_file(ds).relative_to(ROOT)}"), end="")
        return
    if not a.table:
        for ds in a.datasets.split(","):
            for algo in a.algos.split(","):
                for seed in map(int, a.seeds.split(",")):
                    settings = {"steps": a.steps, "eval_every": a.eval_every,
                                "episodes": a.episodes, "threads": a.threads}
                    f = a.results / "runs" / algo / ds / f"seed-{seed}.json"
                    sha = dataset_sha256(ds)
                    if sha is None:
                        base = large_of(ds)
                        sys.exit(f"no {dataset_file(ds)}" + (
                            "" if base is None
                            else f": make it with `scripts/datasets.py --size large --only {base}`"))
                    if f.exists() and not a.rerun:
                        old = json.loads(f.read_text())
                        if old["settings"] == settings and old.get("dataset_sha256") == sha:
                            continue
                    print(f"{algo} on {ds}, seed {seed} ...", flush=True)
                    run = {"algo": algo, "dataset": ds, "dataset_sha256": sha, "seed": seed,
                           "settings": settings, "code": code(algo)}
                    if algo in LVREP_PIPELINES:
                        env_id, curve, wall, cpu, run["stage_seconds"] = run_lvrep(algo, ds, seed, a)
                    else:
                        env_id, curve, wall, cpu, resumed_at = run_peer(
                            algo, ds, seed, a, {"settings": settings, "dataset_sha256": sha})
                        if resumed_at:
                            run["resumed_at"] = resumed_at
                    run |= {"env": env_id, "wall_seconds": wall, "final": curve[-1], "curve": curve}
                    if not np.isnan(cpu):  # NaN: resumed from a checkpoint that did not count it
                        run["cpu_seconds"] = cpu
                    run["processor"] = processor()
                    f.parent.mkdir(parents=True, exist_ok=True)
                    f.write_text(json.dumps(run, indent=1) + "\n")
                    # The run is in its file: a later --rerun starts afresh.
                    shutil.rmtree(checkpoint_dir(algo, ds, seed), ignore_errors=True)
    table(a)


if __name__ == "__main__":
    main()
