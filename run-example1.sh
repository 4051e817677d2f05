#!/usr/bin/env bash
# Set up esorl in ./.venv (if needed) and reproduce the paper's Example 1 (known basis, 5x5 grid),
# writing its figures, series.npz and summary.json to out/example1/.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e .
.venv/bin/esorl run examples/example1.toml --out out/example1 "$@"
