"""Reproduce every experiment of Section IV: the paper's settings, the remedy and law ``"pi"``.

:func:`reproduce` runs the example TOML files (``examples/``) three times each (:data:`VARIANTS`):
as written with the paper's laws, ``law = "paper"`` stated explicitly (``paper``); with
``[learning] precondition = true`` (:mod:`esorl._config.remedy`, ``remedy``); and with the law
``"pi"`` (policy iteration, docs/learning.md, ``pi``: esorl's default). It writes the paper's
figures (Figs 1, 3, 4, 6-14), ``report.md`` and ``report.json``. :func:`basis7_evidence` is the
analysis of Example 1 with the 7-term basis (admissibility of the initial policy, the stall point).

This module runs the cases and measures them (:func:`row`, :func:`stall_point`); the figures are
drawn by :mod:`esorl._loops.paper_figures` and the report written by
:mod:`esorl._studies.reproduce_report`.
"""

from __future__ import annotations

import copy
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._base import outputs
from esorl._config.experiment import Experiment
from esorl._config.load import load_experiment
from esorl._core.rates import rates
from esorl._experiments.run import run
from esorl._loops.paper_figures import write_figures
from esorl._loops.result import SimulationResult
from esorl._studies.reproduce_report import findings, fmt, write_report

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"

#: (row name, TOML file, horizon in s, overrides of [learning]).
CASES: list[tuple[str, str, float, dict[str, Any]]] = [
    ("example1 5x5", "example1.toml", 20.0, {}),
    ("example1 9x9", "example1_grid9.toml", 20.0, {}),
    ("example1 3x3", "example1_grid3.toml", 20.0, {}),
    ("example1 2x2", "example1_grid2.toml", 20.0, {}),
    ("example1 basis7", "example1_basis7.toml", 60.0, {}),
    (
        "example1 basis7, quadratic start",
        "example1_basis7.toml",
        60.0,
        {"theta0": [0.5, 0.0, 0.5, 0.0, 0.5, 0.0, 0.0]},
    ),
    (  # Θ* + U[-0.1, 0.1] (numpy default_rng(0)), rounded to 3 decimals
        "example1 basis7, near ideal",
        "example1_basis7.toml",
        30.0,
        {"theta0": [1.527, -0.046, 0.908, -0.097, 2.063, 0.083, 0.021]},
    ),
    ("example2", "example2.toml", 60.0, {}),
]


#: The variants of every case: (name, [learning] law, precondition). The paper's rows name the
#: paper's law explicitly (the default of a file without a law line is ``"pi"``).
VARIANTS: tuple[tuple[str, str, bool], ...] = (
    ("paper", "paper", False),
    ("remedy", "paper", True),
    ("pi", "pi", False),
)


def _config(
    file: str, learning: dict[str, Any], precondition: bool, law: str = "paper"
) -> dict[str, Any]:
    cfg = tomllib.loads((EXAMPLES / file).read_text())
    cfg["learning"].update(copy.deepcopy(learning))
    if "theta0" in learning:
        cfg["learning"].pop("theta_c0", None)
    cfg["learning"]["precondition"] = precondition
    cfg["learning"]["law"] = law
    return cfg


def row(name: str, variant: str, exp: Experiment, res: SimulationResult) -> dict[str, Any]:
    """One line of the report."""
    s = res.summary
    ref = res.theta_ref
    out = {
        "experiment": name,
        "variant": variant,
        "status": s["status"],
        "t_final": s["t_final"],
        "theta_c": s["theta_c"],
        "theta_ref": s["theta_ref"],
        "max_err": s["theta_err_max"],
        "rel_err": s["theta_err_rel"],
        "t_1pct": s["t_converged_1pct"],
        "converged": s["theta_err_rel"] is not None
        and s["theta_err_rel"] <= 0.01
        and s["t_converged_1pct"] is not None,
        "a4_min": s["a4_min"],
        "bellman_rms_final": s["bellman_rms_final"],
        "x_left_set_at": s["x_left_set_at"],
        "x_final": s["x_final"],
        "lambda_v2": float(exp.controller.learner.gains.lambda_v2),
        "wall_s": s["wall_s"],
    }
    if exp.controller.learner.law.name != "paper":
        pass  # the rates of eq. (15)-(17) (law "pi": k at every equilibrium, docs/learning.md)
    elif ref is not None and exp.remedy is None:
        r = rates(exp.controller.learner, ref)
        out["rate_at_ideal"] = {"slowest": r.slowest, "fastest": r.fastest}
    elif exp.remedy is not None and exp.theta_ref is not None:
        r = rates(exp.controller.learner, exp.theta_ref)
        out["rate_at_ideal"] = {"slowest": r.slowest, "fastest": r.fastest}
    return out


