"""Wall time of one Example 1 run against the number of grid points N and the basis size l.

Run ``python benchmarks/bench_scaling.py`` (several minutes: one compile per configuration);
``python benchmarks/bench_scaling.py --orders [--quick]`` runs only issue 15's part (about 15
minutes): linear chains of order n = 2..8 with a quadratic basis and N = l..10⁴ Sobol points, XLA's
flop count and temporary memory of one right-hand side, its time, the solve's time per step and
memory, and the growth exponents in N and l; ``--quad`` the before/after of ρ_i at l = 36
(``esorl._base.products.QUAD_DOT_FROM_L``); ``--large`` issue 25's row: law "pi" with l = 147
(n = 6, basis degrees [2, 4]) with N = 4 l Sobol points over a 20 s run, against l = 21
(degrees [2]) in the same process, with the Θ error against SciPy's CARE.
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
from esorl._core.basis import family as basis_family  # noqa: E402

# bases for the l-scaling: Θ(0) = the ideal weights of V* padded with 0 (so every run learns)
BASES = {
    3: ["x1**2", "x1*x2", "x2**2"],
    7: ["x1**2", "x1*x2", "x2**2", "x1**3", "x1**2*x2", "x1*x2**2", "x2**3"],
    12: ["x1**2", "x1*x2", "x2**2", "x1**3", "x1**2*x2", "x1*x2**2", "x2**3", "x1**4",
         "x1**3*x2", "x1**2*x2**2", "x1*x2**3", "x2**4"],
}  # fmt: skip


def timed(exp, repeats: int = 3) -> dict:
    import jax
    from _report import solve_args

    from esorl._loops.simulate import _solve_jit

    args = solve_args(exp)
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


def rhs_cost(exp, evaluations: int = 20, keep: bool = False) -> dict:
    """XLA's flops and bytes of one right-hand side, its temporary memory, and its time.

    The time is that of ``evaluations`` chained evaluations inside one compiled loop
    (``s <- s + 1e-30 f(s)``, so no Python dispatch per call), per evaluation, best of 3.
    ``keep``: also return the compiled loop (``again``: one more timing, for interleaved A/B).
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

    run = jax.jit(many).lower(flat).compile()
    jax.block_until_ready(run(flat))

    def again() -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(run(flat))
        return (time.perf_counter() - t0) / evaluations * 1e6

    walls = [again() for _ in range(3)]
    out = dict(flops=float(ca.get("flops", float("nan"))),
               bytes=float(ca.get("bytes accessed", float("nan"))), temp=temp,
               rhs_us=min(walls), out=np.asarray(comp(flat)))  # fmt: skip
    if keep:
        out["again"] = again
    return out


def solve_cost(exp, repeats: int = 2) -> dict:
    """The compiled solve (both phases, events) of one experiment: XLA's memory, time per step.

    Memory: ``memory_analysis()`` of the compiled solve (temporaries, arguments, outputs: the
    solve's peak working set as XLA plans it). Time: median of ``repeats`` runs after the
    compile, per accepted + rejected step (``num_steps``). ``again``: one more timing.
    """
    import jax
    from _report import solve_args

    from esorl._loops.simulate import _solve_jit

    args = solve_args(exp)
    t0 = time.perf_counter()
    comp = _solve_jit.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    mem = comp.compiled.memory_analysis()
    raw = jax.block_until_ready(comp(*args))
    steps = int(raw.num_steps)

    def again() -> float:
        t1 = time.perf_counter()
        jax.block_until_ready(comp(*args))
        return (time.perf_counter() - t1) / steps * 1e6

    walls = [again() for _ in range(repeats)]
    return dict(compile=compile_s, steps=steps, per_step_us=float(np.median(walls)),
                temp=float(mem.temp_size_in_bytes), args=float(mem.argument_size_in_bytes),
                outs=float(mem.output_size_in_bytes), again=again, walls=walls)  # fmt: skip


