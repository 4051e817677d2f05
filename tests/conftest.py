"""Shared fixtures: Example 1 built once per session, so compiled functions are shared."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The CLI's persistent compile cache stays out of the tests (tests/test_runtime.py checks it in a
# temporary directory); every test compiles what it runs.
os.environ["ESORL_CACHE_DIR"] = "off"

import esorl
from esorl import Experiment, load_experiment

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="session")
def example1() -> Experiment:
    """Example 1 of the paper as shipped in examples/example1.toml."""
    return load_experiment(EXAMPLES / "example1.toml")


@pytest.fixture(scope="session")
def example1_run(example1: Experiment) -> esorl.SimulationResult:
    """The full 20 s closed-loop run of Example 1 with the paper's settings (one compile)."""
    return esorl.run(example1)
