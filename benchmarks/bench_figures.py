"""The figures of ``esorl run`` (issue 29 item 5): what they cost, against another source tree.

``python benchmarks/bench_figures.py --against SRC [--repeats K]`` (SRC: another tree's ``src``
folder, e.g. ``git archive 0a1dbb5 src | tar -x -C /tmp/base`` and ``--against /tmp/base/src``;
about ten minutes on the loaded 2-core VM):

1. **Warm, in one process**: the five PNG files of Example 1's run drawn and written by
   :func:`esorl._loops.plots.run_figures` in a process that has run nothing else, after one
   warm-up (matplotlib imported, fonts loaded): this tree and SRC in fresh processes taken in
   turn, ``K`` rounds of 3 renders each; the median of all renders, wall clock and CPU time.
2. **The command**, ``esorl run examples/example1.toml`` with its figures and with
   ``--no-figures``, for this tree (its figures with the figure helper, ``ESORL_FIGURE_HELPER=1``,
   and without, ``=0``) and SRC (run with ``PYTHONPATH=SRC``), all five in turn,
   ``K`` rounds, the compile caches warm (one run of each first): medians of the wall clock and
   of the CPU time of the command's processes (its figure helper included). The figures' cost
   is the difference of the two rows of a tree.

Ratios are against SRC's row in the same script; the machine's load is printed with them
(:func:`_report.machine`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOML = ROOT / "examples" / "example1.toml"
ESORL = str(Path(sys.executable).with_name("esorl"))
#: Renders timed in each fresh process of part 1 (after its warm-up).
RENDERS = 3


def env_for(src: str | None, helper: str | None = None) -> dict[str, str]:
    """The environment of a child running ``src``'s esorl (this tree's for None), with
    ``ESORL_FIGURE_HELPER=helper`` when given."""
    env = dict(os.environ)
    env.pop("ESORL_FIGURE_HELPER", None)
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    if helper is not None:
        env["ESORL_FIGURE_HELPER"] = helper
    return env


def result_dir() -> Path:
    """A folder holding Example 1's series.npz and summary.json (one ``esorl run``)."""
    d = Path(tempfile.mkdtemp()) / "run"
    subprocess.run([ESORL, "run", str(TOML), "--out", str(d), "--no-figures"], check=True,
                   capture_output=True)  # fmt: skip
    return d


CHILD = f"""
import sys, time
from esorl import SimulationResult
from esorl._loops import plots
r = SimulationResult.load(sys.argv[1])
plots.run_figures(r, sys.argv[2])  # warm-up: the import, the font, the first text layout
for _ in range({RENDERS}):
    w, c = time.perf_counter(), time.process_time()
    plots.run_figures(r, sys.argv[2])
    print(time.perf_counter() - w, time.process_time() - c)
"""


def in_process(run: Path, trees: dict[str, str | None], repeats: int) -> list[str]:
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in trees}
    out = tempfile.mkdtemp()
    for _ in range(repeats):
        for name, src in trees.items():
            res = subprocess.run([sys.executable, "-c", CHILD, str(run), out], check=True,
                                 capture_output=True, text=True, env=env_for(src))  # fmt: skip
            for row in res.stdout.split("\n"):
                if row.strip():
                    w, c = map(float, row.split())
                    times[name].append((w, c))
    base = next(reversed(trees))
    return rows("five figures, warm process (`run_figures`)", times, base)


def command(trees: dict[str, str | None], repeats: int) -> list[str]:
    this, base = trees.items()
    variants = {
        f"{this[0]}, figure helper (ESORL_FIGURE_HELPER=1): esorl run": (this[1], [], "1"),
        f"{this[0]}, no helper (ESORL_FIGURE_HELPER=0): esorl run": (this[1], [], "0"),
        f"{this[0]}: esorl run --no-figures": (this[1], ["--no-figures"], None),
        f"{base[0]}: esorl run": (base[1], [], None),
        f"{base[0]}: esorl run --no-figures": (base[1], ["--no-figures"], None),
    }
    out = tempfile.mkdtemp()
    for src, extra, helper in variants.values():  # warm the caches
        subprocess.run([ESORL, "run", str(TOML), "--out", out, *extra], capture_output=True,
                       env=env_for(src, helper))  # fmt: skip
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, (src, extra, helper) in variants.items():
            t0 = os.times()
            w = time.perf_counter()
            subprocess.run([ESORL, "run", str(TOML), "--out", out, *extra], check=True,
                           capture_output=True, env=env_for(src, helper))  # fmt: skip
            w = time.perf_counter() - w
            t1 = os.times()
            cpu = (t1.children_user - t0.children_user) + (t1.children_system - t0.children_system)
            times[name].append((w, cpu))
    base = list(variants)[-1]
    out_rows = rows("`esorl run examples/example1.toml`, warm caches", times, base)
    med = {k: statistics.median(w for w, _ in v) for k, v in times.items()}
    names = list(variants)
    for with_, without in ((0, 2), (1, 2), (3, 4)):
        tree = names[with_].split(":")[0]
        out_rows.append(f"| {tree}: the figures' cost (with − without) | "
                        f"{med[names[with_]] - med[names[without]]:.3f} | | |")  # fmt: skip
    return out_rows


def rows(title: str, times: dict[str, list[tuple[float, float]]], base: str) -> list[str]:
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
           for k, v in times.items()}  # fmt: skip
    n = min(len(v) for v in times.values())
    out = [f"| {title} (n = {n} each) | wall (s, median) | CPU (s, median) | wall / {base} |",
           "|---|---|---|---|"]  # fmt: skip
    for k, (w, c) in med.items():
        out.append(f"| {k} | {w:.3f} | {c:.3f} | {w / med[base][0]:.2f} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="another tree's src folder (the baseline)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-write", action="store_true", help="print only (no results.md)")
    ap.add_argument("--only", choices=("figures", "command"), help="one part only")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from _report import git_rev, machine, write_section

    trees: dict[str, str | None] = {"this tree": None, f"`{args.against}`": args.against}
    lines: list[str] = [machine()]
    if args.only != "command":
        lines += ["", *in_process(result_dir(), trees, args.repeats)]
    if args.only != "figures":
        lines += ["", *command(trees, args.repeats)]
    lines += ["", machine()]
    text = "\n".join(
        [f"## The figures of `esorl run` (issue 29 item 5; `python benchmarks/bench_figures.py"
         f" --against {args.against} --repeats {args.repeats}`, {git_rev()})", "", *lines]
    )  # fmt: skip
    print(text)
    if not args.no_write:
        write_section("bench_figures", text)


if __name__ == "__main__":
    main()
