"""The figures of ``esorl run`` (issue 29 item 5): what they cost, against the code before.

``python benchmarks/bench_figures.py [--repeats K]`` (about ten minutes on the loaded 2-core VM):

1. **In one process**, the five PNG files of Example 1's run drawn and written by today's
   :func:`esorl._loops.plots.run_figures` and by the figure code of commit 36a12fe (pyplot,
   ``tight_layout``, math text; its file read with ``git show``, row skipped without git),
   interleaved, ``K`` repeats each after one warm-up of each: median wall clock and CPU time.
2. **In fresh processes**, the first figures of a process (what ``esorl run`` pays: matplotlib's
   import and first text layout included), old and new interleaved; and the new path split into
   its parts (the import, the first text layout, the five figures).
3. **The command**, ``esorl run examples/example1.toml`` with its figures and with
   ``--no-figures``, fresh processes interleaved, the compile caches warm (one run of each
   first): the figures' share of the command (today it imports matplotlib on a thread while the
   run computes, :func:`esorl._loops.drawing.preload`).

Ratios are against the old code (1, 2) and the ``--no-figures`` run (3) in the same script; the
machine's load is printed with them (:func:`_report.machine`).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOML = ROOT / "examples" / "example1.toml"
OLD_COMMIT = "36a12fe"
ESORL = str(Path(sys.executable).with_name("esorl"))


def old_plots() -> ModuleType | None:
    """The figure module of :data:`OLD_COMMIT`, loaded from git (None without git)."""
    try:
        show = ["git", "show", f"{OLD_COMMIT}:src/esorl/_loops/plots.py"]
        src = subprocess.run(show, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "old_plots.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("old_plots", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def draw(mod: Any, result: Any, out: Path) -> None:
    """Every figure of ``mod`` (old or new) for ``result``, saved as PNG files in ``out``."""
    mod.run_figures(result, out)


def result_dir() -> Path:
    """A folder holding Example 1's series.npz and summary.json (one ``esorl run``)."""
    d = Path(tempfile.mkdtemp()) / "run"
    subprocess.run([ESORL, "run", str(TOML), "--out", str(d), "--no-figures"], check=True,
                   capture_output=True)  # fmt: skip
    return d


def timed(fn: Any) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def in_process(run: Path, repeats: int) -> list[str]:
    from esorl import SimulationResult
    from esorl._loops import plots

    result = SimulationResult.load(run)
    old = old_plots()
    makers = {"new": plots} | ({"old (36a12fe)": old} if old is not None else {})
    out = Path(tempfile.mkdtemp())
    for mod in makers.values():
        draw(mod, result, out)  # warm-up: imports, font cache, math text parser
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in makers}
    for _ in range(repeats):
        for name, mod in makers.items():
            times[name].append(timed(lambda mod=mod: draw(mod, result, out)))
    return rows("five figures, warm process", times, "old (36a12fe)")


CHILD = """
import sys, time
import esorl
from esorl import SimulationResult
r = SimulationResult.load(sys.argv[1])
mod = sys.argv[2]
w, c = time.perf_counter(), time.process_time()
if mod == "new":
    from esorl._loops import plots as m
else:
    import importlib.util
    spec = importlib.util.spec_from_file_location("old_plots", mod)
    m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
m.run_figures(r, sys.argv[3])
print(time.perf_counter() - w, time.process_time() - c)
"""

#: The new path in a fresh process, in its three parts: matplotlib's import and the first text
#: layout (both on the preload thread in ``esorl run``), then the five figures.
SPLIT = """
import sys, time
import esorl
from esorl import SimulationResult
from esorl._loops import drawing
r = SimulationResult.load(sys.argv[1])
c0 = time.process_time()
drawing._canvas()
c1 = time.process_time()
drawing._warm()
c2 = time.process_time()
from esorl._loops import plots
plots.run_figures(r, sys.argv[2])
print(c1 - c0, c2 - c1, time.process_time() - c2)
"""


def fresh(run: Path, repeats: int) -> list[str]:
    old = old_plots()
    mods = {"new": "new"} | ({"old (36a12fe)": str(old.__file__)} if old is not None else {})
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in mods}
    out_dir = tempfile.mkdtemp()
    for _ in range(repeats):
        for name, mod in mods.items():
            res = subprocess.run([sys.executable, "-c", CHILD, str(run), mod, out_dir], check=True,
                                 capture_output=True, text=True)  # fmt: skip
            w, c = map(float, res.stdout.split())
            times[name].append((w, c))
    out = rows("five figures, fresh process (matplotlib import included)", times, "old (36a12fe)")
    parts: list[list[float]] = [[], [], []]
    for _ in range(repeats):
        res = subprocess.run([sys.executable, "-c", SPLIT, str(run), out_dir], check=True,
                             capture_output=True, text=True)  # fmt: skip
        for k, v in enumerate(map(float, res.stdout.split())):
            parts[k].append(v)
    names = ("matplotlib's import", "the first text layout", "the five figures")
    out += ["", "| new, fresh process, CPU s (median) | |", "|---|---|"]
    out += [f"| {n} | {statistics.median(v):.3f} |" for n, v in zip(names, parts, strict=True)]
    return out


def command(repeats: int) -> list[str]:
    variants = {"esorl run (figures)": [], "esorl run --no-figures": ["--no-figures"]}
    out = tempfile.mkdtemp()
    for extra in variants.values():  # warm the caches
        subprocess.run([ESORL, "run", str(TOML), "--out", out, *extra], capture_output=True)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, extra in variants.items():
            t0 = os.times()
            w = time.perf_counter()
            subprocess.run([ESORL, "run", str(TOML), "--out", out, *extra], check=True,
                           capture_output=True)  # fmt: skip
            w = time.perf_counter() - w
            t1 = os.times()
            cpu = (t1.children_user - t0.children_user) + (t1.children_system - t0.children_system)
            times[name].append((w, cpu))
    return rows("`esorl run examples/example1.toml`, warm caches", times, "esorl run --no-figures")


def rows(title: str, times: dict[str, list[tuple[float, float]]], base: str) -> list[str]:
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
           for k, v in times.items()}  # fmt: skip
    out = [f"| {title} | wall (s, median) | CPU (s, median) | wall / {base} |", "|---|---|---|---|"]
    for k, (w, c) in med.items():
        ratio = f"{w / med[base][0]:.2f}" if base in med else "—"
        out.append(f"| {k} | {w:.3f} | {c:.3f} | {ratio} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-write", action="store_true", help="print only (no results.md)")
    args = ap.parse_args()
    run = result_dir()
    lines: list[str] = []
    for part in (in_process(run, args.repeats), fresh(run, args.repeats), command(args.repeats)):
        lines += ["", *part]
    sys.path.insert(0, str(HERE))
    from _report import git_rev, machine, write_section

    text = "\n".join(
        [f"## The figures of `esorl run` (issue 29 item 5; `python benchmarks/bench_figures.py"
         f" --repeats {args.repeats}`, {git_rev()})", "", machine(), *lines]
    )  # fmt: skip
    print(text)
    if not args.no_write:
        write_section("bench_figures", text)


if __name__ == "__main__":
    main()
