"""The critic/actor basis φ(x) (eq. 25-26) and the data points x^i of eq. (49) (Remark 8)."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from numpy.typing import ArrayLike

from esorl._base import validate as V


class Basis(eqx.Module):
    """Activation functions φ: R^n -> R^l, with φ_x computed by automatic differentiation.

    Parameters
    ----------
    phi : callable
        ``phi(x)`` -> array of shape ``(l,)``.
    n : int
        State dimension.
    names : sequence of str, optional
        Labels of the l functions (for plots and reports).
    """

    phi: Callable[[Array], Array] = eqx.field(static=True)
    n: int = eqx.field(static=True)
    size: int = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, phi: Callable[[Array], Array], n: int, names: Sequence[str] | None = None):
        self.phi = V.callable_("Basis.phi", phi)
        self.n = int(V.scalar("Basis.n", n, low=1, low_open=False, integer=True))
        try:
            shape = jax.eval_shape(phi, jnp.zeros(self.n)).shape
        except Exception as err:
            raise V.fail(
                "Basis.phi", phi, f"a JAX function of x (length {self.n}): {err}"
            ) from None
        if len(shape) != 1 or shape[0] < 1:
            raise V.fail("Basis.phi", f"output of shape {shape}", "a vector of l >= 1 functions")
        self.size = int(shape[0])
        if names is None:
            names = [f"phi{i + 1}" for i in range(self.size)]
        if len(names) != self.size:
            raise V.fail("Basis.names", list(names), f"{self.size} names")
        self.names = tuple(str(s) for s in names)

    def __call__(self, x: Array) -> Array:
        """φ(x), shape (l,)."""
        return self.phi(x)

    def jacobian(self, x: Array) -> Array:
        """φ_x(x) = ∂φ/∂x, shape (l, n), by forward-mode autodiff."""
        return jax.jacfwd(self.phi)(x)


def grid(box: ArrayLike, points: int | ArrayLike) -> np.ndarray:
    """An a×…×a grid over a box (Remark 8), as an array of shape (N, n).

    Parameters
    ----------
    box : sequence of (low, high)
        One interval per state, the compact set X.
    points : int or sequence of int
        Points per axis (a), the same for all axes or one per axis; a >= 1.
    """
    b = np.asarray(box, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2:
        raise V.fail("grid.box", box, "a list of [low, high] pairs, one per state")
    if not np.isfinite(b).all() or (b[:, 1] <= b[:, 0]).any():
        raise V.fail("grid.box", box, "finite intervals with low < high")
    n = b.shape[0]
    if isinstance(points, int | float | np.integer):
        counts = [int(V.scalar("grid.points", points, low=1, low_open=False, integer=True))] * n
    else:
        pv = V.vector("grid.points", points, n)
        counts = [int(V.scalar("grid.points", p, low=1, low_open=False, integer=True)) for p in pv]
    axes = [
        np.linspace(lo, hi, a) if a > 1 else np.array([(lo + hi) / 2])
        for (lo, hi), a in zip(b, counts, strict=True)
    ]
    return np.array(list(itertools.product(*axes)), dtype=float)


def points_box(points: ArrayLike) -> np.ndarray:
    """The smallest box holding the data points, (n, 2): the set X where none is given (a grid's
    points span its box; :func:`esorl.experiment`, :func:`esorl.simulate`)."""
    p = np.asarray(points, dtype=float)
    return np.stack([p.min(axis=0), p.max(axis=0)], axis=1)


def check_points(points: object, n: int) -> np.ndarray:
    """User-given data points: an (N, n) array of finite numbers, N >= 1."""
    arr = np.asarray(points, dtype=float) if not isinstance(points, np.ndarray) else points
    if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] < 1:
        raise V.fail("grid.points", points, f"a list of points, each of length n = {n}")
    if not np.isfinite(arr).all():
        raise V.fail("grid.points", points, "finite coordinates")
    return arr.astype(float)
