"""What a warm ``esorl check`` reads from the export cache instead of computing (issue 25, item 7):
the fit certificate's Sobol points (SciPy's, the reference here) and the optimisation of k_g
(eq. (29)); the same numbers as computed, and a warm process that imports neither
``scipy.stats`` nor ``scipy.optimize`` (nor matplotlib: the check draws nothing)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import qmc

from esorl._base import export_cache as ec
from esorl._core.points import sobol
from esorl._experiments import gain_ratio

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "examples" / "example1.toml"


@pytest.fixture
def cache(export_cache_dir):
    return export_cache_dir  # conftest: a temporary export cache


def _scipy_sobol(box: np.ndarray, n: int, seed: int) -> np.ndarray:
    gen = qmc.Sobol(d=box.shape[0], scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        unit = gen.random(n)
    return box[:, 0] + unit * (box[:, 1] - box[:, 0])


def test_the_sobol_points_are_scipys_with_the_cache_off_written_and_read(cache):
    box = np.array([[-2.0, 1.0], [0.5, 3.0], [-1.0, 1.0]])
    want = _scipy_sobol(box, 64, 7)
    ec.set_directory(None)
    off = sobol(box, 64, seed=7)
    ec.set_directory(cache)
    written = sobol(box, 64, seed=7)
    assert len(list(cache.glob("*.esx"))) == 1
    read = sobol(box, 64, seed=7)
    for got in (off, written, read):
        assert got.tobytes() == want.tobytes()
    assert sobol(box, 64, seed=8).tobytes() != want.tobytes()  # the seed is part of the key
    assert len(list(cache.glob("*.esx"))) == 2


def test_values_are_kept_by_their_inputs_and_a_damaged_entry_is_computed_again(cache):
    calls: list[int] = []

    def compute():
        calls.append(1)
        return [0.1, {"a": [1.0, 2.5e-300, -0.0], "b": "x", "n": 3}]

    a = np.linspace(0.0, 1.0, 5)
    first = ec.cached_json("v", (a, 2.0), "p", compute)
    again = ec.cached_json("v", (a.copy(), 2.0), "p", compute)
    assert calls == [1] and again == first == compute()
    calls.clear()
    ec.cached_json("v", (a + 1e-12, 2.0), "p", compute)  # another input: computed
    ec.cached_json("v", (a, 2.0), "q", compute)  # another library version: computed
    assert calls == [1, 1]
    nan = ec.cached_json("w", (a,), "p", lambda: [float("nan")])  # not given back equal: not kept
    assert np.isnan(nan[0]) and len(list(cache.glob("*.esx"))) == 3
    for path in cache.glob("*.esx"):
        blob = path.read_bytes()
        path.write_bytes(blob[:-3] + b"999")  # the payload edited: its HMAC fails
    calls.clear()
    with pytest.warns(UserWarning, match="ignoring the unreadable entry"):
        assert ec.cached_json("v", (a, 2.0), "p", compute) == first
    assert calls == [1]


def test_the_gain_ratio_from_the_cache_is_the_one_computed(cache, example1, monkeypatch):
    ec.set_directory(None)
    want = gain_ratio.control_gain_ratio(example1)
    ec.set_directory(cache)
    written = gain_ratio.control_gain_ratio(example1)

    def not_again(_):
        raise AssertionError("computed again: the cached value was not used")

    monkeypatch.setattr(gain_ratio, "_gain_ratio", not_again)
    read = gain_ratio.control_gain_ratio(example1)
    assert json.dumps(want) == json.dumps(written) == json.dumps(read)
    assert read[0] == want[0] and read[1] == want[1]


_WATCH = """
import atexit, sys
def _report():
    mods = ("scipy.stats", "scipy.optimize", "matplotlib", "sympy")
    sys.stderr.write("MODULES " + repr([m for m in mods if m in sys.modules]) + "\\n")
import esorl_cli
atexit.register(_report)  # ESORL_FAST_EXIT=0: the exit handlers run, this one too
sys.argv = ["esorl", "check", "--json", sys.argv[1]]
esorl_cli.main()
"""


def test_a_warm_check_gives_the_same_report_without_scipy_stats_optimize_or_matplotlib(tmp_path):
    env = {
        **os.environ,
        "ESORL_CACHE_DIR": str(tmp_path / "cache"),
        "ESORL_CACHE_KEY": str(tmp_path / "key"),
        "ESORL_FAST_EXIT": "0",
    }
    runs = [
        subprocess.run(
            [sys.executable, "-c", _WATCH, str(EX1)],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
            check=False,
        )  # fmt: skip
        for _ in range(2)
    ]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    cold, warm = (json.loads(r.stdout) for r in runs)
    assert warm == cold and any(c["name"].startswith("A3: k_g") for c in warm)
    assert "MODULES ['scipy.stats', 'scipy.optimize'" in runs[0].stderr  # computed: SciPy's
    assert "MODULES []" in runs[1].stderr, runs[1].stderr[-2000:]
