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


# --- the fast tier: `pytest -m "not slow"` (docs/testing.md) -------------------------------------
#: The tests of the slow tier, one node id per line, chosen from measured durations by
#: tests/slow_tier.py; they are marked `slow` here, so the tier lives in one file.
SLOW_TESTS = Path(__file__).with_name("slow_tests.txt")


def slow_test_ids() -> set[str]:
    """The node ids listed in tests/slow_tests.txt."""
    lines = SLOW_TESTS.read_text(encoding="utf-8").splitlines()
    return {line.partition("#")[0].strip() for line in lines} - {""}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    slow = slow_test_ids()
    for item in items:
        if item.nodeid in slow:
            item.add_marker(pytest.mark.slow)
