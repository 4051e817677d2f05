"""Data point sets x^i of eq. (49) whose size N does not grow as aⁿ (issue 15).

The grid of Remark 8 (:func:`esorl._core.basis.grid`) has aⁿ points, and every step of the
learning laws (15)-(17) evaluates the Bellman error δ_i of eq. (49) on all of them: 3⁶ = 729 points
for n = 6, 3⁸ = 6561 for n = 8. What the laws need from the points is A4 (eq. 30): the regressors
μ_i must span R^l, which takes N >= l points in general position, not a full tensor grid. This
module builds point sets of a size chosen independently of n:

* :func:`sobol`, :func:`halton`: scrambled quasi-random sequences over the box
  (:mod:`scipy.stats.qmc`, seeded, so the same seed gives the same points);
* :func:`uniform`: independent uniform points over the box (seeded);
* :func:`smolyak`: the sparse grid of nested Clenshaw-Curtis nodes of a level L, whose size grows
  polynomially in n (1, 1 + 2n, 2n² + 2n + 1, ... points for L = 0, 1, 2, ...).

:func:`point_set` is what the TOML's ``[learning] grid = { kind = ..., ... }`` calls. The points
are fixed during a run (redrawing them every T_d seconds is not implemented).
"""

from __future__ import annotations

import itertools
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from esorl._base import validate as V
from esorl._base.options import check

#: The ``kind`` values of ``[learning] grid`` (``"grid"``: the aⁿ grid of Remark 8).
KINDS = ("grid", "sobol", "halton", "uniform", "smolyak")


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
    """
    from scipy.stats import qmc

    b, N = check_box(box), _count(points)
    gen = qmc.Sobol(d=b.shape[0], scramble=True, seed=_seed(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "balance properties ... powers of 2"
        unit = gen.random(N)
    return _scale(unit, b)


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
        raise V.fail("grid.kind", kind, " or ".join(repr(k) for k in KINDS[1:]))
    allowed = ("kind", "box", "level") if kind == "smolyak" else ("kind", "box", "points", "seed")
    V.keys("grid", spec, allowed)
    box = check_box(V.required("grid", spec, "box"), n)
    if kind == "smolyak":
        return smolyak(box, V.required("grid", spec, "level")), box
    N = V.required("grid", spec, "points")
    seed = spec.get("seed", 0)
    make = {"sobol": sobol, "halton": halton, "uniform": uniform}[kind]
    return make(box, N, seed), box
