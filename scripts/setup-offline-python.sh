#!/usr/bin/env bash
# The offline-RL peers of the benchmark against d3rlpy (scripts/bench_offline.py)
# in their own virtual environment, .venv-offline/ (PyTorch from PyPI brings its
# CUDA libraries, about 5 GB). d3rlpy is installed without its dependencies: it
# pins gymnasium==1.0.0, and the policies are evaluated in gymnasium 1.4.0,
# the version lvrep's environments are checked against (requirements-offline.txt
# lists d3rlpy's other dependencies). Idempotent.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${LVREP_OFFLINE_VENV:-$repo_root/.venv-offline}"
LVREP_VENV="$venv" \
LVREP_REQUIREMENTS="$repo_root/scripts/requirements-offline.txt" \
LVREP_IMPORT_CHECK="torch, numpy, pyarrow, gymnasium.envs.mujoco" \
    bash "$repo_root/scripts/setup-python.sh"
if ! "$venv/bin/python" -c 'import d3rlpy' >/dev/null 2>&1; then
    "$venv/bin/python" -m pip install --quiet --no-deps d3rlpy==2.8.1
fi
"$venv/bin/python" -c 'import d3rlpy, gymnasium; print("setup-offline-python: d3rlpy", d3rlpy.__version__, "gymnasium", gymnasium.__version__)'
