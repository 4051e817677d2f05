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

import contextlib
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


def _report_edges(t: fe.Tally) -> str:
    return t.row() + "\n" + "\n".join(t.failures[:10])


def test_files_that_are_not_utf8_or_nested_too_deep_are_refused_cleanly(worker, tmp_path):
    """Stray bytes, other encodings, garbage and nesting up to 10^5 deep: a valid experiment or a
    ConfigError naming the file (and the byte), never a traceback (UnicodeDecodeError,
    RecursionError)."""
    tally = fe.Tally()
    for path, label in fe.encoding_cases(tmp_path):
        outcome = worker.run(None, f"encoding: {label}", check=False, path=path)
        tally.add(outcome in ("ok", "clean"), label, traceback=outcome == "traceback",
                  executed=outcome == "executed", detail=outcome)  # fmt: skip
    for case, label in fe.nesting_cases(tmp_path):
        if isinstance(case, dict):  # the Python API, in this process (JSON cannot carry it)
            import esorl

            try:
                esorl.load_experiment(case)
                outcome = "ok"
            except esorl.ConfigError:
                outcome = "clean"
            except Exception:  # noqa: BLE001 - counted
                outcome = "traceback"
        else:
            outcome = worker.run(None, f"nesting: {label}", check=False, path=case)
        tally.add(outcome == "clean", label, traceback=outcome == "traceback", detail=outcome)
    assert tally.tried >= 40 and tally.clean == tally.tried, _report_edges(tally) + _report(worker)
    # through the command: exit 2, one line naming the file and the byte; --json stays JSON
    stray = tmp_path / "stray.toml"
    data = fe.EX1.read_bytes()
    stray.write_bytes(data[:100] + b"\xff" + data[100:])
    r = fe.esorl_cli(["check", str(stray)])
    assert r.returncode == 2 and fe.clean_exit(r), r.stdout + r.stderr
    assert f"experiment file '{stray}': byte 100 (line" in " ".join(r.stdout.split())
    deep = tmp_path / "nest3.toml"  # [initial] x nested 3000 deep
    r = fe.esorl_cli(["check", "--json", str(deep)])
    doc = json.loads(r.stdout)
    assert r.returncode == 2 and doc["exit_code"] == 2 and "nested more than" in doc["message"]
    assert doc["message"] in r.stderr


@pytest.fixture(scope="module")
def short_run():
    import esorl

    exp = esorl.load_experiment(fe.EX1)
    return esorl.run(exp, t_final=0.05)


@pytest.mark.skipif(bool(MOUNT), reason=f"no tmpfs: {MOUNT}")
def test_a_full_disk_leaves_nothing_that_claims_success(short_run, tmp_path):
    """A result's files saved into a tmpfs with 0-400 kB free: either every file is written and
    summary.json last, or an OutputError names the file; never a summary.json next to a missing
    or truncated file, never a temporary file left. Then ``esorl run`` and ``esorl loop`` on a
    full disk: exit 2 with one line, no summary.json."""
    from esorl import OutputError

    tally = fe.Tally()
    for free_kb in (0, 4, 8, 16, 32, 48, 64, 96, 128, 160, 200, 400):
        for old in (False, True):  # into an empty folder, or over a complete earlier bundle
            label = f"{free_kb} kB free{', over an earlier bundle' if old else ''}"
            with fe.tmpfs(1024) as m:
                d = m / "o"
                if old:
                    short_run.save(d, source=fe.EX1, figures=True)
                fe.fill(m, free_kb * 1024)
                try:
                    short_run.save(d, source=fe.EX1, figures=True)
                    ok, detail = True, "written"
                except OutputError as err:
                    ok, detail = "could not be written" in str(err), str(err)
                except Exception as err:  # noqa: BLE001 - counted
                    tally.add(False, label, traceback=True, detail=repr(err))
                    continue
                temps, claims = fe.judge_folder(d, short_run.series)
                tally.add(ok and not temps, label, claims=claims, detail=f"{detail}; {temps}")
    assert tally.clean == tally.tried == 24, _report_edges(tally)
    for cmd in (["run", str(fe.EX1), "--t-final", "0.05"],
                ["loop", str(fe.EX1), "--t-final", "0.05", "--sample-time", "0.01",
                 "--checkpoint-every", "0.01", "--no-figures"]):  # fmt: skip
        with fe.tmpfs(1024) as m:
            fe.fill(m, 8 * 1024)
            r = fe.esorl_cli([*cmd, "--out", str(m / "o")])
            temps, claims = fe.judge_folder(m / "o")
            out = " ".join((r.stdout + r.stderr).split())
            assert r.returncode == 2 and fe.clean_exit(r) and "output error" in out, out[-2000:]
            assert "No space left on device" in out and not temps and not claims
            assert not (m / "o" / "summary.json").exists()


@pytest.mark.skipif(bool(MOUNT) and os.geteuid() == 0, reason=f"no tmpfs: {MOUNT}")
def test_a_read_only_output_folder_is_refused_and_keeps_what_it_holds(short_run, tmp_path):
    """A folder on a read-only mount (chmod for a non-root user): ``save`` raises OutputError
    and the earlier bundle stays whole; ``esorl run`` exits 2 before any work."""
    from esorl import OutputError

    with contextlib.ExitStack() as stack:
        if os.geteuid() == 0:
            m = stack.enter_context(fe.tmpfs(2048))
        else:
            m = tmp_path / "ro"
            m.mkdir()
        d = m / "o"
        short_run.save(d, source=fe.EX1, figures=True)
        before = {p.name: p.read_bytes() for p in d.iterdir()}
        if os.geteuid() == 0:
            fe.remount_read_only(m)
        else:
            d.chmod(0o555)
            stack.callback(d.chmod, 0o755)
        with pytest.raises(OutputError, match="could not be written|expected a folder esorl"):
            short_run.save(d, source=fe.EX1, figures=True)
        assert {p.name: p.read_bytes() for p in d.iterdir()} == before
        for out in (d, m / "new"):
            r = fe.esorl_cli(["run", str(fe.EX1), "--t-final", "0.05", "--out", str(out)])
            text = " ".join((r.stdout + r.stderr).split())
            assert r.returncode == 2 and fe.clean_exit(r), text[-2000:]
            assert f"--out: got '{out}'; expected a directory esorl can create and write" in text


