#!/usr/bin/env bash
# Checks that a d3rlpy run of scripts/bench_offline.py stopped after a
# checkpoint and started again gives the same evaluations, to the bit, as a
# run without a stop (300 steps on hopper-medium, evaluated every 100 and
# checkpointed every 50, stopped between two evaluations), and that the
# resumed run's file says where it was resumed (`resumed_at`); and that a
# checkpoint only at each evaluation (`--checkpoint-every 100`) gives the
# same evaluations too.
#
#     bash scripts/check-bench-resume.sh [ALGO]   # td3plusbc (default), cql, iql
#
# Needs .venv-offline (scripts/setup-offline-python.sh). A few minutes on
# 2 cores for td3plusbc, about ten for cql.
set -euo pipefail
cd "$(dirname "$0")/.."
algo=${1:-td3plusbc}
ds=hopper-medium
py=.venv-offline/bin/python
args=(--datasets "$ds" --algos "$algo" --seeds 0 --steps 300 --eval-every 100 --checkpoint-every 50 --episodes 1 --threads 1)
ck=runs/offline-bench/$algo-$ds-seed0
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
rm -rf "$ck"
"$py" scripts/bench_offline.py "${args[@]}" --results "$tmp/a" > "$tmp/a.log" 2>&1
"$py" scripts/bench_offline.py "${args[@]}" --checkpoint-every 100 --results "$tmp/c" > "$tmp/c.log" 2>&1
# The same run, stopped once its step-150 checkpoint is complete, then resumed.
"$py" scripts/bench_offline.py "${args[@]}" --results "$tmp/b" > "$tmp/b1.log" 2>&1 &
pid=$!
until [ -f "$ck/step-00000150/state.json" ]; do
    kill -0 "$pid" 2> /dev/null || { cat "$tmp/b1.log"; echo "the run ended before its step-150 checkpoint" >&2; exit 1; }
    sleep 0.2
done
kill "$pid"
wait "$pid" || true
"$py" scripts/bench_offline.py "${args[@]}" --results "$tmp/b" > "$tmp/b2.log" 2>&1
grep -q "resumed at step 150" "$tmp/b2.log" || { cat "$tmp/b2.log"; echo "the second start did not resume" >&2; exit 1; }
"$py" - "$tmp"/{a,b,c}/runs/"$algo/$ds/seed-0.json" <<'PY'
import json, sys
ra, rb, rc = (json.load(open(f)) for f in sys.argv[1:])
if "resumed_at" in ra or rb.get("resumed_at") != [150]:
    sys.exit(f"resumed_at: {ra.get('resumed_at')} without a stop, {rb.get('resumed_at')} resumed (want none, [150])")
a, b = ra["curve"], rb["curve"]
for x, y in zip(a, b):
    print(f"step {x['step']}: {x['return_mean']!r} without a stop, {y['return_mean']!r} resumed")
if [x["return_mean"] for x in a] != [y["return_mean"] for y in b]:
    sys.exit("the resumed run differs")
if [x["return_mean"] for x in a] != [z["return_mean"] for z in rc["curve"]]:
    sys.exit("the run checkpointed at each evaluation differs")
print("same evaluations")
PY
