#!/usr/bin/env bash
# The PyTorch peer of the learning benchmark (scripts/bench_learn.py) in its
# own virtual environment, .venv-bench/ (PyTorch from PyPI pulls its CUDA
# libraries even for CPU use: about 5 GB, so it is kept out of the test venv
# that CI builds). Idempotent.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${LVREP_BENCH_VENV:-$repo_root/.venv-bench}"
python="${PYTHON:-python3}"
spec="torch==2.15.0 numpy==2.4.6"
stamp="$venv/.lvrep-stamp"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$spec" ]; then
    exit 0
fi
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
echo "setup-bench-python: installing $spec into $venv"
"$venv/bin/python" -m pip install --disable-pip-version-check --no-input -q $spec
echo "$spec" > "$stamp"