def test_two_writers_of_one_folder_cannot_interleave(tmp_path):
    """Processes that write one output folder at the same instant: one writes, the others are
    refused naming the folder and the writer; the folder holds one writer's files only. Then two
    ``esorl run`` on one --out: one runs, the other exits 2."""
    for trial in range(3):
        d = tmp_path / f"o{trial}"
        said, consistent = fe.concurrent_writers(d, n=3)
        assert sorted(s.split()[0] for s in said) == ["refused", "refused", "wrote"], said
        assert all("another esorl process (pid" in s for s in said if s.startswith("refused"))
        assert consistent
        assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]
    out = tmp_path / "cli"
    args = ["run", str(fe.EX1), "--t-final", "0.05", "--no-figures", "--out", str(out)]
    code = "import sys, esorl_cli; sys.argv = ['esorl', *sys.argv[1:]]; esorl_cli.main()"
    procs = [subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]  # fmt: skip
    results = [(p.wait(timeout=600), p.stdout.read()) for p in procs]  # type: ignore[union-attr]
    codes = sorted(c for c, _ in results)
    assert codes[0] in (0, 1) and codes[1] == 2, results
    refused = next(" ".join(o.split()) for c, o in results if c == 2)
    assert "another esorl process (pid" in refused and "Traceback" not in refused
    assert fe.judge_folder(out) == ([], False)


def test_a_tampered_cache_entry_runs_nothing(tmp_path):
    """Every expression-cache and export-cache entry replaced by one whose code would create a
    canary (its old checksum recomputed, or an HMAC made with another key), or by garbage: the
    next ``esorl run`` runs none of it (no canary), warns once, gives the run's exit code and
    rewrites the entries. A cache folder others can write to is not used (one warning)."""
    from esorl._base import signing

    cache, canary = tmp_path / "cache", tmp_path / "CANARY"
    env = {"ESORL_CACHE_DIR": str(cache), "ESORL_CACHE_KEY": str(tmp_path / "key")}
    args = ["run", str(fe.EX1), "--t-final", "0.05", "--no-figures"]
    first = fe.esorl_cli([*args, "--out", str(tmp_path / "o0")], env=env)
    assert first.returncode in (0, 1), first.stdout + first.stderr
    for i, kind in enumerate(fe.TAMPER_KINDS, start=1):
        assert fe.tamper(cache, kind, canary) > 0, kind
        r = fe.esorl_cli([*args, "--out", str(tmp_path / f"o{i}")], env=env)
        text = r.stdout + r.stderr
        assert not canary.exists(), kind
        assert r.returncode == first.returncode and fe.clean_exit(r), text[-2000:]
        assert "ignoring" in text, text[-2000:]
    os.environ[signing.KEY_ENV], saved = env["ESORL_CACHE_KEY"], os.environ.get(signing.KEY_ENV)
    try:  # the entries were rewritten: each verifies with the user's key again
        signing._load_key.cache_clear()
        for path in (cache / "export" / "expressions").glob("*.json"):
            entry = json.loads(path.read_text())
            body = json.dumps(entry["functions"], sort_keys=True).encode()
            key = entry["key"].encode()
            assert signing.verify(entry["hmac"], b"ESORL-EXPRESSIONS-ENTRY-2\n", key, body)
    finally:
        signing._load_key.cache_clear()
        if saved is None:
            os.environ.pop(signing.KEY_ENV)
        else:
            os.environ[signing.KEY_ENV] = saved
    cache.chmod(0o777)
    r = fe.esorl_cli([*args, "--out", str(tmp_path / "o9")], env=env)
    text = " ".join((r.stdout + r.stderr).split())
    assert r.returncode == first.returncode and "is not used: others can write to it" in text


MISSING = {
    # blocked module: (command, the pip line the message must give)
    "pandas": (["sweep", str(fe.EX1), "--vary", "learning.lambda_v2=1,5"], "esorl[table]"),
    "rejax": (["compare", str(fe.EX1), "--peers", "rl"], "esorl[rl]"),
    "do_mpc": (["compare", str(fe.EX1), "--peers", "mpc"], "esorl[mpc]"),
    "ray": (["sweep", str(fe.EX1), "--vary", "learning.lambda_v2=1,5", "--backend", "ray"],
            "esorl[ray]"),
}  # fmt: skip


@pytest.mark.parametrize("module", list(MISSING))
def test_a_missing_extra_is_named_with_its_pip_line_before_any_work(module, tmp_path):
    """An optional package made unimportable in the process: exit 2, one line naming the extra
    and ``pip install 'esorl[...]'``, before the command runs anything (nothing written)."""
    cmd, extra = MISSING[module]
    out = tmp_path / "out"
    r = fe.esorl_cli([*cmd, "--out", str(out)], blocked=(module,))
    text = " ".join((r.stdout + r.stderr).split())
    assert r.returncode == 2 and fe.clean_exit(r), text[-2000:]
    assert "missing optional part: " in text and f"pip install '{extra}'" in text, text
    assert not (out / "summary.json").exists() and not (out / "sweep.csv").exists()
