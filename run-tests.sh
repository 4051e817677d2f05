#!/usr/bin/env bash
# Set up esorl with every optional part in ./.venv (if needed), then lint, type-check, test (the
# whole suite: pytest's arguments pass through, e.g. -m "not slow" for the fast tier) and build the
# documentation site, which fails on a broken link or an unresolved reference.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[all,dev,docs]"
# the versions the tests run with (Ray's decides how the test cluster is secured: docs/cluster.md)
.venv/bin/python -c 'from importlib.metadata import version as v; print("versions:", ", ".join(f"{p} {v(p)}" for p in ("jax", "diffrax", "equinox", "numpy", "scipy", "ray")))'
.venv/bin/ruff check src tests benchmarks examples docs/hooks docs/figures docs/architecture.py
.venv/bin/ruff format --check src tests benchmarks examples docs/hooks docs/figures docs/architecture.py
.venv/bin/mypy
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --site-dir "$(mktemp -d)"
.venv/bin/python -m pytest "$@"
