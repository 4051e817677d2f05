"""The fuzz study of issue 13 in CI: nothing a user types crashes, hangs or runs code.

Hypothesis mutates the example files (key deletion, type swaps, extreme numbers, expression
trees and injection attempts; ``tests/fuzz_harness.py``), and every mutated experiment goes through
``esorl.load_experiment`` + ``esorl.check_experiment`` in a worker process with a time bound per
case. The claims (issue 13, "What must work" 1, 2 and 6): each case ends in a valid experiment or
an ``esorl.ConfigError`` (never another exception), within the time bound, and no expression ever
creates the canary file. A few command-line runs (``esorl check``, ``esorl run --t-final 0.05``)
must end with exit code 0, 1 or 2 and no traceback. The seed is fixed (``derandomize=True``), so
CI sees the same cases every time; ``benchmarks/fuzz_study.py`` runs a larger study.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings

sys.path.insert(0, str(Path(__file__).parent))
import fuzz_harness as fh  # noqa: E402

#: Mutations per CI run (a few hundred; each is one worker call).
N_CASES = int(os.environ.get("ESORL_FUZZ_CASES", "200"))
#: Seconds one case may take before it counts as a hang (a check compiles a short simulation).
TIMEOUT = 45.0
#: Valid experiments also run through ``esorl.check_experiment`` (seconds each: it simulates).
CHECK_BUDGET = int(os.environ.get("ESORL_FUZZ_CHECKS", "4"))


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    w = fh.Worker(
        tmp_path_factory.mktemp("fuzz") / "CANARY", timeout=TIMEOUT, check_budget=CHECK_BUDGET
    )
    yield w
    w.stop()


def _report(w: fh.Worker) -> str:
    lines = [f"counts: {w.counts}"]
    for f in w.failures[:10]:
        lines.append(f"--- {f['outcome']}: {f['case']}\n{f['detail']}")
    return "\n".join(lines)


def test_fuzz_mutated_examples(worker):
    """A few hundred Hypothesis mutations of the example files: only valid experiments or
    ConfigErrors, no hang, no code executed."""

    @settings(
        max_examples=N_CASES,
        derandomize=True,
        deadline=None,
        database=None,
        phases=(Phase.explicit, Phase.generate),  # no shrinking: every failure is reported as is
        suppress_health_check=list(HealthCheck),
    )
    @given(fh.mutations())
    def case(m):
        name, cfg, done = m
        worker.run(cfg, f"{name}: {'; '.join(done)}")

    case()
    assert worker.counts_total() >= N_CASES
    assert worker.counts["clean"] > 0  # the mutations do reach the validator
    assert not worker.failures, _report(worker)


@pytest.mark.parametrize("key", ["f", "g0", "basis"])
def test_fuzz_hostile_expressions(worker, key):
    """Every fixed hostile expression (the issue's cases and 20-odd injection attempts) in the
    plant's f, the nominal g0 and the first basis function of Example 1."""
    before = dict(worker.counts)
    for cfg, label in fh.hostile_cases(key):
        worker.run(cfg, label)
    assert sum(worker.counts.values()) - sum(before.values()) == len(fh.SPECIAL)
    assert not worker.failures, _report(worker)


def _cli(args: list[str], cwd: Path, timeout: float = 240.0) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("esorl")
    return subprocess.run(
        [str(exe), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


CLI_CASES = {
    # name: (edit of Example 1's config, command)
    "x1/0": (lambda c: c["plant"].__setitem__("f", "x1/0"), "check"),
    "import payload": (
        lambda c: c["nominal"].__setitem__("g0", f"__import__('os').system('touch {fh.CANARY}')"),
        "run",
    ),
    "rtol as text": (lambda c: c["simulation"].__setitem__("rtol", "1e-6"), "run"),
    "valid": (lambda c: None, "run"),
}


@pytest.mark.parametrize("name", list(CLI_CASES))
def test_fuzz_command_line(name, tmp_path):
    """``esorl check`` / ``esorl run --t-final 0.05 --no-figures`` on hostile files: exit code 0,
    1 or 2, no traceback, no canary, within the time bound (a fresh process each)."""
    edit, command = CLI_CASES[name]
    cfg = tomllib.loads((fh.ROOT / "examples" / "example1.toml").read_text())
    edit(cfg)
    canary = tmp_path / "CANARY"
    path = tmp_path / "case.toml"
    path.write_text(fh.to_toml(fh.with_canary(cfg, str(canary))))
    args = ["check", str(path)]
    if command == "run":
        args = ["run", str(path), "--t-final", "0.05", "--no-figures", "--out", str(tmp_path / "o")]
    r = _cli(args, tmp_path)
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out[-3000:]
    assert r.returncode in (0, 1, 2), (r.returncode, out[-3000:])
    assert not canary.exists()
    if name == "valid":  # 0 ok or 1 run failed (0.05 s is too short to learn a stabilising policy)
        assert r.returncode in (0, 1) and "results written" in out, out[-3000:]
    else:
        assert r.returncode == 2, out[-3000:]  # 2: bad input
