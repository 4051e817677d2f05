"""Closed-loop runs whose data points x^i of eq. (49) change at known times (issues 14, 15).

Two point sets change during a run (:mod:`esorl._core.points`): random points redrawn every T_d
seconds (:class:`~esorl._core.points.RandomPoints`) and a history stack of states recorded along
the trajectory every T_r seconds (:class:`~esorl._core.points.HistoryStack`, concurrent learning,
the paper's Fig. 2a). Both are "the learner's points are replaced at the times t_k = k T": the
run is a segmented solve, the one compiled :func:`esorl._loops.simulate.solve` called once per
segment [t_k, t_{k+1}] with the learner's point leaves (and weights) swapped — same shapes, so
no recompilation —, the loop state carried over (Γ's freeze of eq. (16) too: a segment that starts
frozen stays frozen) and the saved series stitched. Inside a segment the data-grid constants are
computed once from the segment's points (:meth:`~esorl.Learner.with_grid_cache`), as for the
fixed grid. The monitors (A4 of eq. (30), the grid Bellman RMS of eq. (49)) use the points in force
at each save time.

The law ``"pi"`` works with both: its discount α is a state of the loop, carried across the
swaps (it only decreases, :meth:`esorl._core.law_pi.PiLaw.extra_derivative`); the certificate
that gates it (:meth:`esorl._core.law_pi.PiLaw.gate`) is evaluated on the points in force, so it
holds at the points of each segment, not uniformly over all draws — and for a stack that holds
only a few states near the trajectory it constrains little (its empty slots are skipped). An
empty stack certifies nothing, so a file with a history stack and the law ``"pi"`` starts from the
largest discount, α(0) = max :data:`~esorl._core.learning.PI_DISCOUNTS`
(``esorl._config.experiment``); the critic's least-squares solve keeps Θ_v* = Θ_c while the stack
holds no informative state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._base.options import SolverOptions
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import Learner
from esorl._core.plant import Plant
from esorl._core.points import (
    HistoryStack,
    PointSchedule,
    RandomPoints,
    check_segments,
    initial_points,
)
from esorl._loops.interface import AbstractContinuousLoop
from esorl._loops.result import SimulationResult, loop_series
from esorl._loops.simulate import (
    ClosedLoop,
    initial_loop_state,
    save_times,
    solve,
    step_budget,
)
from esorl._loops.status import solver_status
from esorl._loops.types import LoopState, RawSolution

_solve_segment = eqx.filter_jit(solve)


def with_points(loop: AbstractContinuousLoop, points: Any, weights: Any) -> AbstractContinuousLoop:
    """The loop with its learner's data points (and weights, ``None``: 1/N) replaced and no grid
    cache (the solve computes it from the new points)."""
    lr = loop.controller.learner
    new = eqx.tree_at(
        lambda m: (m.points, m.grid_cache), lr, (jnp.asarray(points, dtype=float), None),
        is_leaf=lambda v: v is None,
    )  # fmt: skip
    new = new.with_weights(weights)
    return eqx.tree_at(lambda m: m.controller.learner, loop, new)


# --- the history stack ------------------------------------------------------------------------


@eqx.filter_jit
def _a4_of(learner: Learner, points: Array, weights: Array, theta_c: Array, Gamma: Array) -> Array:
    lr = eqx.tree_at(lambda m: m.points, learner, points).with_weights(weights)
    return lr.a4(theta_c, Gamma)


@eqx.filter_jit
def _a4_replacements(
    learner: Learner, points: Array, new: Array, theta_c: Array, Gamma: Array
) -> tuple[Array, Array]:
    """A4 of the full stack as it is, and with slot j replaced by ``new`` for every j."""
    ones = jnp.ones(points.shape[0])
    now = _a4_of(learner, points, ones, theta_c, Gamma)
    cand = jax.vmap(lambda j: points.at[j].set(new))(jnp.arange(points.shape[0]))
    return now, jax.vmap(lambda p: _a4_of(learner, p, ones, theta_c, Gamma))(cand)


@dataclass
class Stack:
    """The state of a :class:`~esorl._core.points.HistoryStack`: the slots, which hold a state,
    and when each was stored (for FIFO)."""

    points: np.ndarray
    filled: np.ndarray
    stored_at: np.ndarray
    replaced: int = 0
    offered: int = 0

    @classmethod
    def empty(cls, sched: HistoryStack) -> Stack:
        N = sched.points
        return cls(initial_points(sched), np.zeros(N, bool), np.full(N, -np.inf))

    def weights(self) -> np.ndarray:
        return self.filled.astype(float)

    def offer(self, sched: HistoryStack, learner: Learner, x: np.ndarray, t: float,
              theta_c: Array, Gamma: Array) -> None:  # fmt: skip
        """Record the state ``x`` at time ``t`` (the rule of :class:`HistoryStack`)."""
        self.offered += 1
        if not self.filled.all():
            j = int(np.argmin(self.filled))
        elif sched.rule == "fifo":
            j = int(np.argmin(self.stored_at))
        else:
            now, cand = _a4_replacements(
                learner, jnp.asarray(self.points), jnp.asarray(x), theta_c, Gamma
            )
            best = int(jnp.argmax(cand))
            if not float(cand[best]) > float(now):
                return
            j = best
        if self.filled[j]:
            self.replaced += 1
        self.points[j] = x
        self.filled[j] = True
        self.stored_at[j] = t


# --- the segmented solve ----------------------------------------------------------------------


@dataclass
class SegmentedRun:
    """What :func:`solve_segmented` returns: the stitched solve and what the points did."""

    raw: RawSolution  # ys stitched at ts (inf after a stop), the end of the last segment
    segments: list[tuple[float, float, np.ndarray, np.ndarray | None]]  # t0, t1, points, weights
    series_parts: list[tuple[AbstractContinuousLoop, np.ndarray, LoopState, int]]
    a4: np.ndarray  # A4 (eq. (30)) at each save time, with the points in force then
    stack: Stack | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def _windows(ts: np.ndarray, edges: np.ndarray) -> tuple[list[np.ndarray], int]:
    """For each segment k the indices of the save times in [t_k, t_{k+1}) ([.., t_K] for the
    last), and their largest count (the padded length of every segment's save times)."""
    K = len(edges) - 1
    seg = np.clip(np.searchsorted(edges, ts, side="right") - 1, 0, K - 1)
    idx = [np.nonzero(seg == k)[0] for k in range(K)]
    return idx, max(1, max(len(i) for i in idx))


def solve_segmented(
    loop: AbstractContinuousLoop,
    y0: LoopState,
    ts: np.ndarray,
    t_final: float,
    opts: SolverOptions,
    sched: PointSchedule,
) -> SegmentedRun:
    """Solve ``loop`` from ``y0`` on [0, t_final] saving at ``ts``, its learner's points replaced
    at t_k = k T by ``sched`` (module docstring). Stops at the first segment that stops early
    (divergence, solver failure)."""
    T = float(t_final)
    check_segments(T, sched)
    K = max(1, int(math.ceil(T / sched.period - 1e-9)))
    edges = np.minimum(np.arange(K + 1) * sched.period, T)
    edges[-1] = T
    idx, M = _windows(ts, edges)
    max_steps = step_budget(opts, min(sched.period, T))
    eso = loop.controller.eso
    stack = Stack.empty(sched) if isinstance(sched, HistoryStack) else None
    y = y0
    active = jnp.asarray(True)
    n_ts = len(ts)
    ys_all: LoopState | None = None
    a4 = np.full(n_ts, np.nan)
    segments: list[tuple[float, float, np.ndarray, np.ndarray | None]] = []
    parts: list[tuple[AbstractContinuousLoop, np.ndarray, LoopState, int]] = []
    t_gamma = math.inf
    steps = 0
    raw_k: RawSolution | None = None
    t_end = 0.0
    for k in range(K):
        t0, t1 = float(edges[k]), float(edges[k + 1])
        if isinstance(sched, RandomPoints):
            pts, w = sched.draw(k), None
        else:
            assert stack is not None
            c = y.ctrl
            xb = np.asarray(eso.output(c.xhat))[:-1]
            stack.offer(sched, loop.controller.learner, xb, t0, c.theta_c, c.Gamma)
            pts, w = stack.points.copy(), stack.weights()
        lp = with_points(loop, pts, w)
        sel = idx[k]
        tk = np.full(M, t1)
        tk[: len(sel)] = ts[sel]
        raw_k = _solve_segment(
            lp, y, jnp.asarray(tk), jnp.asarray(t1), opts, max_steps,
            t_start=jnp.asarray(t0), gamma_active0=active,
        )  # fmt: skip
        steps += int(raw_k.num_steps)
        if math.isfinite(float(raw_k.t_gamma)) and not math.isfinite(t_gamma):
            t_gamma = float(raw_k.t_gamma)
            active = jnp.asarray(False)
        segments.append((t0, t1, pts, w))
        t_end = float(raw_k.t_end)
        ys_k = jax.tree_util.tree_map(np.asarray, raw_k.ys)
        if ys_all is None:
            ys_all = jax.tree_util.tree_map(
                lambda a: np.full((n_ts,) + a.shape[1:], np.inf, a.dtype), ys_k
            )
        n_sel = len(sel)
        valid = tk[:n_sel] <= t_end + 1e-12
        for dst, src in zip(jax.tree_util.tree_leaves(ys_all), jax.tree_util.tree_leaves(ys_k),
                            strict=True):  # fmt: skip
            dst[sel[valid]] = src[:n_sel][valid]
        kept = int(valid.sum())
        if kept:
            part_ys = _zero_from(ys_k, kept)
            parts.append((lp, tk, part_ys, kept))
            a4[sel[valid]] = np.asarray(_a4_series(lp.controller.learner, part_ys.ctrl))[:kept]
        stopped = (
            bool(raw_k.diverged)
            or not bool(raw_k.result_ok)
            or t_end < t1 - 1e-9 * max(1.0, abs(t1))
        )
        y = raw_k.y_end
        if stopped:
            break
    assert raw_k is not None and ys_all is not None
    raw = RawSolution(
        ys_all, raw_k.y_end, jnp.asarray(t_end), jnp.asarray(t_gamma), raw_k.diverged,
        raw_k.result_ok, jnp.asarray(steps), raw_k.result,
    )  # fmt: skip
    meta: dict[str, Any] = {"points_schedule": sched.describe(), "segments": len(segments)}
    if stack is not None:
        meta.update(stack_offered=stack.offered, stack_replaced=stack.replaced,
                    stack_filled=int(stack.filled.sum()))  # fmt: skip
    return SegmentedRun(raw, segments, parts, a4, stack, meta)


def _zero_from(ys: LoopState, kept: int) -> LoopState:
    """The saved states with the entries from ``kept`` on (padding, after a stop) zeroed."""

    def one(a: np.ndarray) -> np.ndarray:
        keep = (np.arange(a.shape[0]) < kept).reshape((-1,) + (1,) * (a.ndim - 1))
        return np.where(keep, a, 0.0)

    return jax.tree_util.tree_map(one, ys)


@eqx.filter_jit
def _a4_series(learner: Learner, ctrl: ControllerState) -> Array:
    return jax.vmap(learner.a4)(ctrl.theta_c, ctrl.Gamma)


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _a4_draws(learner: Learner, pts: Array, w: Array, tc: Array, G: Array) -> Array:
    return jax.vmap(lambda p: _a4_of(learner, p, w, tc, G))(pts)


def a4_of_draws(
    learner: Learner, sched: RandomPoints, t_final: float, theta_c: Any, Gamma: Any
) -> tuple[float, float, int]:
    """A4 (eq. (30)) at Θ_c, Γ (the start's) for every draw in [0, t_final): the first draw's, the
    smallest and the draw k that gives it (what ``esorl check`` reports for redrawn points)."""
    K = check_segments(float(t_final), sched)
    tc, G = jnp.asarray(theta_c), jnp.asarray(Gamma)
    ones = jnp.ones(sched.points)
    chunk = max(1, min(K, 256, 2_000_000 // max(1, sched.points)))  # draws per compiled call
    vals = np.empty(K)
    for k0 in range(0, K, chunk):
        ks = [min(k, K - 1) for k in range(k0, k0 + chunk)]  # the last chunk padded
        pts = jnp.asarray(np.stack([sched.draw(k) for k in ks]))
        out = np.asarray(_a4_draws(learner, pts, ones, tc, G))
        n = min(chunk, K - k0)
        vals[k0 : k0 + n] = out[:n]
    k_min = int(np.argmin(vals))
    return float(vals[0]), float(vals[k_min]), k_min


def simulate_segmented(
    plant: Plant,
    controller: ControlLaw,
    sched: PointSchedule,
    x0: Any,
    z0: Any = None,
    state0: ControllerState | None = None,
    t_final: float = 20.0,
    options: SolverOptions | None = None,
    theta_ref: Any = None,
    set_box: Any = None,
    name: str = "run",
) -> SimulationResult:
    """:func:`esorl.simulate` with the data points replaced by ``sched`` during the run.

    The result's ``a4`` and ``bellman_rms`` series use the points in force at each save time;
    its status checks the learned policy on the last segment's points. ``meta`` holds the
    schedule, the number of segments, ``a4_first_draw``/``a4_min_draws`` (redrawn points: A4 at
    Θ_c(0), Γ(0) of the first draw and the smallest over the draws) and the stack's counts.
    """
    opts = options or SolverOptions()
    T = float(t_final)
    cstate = controller.init_state() if state0 is None else state0
    y0 = initial_loop_state(plant, controller, x0, z0, cstate)
    ts = save_times(T, opts.save_dt)
    loop = ClosedLoop(plant, controller)
    t_start = time.perf_counter()
    run = solve_segmented(loop, y0, ts, T, opts, sched)
    wall = time.perf_counter() - t_start
    t_end = float(run.raw.t_end)
    chunks = [loop_series(lp, tk, ys, kept) for lp, tk, ys, kept in run.series_parts]
    series = {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}
    last = run.series_parts[-1][0]
    res = SimulationResult.from_series(
        last, series, status=solver_status(last, run.raw, t_end, T, opts), t_end=t_end,
        t_final=T, wall_s=wall, n_steps=int(run.raw.num_steps), t_gamma=float(run.raw.t_gamma),
        theta_ref=theta_ref, set_box=set_box, name=name,
    )  # fmt: skip
    res.meta.update(run.meta)
    if isinstance(sched, RandomPoints):
        first, low, k = a4_of_draws(controller.learner, sched, T, cstate.theta_c, cstate.Gamma)
        res.meta.update(a4_first_draw=first, a4_min_draws=low, a4_min_draw_index=k)
    return res
