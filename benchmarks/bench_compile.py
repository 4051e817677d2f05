"""Where the compile of one run goes: the two-phase solve as one ``scan`` vs two solves.

The former ``esorl._simulate.solve`` (kept here as :func:`solve_two`) called ``diffeqsolve``
twice (phase 1 with the indicator of eq. 16 on until the Γ event, phase 2 with Γ frozen), so XLA
compiled two copies of the solver loop (each with the right-hand side inlined in every
Runge-Kutta stage, the event and the root finder). The current ``solve`` runs the same two
phases as the two iterations of one ``jax.lax.scan`` (the phase's indicator is a traced boolean;
phase 2's event function is ``min(inf, divergence margin)``, which is the margin exactly), so
the solver loop is traced and compiled once. This script checks that the outputs are bitwise
identical and times both, each in a fresh process: ``python benchmarks/bench_compile.py``
(about 1-2 minutes).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def solve_two(loop, y0, ts, t_final, opts, max_steps):
    """The former ``esorl._simulate.solve`` (gamma_switch="event"): two ``diffeqsolve`` calls."""
    import diffrax as dfx
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from esorl import _simulate as S
    from esorl._learning import gamma_norm

    solver = S.SOLVERS[opts.solver]()
    ctrl, dt0 = S._step_control(opts)
    bound = opts.divergence_bound
    gb = loop.controller.learner.gains.gamma_bound
    root = optx.Bisection(rtol=1e-12, atol=1e-12)

    def run(active, t0, t1, y, times, cond):
        return dfx.diffeqsolve(
            dfx.ODETerm(lambda t, s, args: loop.derivative(t, s, active)), solver, t0, t1, dt0, y,
            saveat=dfx.SaveAt(subs=[dfx.SubSaveAt(ts=times), dfx.SubSaveAt(t1=True)]),
            stepsize_controller=ctrl, event=dfx.Event(cond, root_finder=root),
            max_steps=max_steps, throw=False,
        )  # fmt: skip

    def last(sol):
        return sol.ts[1][-1], jax.tree_util.tree_map(lambda a: a[-1], sol.ys[1])

    def finished(sol):
        return (sol.result == dfx.RESULTS.successful) | (sol.result == dfx.RESULTS.event_occurred)

    def first_cond(t, y, args, **kw):
        return jnp.minimum(gb - gamma_norm(y.ctrl.Gamma), S._divergence_margin(y, bound))

    def diverge_cond(t, y, args, **kw):
        return S._divergence_margin(y, bound)

    sol1 = run(True, 0.0, t_final, y0, ts, first_cond)
    t1, y1 = last(sol1)
    ok1 = finished(sol1)
    froze = (t1 < t_final) & ~S._too_large(y1, bound) & jnp.all(jnp.isfinite(y1.ctrl.Gamma))
    t_stop2 = jnp.where(froze & ok1, t_final, t1)
    sol2 = run(False, t1, t_stop2, y1, jnp.clip(ts, t1, t_stop2), diverge_cond)
    t_end, y_end = last(sol2)
    ys = jax.tree_util.tree_map(
        lambda a, b: jnp.where((ts <= t1).reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
        sol1.ys[0],
        sol2.ys[0],
    )
    return S.RawSolution(
        ys, y_end, t_end, jnp.where(froze, t1, jnp.inf), S._too_large(y_end, bound),
        ok1 & finished(sol2), sol1.stats["num_steps"] + sol2.stats["num_steps"],
    )  # fmt: skip


def child(which: str) -> None:
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import esorl  # noqa: F401
    from esorl import _simulate as S
    from esorl._experiment import load_experiment

    t_imp = time.perf_counter()
    exp = load_experiment(ROOT / "examples/example1.toml")
    opts, T = exp.options, exp.t_final
    loop = S.ClosedLoop(exp.plant, exp.controller)
    y0 = S.initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts = jnp.asarray(S.save_times(T, opts.save_dt))
    args = (loop, y0, ts, jnp.asarray(T), opts, S.step_budget(opts, T))
    fn = S._solve_jit if which == "one-scan" else eqx.filter_jit(solve_two)
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    raw = jax.block_until_ready(fn(*args))
    walls = []
    for _ in range(5):
        t3 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        walls.append(time.perf_counter() - t3)
    from esorl._result import _monitors_batch

    t4 = time.perf_counter()
    jax.block_until_ready(_monitors_batch(loop, ts, raw.ys))
    t_mon = time.perf_counter() - t4
    leaves = [np.asarray(a).tolist() for a in jax.tree_util.tree_leaves(raw)]
    print(json.dumps(dict(which=which, load=t0 - t_imp, trace=t1 - t0, compile=t2 - t1,
                          run=float(np.median(walls)), monitors_first=t_mon,
                          hlo_chars=len(lowered.as_text()), leaves=leaves)))  # fmt: skip


def main() -> None:
    sys.path.insert(0, str(HERE))
    from _report import machine, write_section

    res = {}
    for which in ("two-solves", "one-scan", "two-solves", "one-scan"):
        out = subprocess.run([sys.executable, __file__, which], capture_output=True, text=True,
                             check=True)  # fmt: skip
        r = json.loads(out.stdout.strip().splitlines()[-1])
        res.setdefault(which, []).append(r)
        print({k: v for k, v in r.items() if k != "leaves"}, flush=True)
    same = res["two-solves"][0]["leaves"] == res["one-scan"][0]["leaves"]
    rows = [
        f"| {w} | {r['load']:.2f} | {r['trace']:.2f} | {r['compile']:.2f} | "
        f"{r['monitors_first']:.2f} | {r['run'] * 1e3:.1f} | {r['hlo_chars']} |"
        for w, rs in res.items()
        for r in rs
    ]
    text = "\n".join(
        [
            f"Machine: {machine()}",
            "",
            "Example 1, fresh process per row: load = TOML + sympy + building the modules; trace = "
            "JAX tracing + lowering of the solve; compile = XLA; monitors = first call of the "
            "jitted monitors of `SimulationResult` (trace + compile + run); run = steady solve.",
            "",
            "| solve | load [s] | trace [s] | compile [s] | monitors [s] | run [ms] | HLO chars |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"Outputs of the two variants bitwise identical: {same}.",
        ]
    )
    print(text)
    write_section("bench_compile", "## Where the compile goes\n\n" + text)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        child(sys.argv[1])
    else:
        main()
