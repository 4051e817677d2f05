"""What ``esorl check`` costs, and the share of the fit certificate (issue 25, item 7).

    python benchmarks/bench_check.py [FILE ...] [--against SRC] [--repeats N] [--phases]
        (default files: Example 1 and zoo/n4_nonlinear; N = 5 warm runs of each tree)

``--phases``: instead, N fresh processes per tree (interleaved) with the phases of a warm check
timed: ``import esorl._cli.app``, ``load_experiment``, the three check functions, the time in
``CachedJit._resolve`` (the compiled programs loaded), and whether ``scipy.stats``,
``scipy.optimize`` and ``matplotlib`` were imported.

Each file is checked in fresh processes (``esorl check FILE``, the compile and export caches as
the command uses them): once to fill the caches, then ``REPEATS`` times warm; and, in one process
per file, the parts timed separately: loading, ``check_experiment`` (A3, A4, E, eq. (47),
admissibility), ``learning_checks`` (rates, equilibria, the law's start) and ``fit_checks`` (the
basis fit of :mod:`esorl._experiments.fit`), each warm (second call), with its ratio to the whole.
Targets of issue 25: at most 3 s (Example 1) and 10 s (n4_nonlinear), warm, quiet machine.

``--against SRC`` also runs the command of another source tree (its ``src`` folder, e.g. ``git
archive main src | tar -x -C /tmp/old``, then ``--against /tmp/old/src``: put first on
``PYTHONPATH``), its runs interleaved with this tree's, and prints the ratio of the medians.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "examples/example1.toml", ROOT / "examples/zoo/n4_nonlinear.toml"]
REPEATS = 5
ESORL = str(Path(sys.executable).with_name("esorl"))

PARTS = """
import json, sys, time
from esorl._base.runtime import enable_compile_cache
enable_compile_cache()
import esorl
from esorl._experiments.checks import check_experiment
from esorl._experiments.diagnostics import learning_checks
from esorl._experiments.fit import fit_checks
t = time.perf_counter()
exp = esorl.load_experiment(sys.argv[1])
out = {"load": time.perf_counter() - t}
for name, f in (("check_experiment", check_experiment), ("learning_checks", learning_checks),
                ("fit_checks", fit_checks)):
    f(exp)  # warm: the second call is timed
    t = time.perf_counter(); f(exp); out[name] = time.perf_counter() - t
print(json.dumps(out))
"""


PHASES = """import os, sys, time
os.environ.setdefault("EQX_ON_ERROR", "nan")
T0 = time.perf_counter()
import esorl._cli.app  # noqa
T1 = time.perf_counter()
from esorl._base.runtime import enable_compile_cache
enable_compile_cache()
from esorl._base import export_cache as ec
acc = {"n": 0, "t": 0.0}
orig = ec.CachedJit._resolve
def _resolve(self, args, compile_now):
    t = time.perf_counter(); r = orig(self, args, compile_now); dt = time.perf_counter() - t
    if dt > 0.003: acc["n"] += 1; acc["t"] += dt
    return r
ec.CachedJit._resolve = _resolve
from esorl._config.load import load_experiment
t = time.perf_counter(); exp = load_experiment(sys.argv[1])
out = {"import": T1 - T0, "load": time.perf_counter() - t}
from esorl._experiments.checks import check_experiment
from esorl._experiments.diagnostics import learning_checks
from esorl._experiments.fit import fit_checks
for name, f in (("check_experiment", check_experiment), ("learning_checks", learning_checks),
                ("fit_checks", fit_checks)):
    t = time.perf_counter(); f(exp); out[name] = time.perf_counter() - t
out["programs_loaded"] = acc["t"]
out["total"] = time.perf_counter() - T0
print(" ".join(f"{k}={v:.2f}" for k, v in out.items()), f"n_programs={acc['n']}",
      *[m in sys.modules for m in ("scipy.stats", "scipy.optimize", "matplotlib")])
"""


def _env(src: str | None) -> dict[str, str]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _phases(files: list[Path], trees: list[str | None], repeats: int) -> None:
    for f in files:
        for src in trees:
            _wall(f, src)  # fill the caches
        for _ in range(repeats):
            for src in trees:
                r = subprocess.run([sys.executable, "-c", PHASES, str(f)], capture_output=True,
                                   text=True, check=True, env=_env(src))  # fmt: skip
                print(f"{f.name} {src or 'this tree'}: {r.stdout.strip()} "
                      f"(load {os.getloadavg()[0]:.1f})")  # fmt: skip


def _wall(f: Path, src: str | None) -> float:
    """Seconds of one ``esorl check f`` in a fresh process (``src``: that tree's esorl)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t = time.perf_counter()
    subprocess.run([ESORL, "check", str(f)], capture_output=True, check=False, env=env)
    return time.perf_counter() - t


def main() -> None:
    argv = sys.argv[1:]
    against, repeats = None, REPEATS
    if "--repeats" in argv:
        i = argv.index("--repeats")
        repeats = int(argv[i + 1])
        del argv[i : i + 2]
    if "--against" in argv:
        i = argv.index("--against")
        against = argv[i + 1]
        del argv[i : i + 2]
    phases = "--phases" in argv
    if phases:
        argv.remove("--phases")
    files = [Path(a) for a in argv] or FILES
    if phases:
        _phases(files, [None] + ([against] if against else []), repeats)
        return
    for f in files:
        trees = [None] + ([against] if against else [])
        for src in trees:
            _wall(f, src)  # fill the caches
        walls: dict[str | None, list[float]] = {src: [] for src in trees}
        for _ in range(repeats):
            for src in trees:  # interleaved
                walls[src].append(_wall(f, src))
        load = os.getloadavg()[0]
        if against:
            old, new = statistics.median(walls[against]), statistics.median(walls[None])
            runs = "; ".join(" ".join(f"{w:.2f}" for w in walls[src]) for src in (against, None))
            print(f"{f.name}: esorl check warm median {old:.2f} s ({against}) -> {new:.2f} s "
                  f"(this tree), {old / new:.2f}x (runs: {runs}; load {load:.1f})")  # fmt: skip
        res = subprocess.run(
            [sys.executable, "-c", PARTS, str(f)],
            capture_output=True, text=True, check=True, env={**os.environ, "EQX_ON_ERROR": "nan"},
        )  # fmt: skip
        parts = json.loads(res.stdout.strip().splitlines()[-1])
        total = sum(parts.values())
        shares = ", ".join(f"{k} {v:.2f} s ({v / total:.0%})" for k, v in parts.items())
        print(f"{f.name}: esorl check warm median {statistics.median(walls[None]):.2f} s "
              f"(of {repeats}); in one process, warm: {shares}")  # fmt: skip


if __name__ == "__main__":
    main()