def basis7_evidence(t_final: float = 30.0) -> dict[str, Any]:
    """Is the initial policy of Example 1, 7-term basis (all weights 0.5) admissible on X?

    The nominal closed loop ẋ = Ax + B(f0 + g0 û0(x, Θ)) (ESO and uncertainty removed) is solved
    from each nonzero point of the 5x5 grid, under the initial policy and under Θ*; also the grid
    Bellman error and λmin of the quadratic part of V̂ = Θᵀφ at both.
    """
    import diffrax as dfx

    exp = load_experiment(EXAMPLES / "example1_basis7.toml")
    lr = exp.controller.learner

    def final_states(theta: np.ndarray) -> np.ndarray:
        th = jnp.asarray(theta)

        def rhs(t, x, args):
            return lr.nominal.drift(x, lr.policy(x, th))

        def one(x0):
            sol = dfx.diffeqsolve(
                dfx.ODETerm(rhs),
                dfx.Tsit5(),
                0.0,
                t_final,
                0.01,
                x0,
                stepsize_controller=dfx.PIDController(rtol=1e-6, atol=1e-9),
                max_steps=20000,
                throw=False,
                event=dfx.Event(lambda t, y, args, **kw: 50.0 - jnp.max(jnp.abs(y))),
            )
            return sol.ys[-1]

        pts = lr.points[jnp.any(lr.points != 0, axis=1)]
        return np.asarray(jax.vmap(one)(pts))

    out: dict[str, Any] = {}
    ideal = np.asarray(exp.theta_ref, dtype=float)
    for label, th in (("initial (0.5)", np.asarray(exp.state0.theta_c)), ("ideal", ideal)):
        xf = final_states(th)
        escaped = int((np.abs(xf).max(axis=1) >= 49).sum())
        settled_nonzero = int(
            ((np.abs(xf).max(axis=1) < 49) & (np.abs(xf).max(axis=1) > 1e-3)).sum()
        )
        out[label] = {
            "from_grid_points": int(xf.shape[0]),
            "escaped": escaped,
            "settled_away_from_0": settled_nonzero,
            "to_origin": int(xf.shape[0] - escaped - settled_nonzero),
            "nonzero_end_states": np.unique(
                np.round(xf[np.abs(xf).max(axis=1) < 49], 2), axis=0
            ).tolist()[:6],
            "grid_bellman_rms": float(lr.grid_bellman_rms(jnp.asarray(th), jnp.asarray(th))),
        }
    return out


def stall_point(res: SimulationResult, exp: Experiment) -> dict[str, Any]:
    """Where the weights of a run end: Θ, the grid Bellman RMS, whether V̂ > 0 on the grid."""
    lr = exp.controller.learner
    th = np.asarray(res.series["theta_c"][-1])
    scale = np.asarray(exp.remedy["scale"]) if exp.remedy is not None else np.ones(th.size)
    # weights of ``res`` are in the original basis; rebuild V̂ with the original basis
    base = load_experiment(EXAMPLES / "example1_basis7.toml").controller.learner
    Phi = np.asarray(jax.vmap(base.basis.phi)(base.points))
    v = Phi @ th
    nz = np.any(np.asarray(base.points) != 0, axis=1)
    return {
        "theta_c": th.tolist(),
        "grid_bellman_rms": float(base.grid_bellman_rms(jnp.asarray(th), jnp.asarray(th))),
        "V_min_on_grid": float(v[nz].min()),
        "V_positive_on_grid": bool((v[nz] > 0).all()),
        # rate of the law that ran (normalised coordinates for the remedy), at its end point
        "slowest_rate_there": rates(lr, th * scale).slowest,
        "learner_basis_size": lr.size,
    }


def reproduce(
    out: str | Path,
    cases: list[tuple[str, str, float, dict[str, Any]]] | None = None,
    progress: Callable[[int, int], None] | None = None,
):
    """Run every case (paper and remedy), write the figures and the reports into ``out``;
    ``progress(done, total)`` after each run (for a progress bar).

    Returns
    -------
    dict
        ``{"rows": [...], "runtime_s": ..., "evidence": {...}}``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    results: dict[tuple[str, str], SimulationResult] = {}
    exps: dict[tuple[str, str], Experiment] = {}
    todo = cases or CASES
    for name, file, horizon, learning in todo:
        for variant, law, pre in VARIANTS:
            exp = load_experiment(_config(file, learning, pre, law))
            res = run(exp, t_final=horizon)
            results[(name, variant)] = res
            exps[(name, variant)] = exp
            rows.append(row(name, variant, exp, res))
            print(f"{name:36s} {variant:7s} {res.status[:30]:30s} err {fmt(rows[-1]['max_err'])}")
            if progress is not None:
                progress(len(rows), len(VARIANTS) * len(todo))
    evidence: dict[str, Any] = {}
    if ("example1 basis7", "paper") in results:
        evidence["basis7_initial_policy"] = basis7_evidence()
        for v in ("paper", "remedy"):
            key = ("example1 basis7", v)
            evidence[f"basis7_stall_{v}"] = stall_point(results[key], exps[key])
    with outputs.bundle(out, "directory", summary="report.json"):  # report.json last
        figs = write_figures(out, results)
        extra = {
            "findings": findings(rows),
            "evidence": evidence,
            "figures": figs,
            "runtime_s": time.perf_counter() - t0,
        }
        write_report(out, rows, extra)
    return {"rows": rows, **extra}
