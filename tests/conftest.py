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


def _memory_maps() -> tuple[int, int] | None:
    """(memory mappings of this process, the kernel's limit ``vm.max_map_count``); ``None``
    where /proc does not tell (not Linux)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            used = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
    except (OSError, ValueError):
        return None
    return used, limit


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After a test module, drop JAX's compiled programs once the process holds more than half
    the memory mappings the kernel allows.

    Every XLA CPU executable is three or so mappings of its own (code, constants, data), and
    JAX's caches keep each one alive for the life of the process: the whole suite in one process
    compiles thousands of programs (18 000 mappings at a quarter of it, 22 December), and at the
    default limit of 65 530 an mmap inside XLA fails and the process dies of SIGSEGV (it did at
    test 831 of 833). ``jax.clear_caches()`` releases them (a 4-run Example 1 script: 1967 ->
    612 mappings above its start); a later test compiles again what it needs."""
    yield
    maps = _memory_maps()
    if maps is not None and maps[0] > maps[1] // 2:
        import gc

        import jax

        jax.clear_caches()
        gc.collect()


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
