"""The NMPC peer of ``esorl compare`` (do-mpc) on Example 1: J, ultimate bound, wall time per step.

Run from the repository root (needs ``esorl[mpc]``)::

    python benchmarks/bench_peers.py [--t-final 20] [--horizons 1 2] [--rounds 2]

For each horizon: the NMPC closed loop on the disturbed plant (h = 50 ms, CARE terminal cost) with
its J, ultimate bound (max |x_i| over the last 10 %) and the wall time of each ``make_step``; in the
same process, interleaved, the wall time of ``esorl.Controller.step(y, 0.05)`` (after its compile)
on the same machine, so that the ratio is meaningful on a loaded VM.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import esorl
from esorl._studies.compare import metrics
from esorl._studies.peers_mpc import MpcOptions, make_mpc, run_mpc

ROOT = Path(__file__).resolve().parents[1]


def controller_ms(path: Path, steps: int, h: float) -> np.ndarray:
    ctrl = esorl.Controller.from_toml(path)
    ctrl.step(1.5, h)  # compile
    out = []
    y = 1.5
    for _ in range(steps):
        t0 = time.perf_counter()
        u = ctrl.step(y, h)
        out.append(time.perf_counter() - t0)
        y = 0.98 * y + 1e-3 * u
    return np.asarray(out) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--toml", default=str(ROOT / "examples" / "example1.toml"))
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--horizons", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    exp = esorl.load_experiment(args.toml)
    band = 0.02 * float(np.abs(exp.x0).max())
    mpcs = {H: make_mpc(exp, MpcOptions(horizon=H)) for H in args.horizons}
    print("| horizon | J | bound | NMPC ms/step (median, p90) | Controller ms/step | status |")
    print("|---|---|---|---|---|---|")
    for _ in range(args.rounds):
        for H, mpc in mpcs.items():
            r = run_mpc(exp, MpcOptions(horizon=H), t_final=args.t_final, mpc=mpc)
            m = metrics(r.series, band, None, False)
            w = r.step_wall_s * 1e3
            c = controller_ms(Path(args.toml), len(w), 0.05)
            print(
                f"| {H:g} s | {m['J']:.4g} | {m['ultimate_bound']:.3g} | "
                f"{np.median(w):.3g}, {np.percentile(w, 90):.3g} | {np.median(c):.3g} | "
                f"{r.status}, IPOPT failures {r.solver_failures} |"
            )


if __name__ == "__main__":
    main()
