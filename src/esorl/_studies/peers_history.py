"""A peer of ``esorl compare``: concurrent learning with a recorded history stack (issue 14, 3c).

The paper's Remark 6 and Fig. 2 contrast two ways to feed the Bellman errors δ_i of eq. (49) to
the critic law (15)-(17): the standard concurrent-learning (CL) update, whose data are states
recorded along the trajectory (Fig. 2a), and the paper's "simulation of experience", where the
Bellman error is extrapolated with the nominal model to a grid chosen offline that the trajectory
need not visit (Fig. 2b). This row runs the first at equal N: the same ESO, the same laws, the
same gains, the same extrapolation with the nominal model (eq. (49)), only the data points x^i are
the states x̄ (eq. (28)) recorded every T_r seconds in a stack of N slots managed by Chowdhary's
singular-value-maximising rule or first-in first-out (:class:`~esorl._core.points.HistoryStack`,
segmented solve of :mod:`esorl._loops.segmented`). No probing signal is added: what the stack
holds is what the trajectory visits, which is the point of the comparison.

Besides the table's metrics (the rows' ``J``, ``ultimate_bound``, ``weight_err``, ...), the peer
reports, for the grid row (esorl) and the stack, the time after which max|Θc - Θ*| stays within
1 % of max|Θ*| and A4 (eq. (30)) over time, in ``meta["peers"]["history"]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from esorl._base import validate as V
from esorl._base.options import SolverOptions, check
from esorl._config.experiment import Experiment
from esorl._core.points import STACK_RULES, HistoryStack
from esorl._loops.baselines import esorl_loop
from esorl._loops.plants import PlantVariant
from esorl._loops.result import loop_series
from esorl._loops.segmented import solve_segmented
from esorl._loops.types import LoopState

LABEL = "concurrent learning (history stack)"

#: The times (s) at which the peer's A4 (eq. (30)) is reported.
A4_TIMES = (0.5, 1.0, 2.5, 5.0, 10.0)


@dataclass(frozen=True)
class HistoryOptions:
    """Settings of the history-stack peer.

    Parameters
    ----------
    record : float
        T_r: a state x̄ is offered to the stack every T_r seconds; default 0.1 s.
    rule : {"svd", "fifo"}
        The stack management rule (:class:`~esorl._core.points.HistoryStack`).
    points : int, optional
        N, the stack size; default the number of the experiment's data points (equal N).
    """

    record: float = 0.1
    rule: str = "svd"
    points: int | None = None

    def __post_init__(self) -> None:
        check("learning.grid.record", self.record, "history record")
        if self.rule not in STACK_RULES:
            raise V.fail("history rule", self.rule, " or ".join(repr(r) for r in STACK_RULES))
        if self.points is not None:
            check("learning.grid.points", self.points, "history points")

    def stack(self, exp: Experiment) -> HistoryStack:
        """The stack for ``exp``: N = ``points`` or the experiment's number of data points."""
        lr = exp.controller.learner
        N = int(lr.points.shape[0]) if self.points is None else int(self.points)
        return HistoryStack(np.asarray(exp.set_box, dtype=float), N, float(self.record), self.rule)


@dataclass
class HistoryRun:
    """One closed-loop run of the stack: status, series (those of the comparison's rows, plus
    ``a4``) and the stack's counts."""

    status: str
    series: dict[str, np.ndarray]
    meta: dict[str, Any]


