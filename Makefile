# The two commands a newcomer types: `make demo` (the main job) and
# `make test` (everything CI checks). Both install what they need.

CARGO ?= cargo
VENV := .venv
export LVREP_PYTHON := $(abspath $(VENV))/bin/python

.PHONY: demo test test-gpu setup setup-system setup-python build lint datasets bench-ingest bench-env bench-learn clean-cache

# Debian packages, then MuJoCo 3.17.0 and Gymnasium's model XML from PyPI
# wheels into .deps/ (the build links and embeds them, so before any cargo).
setup-system:
	bash scripts/setup-system.sh
	bash scripts/setup-mujoco.sh

setup-python:
	bash scripts/setup-python.sh

setup: setup-system setup-python

# The dev profile compiles dependencies optimised (Cargo.toml), so the demo
# and the tests share one build.
build: setup-system
	$(CARGO) build --locked

## The main job: the quickstart pipeline (ingest, fit, penalty, train, evaluate) on a Hopper log shipped in datasets/, ending in a report.
demo: build
	$(CARGO) run --locked --quiet -- run pipelines/quickstart.toml

lint: setup-system
	$(CARGO) fmt --check
	$(CARGO) clippy --locked --all-targets -- -D warnings

## Everything CI runs: formatting, lints, unit and integration tests (with the Python peers),
## then the regression check of pipelines/ci-*.toml against reports/baseline/.
test: setup lint
	$(CARGO) test --locked
	$(CARGO) run --locked --quiet -- --no-progress regress

## The network tests on the `gpu` feature (burn's wgpu backend); on a machine without a GPU,
## on Mesa's lavapipe (installed if missing). Not part of `make test`: it rebuilds burn (target/gpu).
test-gpu: setup
	bash scripts/test-gpu.sh

## Regenerate the dataset suite (datasets/suite.toml) and check every file against its manifest's SHA-256.
## `scripts/datasets.py --write` rewrites them; `--size large` makes the large versions into datasets/large/.
datasets: build setup-python
	$(VENV)/bin/python scripts/datasets.py

## Throughput of MCAP -> Parquet against the Python mcap + pyarrow script; writes reports/bench/ingest.json.
bench-ingest: setup
	bash scripts/bench-ingest.sh

## Env steps/s against Gymnasium and the bare mj_step loop; writes reports/bench/env.json.
bench-env: setup
	$(CARGO) bench --locked --bench env

## ELBO steps/s and SAC updates/s against PyTorch, Σ against numpy; writes reports/bench/learn.json.
bench-learn: setup
	bash scripts/setup-bench-python.sh
	$(CARGO) bench --locked --bench learn

clean-cache:
	rm -rf .lvrep/cache
