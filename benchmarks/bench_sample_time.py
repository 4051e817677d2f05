"""The largest sample time h at which the sampled loop's ultimate bound stays within 2x of the
continuous loop's, for the held ESO and the discrete ESO (issue 14), on Examples 1 and 2.

Run ``python benchmarks/bench_sample_time.py [--t-final 10] [--examples 1,2]`` (tens of minutes on
the 2-core VM: one compile per example, observer and sub-step count, then one sampled run per h).
The ultimate bound is max_i |x_i| over the last 10 % of the horizon (as in ``esorl compare``);
``inf`` when the run stopped (left the divergence bound). h is swept on a grid in units of the
observer's time constant ε (ω_o h = h/ε for E's poles at -1): the "largest h" is the largest grid
value up to which every h gives a bound within 2x, so it is exact to the grid's factor.

Prints a markdown table (and, with ``--write``, appends it to ``benchmarks/results.md``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

import esorl
from esorl import LoopOptions, load_experiment, simulate_sampled

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: h/ε values swept (ω_o h for poles at -1).
RATIOS = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


def ultimate_bound(t: np.ndarray, x: np.ndarray, t_final: float, t_end: float) -> float:
    if t_end < t_final - 1e-9:
        return math.inf
    last = t >= 0.9 * t_final
    return float(np.abs(x[last]).max())


#: RK4 sub-steps per sample of the discrete scheme (they integrate only the learning laws, with x̂
#: held, so they need not follow ε; one count for every h means one compilation). The held scheme
#: uses the default max(4, ⌈5 h/ε⌉) (the ESO inside the sample needs it).
DISCRETE_SUBSTEPS = 10


def sampled_bound(exp, h: float, observer: str, t_final: float) -> tuple[float, float, str]:
    t0 = time.perf_counter()
    sub = DISCRETE_SUBSTEPS if observer == "discrete" else None
    r = simulate_sampled(
        exp.plant, exp.controller, exp.x0, exp.z0, h, t_final, state0=exp.state0,
        loop=LoopOptions(substeps=sub, observer=observer),
    )  # fmt: skip
    wall = time.perf_counter() - t0
    b = ultimate_bound(np.asarray(r.series["t"]), np.asarray(r.series["x"]), t_final, r.t_end)
    return b, wall, r.status


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--examples", default="1,2")
    ap.add_argument("--ratios", default=",".join(map(str, RATIOS)))
    ap.add_argument("--observers", default="held,discrete")
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    ratios = [float(r) for r in a.ratios.split(",")]
    lines = [
        f"### Sample time: held vs discrete ESO (t_final = {a.t_final:g} s)",
        "",
        "| example | ε | continuous bound | observer | h/ε: bound (×continuous) | largest h "
        "within 2x |",
        "|---|---|---|---|---|---|",
    ]
    for ex in a.examples.split(","):
        exp = load_experiment(ROOT / "examples" / f"example{ex}.toml")
        eps = float(exp.controller.eso.eps)
        rc = esorl.run(exp, t_final=a.t_final)
        bc = ultimate_bound(
            np.asarray(rc.series["t"]), np.asarray(rc.series["x"]), a.t_final, rc.t_end
        )
        print(f"example {ex}: continuous bound {bc:.4g} ({rc.status})", flush=True)
        for obs in a.observers.split(","):
            cells, best, broken = [], None, False
            for q in ratios:
                h = q * eps
                if abs(round(a.t_final / h) * h - a.t_final) > 1e-9 * a.t_final:
                    continue
                b, wall, st = sampled_bound(exp, h, obs, a.t_final)
                print(f"  {obs:8s} h = {h:.3g} (h/ε = {q:g}): bound {b:.4g} = {b / bc:.3g}x "
                      f"continuous, {wall:.1f} s, {st}", flush=True)  # fmt: skip
                cells.append(f"{q:g}: {b:.3g} ({b / bc:.2g}x)")
                if not broken and b <= 2.0 * bc:
                    best = h
                elif broken:
                    break  # two points past the limit: enough
                else:
                    broken = True
            lines.append(
                f"| {ex} | {eps:g} | {bc:.3g} | {obs} | {'; '.join(cells)} | "
                + ("none on the grid" if best is None else f"{best:.3g} s (h/ε = {best / eps:g})")
                + " |"
            )
    text = "\n".join(lines)
    print()
    print(text)
    if a.write:
        with open(HERE / "results.md", "a", encoding="utf-8") as f:
            f.write("\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
