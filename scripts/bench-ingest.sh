#!/usr/bin/env bash
# Ingest benchmark (see benches/ingest.rs): writes reports/bench/ingest.json.
set -euo pipefail
cd "$(dirname "$0")/.."
export LVREP_PYTHON="${LVREP_PYTHON:-$PWD/.venv/bin/python}"
cargo bench --locked --bench ingest
