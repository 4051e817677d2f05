"""The critic/actor basis φ(x) (eq. (25)-(26)), its polynomial families, and the data points x^i of
eq. (49) (Remark 8)."""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from numpy.typing import ArrayLike

from esorl._base import validate as V
from esorl._base.options import check_count
from esorl._base.runtime import device_array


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
            shape = jax.eval_shape(phi, device_array(np.zeros(self.n))).shape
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
        """φ_x(x) = ∂φ/∂x, shape (l, n): written out for a polynomial family
        (:class:`MonomialPhi`), else by forward-mode autodiff."""
        if isinstance(self.phi, MonomialPhi):
            return self.phi.jacobian(x)
        return jax.jacfwd(self.phi)(x)

    @classmethod
    def polynomial(
        cls,
        n: int,
        degrees: Sequence[int] = (2,),
        states: Sequence[int] | None = None,
        even: bool = False,
    ) -> Basis:
        """Every monomial of x_1..x_n of the total degrees ``degrees`` (:func:`monomials`: the
        order, ``states`` and ``even``), named as math text (``x_1^2 x_2``).

        ``Basis.polynomial(2)`` is Example 1's [x1², x1x2, x2²]; ``Basis.polynomial(2, [2, 4])``
        adds the 5 quartic terms. The TOML's ``basis = { kind = "polynomial", degrees = [2, 4] }``
        is the same family.
        """
        n = int(V.scalar("Basis.n", n, low=1, low_open=False, integer=True))
        exps = tuple(monomials(n, degrees, states, even))
        return _polynomial(cls, n, exps)


#: The largest total degree of a polynomial basis family.
MAX_DEGREE = 12


def monomials(
    n: int,
    degrees: Sequence[int] = (2,),
    states: Sequence[int] | None = None,
    even: bool = False,
) -> list[tuple[int, ...]]:
    """The exponents (e_1..e_n) of every monomial x_1^e_1 ... x_n^e_n of the total degrees
    ``degrees``, in the documented order: by degree as given, within one degree graded
    lexicographically (x_1 first: x1², x1x2, x1x3, x2², x2x3, x3² for n = 3, degree 2, the
    order of ``itertools.combinations_with_replacement``).

    Parameters
    ----------
    n : int
        The number of states.
    degrees : sequence of int
        Total degrees, each in 1..:data:`MAX_DEGREE`, distinct (e.g. ``[2, 4]``).
    states : sequence of int, optional
        The states (1-based) the monomials are made of; the others do not appear (default: all).
    even : bool
        Only monomials whose every exponent is even (x1², x1²x2², x2⁴: a V that is even in each
        state separately, as for a plant symmetric in each state).
    """
    degs = _degrees(degrees)
    if states is None:
        use = list(range(n))
    else:
        if not isinstance(states, list | tuple) or not states:
            raise V.fail("basis.states", states, f"a non-empty list of states in 1..{n}")
        for k in states:
            V.scalar(
                "basis.states", k, low=1, high=n, low_open=False, high_open=False, integer=True
            )
        if len(set(int(k) for k in states)) != len(states):
            raise V.fail("basis.states", list(states), "distinct states")
        use = sorted(int(k) - 1 for k in states)
    size = sum(math.comb(len(use) + d - 1, d) for d in degs)
    check_count("learning.basis_size", size, "basis (its size l: every monomial of the degrees)")
    out = []
    for d in degs:
        for combo in itertools.combinations_with_replacement(use, d):
            e = [0] * n
            for i in combo:
                e[i] += 1
            if not even or all(v % 2 == 0 for v in e):
                out.append(tuple(e))
    if not out:
        raise V.fail(
            "basis",
            {"degrees": degs, "states": states, "even": even},
            "a family with at least one monomial (even = true needs even degrees)",
        )
    return out


def _degrees(degrees: object) -> list[int]:
    if not isinstance(degrees, list | tuple) or not degrees:
        raise V.fail("basis.degrees", degrees, f"a non-empty list of degrees in 1..{MAX_DEGREE}")
    out = [
        int(
            V.scalar(
                "basis.degrees",
                d,
                low=1,
                high=MAX_DEGREE,
                low_open=False,
                high_open=False,
                integer=True,
            )
        )
        for d in degrees
    ]
    if len(set(out)) != len(out):
        raise V.fail("basis.degrees", list(degrees), "distinct degrees")
    return out


