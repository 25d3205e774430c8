#!/usr/bin/env python3
"""The benchmark dataset suite, `datasets/suite.toml`: regenerate and verify.

    scripts/datasets.py              regenerate every dataset of the suite into a
                                     temporary directory and check each file against
                                     the SHA-256 of its committed manifest (`make datasets`)
    scripts/datasets.py --write      (re)generate into datasets/ and write the
                                     manifests; review the diff
    scripts/datasets.py --size large the large versions, into datasets/large/
                                     (not committed; manifests written beside them)
    --only NAME                      one dataset (repeatable)
    --online                         also rerun (or resume) the online runs that
                                     `replay` datasets come from (hours); without it a
                                     replay dataset is checked from its committed log
    --pick RUN                       choose the behaviour policies of an online run
                                     ([runs.RUN]): `expert` is its best evaluated policy,
                                     `medium` the checkpoint at or before it whose score
                                     is nearest a third of the expert's (D4RL's recipe);
                                     both are copied to datasets/policies/ with a note
                                     of the pick (policies/RUN.pick.json)

Every dataset is made by the lvrep binary (LVREP, default target/debug/lvrep)
from committed inputs, deterministically: `collect` datasets from a committed
behaviour policy (or `random`) and a seed, `concat` datasets by ingesting
other datasets' logs together, `replay` datasets from the replay buffer of an
online run at a checkpoint, exported as a log. Each dataset is an MCAP log
(`<name>.mcap`, what `ingest` reads) and the Parquet dataset ingested from it
(`<name>.parquet`), with `<name>.manifest.json`: how it was made, its size,
its mean return and D4RL score, and the SHA-256 of both files.
"""

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATASETS = ROOT / "datasets"


