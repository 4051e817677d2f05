"""Data point sets x^i of eq. (49) whose size N does not grow as aⁿ (issue 15).

The grid of Remark 8 (:func:`esorl._core.basis.grid`) has aⁿ points, and every step of the
learning laws (15)-(17) evaluates the Bellman error δ_i of eq. (49) on all of them: 3⁶ = 729 points
for n = 6, 3⁸ = 6561 for n = 8. What the laws need from the points is A4 (eq. (30)): the regressors
μ_i must span R^l, which takes N >= l points in general position, not a full tensor grid. This
module builds point sets of a size chosen independently of n:

* :func:`sobol`, :func:`halton`: scrambled quasi-random sequences over the box
  (:mod:`scipy.stats.qmc`, seeded, so the same seed gives the same points);
* :func:`uniform`: independent uniform points over the box (seeded);
* :func:`smolyak`: the sparse grid of nested Clenshaw-Curtis nodes of a level L, whose size grows
  polynomially in n (1, 1 + 2n, 2n² + 2n + 1, ... points for L = 0, 1, 2, ...).

Point sets that change during a run (issue 15 item 1, issue 14 item 3c), integrated segment by
segment by :mod:`esorl._loops.segmented`:

* :class:`RandomPoints` (``kind = "random"``): N uniform points over the box, redrawn every T_d
  seconds; draw k is :func:`uniform` with the seed sequence (seed, k), so the same seed gives
  the same numbers whatever the horizon;
* :class:`HistoryStack` (``kind = "history"``): concurrent learning with a recorded history
  stack (Remark 6, Fig. 2a): N states x̄ recorded along the trajectory every T_r seconds,
  managed by Chowdhary's rule (``"svd"``) or first-in first-out (``"fifo"``).

:func:`point_set` is what the TOML's ``[learning] grid = { kind = ..., ... }`` calls;
:func:`schedule` builds the moving kinds.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from esorl._base import export_cache
from esorl._base import validate as V
from esorl._base.options import MAX_SEGMENTS, check, check_ratio

#: The ``kind`` values of ``[learning] grid`` (``"grid"``: the aⁿ grid of Remark 8).
KINDS = ("grid", "sobol", "halton", "uniform", "smolyak")
#: The kinds whose points change during a run (:func:`schedule`, :mod:`esorl._loops.segmented`).
MOVING_KINDS = ("random", "history")
#: The stack management rules of ``kind = "history"`` (:class:`HistoryStack`).
STACK_RULES = ("svd", "fifo")


def check_box(box: ArrayLike, n: int | None = None) -> np.ndarray:
    """The compact set X as an (n, 2) array of finite intervals ``[low, high]`` with low < high."""
    try:
        b = np.asarray(box, dtype=float)
    except (TypeError, ValueError):
        raise V.fail("grid.box", box, "a list of [low, high] pairs, one per state") from None
    if b.ndim != 2 or b.shape[1] != 2 or (n is not None and b.shape[0] != n):
        what = f"{n} intervals [low, high]" if n is not None else "[low, high] pairs"
        raise V.fail("grid.box", box, what)
    if not np.isfinite(b).all() or (b[:, 1] <= b[:, 0]).any():
        raise V.fail("grid.box", box, "finite intervals with low < high")
    return b


def _scale(unit: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Points of [0, 1]ⁿ mapped affinely onto the box."""
    lo, hi = box[:, 0], box[:, 1]
    return lo + unit * (hi - lo)


def _count(points: Any) -> int:
    return int(check("learning.grid.points", points))


def _seed(seed: Any) -> int:
    return int(check("learning.grid.seed", seed))


def sobol(box: ArrayLike, points: int, seed: int = 0) -> np.ndarray:
    """N points of a scrambled Sobol sequence over the box, shape (N, n).

    Parameters
    ----------
    box : sequence of (low, high)
        One interval per state, the compact set X.
    points : int
        N >= 1. Powers of two keep the sequence's balance properties; other N take its first N
        points (SciPy's warning about that is silenced: A4 is what matters here).
    seed : int
        Seed of the Owen scrambling (the same seed gives the same points).

    The points of [0, 1]ⁿ are SciPy's (``scipy.stats.qmc.Sobol``), kept in the export cache
    where it is on (:func:`esorl._base.export_cache.cached_array`, keyed by n, N, the seed and
    the library versions every key of that cache holds, SciPy's and NumPy's among them): a warm
    ``esorl check`` does not import ``scipy.stats`` (0.5-1 s) for its validation points.
    """
    b, N, s = check_box(box), _count(points), _seed(seed)
    n = b.shape[0]
    unit = export_cache.cached_array("sobol", f"d={n};N={N};seed={s}", lambda: _sobol_unit(n, N, s))
    return _scale(unit, b)