def monomial_name(e: Sequence[int]) -> str:
    """Math text of x_1^e_1 ... x_n^e_n: ``x_1^2 x_2``, ``x_1 x_3``."""
    return " ".join(f"x_{i + 1}" + (f"^{k}" if k > 1 else "") for i, k in enumerate(e) if k)


def monomial_expression(e: Sequence[int]) -> str:
    """The TOML expression of x_1^e_1 ... x_n^e_n: ``x1**2*x2``."""
    return "*".join(f"x{i + 1}" + (f"**{k}" if k > 1 else "") for i, k in enumerate(e) if k)


def family(spec: object, n: int) -> tuple[list[str], list[str]]:
    """The TOML's ``basis = { kind = "polynomial", degrees = [...], states = [...], even = ... }``
    as expressions (``x1**2*x2``) and math-text names (``x_1^2 x_2``), in the order of
    :func:`monomials`."""
    if not isinstance(spec, dict) or spec.get("kind") != "polynomial":
        raise V.fail(
            "basis",
            spec,
            'a list of expressions or { kind = "polynomial", degrees = [2, 4] } (optional: '
            "states = [1, 2], even = true)",
        )
    V.keys("basis", spec, ("kind", "degrees", "states", "even"))
    even = spec.get("even", False)
    if not isinstance(even, bool):
        raise V.fail("basis.even", even, "true or false")
    exps = monomials(n, V.required("basis", spec, "degrees"), spec.get("states"), even)
    return [monomial_expression(e) for e in exps], [monomial_name(e) for e in exps]


@dataclass(frozen=True)
class MonomialPhi:
    """φ(x) = (x^e)_j for the exponents ``exps`` (a polynomial family, :func:`monomials`), with
    its Jacobian written out, ∂x^e/∂x_k = e_k x^(e - 1_k), each as one gather of the coordinates
    and one product over them (padded with 1): a handful of operations to trace and compile
    whatever l, where φ as sympy expressions turned into JAX, differentiated by ``jax.jacfwd``,
    traces every monomial and its n tangents (issue 25: n = 6, degrees [2, 4], l = 147).
    Compares by value (one trace per family)."""

    n: int
    exps: tuple[tuple[int, ...], ...]

    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The factor indices of φ (l, d), of φ_x (l, n, d - 1) and e_k (l, n); index n is the
        padding 1 (d = the largest degree)."""
        d = max(max(sum(e) for e in self.exps), 1)
        phi = np.full((len(self.exps), d), self.n, dtype=np.int32)
        jac = np.full((len(self.exps), self.n, max(d - 1, 1)), self.n, dtype=np.int32)
        mult = np.zeros((len(self.exps), self.n))
        for j, e in enumerate(self.exps):
            f = _factors(e)
            phi[j, : len(f)] = f
            for k in range(self.n):
                if e[k]:
                    r = _factors(tuple(v - (i == k) for i, v in enumerate(e)))
                    jac[j, k, : len(r)] = r
                    mult[j, k] = e[k]
        return phi, jac, mult

    def __call__(self, x: Array) -> Array:
        idx, _, _ = self._tables()
        xp = jnp.concatenate([x, jnp.ones((1,), dtype=x.dtype)])
        return jnp.prod(xp[idx], axis=-1)

    def jacobian(self, x: Array) -> Array:
        """∂φ/∂x, shape (l, n)."""
        _, idx, mult = self._tables()
        xp = jnp.concatenate([x, jnp.ones((1,), dtype=x.dtype)])
        return jnp.asarray(mult, dtype=x.dtype) * jnp.prod(xp[idx], axis=-1)


def _factors(e: Sequence[int]) -> tuple[int, ...]:
    """The coordinates of x^e with their multiplicity: (0, 0, 2) for x1² x3."""
    return tuple(i for i, v in enumerate(e) for _ in range(v))


def family_phi(spec: dict[str, Any], n: int) -> MonomialPhi:
    """The :class:`MonomialPhi` of a family ``spec`` that :func:`family` accepted (the same
    monomials in the same order)."""
    exps = monomials(n, spec["degrees"], spec.get("states"), spec.get("even", False))
    return MonomialPhi(n, tuple(exps))


@functools.lru_cache(maxsize=64)
def _polynomial(cls: type[Basis], n: int, exps: tuple[tuple[int, ...], ...]) -> Basis:
    """The basis of the monomials ``exps``, one object per family (so that compiled functions of
    it are traced once per process)."""
    return cls(MonomialPhi(n, exps), n, [monomial_name(ex) for ex in exps])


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