def lvrep(*args, cwd):
    exe = os.environ.get("LVREP", str(ROOT / "target/debug/lvrep"))
    out = subprocess.run(
        [exe, "--json", "--no-progress", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        sys.exit(f"lvrep {' '.join(map(str, args))} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def make(d, suite, size, work, online):
    """Makes dataset `d` in `work` (relative paths, so the files do not depend on
    where they are made); returns its manifest."""
    name, kind = d["name"], d["kind"]
    scale = suite["sizes"][size]["episode_scale"] if kind == "collect" else 1
    m = {"name": name, "kind": kind, "size": size}
    mcap, parquet = f"{name}.mcap", f"{name}.parquet"
    if kind == "collect":
        # Run from datasets/ so the log's metadata names the policy as the
        # suite does (a path relative to datasets/), wherever it is made.
        episodes = d["episodes"] * scale
        args = ["collect", "--env", d["env"], "--policy", d["policy"], "--episodes", episodes,
                "--seed", d["seed"], "--encoding", d.get("encoding", "protobuf"),
                "--out", work / mcap]
        if d.get("noise"):
            args += ["--noise", d["noise"]]
        if d.get("stochastic"):
            args += ["--stochastic"]
        r = lvrep(*args, cwd=DATASETS)["report"]
        m.update(env=d["env"], policy=d["policy"], policy_hash=r["policy_hash"], seed=d["seed"],
                 episodes=episodes, noise=d.get("noise", 0.0), stochastic=d.get("stochastic", False),
                 encoding=d.get("encoding", "protobuf"))
        inputs = [mcap]
    elif kind == "concat":
        inputs = [f"{i}.mcap" for i in d["inputs"]]
        for i in inputs:
            if not (work / i).exists():
                sys.exit(f"{name}: make {i} first (list it earlier in the suite)")
        m.update(env=d["env"], inputs=d["inputs"])
        mcap = None
    elif kind == "replay":
        run = suite["runs"][d["run"]]
        run_dir = ROOT / run["out"]
        replay = run_dir / "checkpoints" / f"step-{d['step']:09d}" / "replay.parquet"
        if online:
            lvrep("online", "--env", run["env"], "--algo", "sac", "--steps", run["steps"],
                  "--seed", run["seed"], "--config", DATASETS / run["config"], "--out", run_dir,
                  cwd=ROOT)
        # The small version keeps every `small_episode_stride`-th episode of
        # the buffer (a whole buffer up to the medium checkpoint can be
        # far more than a few MB); the large one keeps them all.
        stride = d.get("small_episode_stride", 1) if size == "small" else 1
        if replay.exists():
            shutil.copy(replay, work / "replay.parquet")
            lvrep("export", "--data", "replay.parquet", "--encoding", d.get("encoding", "protobuf"),
                  "--episode-stride", stride, "--out", mcap, cwd=work)
        elif (DATASETS / mcap).exists():
            # Without the run, the committed log is the input; its checksum
            # is still checked against the manifest.
            shutil.copy(DATASETS / mcap, work / mcap)
        else:
            sys.exit(f"{name}: no {replay} and no committed {mcap}: run with --online")
        m.update(env=run["env"], run=d["run"], step=d["step"],
                 made_by=f"lvrep online --env {run['env']} --algo sac --steps {run['steps']} "
                         f"--seed {run['seed']} --config datasets/{run['config']}, "
                         f"checkpoint step {d['step']}, exported by lvrep export"
                         + (f" --episode-stride {stride}" if stride > 1 else ""),
                 episode_stride=stride, encoding=d.get("encoding", "protobuf"))
        inputs = [mcap]
    else:
        sys.exit(f"{name}: unknown kind `{kind}` (collect, concat, replay)")
    lvrep("ingest", *inputs, "--out", parquet, cwd=work)
    i = lvrep("inspect", parquet, cwd=work)
    i = i["inspection"]
    m.update(transitions=i["transitions"], episodes_in_dataset=i["episodes"],
             return_mean=i["episode_return"]["mean"], return_std=i["episode_return"]["std"],
             normalized_score=i.get("normalized_score"),
             parquet=parquet, sha256=sha256(work / parquet))
    if mcap:
        m.update(mcap=mcap, mcap_sha256=sha256(work / mcap))
    return m


def pick(suite, name):
    run = suite["runs"][name]
    run_dir = ROOT / run["out"]
    checkpoints = sorted((run_dir / "checkpoints").glob("step-*"))
    checkpoints = [c for c in checkpoints if (c / "state/state.json").exists()]
    if not checkpoints:
        sys.exit(f"{run_dir}: no checkpoint")
    latest = checkpoints[-1]
    state = json.loads((latest / "state/state.json").read_text())
    scores = {r["step"]: r["eval"]["normalized_score"] for r in state["curve"]}
    best_step, best_eval = state["best"]
    expert = best_eval["normalized_score"]
    candidates = [c for c in checkpoints if int(c.name[5:]) <= best_step]
    medium = min(candidates, key=lambda c: abs(scores[int(c.name[5:])] - expert / 3))
    out = DATASETS / "policies"
    for level, src in (("expert", latest / "state/best"), ("medium", medium)):
        dst = out / f"{run['family']}-{level}"
        dst.mkdir(parents=True, exist_ok=True)
        for f in ("config.json", "actor.safetensors"):
            shutil.copy(src / f, dst / f)
    note = {"run": name, "env": run["env"], "steps_run": state["step"],
            "expert": {"step": best_step, "score": expert, "return": best_eval["return_mean"]},
            "medium": {"step": int(medium.name[5:]), "score": scores[int(medium.name[5:])],
                       "target_score": expert / 3},
            "curve": [(r["step"], r["eval"]["normalized_score"]) for r in state["curve"]]}
    (out / f"{name}.pick.json").write_text(json.dumps(note, indent=1) + "\n")
    print(json.dumps({k: note[k] for k in ("expert", "medium")}))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--size", default="small")
    ap.add_argument("--only", action="append", default=[])
    ap.add_argument("--online", action="store_true")
    ap.add_argument("--pick")
    a = ap.parse_args()
    suite = tomllib.loads((DATASETS / "suite.toml").read_text())
    if a.pick:
        return pick(suite, a.pick)
    if a.size not in suite["sizes"]:
        sys.exit(f"--size {a.size}: the suite has {', '.join(suite['sizes'])}")
    out = DATASETS if a.size == "small" else DATASETS / a.size
    out.mkdir(exist_ok=True)
    wanted = [d for d in suite["dataset"] if not a.only or d["name"] in a.only]
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        # `concat` datasets ingest other datasets' logs: make those first.
        needed = {i for d in wanted if d["kind"] == "concat" for i in d["inputs"]}
        for d in suite["dataset"]:
            if d not in wanted and d["name"] not in needed:
                continue
            m = make(d, suite, a.size, work, a.online)
            files = [m["parquet"]] + ([m["mcap"]] if "mcap" in m else [])
            manifest = out / f"{d['name']}.manifest.json"
            if d not in wanted:
                continue
            if a.write or a.size != "small":
                for f in files:
                    shutil.copy(work / f, out / f)
                manifest.write_text(json.dumps(m, indent=2) + "\n")
                print(f"{d['name']}: {m['transitions']} transitions, return {m['return_mean']:.1f}"
                      f" (score {m['normalized_score']:.1f}) -> {out}")
                continue
            if not manifest.exists():
                failed.append(f"{d['name']}: no manifest (scripts/datasets.py --write makes one)")
                continue
            want = json.loads(manifest.read_text())
            for key in ("sha256", "mcap_sha256"):
                if want.get(key) != m.get(key):
                    failed.append(f"{d['name']}: {key} {m.get(key)} is not the manifest's {want.get(key)}")
            for f in files:
                if not (out / f).exists() or sha256(out / f) != m["sha256" if f == m["parquet"] else "mcap_sha256"]:
                    failed.append(f"{d['name']}: the committed {f} is not what regenerating gives")
            if not any(x.startswith(d["name"] + ":") for x in failed):
                print(f"{d['name']}: regenerated, checksums match ({m['transitions']} transitions)")
    if failed:
        sys.exit("\n".join(failed))


if __name__ == "__main__":
    main()
