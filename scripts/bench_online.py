#!/usr/bin/env python3
"""The online benchmark: LV-Rep online (the paper's Algorithm 1, `lvrep online
--algo lvrep`) against SAC (`--algo sac`) at 200k environment steps, the
comparison of the paper's Table 1 on today's environments.

    python3 scripts/bench_online.py --envs HalfCheetah-v5,Hopper-v5 --seeds 0 --steps 200000
    python3 scripts/bench_online.py --table            # only rewrite the report
    python3 scripts/bench_online.py --table --partial  # also report unfinished runs (marked)

Each run is `lvrep online` into runs/online-bench/<algo>-<env>-seed<seed>/
(resumed when the directory holds it, so a stopped sitting continues; a
directory of other settings is refused by lvrep and must be moved away); a
run counts as done when its committed result records the config that the
flags and --config resolve to (`lvrep online --print-config`), so changed
settings run again and replace the result when they end; a finished run's
online.json is copied, with what made it (`code`, `processor`), to
reports/benchmarks/online-runs/<algo>-<env>-seed<seed>.json (committed), from
which reports/benchmarks/online.md is written: the mean return of the
evaluations at the budget and of those in the last quarter of the steps
(mean ± std over seeds), the paper's number for
the same algorithm and task, the wall time, the hand-written notes
(reports/benchmarks/online-notes.md), and the learning curves
(reports/benchmarks/curves/online-<env>.svg, lvrep's own plot would need a
run: these are drawn with matplotlib when it is installed, else left out).
Both algorithms use `lvrep online`'s defaults (the paper's sizes) unless
--config names a TOML with other fields.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

from provenance import lvrep_code, lvrep_exe, processor

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "reports/benchmarks"
# The paper's Table 1 (200k steps, the MBBL versions of the tasks: Hopper
# with early termination), mean ± std over 4 seeds: LV-Rep-C and SAC (3-layer).
PAPER = {
    ("lvrep", "HalfCheetah"): (5557.6, 439.5),
    ("sac", "HalfCheetah"): (4000.7, 202.1),
    ("lvrep", "Hopper"): (2204.8, 496.0),
    ("sac", "Hopper"): (1815.5, 655.1),
    ("lvrep", "Walker2d"): (2523.5, 333.9),
    ("sac", "Walker2d"): (2216.4, 678.7),
    ("lvrep", "Ant"): (2511.8, 460.0),
    ("sac", "Ant"): (2012.7, 571.3),
}


# The fields in which the benchmark's LV-Rep settings have differed between
# runs (scripts/online-lvrep.toml's history), shown beside each LV-Rep row;
# a run made before a field existed had its default.
SETTINGS = [("learn_features", None, False), ("kl_weight", "model", 1.0),
            ("length_scale", "penalty", 1.0)]


def settings(algo, runs):
    """The SETTINGS of the runs, `–` for SAC (none of them applies)."""
    if algo != "lvrep":
        return "–"
    shown = set()
    for r in runs:
        c = r.get("config")
        if c is None:
            shown.add("see the run's config")
            continue
        shown.add(", ".join(f"{k} = {json.dumps((c[t] if t else c).get(k, d))}"
                            for k, t, d in SETTINGS))
    return "; ".join(sorted(shown))


def run_dir(algo, env, seed):
    return ROOT / "runs/online-bench" / f"{algo}-{env}-seed{seed}"


def result_file(a, algo, env, seed):
    return a.results / "online-runs" / f"{algo}-{env}-seed{seed}.json"


def online_args(a, algo, env, seed, config=True):
    """`lvrep online` for one run (without --out), with --config unless told not."""
    args = [str(lvrep_exe()), "online", "--env", env, "--algo", algo, "--steps", str(a.steps), "--seed", str(seed)]
    if config and a.config:
        args += ["--config", str(a.config)]
    return args


def resolved_config(args):
    """The config `lvrep online ARGS` would run (`--print-config`)."""
    p = subprocess.run(args + ["--print-config"], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(args)} --print-config failed:\n{p.stderr}")
    return json.loads(p.stdout)


def with_defaults(have, default):
    """`have` with the fields it lacks taken from `default` (a run made
    before a field existed had its default)."""
    out = dict(have)
    for k, v in default.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, dict) and isinstance(out[k], dict):
            out[k] = with_defaults(out[k], v)
    return out


def done(a, algo, env, seed):
    """Whether the committed result is this invocation's run: its recorded
    config is the one these flags and --config resolve to. A result of
    other settings is made again (and replaced when the new run ends)."""
    f = result_file(a, algo, env, seed)
    if not f.exists():
        return False
    have = json.loads(f.read_text()).get("config") or {}
    want = resolved_config(online_args(a, algo, env, seed))
    default = resolved_config(online_args(a, algo, env, seed, config=False))
    if with_defaults(have, default) == want:
        return True
    print(f"{f} holds a run of other settings: running these (the file is replaced "
          "when the run ends)", flush=True)
    return False


def run(a, algo, env, seed):
    args = online_args(a, algo, env, seed) + ["--out", str(run_dir(algo, env, seed))]
    print(" ".join(args), flush=True)
    if subprocess.run(args).returncode != 0:
        sys.exit(f"lvrep online {algo} {env} seed {seed} failed")
    out = result_file(a, algo, env, seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    # lvrep's online.json with what made it: the binary that finished the run
    # (a resumed run's earlier part may have had another) and the processor.
    result = json.loads((run_dir(algo, env, seed) / "online.json").read_text())
    result["code"] = lvrep_code()
    result["processor"] = processor()
    out.write_text(json.dumps(result, indent=2) + "\n")


def latest_partial(algo, env, seed):
    """The curve of an unfinished run, from its last checkpoint."""
    cks = sorted((run_dir(algo, env, seed) / "checkpoints").glob("step-*/state/state.json"))
    if not cks:
        return None
    s = json.loads(cks[-1].read_text())
    config = json.loads((run_dir(algo, env, seed) / "run.json").read_text()).get("config")
    return {"curve": s["curve"], "steps": s["step"], "partial": True, "config": config}


def mean_std(xs):
    mean = sum(xs) / len(xs)
    return f"{mean:.1f} ± {(sum((x - mean) ** 2 for x in xs) / len(xs)) ** 0.5:.1f}"


def late_mean(r):
    """The mean return of a run's evaluations after 3/4 of its steps."""
    end = r["curve"][-1]["step"]
    late = [c["eval"]["return_mean"] for c in r["curve"] if c["step"] > 0.75 * end]
    return sum(late) / len(late)