def slope(x, y) -> float:
    """Least-squares slope of log y against log x (the growth exponent)."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def flop_model(rows: list[dict]) -> tuple[dict, float]:
    """flops ≈ a N l² + b N l + c N + d l³ + e l² + f, fitted by least squares on relative error."""
    names = ("N l²", "N l", "N", "l³", "l²", "1")
    N = np.asarray([r["N"] for r in rows], float)
    l = np.asarray([r["l"] for r in rows], float)
    y = np.asarray([r["flops"] for r in rows], float)
    X = np.stack([N * l * l, N * l, N, l**3, l * l, np.ones_like(N)], axis=1)
    coef = np.linalg.lstsq(X / y[:, None], np.ones_like(y), rcond=None)[0]
    resid = float(np.abs(X @ coef / y - 1).max())
    return dict(zip(names, coef, strict=True)), resid


def counts_for(l: int, quick: bool) -> list[int]:
    """N from about l (l, 3 l) to 10⁴."""
    base = {l, 3 * l, 100, 1000, 10000} | (set() if quick else {3000})
    return sorted(N for N in base if N >= l)


def first_points(exp, N: int):
    """The experiment with the first N of its data points (a prefix of its Sobol sequence): one
    load per order n instead of one per N (the cost does not depend on where the points are)."""
    import dataclasses

    import equinox as eqx

    pts = exp.controller.learner.points[:N]
    ctrl = eqx.tree_at(lambda c: c.learner.points, exp.controller, pts)
    return dataclasses.replace(exp, controller=ctrl)


def order_scaling(quick: bool = False) -> str:
    """Issue 15: n = 2..8 (quadratic basis, l = n(n+1)/2), N from l to 10⁴ Sobol points."""
    import resource

    orders = (2, 4, 6, 8) if quick else (2, 3, 4, 5, 6, 7, 8)
    rows: list[dict] = []
    lines = []
    for law in ("paper", "pi"):
        for n in orders:
            l = n * (n + 1) // 2
            full = load_experiment(chain_config(n, 10000, law))
            for N in counts_for(l, quick):
                exp = first_points(full, N)
                c = rhs_cost(exp, evaluations=max(3, min(50, int(2e6 / (N * l * l)) + 3)))
                r = dict(law=law, n=n, l=l, N=N, **{k: c[k] for k in ("flops", "temp", "rhs_us")})
                rows.append(r)
                lines.append(
                    f"| {law} | {n} | {l} | {N} | {c['flops'] / 1e6:.3g} | "
                    f"{c['flops'] / (N * l * l):.2f} | {c['temp'] / 1e6:.3g} | "
                    f"{c['temp'] / (8 * N * l):.1f} | {c['rhs_us']:.0f} | "
                    f"{c['flops'] / c['rhs_us'] / 1e3:.2f} |"
                )
                print(lines[-1], flush=True)
    # the compiled solve: per step and XLA's memory, on a subset
    solve_lines = []
    subset = [("pi", n, 1000) for n in (2, 4, 6, 8)] + [("pi", 8, 108), ("paper", 4, 1000)]
    subset += [("paper", 8, 108), ("paper", 8, 1000)]  # N = 10⁴ at n = 8: the --quad table
    for law, n, N in subset:
        l = n * (n + 1) // 2
        exp = load_experiment(chain_config(n, N, law))
        s = solve_cost(exp)
        rhs = next(r for r in rows if (r["law"], r["n"], r["N"]) == (law, n, N)) if any(
            (r["law"], r["n"], r["N"]) == (law, n, N) for r in rows) else None  # fmt: skip
        ratio = f"{s['per_step_us'] / rhs['rhs_us']:.1f}" if rhs else "—"
        solve_lines.append(
            f"| {law} | {n} | {l} | {N} | {s['steps']} | {s['per_step_us']:.0f} | {ratio} | "
            f"{s['temp'] / 1e6:.3g} | {(s['args'] + s['outs']) / 1e6:.3g} | {s['compile']:.1f} |"
        )
        print(solve_lines[-1], flush=True)
    # growth exponents
    fit_lines = []
    for law in ("paper", "pi"):
        for n in orders:
            rs = [r for r in rows if r["law"] == law and r["n"] == n]
            big = [r for r in rs if r["N"] >= 1000]
            fit_lines.append(
                f"| {law} | {n} | {rs[0]['l']} | "
                f"{slope([r['N'] for r in rs], [r['flops'] for r in rs]):.3f} | "
                f"{slope([r['N'] for r in big], [r['flops'] for r in big]):.3f} | "
                f"{slope([r['N'] for r in rs], [r['rhs_us'] for r in rs]):.2f} | "
                f"{slope([r['N'] for r in big], [r['rhs_us'] for r in big]):.2f} | "
                f"{slope([r['N'] for r in big], [r['temp'] for r in big]):.2f} |"
            )
    l_lines = []
    for law in ("paper", "pi"):
        for N in (1000, 10000):
            rs = [r for r in rows if r["law"] == law and r["N"] == N and r["n"] >= 4]
            l_lines.append(
                f"| {law} | {N} | {min(r['l'] for r in rs)}-{max(r['l'] for r in rs)} | "
                f"{slope([r['l'] for r in rs], [r['flops'] for r in rs]):.2f} | "
                f"{slope([r['l'] for r in rs], [r['rhs_us'] for r in rs]):.2f} | "
                f"{slope([r['l'] for r in rs], [r['temp'] for r in rs]):.2f} |"
            )
    model_lines = []
    for law in ("paper", "pi"):
        coef, resid = flop_model([r for r in rows if r["law"] == law])
        terms = " + ".join(f"{v:.3g} {k}" for k, v in coef.items())
        model_lines.append(f"- `{law}`: flops ≈ {terms} (largest relative residual {resid:.1%})")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return "\n".join(
        [
            "Linear chains of order n (examples/chains/make_chains.py), quadratic basis "
            "l = n(n+1)/2, N scrambled Sobol points; one right-hand side (RHS) of the closed loop "
            "as inside the solve (grid constants cached). flops = XLA's `cost_analysis()` of the "
            "compiled RHS; temp = XLA's `memory_analysis()` temporaries of the RHS, also per "
            "N l doubles; RHS = best of 3, per evaluation, of a compiled loop of chained "
            "evaluations; Gflop/s = flops / RHS time. Per step = the compiled solve (0.3 s, "
            "Tsit5: 6 RHS per step) per step, median of 2 runs; its memory = XLA's "
            "`memory_analysis()` of the compiled solve. Peak RSS of the whole script: "
            f"{rss:.0f} MB.",
            "",
            "| law | n | l | N | Mflop per RHS | flops / (N l²) | temp [MB] | temp / (N l) | "
            "RHS [µs] | Gflop/s |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *lines,
            "",
            "The compiled solve:",
            "",
            "| law | n | l | N | steps | per step [µs] | per step / RHS | temp [MB] | "
            "args + outputs [MB] | compile [s] |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *solve_lines,
            "",
            "Growth exponents in N (least-squares slope of log y against log N, all N and N >= "
            "1000):",
            "",
            "| law | n | l | flops, all N | flops, N >= 10³ | RHS time, all N | "
            "RHS time, N >= 10³ | temp, N >= 10³ |",
            "|---|---|---|---|---|---|---|---|",
            *fit_lines,
            "",
            "Growth exponents in l at fixed N (n = 4..8):",
            "",
            "| law | N | l | flops | RHS time | temp |",
            "|---|---|---|---|---|---|",
            *l_lines,
            "",
            "Flop count per RHS fitted over every row of the law:",
            "",
            *model_lines,
        ]
    )


def quad_ab(rounds: int = 3) -> str:
    """ρ_i = 1 + γ μ_iᵀΓμ_i at n = 8 (l = 36): multiply-and-sum over l×l (before) or (μᵀΓ) μ
    (after, ``esorl._base.products.QUAD_DOT_FROM_L``), per RHS and per solve step, interleaved."""
    import jax

    import esorl._base.products as P

    lines = []
    for law in ("pi", "paper"):
        for N in (1000, 10000):
            cases = {}
            for name, limit in (("before", 10**9), ("after", P.QUAD_DOT_FROM_L)):
                keep, P.QUAD_DOT_FROM_L = P.QUAD_DOT_FROM_L, limit  # read at trace time
                jax.clear_caches()  # the solve's trace is cached by shape: trace it again
                try:
                    exp = load_experiment(chain_config(8, N, law))
                    c = rhs_cost(exp, evaluations=3 if N > 1000 else 10, keep=True)
                    s = solve_cost(exp, repeats=1)
                finally:
                    P.QUAD_DOT_FROM_L = keep
                cases[name] = (c, s, [c["rhs_us"]], list(s["walls"]))
            for _ in range(rounds - 1):  # interleaved
                for c, s, rt, st in cases.values():
                    rt.append(c["again"]())
                    st.append(s["again"]())
            b, a = cases["before"], cases["after"]
            diff = float(np.abs(b[0]["out"] - a[0]["out"]).max() / np.abs(b[0]["out"]).max())
            for name, (c, s, rt, st) in cases.items():
                lines.append(
                    f"| {law} | {N} | {name} | {c['flops'] / 1e6:.3g} | {c['temp'] / 1e6:.3g} | "
                    f"{np.median(rt):.0f} ({min(rt):.0f}-{max(rt):.0f}) | "
                    f"{np.median(st):.0f} ({min(st):.0f}-{max(st):.0f}) | {s['steps']} | "
                    f"{s['temp'] / 1e6:.3g} |"
                )
                print(lines[-1], flush=True)
            lines.append(
                f"| {law} | {N} | before / after | {b[0]['flops'] / a[0]['flops']:.2f} | "
                f"{b[0]['temp'] / a[0]['temp']:.1f} | {np.median(b[2]) / np.median(a[2]):.2f} | "
                f"{np.median(b[3]) / np.median(a[3]):.2f} | | {b[1]['temp'] / a[1]['temp']:.1f} |"
            )
            lines.append(f"| | | RHS rel. difference | {diff:.1e} | | | | | |")
            print(lines[-2:], flush=True)
    return "\n".join(
        [
            "Chain n = 8 (l = 36), N Sobol points; ρ_i = 1 + γ μ_iᵀΓμ_i as the multiply-and-sum "
            "Σ_jk μ_j Γ_jk μ_k (before: XLA writes the N×l×l product out at l = 36) or as "
            f"(μᵀΓ) μ (after: one dot N×l · l×l and a sum over l, from l = {P.QUAD_DOT_FROM_L}). "
            f"RHS and per step: median (range) of {rounds} interleaved runs; temp = XLA's "
            "`memory_analysis()` temporaries of one RHS and of the compiled solve (0.3 s). RHS "
            "rel. difference: max |before - after| / max |before| of the RHS at the initial "
            "state (Γ(0) diagonal: equal; a dense Γ agrees to rounding, tests/test_products.py).",
            "",
            "| law | N | ρ_i | Mflop per RHS | RHS temp [MB] | RHS [µs] | per step [µs] | "
            "steps | solve temp [MB] |",
            "|---|---|---|---|---|---|---|---|---|",
            *lines,
        ]
    )


def chain_theta_star(names: list[str], n: int) -> np.ndarray:
    """Θ* of the order-n chain in a polynomial basis named as math text (``x_1^2``, ``x_1 x_2``):
    SciPy's CARE of the linear nominal model (examples/chains/make_chains.py), P_ii on x_i²,
    2 P_ij on x_i x_j and 0 on every other monomial (V* = xᵀPx is in the span)."""
    sys.path.insert(0, str(ROOT / "examples" / "chains"))
    from make_chains import care

    _, P, _, _ = care(n)
    out = []
    for name in names:
        parts = name.split(" ")
        if len(parts) == 1 and parts[0].endswith("^2"):
            i = int(parts[0][2:-2]) - 1
            out.append(P[i, i])
        elif len(parts) == 2 and "^" not in name:
            i, j = (int(p[2:]) - 1 for p in parts)
            out.append(2.0 * P[i, j])
        else:
            out.append(0.0)
    return np.asarray(out)


def large_basis(points_per_l: int = 4, t_final: float = 20.0) -> str:
    """Law "pi" on the order-6 chain with the polynomial family of degrees [2, 4] (l = 147) and
    N = ``points_per_l`` · l Sobol points (4 l: what the fit certificate of ``esorl check`` asks
    of its validation set), a whole ``esorl.run`` of ``t_final`` s (compile included: what a user
    waits for), against degrees [2] (l = 21) run the same way in the same process. The Θ error is
    max |Θc(T) - Θ*| / max |Θ*| against SciPy's CARE (:func:`chain_theta_star`)."""
    import os

    from esorl._loops.status import status_kind

    rows = []
    for degrees in ([2], [2, 4]):
        l = len(basis_family({"kind": "polynomial", "degrees": degrees}, 6)[0])
        N = points_per_l * l
        cfg = chain_config(6, N, "pi", t_final)
        cfg["learning"]["basis"] = {"kind": "polynomial", "degrees": degrees}
        cfg["learning"]["theta0"] = "lqr"
        cfg.pop("reference", None)
        t0 = time.perf_counter()
        exp = load_experiment(cfg)
        load = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = esorl.run(exp)
        wall = time.perf_counter() - t0
        s = res.summary()
        ref = chain_theta_star(s["basis"], 6)
        err = float(np.abs(np.asarray(s["theta_c"]) - ref).max() / np.abs(ref).max())
        load_avg = os.getloadavg()[0]
        rows.append((l, N, load, wall, s["n_steps"], err, s["status"], load_avg))
        print(rows[-1], flush=True)
    base = rows[0][3]
    lines = [
        f"Law pi, order-6 chain, {t_final:g} s, N = {points_per_l} l Sobol points, theta0 = lqr; "
        "load = esorl.load_experiment, wall = the whole esorl.run (compile, solve, checks); ratio "
        "against l = 21 in the same process; Θ error = max |Θc(T) - Θ*| / max |Θ*| against "
        "SciPy's CARE; status = the kinds of failure of the run's status (``esorl._loops.status."
        "status_kind``); load avg = the 1-minute load average after the run.",
        "",
        "| l | N | load [s] | wall [s] | ratio | steps | per step [ms] | Θ error | status | "
        "load avg |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for l, n_pts, load, wall, steps, err, status, load_avg in rows:
        lines.append(
            f"| {l} | {n_pts} | {load:.1f} | {wall:.1f} | {wall / base:.2f} | {steps} | "
            f"{wall / max(steps, 1) * 1e3:.2f} | {err:.1e} | {status_kind(status)} | "
            f"{load_avg:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    from _report import machine, write_section

    if "--large" in sys.argv:  # issue 25: l = 147
        text = f"Machine: {machine()}\n\n" + large_basis()
        print(text)
        write_section("bench_scaling_large", "## Law pi with l = 147 (issue 25)\n\n" + text)
        return

    if "--quad" in sys.argv:  # before/after of Products.quad at l = 36
        text = f"Machine: {machine()}\n\n" + quad_ab()
        print(text)
        write_section("bench_scaling_quad", "## ρ_i at l = 36 without the N×l×l array\n\n" + text)
        return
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
