"""Speed of one closed-loop run: esorl vs a NumPy RK4 loop vs python-control, in one process.

Run ``python benchmarks/bench_speed.py`` (about 3-5 minutes: each NumPy RK4 run takes 15-40 s and
is run once). Prints, for Example 1 (5×5 and 9×9 grids) and Example 2 (5×5×5 grid): wall times,
ratios, the max difference between the trajectories, XLA's flop count of one right-hand-side
evaluation against the steady-state time, and the cold start of ``esorl run``. The table is
written to ``benchmarks/results.md``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _report import machine, write_section  # noqa: E402
from baselines import (  # noqa: E402
    example1,
    example2,
    simulate_numpy_rk4,
    simulate_python_control,
)

import esorl  # noqa: E402, F401
from esorl import load_experiment  # noqa: E402

FLOP_RATE = 1e9  # assumed scalar rate of one core (1 double-precision flop per ns) for the floor


def esorl_case(toml: Path, points: int, repeats: int = 5):
    exp = load_experiment(toml)
    cfg = exp.config
    cfg["learning"]["grid"]["points"] = points
    exp = load_experiment(cfg)
    t0 = time.perf_counter()
    res = esorl.run(exp)
    first = time.perf_counter() - t0
    walls = [esorl.run(exp).wall_s for _ in range(repeats)]
    return exp, res, first, float(np.median(walls)), min(walls)


def rhs_flops(exp) -> float:
    import jax

    from esorl._loops.simulate import ClosedLoop, initial_loop_state

    loop = ClosedLoop(exp.plant, exp.controller).with_grid_cache()  # as inside the solve
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    comp = jax.jit(lambda y: loop.derivative(0.1, y, True)).lower(y0).compile()
    ca = comp.cost_analysis()
    if isinstance(ca, list):
        ca = ca[0]
    return float(ca.get("flops", float("nan")))


def compare(res, base) -> tuple[float, float]:
    """max |Δx| and max |ΔΘc| between esorl's series and a baseline's, on esorl's save times."""
    sl = base["sys"].sl
    tb, yb = base["t"], base["y"]
    t = res.series["t"]
    dx = dtc = 0.0
    for k in range(res.series["x"].shape[1]):
        dx = max(
            dx,
            float(np.max(np.abs(np.interp(t, tb, yb[:, sl["x"]][:, k]) - res.series["x"][:, k]))),
        )
    for k in range(res.series["theta_c"].shape[1]):
        col = np.interp(t, tb, yb[:, sl["tc"]][:, k])
        dtc = max(dtc, float(np.max(np.abs(col - res.series["theta_c"][:, k]))))
    return dx, dtc


def cold_start() -> tuple[float, float, float]:
    """``import esorl``, then ``esorl run`` twice with one new persistent compile cache: the first
    run compiles (and writes the cache), the second loads the compiled solve (bench_cold.py has
    the stages and more runs)."""
    from bench_cold import command

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import esorl"], check=True)
    t_import = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as cache:
        return t_import, command(cache), command(cache)


