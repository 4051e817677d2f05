#!/usr/bin/env bash
# Set up esorl with every optional part in ./.venv (if needed), then lint, type-check and test.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[all,dev]"
# the versions the tests run with (Ray's decides how the test cluster is secured: docs/cluster.md)
.venv/bin/python -c 'from importlib.metadata import version as v; print("versions:", ", ".join(f"{p} {v(p)}" for p in ("jax", "diffrax", "equinox", "numpy", "scipy", "ray")))'
.venv/bin/ruff check src tests benchmarks examples
.venv/bin/ruff format --check src tests benchmarks examples
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
