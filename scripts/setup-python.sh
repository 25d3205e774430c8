#!/usr/bin/env bash
# Create (or refresh) the Python virtual environment used by lvrep's test fixtures,
# tests/python/check_parquet.py, tests/python/gym_reference.py and the
# scripts/bench_*.py peers.
#
#   scripts/setup-python.sh            # create .venv/ at the repo root if needed
#   PYTHON=python3.11 scripts/setup-python.sh
#   LVREP_VENV=/some/where scripts/setup-python.sh
#   LVREP_REQUIREMENTS=... LVREP_IMPORT_CHECK=... for another venv (setup-bench-python.sh)
#
# Idempotent: the pip install is skipped when .venv/.lvrep-stamp already holds the
# hash of scripts/requirements-test.txt (plus the interpreter version).
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
req="${LVREP_REQUIREMENTS:-$repo_root/scripts/requirements-test.txt}"
# The modules that must import once installed (a broken install fails here).
check="${LVREP_IMPORT_CHECK:-mcap, mcap_protobuf, mcap_ros2, h5py, pyarrow, polars, numpy, google.protobuf, mujoco, gymnasium.envs.mujoco}"
venv="${LVREP_VENV:-$repo_root/.venv}"
python="${PYTHON:-python3}"
stamp="$venv/.lvrep-stamp"

if ! command -v "$python" >/dev/null 2>&1; then
    echo "setup-python: interpreter '$python' not found (set PYTHON=...)" >&2
    exit 1
fi

# A venv whose interpreter no longer runs (moved repo, removed Python) is rebuilt.
if [ -d "$venv" ] && ! "$venv/bin/python" -c 'import sys' >/dev/null 2>&1; then
    echo "setup-python: $venv is broken; recreating it" >&2
    rm -rf "$venv"
fi

if [ ! -x "$venv/bin/python" ]; then
    echo "setup-python: creating $venv with $("$python" --version 2>&1)"
    "$python" -m venv "$venv"
fi

py_version="$("$venv/bin/python" -c 'import sys; print(sys.version)')"
want="$( { cat "$req"; echo "python=$py_version"; } | sha256sum | cut -d' ' -f1)"

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    echo "setup-python: $venv is up to date"
    exit 0
fi

echo "setup-python: installing $(basename "$req") into $venv"
rm -f "$stamp"
"$venv/bin/python" -m pip install --disable-pip-version-check --no-input -q -r "$req"
"$venv/bin/python" -c "import $check"
echo "$want" > "$stamp"
echo "setup-python: done"