def main() -> None:
    cases = [
        ("Example 1, 5x5 grid", ROOT / "examples/example1.toml", 5, example1(5)),
        ("Example 1, 9x9 grid", ROOT / "examples/example1.toml", 9, example1(9)),
        ("Example 2, 5x5x5 grid", ROOT / "examples/example2.toml", 5, example2(5)),
    ]
    lines = [
        f"Machine: {machine()}",
        "",
        "Same closed loop, same process; esorl = diffrax Tsit5 (rtol 1e-6, atol 1e-8) "
        "jit-compiled, "
        "Γ switch as an event; NumPy = fixed-step RK4 dt = 1e-3 (switch located in the step); "
        "python-control = nlsys + input_output_response (RK45, rtol 1e-6, atol 1e-8; literal "
        "indicator). esorl steady = median (best) of 5 runs after the compile; NumPy: one run; "
        "python-control: best of 3 runs (its time varied by up to 1.5x between runs). Ratios: "
        "baseline's best / esorl's best, all in this process.",
        "",
        "| case | esorl compile+run [s] | esorl steady [s] | steps | NumPy RK4 [s] | "
        "python-control [s] (RHS calls) | NumPy/esorl | python-control/esorl | "
        "max abs diff x, Θc vs NumPy | "
        "vs python-control | ‖Γ‖ frozen (esorl, NumPy, python-control) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    flops_lines = []
    for name, toml, pts, pb in cases:
        print(f"== {name}", flush=True)
        exp, res, first, steady, best = esorl_case(toml, pts)
        print(f"esorl: first {first:.2f} s, steady {steady:.4f} s (best {best:.4f}), "
              f"{res.n_steps} steps, status {res.status}", flush=True)  # fmt: skip
        rk = simulate_numpy_rk4(pb)
        print(f"numpy RK4: {rk['wall_s']:.2f} s", flush=True)
        pcs = [simulate_python_control(pb) for _ in range(3)]
        pc = min(pcs, key=lambda r: r["wall_s"])
        pc_walls = ", ".join(f"{r['wall_s']:.2f}" for r in pcs)
        print(f"python-control: {pc_walls} s, {pc['n_rhs']} RHS calls", flush=True)
        d_rk, d_pc = compare(res, rk), compare(res, pc)
        g_rk = rk["sys"].gamma_norm(rk["y"][-1])
        g_pc = pc["sys"].gamma_norm(pc["y"][-1])
        g_es = float(res.series["gamma_norm"][-1])
        lines.append(
            f"| {name} | {first:.2f} | {steady:.4f} ({best:.4f}) | {res.n_steps} | "
            f"{rk['wall_s']:.2f} | {pc['wall_s']:.2f} ({pc['n_rhs']}) | "
            f"{rk['wall_s'] / best:.0f}x | {pc['wall_s'] / best:.0f}x | "
            f"{d_rk[0]:.1e}, {d_rk[1]:.1e} | "
            f"{d_pc[0]:.1e}, {d_pc[1]:.1e} | {g_es:.6f}, {g_rk:.6f}, {g_pc:.3f} |"
        )
        fl = rhs_flops(exp)
        evals = 6 * res.n_steps  # Tsit5: 6 new stages per step (FSAL); events/saving not counted
        floor = fl * evals / FLOP_RATE
        flops_lines.append(
            f"| {name} | {fl:.0f} | {evals} | {fl * evals / 1e6:.1f} | {floor * 1e3:.2f} | "
            f"{steady * 1e3:.1f} | {steady / floor:.1f}x | {fl * evals / steady / 1e9:.2f} |"
        )
        print("\n".join(lines[-1:] + flops_lines[-1:]), flush=True)
    lines += [
        "",
        "Arithmetic floor: XLA's cost analysis of one right-hand-side evaluation (flops), times "
        f"6 evaluations per Tsit5 step, at an assumed {FLOP_RATE / 1e9:g} Gflop/s.",
        "",
        "| case | flops per RHS (XLA) | RHS evaluations | Mflop per run | floor [ms] | steady [ms] "
        "| steady/floor | achieved Gflop/s |",
        "|---|---|---|---|---|---|---|---|",
        *flops_lines,
    ]
    t_imp, t_first, t_warm = cold_start()
    lines += [
        "",
        f"Cold start (fresh process): `python -c 'import esorl'` {t_imp:.2f} s; "
        f"`esorl run examples/example1.toml --no-figures` (import + load + trace + compile + run "
        f"+ write) {t_first:.2f} s with an empty compile cache, {t_warm:.2f} s once the cache "
        "holds the compiled solve.",
    ]
    text = "\n".join(lines)
    print(text)
    write_section("bench_speed", "## One run: esorl vs NumPy vs python-control\n\n" + text)


if __name__ == "__main__":
    main()