def _sobol_unit(n: int, N: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    gen = qmc.Sobol(d=n, scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "balance properties ... powers of 2"
        return gen.random(N)


def halton(box: ArrayLike, points: int, seed: int = 0) -> np.ndarray:
    """N points of a scrambled Halton sequence over the box, shape (N, n), seeded as
    :func:`sobol`."""
    from scipy.stats import qmc

    b, N = check_box(box), _count(points)
    gen = qmc.Halton(d=b.shape[0], scramble=True, seed=_seed(seed))
    return _scale(gen.random(N), b)


def uniform(box: ArrayLike, points: int, seed: int = 0) -> np.ndarray:
    """N independent uniform points over the box, shape (N, n) (NumPy's ``default_rng(seed)``)."""
    b, N = check_box(box), _count(points)
    return _scale(np.random.default_rng(_seed(seed)).random((N, b.shape[0])), b)


def _cc_nodes(i: int) -> np.ndarray:
    """The nested Clenshaw-Curtis nodes of level i >= 1 on [-1, 1]: 1 node (0) for i = 1, else
    m = 2^(i-1) + 1 nodes cos(π j / (m - 1)), j = 0..m-1."""
    if i == 1:
        return np.zeros(1)
    m = 2 ** (i - 1) + 1
    nodes = np.cos(np.pi * np.arange(m) / (m - 1))
    nodes[np.abs(nodes) < 1e-15] = 0.0
    return nodes


def smolyak(box: ArrayLike, level: int) -> np.ndarray:
    """The Smolyak sparse grid of nested Clenshaw-Curtis nodes of a level L over the box.

    The union, over the multi-indices i ∈ {1, 2, ...}ⁿ with Σ (i_k - 1) <= L, of the tensor
    products of the one-dimensional node sets of levels i_k (:func:`_cc_nodes`); the node sets are
    nested, so the union has no repeats. L = 0: the centre of the box; L = 1: the centre and the
    2n face centres; L = 2: 2n² + 2n + 1 points, among them (±1, ±1) in every pair of axes, which
    a quadratic basis needs (A4: every product x_j x_k must vary over the points).

    Parameters
    ----------
    box : sequence of (low, high)
        One interval per state.
    level : int
        L >= 0.
    """
    b = check_box(box)
    n = b.shape[0]
    L = int(check("learning.grid.level", level))
    seen: set[tuple[float, ...]] = set()
    out: list[tuple[float, ...]] = []
    # only the multi-indices with at most L entries above 1 contribute; enumerate those directly
    for active in range(min(n, L) + 1):
        for axes in itertools.combinations(range(n), active):
            for extra in itertools.product(range(1, L + 1), repeat=active):
                if sum(extra) > L:
                    continue
                levels = [1] * n
                for ax, e in zip(axes, extra, strict=True):
                    levels[ax] = 1 + e
                for p in itertools.product(*(_cc_nodes(i) for i in levels)):
                    if p not in seen:
                        seen.add(p)
                        out.append(p)
    unit = (np.asarray(out, dtype=float).reshape(-1, n) + 1.0) / 2.0
    return _scale(unit, b)


def point_set(spec: dict[str, Any], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The data points and the box of ``[learning] grid = { kind = ..., box = ..., ... }``.

    ``kind = "sobol" | "halton" | "uniform"`` with ``points = N`` and ``seed`` (default 0);
    ``kind = "smolyak"`` with ``level = L``. (``kind = "grid"`` is the aⁿ grid, built by the
    caller.)

    Returns
    -------
    points : array, shape (N, n)
    box : array, shape (n, 2)
    """
    kind = spec.get("kind", "grid")
    if kind not in KINDS or kind == "grid":
        raise V.fail("grid.kind", kind, " or ".join(repr(k) for k in KINDS[1:] + MOVING_KINDS))
    allowed = ("kind", "box", "level") if kind == "smolyak" else ("kind", "box", "points", "seed")
    V.keys("grid", spec, allowed)
    box = check_box(V.required("grid", spec, "box"), n)
    if kind == "smolyak":
        return smolyak(box, V.required("grid", spec, "level")), box
    N = V.required("grid", spec, "points")
    seed = spec.get("seed", 0)
    make = {"sobol": sobol, "halton": halton, "uniform": uniform}[kind]
    return make(box, N, seed), box


@dataclass(frozen=True)
class RandomPoints:
    """N uniform random points over the box, redrawn every ``redraw`` = T_d seconds (seeded).

    Draw k (in force on [k T_d, (k + 1) T_d)) is :func:`uniform` with NumPy's
    ``default_rng([seed, k])``: deterministic, and the draws of a longer horizon extend those of
    a shorter one.
    """

    box: np.ndarray
    points: int
    seed: int
    redraw: float

    @property
    def period(self) -> float:
        """T_d, the time between two draws (s)."""
        return self.redraw

    def draw(self, k: int) -> np.ndarray:
        """The points of draw k, shape (N, n)."""
        rng = np.random.default_rng([self.seed, int(k)])
        return _scale(rng.random((self.points, self.box.shape[0])), self.box)

    def describe(self) -> dict[str, Any]:
        return {"kind": "random", "points": self.points, "seed": self.seed, "redraw": self.redraw}


@dataclass(frozen=True)
class HistoryStack:
    """Concurrent learning with a recorded history stack instead of the grid (Remark 6, Fig. 2a).

    Every ``record`` = T_r seconds the ESO output x̄ (eq. (28), its first n components) is offered
    to a stack of N slots; the Bellman error is extrapolated with the nominal model (eq. (49)) at
    the stored states, exactly as at the grid points. While the stack is not full the state is
    appended and the sums of eq. (15)-(17) run over the stored points only (each weighed 1/p for
    p stored points, :attr:`esorl.Learner.weights`). Once full, ``rule``:

    * ``"svd"`` (Chowdhary and Johnson's singular-value-maximising rule): the new state replaces
      the stored one whose replacement gives the largest λmin(Σ μ_i μ_iᵀ/ρ_i) (the A4 matrix of
      eq. (30) at the current Θ_c, Γ: the squared smallest singular value of the stack's
      regressors μ_i/√ρ_i), and only if that exceeds the stack's current value;
    * ``"fifo"``: the new state replaces the oldest.
    """

    box: np.ndarray
    points: int
    record: float
    rule: str = "svd"

    @property
    def period(self) -> float:
        """T_r, the time between two recordings (s)."""
        return self.record

    def describe(self) -> dict[str, Any]:
        return {"kind": "history", "points": self.points, "record": self.record, "rule": self.rule}


PointSchedule = RandomPoints | HistoryStack


def schedule(spec: dict[str, Any], n: int) -> PointSchedule:
    """The moving point set of ``[learning] grid = { kind = "random" | "history", ... }``.

    ``kind = "random"``: ``box``, ``points = N``, ``redraw = T_d`` (s), ``seed`` (default 0).
    ``kind = "history"``: ``box`` (the set X), ``points = N`` (the stack size), ``record = T_r``
    (s), ``rule = "svd" | "fifo"`` (default ``"svd"``).
    """
    kind = spec.get("kind")
    if kind not in MOVING_KINDS:
        raise V.fail("grid.kind", kind, " or ".join(repr(k) for k in MOVING_KINDS))
    if kind == "random":
        V.keys("grid", spec, ("kind", "box", "points", "seed", "redraw"))
        box = check_box(V.required("grid", spec, "box"), n)
        N = _count(V.required("grid", spec, "points"))
        T = check("learning.grid.redraw", V.required("grid", spec, "redraw"), "grid.redraw")
        return RandomPoints(box, N, _seed(spec.get("seed", 0)), float(T))
    V.keys("grid", spec, ("kind", "box", "points", "record", "rule"))
    box = check_box(V.required("grid", spec, "box"), n)
    N = _count(V.required("grid", spec, "points"))
    T = check("learning.grid.record", V.required("grid", spec, "record"), "grid.record")
    rule = spec.get("rule", "svd")
    if rule not in STACK_RULES:
        raise V.fail("grid.rule", rule, " or ".join(repr(r) for r in STACK_RULES))
    return HistoryStack(box, N, float(T), rule)


def initial_points(sched: PointSchedule) -> np.ndarray:
    """The points the learner holds at t = 0: the first draw, or (a stack, empty before its
    first recording) N copies of the centre of the box."""
    if isinstance(sched, RandomPoints):
        return sched.draw(0)
    centre = sched.box.mean(axis=1)
    return np.tile(centre, (sched.points, 1))


def check_segments(t_final: float, sched: PointSchedule, name: str | None = None) -> int:
    """The number of segments t_final / T of a run with this schedule, at most
    :data:`esorl._base.options.MAX_SEGMENTS` (a ConfigError naming the period otherwise)."""
    key = name or ("grid.redraw" if isinstance(sched, RandomPoints) else "grid.record")
    check_ratio(t_final, sched.period, MAX_SEGMENTS, key, "segments")
    return max(1, int(np.ceil(t_final / sched.period - 1e-9)))