def time_to_tol(
    t: np.ndarray, theta_c: np.ndarray, theta_ref: np.ndarray | None, rel: float = 0.01
) -> float | None:
    """The time after which max_j |Θc_j - Θ*_j| stays <= rel · max|Θ*| (None: never, or no Θ*)."""
    if theta_ref is None or len(t) == 0:
        return None
    err = np.abs(theta_c - theta_ref).max(axis=1)
    above = np.nonzero(err > rel * float(np.abs(theta_ref).max()))[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == t.size - 1:
        return None
    return float(t[above[-1] + 1])


def a4_at(t: np.ndarray, a4: np.ndarray, times: tuple[float, ...] = A4_TIMES) -> dict[str, Any]:
    """A4 at the save times nearest ``times`` (within the run), keyed ``"t=<s>"``."""
    out: dict[str, Any] = {}
    for s in times:
        if len(t) and t[0] <= s <= t[-1]:
            out[f"t={s:g}"] = float(a4[int(np.argmin(np.abs(t - s)))])
    return out


def run_history(
    exp: Experiment,
    o: HistoryOptions,
    *,
    t_final: float,
    ts: np.ndarray,
    opts: SolverOptions,
    kappa: float = 1.0,
) -> HistoryRun:
    """The paper's loop (the comparison's form, :func:`~esorl._loops.baselines.esorl_loop`) on
    the plant variant ``kappa`` with the history stack of ``o`` instead of the data grid."""
    ctrl = exp.controller
    loop = esorl_loop(PlantVariant.blended(exp.plant, ctrl.nominal, float(kappa)), ctrl)
    y0 = LoopState(jnp.asarray(exp.x0, dtype=float), jnp.asarray(exp.z0, dtype=float),
                   exp.state0, jnp.zeros(3))  # fmt: skip
    sched = o.stack(exp)
    run = solve_segmented(loop, y0, ts, float(t_final), opts, sched)
    chunks = [loop_series(lp, tk, ys, kept) for lp, tk, ys, kept in run.series_parts]
    series = {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}
    series["a4"] = run.a4[: len(series["t"])]
    t_end = float(run.raw.t_end)
    if bool(run.raw.diverged):
        status = f"diverged at t = {t_end:.4g} s"
    elif not bool(run.raw.result_ok) or t_end < float(t_final) - 1e-9:
        status = f"solver stopped at t = {t_end:.4g} s"
    else:
        status = "ok"
    return HistoryRun(status, series, run.meta)


def summary(
    t: np.ndarray,
    theta_c: np.ndarray,
    a4: np.ndarray | None,
    theta_ref: np.ndarray | None,
    t_full: float | None = None,
) -> dict[str, Any]:
    """Time to 1 % of Θ*, the final relative weight error and A4 over time of one run (the
    smallest A4 from ``t_full``, the stack's fill time, on)."""
    err = None
    if theta_ref is not None and len(t):
        e = float(np.abs(theta_c[-1] - theta_ref).max())
        err = e / float(np.abs(theta_ref).max())
    out: dict[str, Any] = {"t_1pct": time_to_tol(t, theta_c, theta_ref), "weight_err_rel": err}
    if a4 is not None:
        fin = a4[np.isfinite(a4)]
        out["a4"] = a4_at(t, a4)
        out["a4_final"] = float(fin[-1]) if fin.size else None
        if t_full is not None:
            out["a4_min_after_full"] = a4_min_after(t, a4, t_full)
    return out


def a4_min_after(t: np.ndarray, a4: np.ndarray, t0: float) -> float | None:
    """The smallest A4 at or after t0 (the stack's fill time), None if the run ended before."""
    sel = (t >= t0) & np.isfinite(a4)
    return float(a4[sel].min()) if sel.any() else None


def fill_time(sched: HistoryStack) -> float:
    """The time at which a stack that appends every offered state is full: (N - 1) T_r."""
    return (sched.points - 1) * sched.record if math.isfinite(sched.record) else math.inf


def markdown_line(meta: dict[str, Any]) -> str:
    """The line under ``esorl compare``'s table for this peer (its ``meta["peers"]["history"]``):
    time to 1 % of Θ* of the stack and of the grid, A4 over time, the stack's counts."""

    def f(v: Any) -> str:
        return "never" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)

    def secs(v: Any) -> str:  # a time: "never" carries no unit
        return "never" if v is None else f"{f(v)} s"

    parts = []
    for variant in ("disturbed", "nominal"):
        d = meta.get(variant)
        if not d:
            continue
        grid = d.get("grid") or {}
        a4 = ", ".join(f"{k} {f(v)}" for k, v in (d.get("a4") or {}).items())
        parts.append(
            f"{variant}: time to 1 % of Θ* {secs(d.get('t_1pct'))} "
            f"(grid {secs(grid.get('t_1pct'))}), A4 {a4}; {d.get('stack_replaced')} of "
            f"{d.get('stack_offered')} states offered replaced a stored one"
        )
    return f"- {meta['label']} (Remark 6, Fig. 2a; no probing signal): " + "; ".join(parts)
