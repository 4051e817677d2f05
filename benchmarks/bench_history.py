"""Grid vs history stack vs redrawn random points at equal N (issue 14 item 3c, issue 15 item 1).

Does the paper's "simulation of experience" on a grid chosen offline (Fig. 2b) beat concurrent
learning with a recorded history stack (Fig. 2a) at the same number of points N? And random
points redrawn every T_d? Each row runs the same experiment (same ESO, laws, gains, nominal-model
extrapolation of eq. (49)); only the data points differ:

* ``grid``: the experiment's grid (Example 1: 5x5, N = 25; Example 2: 5x5x5, N = 125);
* ``history svd`` / ``history fifo``: N states x̄ recorded every T_r (Chowdhary's rule / FIFO);
* ``random T_d``: N uniform points over the box, redrawn every T_d (seed 0).

Columns: t_1pct (the time after which max|Θc - Θ*| stays within 1 % of max|Θ*|; Example 1:
Θ* = [1.5, 2, 1] analytic, Example 2: SciPy's CARE), the final relative error, the ultimate bound
max|x| over the last 10 % of the horizon, A4 (eq. (30)) at a few times and its smallest value after
the stack is full, and the wall time (noisy on the shared VM: not a result).

    python benchmarks/bench_history.py                      # Examples 1 and 2, 20 s
    python benchmarks/bench_history.py --examples example1 --t-final 20 --law pi
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numpy as np

import esorl
from esorl import load_experiment

ROOT = Path(__file__).resolve().parents[1]


def _a4_at(t: np.ndarray, a4: np.ndarray, s: float) -> float:
    return float(a4[int(np.argmin(np.abs(t - s)))])


def rows_for(
    name: str, T: float, record: float, redraw: float, law: str, x0: list[float] | None = None
) -> list[dict]:
    path = ROOT / "examples" / f"{name}.toml"
    base = load_experiment(path)
    cfg0 = copy.deepcopy(base.config)
    cfg0["simulation"]["t_final"] = T
    if x0 is not None:
        cfg0["initial"]["x"] = x0
    if law != "paper":
        cfg0["learning"]["law"] = law
    N = int(base.controller.learner.points.shape[0])
    box = np.asarray(base.set_box).tolist()
    variants = {
        "grid": cfg0["learning"]["grid"],
        f"history svd, T_r = {record:g} s": {
            "kind": "history", "box": box, "points": N, "record": record, "rule": "svd",
        },
        f"history fifo, T_r = {record:g} s": {
            "kind": "history", "box": box, "points": N, "record": record, "rule": "fifo",
        },
        f"random, T_d = {redraw:g} s": {
            "kind": "random", "box": box, "points": N, "seed": 0, "redraw": redraw,
        },
    }  # fmt: skip
    out = []
    for label, grid in variants.items():
        cfg = copy.deepcopy(cfg0)
        cfg["learning"]["grid"] = grid
        exp = load_experiment(cfg)
        t0 = time.perf_counter()
        r = esorl.run(exp)
        wall = time.perf_counter() - t0
        s = r.summary()
        t, a4 = r.t, r.a4
        full = (N - 1) * record if label.startswith("history") else 0.0
        sel = t >= full
        out.append(
            {
                "example": name if x0 is None else f"{name}, x(0) = {x0}", "law": law,
                "points": label, "N": N, "status": r.status,
                "t_1pct": s["t_converged_1pct"], "err_rel": s["theta_err_rel"],
                "bound": max(s["x_absmax_last_10pct"]),
                "a4_t1": _a4_at(t, a4, 1.0), "a4_t5": _a4_at(t, a4, 5.0),
                "a4_end": float(a4[-1]),
                "a4_min_after_full": float(a4[sel].min()) if sel.any() else None,
                "wall_s": wall, "meta": {k: v for k, v in r.meta.items() if "stack" in k
                                         or k.startswith("a4_")},
            }
        )  # fmt: skip
        print(out[-1], flush=True)
    return out


def _fmt(v: object) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def markdown(rows: list[dict]) -> str:
    cols = ("example", "law", "points", "N", "t_1pct", "err_rel", "bound", "a4_t1", "a4_t5",
            "a4_end", "a4_min_after_full", "wall_s")  # fmt: skip
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=["example1", "example2"])
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--record", type=float, default=0.1, help="T_r of the history stack (s)")
    ap.add_argument("--redraw", type=float, default=1.0, help="T_d of the random points (s)")
    ap.add_argument("--law", default="paper", choices=["paper", "pi"])
    ap.add_argument("--x0", type=float, nargs="+", default=None, help="override x(0)")
    a = ap.parse_args()
    rows = []
    for name in a.examples:
        rows += rows_for(name, a.t_final, a.record, a.redraw, a.law, a.x0)
    print()
    print(markdown(rows))


if __name__ == "__main__":
    main()
