#!/usr/bin/env bash
# The PyTorch peer of the learning benchmark (scripts/bench_learn.py) in its
# own virtual environment, .venv-bench/ (PyTorch from PyPI pulls its CUDA
# libraries even for CPU use: about 5 GB, so it is kept out of the test venv
# that CI builds). Idempotent: setup-python.sh with the bench requirements.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LVREP_VENV="${LVREP_BENCH_VENV:-$repo_root/.venv-bench}" \
LVREP_REQUIREMENTS="$repo_root/scripts/requirements-bench.txt" \
LVREP_IMPORT_CHECK="torch, numpy" \
    exec bash "$repo_root/scripts/setup-python.sh"
