"""Data points that do not grow as aⁿ (issue 15): the 3ⁿ grid vs Sobol, Halton and Smolyak sets.

Run ``python benchmarks/bench_points.py [--quick] [--short-grid]`` (about 10 minutes: the n = 8
grid has 6561 points; ``--quick`` leaves it out, ``--short-grid`` runs it for 0.1 s only).
Plants: the linear chains of examples/chains (n = 4, 6, 8; Θ* from SciPy's CARE in the file) and
the nonlinear n = 4 plant of the zoo (examples/zoo/n4_nonlinear.toml, converse-HJB Θ*), all with
the learning law ``"pi"``. For each point set: the compiled solve alone (median of interleaved
runs after the compile), its steps and time per step, the final error max|Θc - Θ*| / max|Θ*| and
the time from which it stays within 1 %. Writes its table to ``benchmarks/results.md``.
"""

from __future__ import annotations

import copy
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import esorl  # noqa: E402, F401
from esorl import load_experiment  # noqa: E402

T_FINAL = 5.0  # 1 % was reached at 0.87-0.9 s on these plants in exploratory runs
#: The horizon of the 3^8 grid (6561 points) with ``--short-grid``: its time per step only.
T_BIG = 0.1


def sets(n: int, l: int, box: list) -> list[tuple[str, dict]]:
    return [
        (f"grid 3^{n}", {"box": box, "points": 3}),
        ("Sobol 3l", {"kind": "sobol", "box": box, "points": 3 * l, "seed": 0}),
        ("Halton 3l", {"kind": "halton", "box": box, "points": 3 * l, "seed": 0}),
        ("Smolyak L=2", {"kind": "smolyak", "box": box, "level": 2}),
    ]


def prepare(exp) -> dict:
    """Compile the solve of one experiment (as ``bench_scaling.timed``) and run it once."""
    import jax
    from _report import solve_args

    from esorl._loops.simulate import _solve_jit

    args = solve_args(exp)
    ts = args[2]
    t0 = time.perf_counter()
    _solve_jit.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    raw = jax.block_until_ready(_solve_jit(*args))
    first = time.perf_counter() - t0  # after the compile: a valid timing (the only one for 3^8)
    return dict(args=args, compile=compile_s, steps=int(raw.num_steps), ts=np.asarray(ts),
                theta_c=np.asarray(raw.y_end.ctrl.theta_c), walls=[first],
                theta_series=np.asarray(raw.ys.ctrl.theta_c))  # fmt: skip


def time_to(case: dict, ref: np.ndarray, tol: float = 0.01) -> float:
    """The first saved time from which max|Θc - Θ*| / max|Θ*| stays <= ``tol`` (inf: never)."""
    err = np.abs(case["theta_series"] - ref).max(axis=1) / np.abs(ref).max()
    bad = np.flatnonzero(~(err <= tol))  # NaN/inf rows (after a stop) count as not converged
    if bad.size == 0:
        return float(case["ts"][0])
    if bad[-1] + 1 >= len(err):
        return float("inf")
    return float(case["ts"][bad[-1] + 1])


def run_once(case: dict) -> None:
    import jax

    from esorl._loops.simulate import _solve_jit

    t0 = time.perf_counter()
    jax.block_until_ready(_solve_jit(*case["args"]))
    case["walls"].append(time.perf_counter() - t0)


def main(quick: bool = False, rounds: int = 3, short_grid: bool = False) -> None:
    from _report import machine, write_section

    plants = [(f"chain n={n}", ROOT / f"examples/chains/chain{n}_sobol.toml") for n in (4, 6, 8)]
    plants.append(("n4_nonlinear", ROOT / "examples/zoo/n4_nonlinear.toml"))
    rows = []
    for label, path in plants:
        base = tomllib.loads(path.read_text())
        n = int(base["plant"]["n"])
        l = len(base["learning"]["basis"])
        box = [[-1.0, 1.0]] * n
        cases = []
        for name, grid in sets(n, l, box):
            if quick and name.startswith("grid") and n > 6:
                continue
            cfg = copy.deepcopy(base)
            cfg["learning"].update(grid=grid, law="pi")
            big = 3**n > 2000 and name.startswith("grid")
            cfg["simulation"]["t_final"] = T_BIG if big and short_grid else T_FINAL
            exp = load_experiment(cfg)
            case = prepare(exp)
            case.update(name=name, N=int(exp.controller.learner.points.shape[0]), exp=exp)
            cases.append(case)
        for _k in range(rounds):  # interleaved: every set once per round
            for case in cases:
                if case["N"] <= 2000:
                    run_once(case)
        base_step = None
        for case in cases:
            ref = np.asarray(case["exp"].theta_ref)
            err = float(np.abs(case["theta_c"] - ref).max() / np.abs(ref).max())
            w = np.asarray(case["walls"])
            step = float(np.median(w)) / case["steps"] * 1e6
            base_step = base_step or step  # the grid is the first case
            t1 = time_to(case, ref)
            rows.append(
                f"| {label} | {n} | {l} | {case['name']} | {case['N']} | {step:.0f} "
                f"({w.min() / case['steps'] * 1e6:.0f}-{w.max() / case['steps'] * 1e6:.0f}) | "
                f"{base_step / step:.1f}x | {case['steps']} | {np.median(w):.3f} | "
                f"{case['compile']:.1f} | {err:.1e} at {case['exp'].t_final:g} s | "
                f"{'never' if t1 == float('inf') else f'{t1:.2f} s'} |"
            )
            print(rows[-1], flush=True)
    text = "\n".join(
        [
            f"Machine: {machine()}",
            "",
            f'Law `"pi"`, Θ(0) = 0 (chains) or 0.5 (n4_nonlinear), {T_FINAL:g} s, Tsit5 '
            "rtol 1e-6 atol 1e-8; run = the compiled solve alone, median of 4 runs after the "
            "compile, interleaved (every point set of a plant once per round; 1 run for "
            "N > 2000); compile = XLA's compile (0 where the persistent cache held it); "
            "error = max|Θc(T) - Θ*| / max|Θ*| "
            "with Θ* from SciPy's CARE (chains) or the converse-HJB construction "
            "(n4_nonlinear); t(1 %) = the first saved time (every save_dt) from which that "
            "error stays <= 1 %. The 3ⁿ grid is the smallest full grid with A4 > 0 for a "
            "quadratic basis.",
            "",
            "| plant | n | l | points | N | per step [µs] median (range) | grid / this | steps | "
            "run [s] | compile [s] | error | t(1 %) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    print(text)
    write_section("bench_points", "## Data points that do not grow as aⁿ (issue 15)\n\n" + text)


if __name__ == "__main__":
    main(quick="--quick" in sys.argv, short_grid="--short-grid" in sys.argv)
