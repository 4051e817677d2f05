"""Wall time of one Example 1 run against the number of grid points N and the basis size l.

Run ``python benchmarks/bench_scaling.py`` (several minutes: one compile per configuration).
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
                theta=tc[:3])  # fmt: skip


def main() -> None:
    from _report import machine, write_section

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
