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

import json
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


# --- the edges (issue 28): encodings, nesting, disks, read-only folders, writers, caches, extras --

import fuzz_edges as fe  # noqa: E402

MOUNT = fe.can_mount()  # "" where this process may mount a tmpfs (root), else why not


def _clean(t: fe.Tally, at_least: int) -> None:
    """Every case of the class clean: no traceback, no code run, nothing claiming success."""
    detail = t.row() + "\n" + "\n".join(t.failures[:8])
    assert t.tried >= at_least and t.clean == t.tried, detail
    assert t.tracebacks == t.executed == t.claims == 0, detail


def test_files_that_are_not_utf8_or_nested_too_deep_are_refused_cleanly(worker, tmp_path):
    """Stray bytes, other encodings, garbage and nesting up to 10^5 deep: a valid experiment or a
    ConfigError naming the file (and the byte), never a traceback (UnicodeDecodeError,
    RecursionError). Through the command: exit 2 with one line; ``check --json`` stays JSON."""
    tallies = fe.run_inputs(worker, tmp_path)
    _clean(tallies["encodings"], 30)
    _clean(tallies["nesting"], 13)
    stray = tmp_path / "stray.toml"
    data = fe.EX1.read_bytes()
    stray.write_bytes(data[:100] + b"\xff" + data[100:])
    r = fe.esorl_cli(["check", str(stray)])
    assert r.returncode == 2 and fe.clean_exit(r), r.stdout + r.stderr
    assert f"experiment file '{stray}': byte 100 (line" in " ".join(r.stdout.split())
    deep = next(p for p, label in fe.nesting_cases(tmp_path) if label.endswith("3000 deep"))
    r = fe.esorl_cli(["check", "--json", str(deep)])
    doc = json.loads(r.stdout)
    assert r.returncode == 2 and doc["exit_code"] == 2 and "nested more than" in doc["message"]
    assert doc["message"] in " ".join(r.stderr.split())


@pytest.fixture(scope="module")
def short_run():
    import esorl

    return esorl.run(esorl.load_experiment(fe.EX1), t_final=0.05)


@pytest.mark.skipif(bool(MOUNT), reason=f"no tmpfs: {MOUNT}")
def test_a_full_disk_leaves_nothing_that_claims_success(short_run):
    """A result saved into a tmpfs with 0-400 kB free (into an empty folder, over a complete
    earlier bundle): every file written and summary.json last, or an OutputError naming the
    file; never a summary.json next to a missing or truncated file, never a temporary file left.
    ``esorl run`` and ``esorl loop`` on a full disk: exit 2, one line, no summary.json."""
    _clean(fe.run_full_disk(short_run), 2 * len(fe.FREE_KB) + 2)


@pytest.mark.skipif(bool(MOUNT) and os.geteuid() == 0, reason=f"no tmpfs: {MOUNT}")
def test_a_read_only_output_folder_is_refused_and_keeps_what_it_holds(short_run, tmp_path):
    """A folder on a read-only mount (chmod for a non-root user): ``save`` raises OutputError
    and the earlier bundle stays byte for byte; ``esorl run`` exits 2 before any work."""
    _clean(fe.run_read_only(short_run, tmp_path), 4)


def test_two_writers_of_one_folder_cannot_interleave(tmp_path):
    """Three processes writing one output folder at the same instant: one writes, the others are
    refused naming the folder and the writer; the folder holds that writer's files only. Two
    ``esorl run`` on one --out: one runs, the other exits 2."""
    _clean(fe.run_concurrent(tmp_path), 4)


def test_a_tampered_cache_entry_runs_nothing(tmp_path):
    """Every expression-cache and export-cache entry replaced by one whose code would create a
    canary (its old checksum recomputed, or an HMAC made with another key), or by garbage: the
    next ``esorl run`` runs none of it, warns, gives the run's exit code and rewrites the
    entries (they verify with the user's key again). A cache folder others can write to is not
    used (one warning)."""
    from esorl._base import signing

    _clean(fe.run_tampered(tmp_path), len(fe.TAMPER_KINDS) + 1)
    saved = os.environ.get(signing.KEY_ENV)
    os.environ[signing.KEY_ENV] = str(tmp_path / "key")
    signing._load_key.cache_clear()
    try:
        entries = list((tmp_path / "cache" / "export" / "expressions").glob("*.json"))
        assert entries
        for path in entries:
            entry = json.loads(path.read_text())
            body = json.dumps(entry["functions"], sort_keys=True).encode()
            fmt = b"ESORL-EXPRESSIONS-ENTRY-2\n"
            assert signing.verify(entry["hmac"], fmt, entry["key"].encode(), body)
    finally:
        signing._load_key.cache_clear()
        if saved is None:
            os.environ.pop(signing.KEY_ENV)
        else:
            os.environ[signing.KEY_ENV] = saved


@pytest.mark.parametrize("module", list(fe.MISSING))
def test_a_missing_extra_is_named_with_its_pip_line_before_any_work(module, tmp_path):
    """An optional package made unimportable in the process: exit 2, one line naming the extra
    and ``pip install 'esorl[...]'``, before the command writes anything."""
    _clean(fe.run_missing(tmp_path, (module,)), 1)