def table(a):
    runs = {}
    for f in sorted((a.results / "online-runs").glob("*.json")):
        algo, rest = f.stem.split("-", 1)
        env, seed = rest.rsplit("-seed", 1)
        runs[(algo, env, int(seed))] = json.loads(f.read_text())
    if a.partial:
        for d in sorted((ROOT / "runs/online-bench").glob("*-seed*")):
            algo, rest = d.name.split("-", 1)
            env, seed = rest.rsplit("-seed", 1)
            key = (algo, env, int(seed))
            if key not in runs and (p := latest_partial(algo, env, int(seed))):
                runs[key] = p
    md = ["# Online benchmark: LV-Rep against SAC", "",
          "Mean return of the deterministic policy's evaluation at the last step",
          "(10 episodes), mean ± std over seeds; beside it the mean of each run's",
          "evaluations in the last quarter of its steps (steadier than one evaluation",
          "where a policy's return swings between neighbouring evaluations), and the",
          "paper's Table 1 (200k steps, MBBL's task versions, 4 seeds). Made by",
          "`scripts/bench_online.py`; the runs are in `reports/benchmarks/online-runs/`.", "",
          "| env | algorithm | steps | seeds | return | last quarter | paper | wall time | settings |",
          "|---|---|---|---|---|---|---|---|---|"]
    groups = {}
    for (algo, env, seed), r in runs.items():
        groups.setdefault((env, algo), []).append(r)
    for (env, algo), rs in sorted(groups.items()):
        last = [r["curve"][-1]["eval"]["return_mean"] for r in rs]
        quarter = [late_mean(r) for r in rs]
        steps = max(r.get("steps", 0) for r in rs)
        wall = [r["curve"][-1]["seconds"] for r in rs]
        paper = PAPER.get((algo, env.split("-")[0]))
        mark = " (unfinished)" if any(r.get("partial") for r in rs) else ""
        md.append(f"| {env} | {algo} | {steps}{mark} | {len(rs)} | {mean_std(last)} | {mean_std(quarter)} | "
                  + (f"{paper[0]} ± {paper[1]}" if paper else "–")
                  + f" | {sum(wall) / len(wall) / 3600:.1f} h | {settings(algo, rs)} |")
    md += ["", "Why ours may differ from the paper: Gymnasium's v5 tasks, not MBBL's",
           "(other observation and reward details, Hopper's health check), other seeds,",
           "and our defaults where the paper gives no value (λ, α of the bonus, Σ refresh)."]
    try:
        import matplotlib
        matplotlib.use("Agg")
        # Fixed ids and no date: an SVG changes only when its curves do.
        matplotlib.rcParams["svg.hashsalt"] = "lvrep"
        import matplotlib.pyplot as plt
        curves = a.results / "curves"
        curves.mkdir(parents=True, exist_ok=True)
        for env in sorted({e for e, _ in groups}):
            fig, ax = plt.subplots(figsize=(6, 3.5))
            for (e, algo), rs in sorted(groups.items()):
                if e != env:
                    continue
                for r in rs:
                    ax.plot([c["step"] for c in r["curve"]],
                            [c["eval"]["return_mean"] for c in r["curve"]], label=algo)
            ax.set(title=env, xlabel="environment step", ylabel="return")
            ax.legend()
            fig.tight_layout()
            fig.savefig(curves / f"online-{env}.svg", metadata={"Date": None})
            plt.close(fig)
            md.append(f"\n![{env}](curves/online-{env}.svg)")
    except ImportError:
        pass
    # What was measured and what it means, written by hand beside the runs.
    notes = a.results / "online-notes.md"
    if notes.exists():
        md += ["", notes.read_text().rstrip()]
    out = a.results / "online.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(md) + "\n")
    print(out.read_text())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", default="HalfCheetah-v5,Hopper-v5")
    ap.add_argument("--algos", default="sac,lvrep")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--config", type=Path)
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--partial", action="store_true")
    ap.add_argument("--results", type=Path, default=RESULTS)
    a = ap.parse_args()
    if not a.table:
        for env in a.envs.split(","):
            for algo in a.algos.split(","):
                for seed in map(int, a.seeds.split(",")):
                    if not done(a, algo, env, seed):
                        run(a, algo, env, seed)
    table(a)


if __name__ == "__main__":
    main()
