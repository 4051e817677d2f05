"""Wall time of one Example 1 run against the number of grid points N and the basis size l.

Run ``python benchmarks/bench_scaling.py`` (several minutes: one compile per configuration);
``python benchmarks/bench_scaling.py --orders [--quick]`` runs only issue 15's part: linear chains
of order n = 2..8 with a quadratic basis and N = 10²..10⁴ Sobol points, XLA's flop count, bytes and
temporary memory of one right-hand side, its time, and the solve's time per step.
Times the compiled solve alone (``esorl._loops.simulate.solve``: both phases, events) with the
compile
split into trace/lower and XLA compile, and reports time per step, since the step count changes
with the configuration. Writes its tables to ``benchmarks/results.md``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import esorl  # noqa: E402, F401
from esorl import load_experiment  # noqa: E402

# bases for the l-scaling: Θ(0) = the ideal weights of V* padded with 0 (so every run learns)
BASES = {
    3: ["x1**2", "x1*x2", "x2**2"],
    7: ["x1**2", "x1*x2", "x2**2", "x1**3", "x1**2*x2", "x1*x2**2", "x2**3"],
    12: ["x1**2", "x1*x2", "x2**2", "x1**3", "x1**2*x2", "x1*x2**2", "x2**3", "x1**4",
         "x1**3*x2", "x1**2*x2**2", "x1*x2**3", "x2**4"],
}  # fmt: skip


def timed(exp, repeats: int = 3) -> dict:
    import jax
    import jax.numpy as jnp

    from esorl._loops.simulate import (
        ClosedLoop,
        _solve_jit,
        initial_loop_state,
        save_times,
        step_budget,
    )

    opts, T = exp.options, exp.t_final
    loop = ClosedLoop(exp.plant, exp.controller)
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts = jnp.asarray(save_times(T, opts.save_dt))
    args = (loop, y0, ts, jnp.asarray(T), opts, step_budget(opts, T))
    t0 = time.perf_counter()
    lowered = _solve_jit.lower(*args)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    raw = _solve_jit(*args)
    jax.block_until_ready(raw)
    walls = []
    for _ in range(repeats):
        t3 = time.perf_counter()
        jax.block_until_ready(_solve_jit(*args))
        walls.append(time.perf_counter() - t3)
    steps = int(raw.num_steps)
    run = float(np.median(walls))
    tc = np.asarray(raw.y_end.ctrl.theta_c)
    return dict(trace=t1 - t0, compile=t2 - t1, run=run, steps=steps, per_step_us=run / steps * 1e6,
                theta=tc[:3], theta_c=tc)  # fmt: skip


def chain_config(n: int, N: int, law: str, t_final: float = 0.3) -> dict:
    """The order-n chain of examples/chains (make_chains.py, any n >= 2) with N Sobol points."""
    sys.path.insert(0, str(ROOT / "examples" / "chains"))
    import tomllib

    from make_chains import toml

    cfg = tomllib.loads(toml(n))
    cfg["learning"]["grid"]["points"] = N
    cfg["learning"]["law"] = law
    cfg["simulation"]["t_final"] = t_final
    return cfg


def rhs_cost(exp, evaluations: int = 20) -> dict:
    """XLA's flops and bytes of one right-hand side, its temporary memory, and its time.

    The time is that of ``evaluations`` chained evaluations inside one compiled loop
    (``s <- s + 1e-30 f(s)``, so no Python dispatch per call), per evaluation.
    """
    import jax
    from jax.flatten_util import ravel_pytree

    from esorl._loops.simulate import ClosedLoop, initial_loop_state

    loop = ClosedLoop(exp.plant, exp.controller).with_grid_cache()  # as inside the solve
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    flat, unravel = ravel_pytree(y0)

    def f(s):
        return ravel_pytree(loop.derivative(0.1, unravel(s), True))[0]

    comp = jax.jit(f).lower(flat).compile()
    ca = comp.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    mem = comp.memory_analysis()
    temp = float(getattr(mem, "temp_size_in_bytes", float("nan")))

    def many(s):
        return jax.lax.fori_loop(0, evaluations, lambda i, v: v + 1e-30 * f(v), s)

    run = jax.jit(many)
    jax.block_until_ready(run(flat))
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(run(flat))
        walls.append(time.perf_counter() - t0)
    return dict(flops=float(ca.get("flops", float("nan"))),
                bytes=float(ca.get("bytes accessed", float("nan"))), temp=temp,
                rhs_us=min(walls) / evaluations * 1e6)  # fmt: skip


def order_scaling(quick: bool = False) -> str:
    """Issue 15: n = 2..8 (quadratic basis, l = n(n+1)/2), N = 10^2..10^4 Sobol points."""
    import resource

    orders = (2, 4, 6, 8) if quick else (2, 3, 4, 5, 6, 7, 8)
    counts = (100, 1000, 10000)
    rows, fits = [], []
    for law in ("paper", "pi"):
        for n in orders:
            l = n * (n + 1) // 2
            per = []
            for N in counts:
                exp = load_experiment(chain_config(n, N, law))
                c = rhs_cost(exp, evaluations=max(3, min(50, int(2e6 / (N * l * l)) + 3)))
                step = ""
                if (
                    law == "pi" and n in (4, 8) and N <= 1000
                ):  # the solve itself: time per step (short horizon)
                    r = timed(exp, repeats=1)
                    step = f"{r['per_step_us']:.0f} ({r['steps']})"
                per.append((N, c))
                cache_mb = N * (2 * l + 2) * 8 / 1e6  # PointData: a, b (l each), g0, Q per point
                rows.append(
                    f"| {law} | {n} | {l} | {N} | {c['flops'] / 1e6:.3g} | "
                    f"{c['flops'] / (N * l * l):.1f} | {c['bytes'] / 1e6:.3g} | "
                    f"{c['temp'] / 1e6:.3g} | {cache_mb:.3g} | {c['rhs_us']:.0f} | {step} |"
                )
                print(rows[-1], flush=True)
            (n1, c1), (n2, c2) = per[-2], per[-1]
            fits.append(
                f"| {law} | {n} | {l} | {c2['flops'] / c1['flops']:.2f} | "
                f"{c2['rhs_us'] / c1['rhs_us']:.2f} | {n2 / n1:.0f} |"
            )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return "\n".join(
        [
            "Linear chains of order n (examples/chains/make_chains.py), quadratic basis "
            "l = n(n+1)/2, N scrambled Sobol points; one right-hand side of the closed loop as "
            "inside the solve (grid constants cached). flops, bytes = XLA's `cost_analysis()` of "
            "the compiled right-hand side; temp = XLA's `memory_analysis()` temporaries; cache = "
            "the grid's constants (N (2l + 2) doubles); RHS = best of 3, per evaluation, of a "
            "compiled loop of chained evaluations; per step = the compiled solve (0.3 s, Tsit5) "
            f"per step, with its steps. Peak RSS of the whole script: {rss:.0f} MB.",
            "",
            "| law | n | l | N | Mflop per RHS | flops / (N l²) | MB accessed | temp [MB] | "
            "cache [MB] | RHS [µs] | per step [µs] (steps) |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            "Growth from N = 1000 to 10000 (ratio of the N = 10⁴ row to the N = 10³ row):",
            "",
            "| law | n | l | flops ratio | RHS time ratio | N ratio |",
            "|---|---|---|---|---|---|",
            *fits,
        ]
    )


def main() -> None:
    from _report import machine, write_section

    if "--orders" in sys.argv:  # issue 15's section only
        text = order_scaling(quick="--quick" in sys.argv)
        text = f"Machine: {machine()}\n\n" + text
        print(text)
        write_section(
            "bench_scaling_orders",
            "## Cost growth with the order n, the basis size l and N (issue 15)\n\n" + text,
        )
        return

    base = load_experiment(ROOT / "examples/example1.toml").config
    rows_n = []
    for a in (3, 5, 7, 9, 11, 13, 15):
        cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        cfg["learning"] = dict(base["learning"], grid={"box": [[-2, 2], [-2, 2]], "points": a})
        r = timed(load_experiment(cfg))
        rows_n.append(
            f"| {a}x{a} | {a * a} | {r['trace']:.1f} | {r['compile']:.1f} | {r['run'] * 1e3:.1f} | "
            f"{r['steps']} | {r['per_step_us']:.1f} |"
        )
        print(rows_n[-1], flush=True)
    rows_l = []
    for l, basis in BASES.items():
        cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        theta0 = [1.5, 2.0, 1.0] + [0.0] * (l - 3)
        cfg["learning"] = dict(base["learning"], basis=basis, theta0=theta0)
        cfg.pop("reference", None)
        r = timed(load_experiment(cfg))
        rows_l.append(
            f"| {l} | {r['trace']:.1f} | {r['compile']:.1f} | {r['run'] * 1e3:.1f} | "
            f"{r['steps']} | {r['per_step_us']:.1f} |"
        )
        print(rows_l[-1], flush=True)
    text = "\n".join(
        [
            f"Machine: {machine()}",
            "",
            "Example 1, 20 s, Tsit5 rtol 1e-6 atol 1e-8, compiled solve only (no monitors). "
            "trace = Python tracing + lowering, compile = XLA; run = median of 3.",
            "",
            "| grid | N | trace [s] | compile [s] | run [ms] | steps | per step [µs] |",
            "|---|---|---|---|---|---|---|",
            *rows_n,
            "",
            "Basis size l (5x5 grid; Θ(0) = Θ* padded with zeros):",
            "",
            "| l | trace [s] | compile [s] | run [ms] | steps | per step [µs] |",
            "|---|---|---|---|---|---|",
            *rows_l,
        ]
    )
    print(text)
    write_section(
        "bench_scaling", "## Scaling with the grid size N and the basis size l\n\n" + text
    )


if __name__ == "__main__":
    main()
