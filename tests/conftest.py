"""Shared fixtures: Example 1 built once per session, so compiled functions are shared."""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import tempfile
from pathlib import Path

import pytest

# The CLI's persistent compile cache stays out of the tests (tests/test_runtime.py checks it in a
# temporary directory); every test compiles what it runs.
os.environ["ESORL_CACHE_DIR"] = "off"


import esorl
from esorl import Experiment, load_experiment

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _ray_session_token() -> None:
    """One Ray token for every node and driver the tests start, as Ray >= 2.5x requires of a
    cluster with token authentication (its default): 32 random bytes in hex, as
    ``ray get-auth-token --generate`` makes, in a private folder (0700, the file 0600) named by
    ``RAY_AUTH_TOKEN_PATH``, removed at exit. Set before anything imports Ray: a process keeps the
    first token it reads. Older Ray ignores it. The user's ~/.ray/auth_token is not touched."""
    folder = tempfile.mkdtemp(prefix="esorl-ray-token-")
    path = Path(folder) / "auth_token"
    path.write_text(secrets.token_hex(32))
    path.chmod(0o600)
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    os.environ.pop("RAY_AUTH_TOKEN", None)
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(path)


_ray_session_token()


@pytest.fixture
def export_cache_dir(tmp_path, monkeypatch):
    """An export cache (esorl._base.export_cache) in a temporary directory, off again after."""
    from esorl._base import export_cache as ec

    monkeypatch.delenv("ESORL_EXPORT_CACHE", raising=False)
    monkeypatch.setitem(ec._state, "warned", False)
    d = ec.set_directory(tmp_path / "export")
    yield d
    ec.set_directory(None)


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
