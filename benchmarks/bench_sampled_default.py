"""What a user gets with only a sample time (issue 27): Example 1 run as a sampled loop with the
defaults (``esorl run FILE --sample-time H``, i.e. ``esorl.run_sampled(exp, sample_time=H)``: the
discrete ESO, sub-steps from h) against the continuous loop (``esorl run FILE``), and the held
ESO for comparison.

Run ``python benchmarks/bench_sampled_default.py [--t-final 20] [--observers discrete,held]
[--h 0.001,0.01,0.05,...]``. Printed per h and scheme: the status, J = ∫ Q(x) + R u² dt of the
applied u, J / J_continuous, the ultimate bound max|x| over the last 10 %, and whether the run
holds (status "ok" and J within 2 % of the continuous loop's); then the largest h on the grid up to
which every h holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

import esorl
from esorl._core.discrete_observer import sample_ratio

ROOT = Path(__file__).resolve().parents[1]
H_GRID = (0.001, 0.002, 0.005, 0.01, 0.02, 0.025, 0.04, 0.05, 0.08, 0.1, 0.125, 0.16, 0.2, 0.25)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--file", default=str(ROOT / "examples" / "example1.toml"))
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--observers", default="discrete,held")
    ap.add_argument("--h", default=",".join(map(str, H_GRID)))
    a = ap.parse_args(argv)
    exp = esorl.load_experiment(a.file)
    rc = esorl.run(exp, t_final=a.t_final)
    Jc = float(rc.summary()["J"])
    print(f"{Path(a.file).stem}, T = {a.t_final:g} s: continuous J = {Jc:.5g} ({rc.status})")
    print("| observer | h (ms) | ω_o h | status | J | J / J_cont | max|x| last 10 % | holds |")
    print("|---|---|---|---|---|---|---|---|")
    for obs in a.observers.split(","):
        best, broken = None, False
        e = dataclasses.replace(exp, loop=dataclasses.replace(exp.loop, observer=obs))
        for h in (float(v) for v in a.h.split(",")):
            t0 = time.perf_counter()
            r = esorl.run_sampled(e, sample_time=h, t_final=a.t_final)
            s = r.summary()
            J = float(s["J"])
            holds = r.status == "ok" and abs(J / Jc - 1.0) <= 0.02
            if holds and not broken:
                best = h
            broken = broken or not holds
            ub = float(np.max(s["x_absmax_last_10pct"]))
            print(
                f"| {obs} | {h * 1e3:g} | {sample_ratio(exp.controller.eso, h):.3g} | "
                f"{r.status} | {J:.5g} | "
                f"{J / Jc:.4f} | {ub:.3g} | {'yes' if holds else 'no'} |"
                f"  <!-- {time.perf_counter() - t0:.0f} s -->",
                flush=True,
            )
        print(f"\n{obs}: largest h holding (every h up to it): "
              f"{'none' if best is None else f'{best * 1e3:g} ms'}\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
