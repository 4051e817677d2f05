"""The plant in normal form (eq. (1)), its nominal model (eq. (2), Remark 1) and the cost
(eq. (24)).

All functions are pure JAX functions of single (unbatched) vectors.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.options import check
from esorl._base.products import SUMS, Products
from esorl._base.runtime import device_array
from esorl._core.saturation import saturate

PlantFn = Callable[[Array, Array, Array, Array], Array]


def _with_time(fn: Callable[..., Any], name: str) -> PlantFn:
    """Accept ``fn(x, z, w)`` or ``fn(x, z, w, t)`` and return the 4-argument form."""
    V.callable_(name, fn)
    try:
        params = inspect.signature(fn).parameters.values()
        npos = sum(
            p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
            for p in params
        )
        varargs = any(p.kind == p.VAR_POSITIONAL for p in params)
    except (TypeError, ValueError):
        npos, varargs = 4, False
    if varargs or npos >= 4:
        return fn
    if npos == 3:
        return lambda x, z, w, t: fn(x, z, w)
    raise V.fail(name, fn, "a function f(x, z, w) or f(x, z, w, t)")


def _no_zero_dynamics(x: Array, z: Array, w: Array, t: Array) -> Array:
    return jnp.zeros((0,))


def _zero_disturbance(t: Array) -> Array:
    return jnp.zeros(())


class Plant(eqx.Module):
    """A SISO plant in the normal form of eq. (1).

    ``ż = f_z(x, z, ω)``, ``ẋ_i = x_{i+1}`` (i < n), ``ẋ_n = f(x, z, ω) + g(x, z, ω) u``,
    ``y = x_1``.

    Parameters
    ----------
    n : int
        Relative degree (length of x), n >= 1.
    f, g : callable
        Uncertain drift and control coefficient, ``f(x, z, w)`` or ``f(x, z, w, t)`` -> scalar.
    zero_dynamics : callable, optional
        ``f_z(x, z, w[, t])`` -> vector of length ``p`` (Assumption A2). Omit for p = 0.
    p : int
        Dimension of z (0 when there are no zero dynamics).
    disturbance : callable, optional
        ω(t) -> scalar (Assumption A1). Default ω = 0.
    """

    n: int = eqx.field(static=True)
    p: int = eqx.field(static=True)
    f: PlantFn = eqx.field(static=True)
    g: PlantFn = eqx.field(static=True)
    fz: PlantFn = eqx.field(static=True)
    disturbance: Callable[[Array], Array] = eqx.field(static=True)

    def __init__(
        self,
        n: int,
        f: Callable[..., Any],
        g: Callable[..., Any],
        zero_dynamics: Callable[..., Any] | None = None,
        p: int = 0,
        disturbance: Callable[[Array], Array] | None = None,
    ):
        self.n = int(V.scalar("Plant.n", n, low=1, low_open=False, integer=True))
        self.p = int(V.scalar("Plant.p", p, low=0, low_open=False, integer=True))
        self.f = _with_time(f, "Plant.f")
        self.g = _with_time(g, "Plant.g")
        if zero_dynamics is None:
            if self.p != 0:
                raise V.fail("Plant.zero_dynamics", None, f"a function returning {self.p} values")
            self.fz = _no_zero_dynamics
        else:
            self.fz = _with_time(zero_dynamics, "Plant.zero_dynamics")
        self.disturbance = V.callable_("Plant.disturbance", disturbance or _zero_disturbance)
        x, z, s = _spec(self.n), _spec(self.p), _spec()  # abstract: nothing computed
        _shape("Plant.f", lambda x, z, s: self.f(x, z, s, s), (), x, z, s)
        _shape("Plant.g", lambda x, z, s: self.g(x, z, s, s), (), x, z, s)
        _shape("Plant.zero_dynamics", lambda x, z, s: self.fz(x, z, s, s), (self.p,), x, z, s)
        _shape("Plant.disturbance", lambda s: self.disturbance(s), (), s)

    def derivative(self, t: Array, x: Array, z: Array, u: Array) -> tuple[Array, Array]:
        """Right-hand side of eq. (1): returns ``(ẋ, ż)``."""
        w = self.disturbance(t)
        xn_dot = self.f(x, z, w, t) + self.g(x, z, w, t) * u
        return jnp.concatenate([x[1:], jnp.reshape(xn_dot, (1,))]), self.fz(x, z, w, t)

    def output(self, x: Array) -> Array:
        """``y = C x = x_1``."""
        return x[0]


def _spec(*shape: int) -> jax.ShapeDtypeStruct:
    """An abstract float64 array: the functions are traced on it (zeros of the right shapes),
    never run."""
    return jax.ShapeDtypeStruct(shape, jnp.float64)


def _shape(name: str, call: Callable[..., Any], expected: tuple[int, ...], *args: Any) -> None:
    try:
        out = jax.eval_shape(call, *args)
    except Exception as err:  # the user's function failed on zeros of the right shapes
        raise V.fail(
            name, "a function", f"a JAX-traceable function ({type(err).__name__}: {err})"
        ) from None
    if tuple(out.shape) != expected:
        raise V.fail(name, f"output of shape {tuple(out.shape)}", f"output of shape {expected}")


class NominalModel(eqx.Module):
    """The known nominal model f0(x), g0(x) of eq. (2), smoothly saturated at M_f, M_g (Remark 1).

    Parameters
    ----------
    n : int
        Relative degree.
    f0, g0 : callable
        ``f0(x)`` and ``g0(x)`` -> scalar, with g0 != 0.
    Mf, Mg : float, optional
        Smooth saturation bounds: ``f0`` is replaced by ``Mf s(f0/Mf)`` (and likewise g0).
        ``None`` (default) means no saturation.
    sat_eps : float, optional
        Width ε of the smooth saturation s(ν). ``None`` (default): the ESO's width, set when the
        model becomes part of a :class:`~esorl.ControlLaw` (the ESO's ``sat_eps``, by default its
        ε: the TOML's default too); a model used without an ESO needs it given.
    """

    n: int = eqx.field(static=True)
    f0_raw: Callable[[Array], Array] = eqx.field(static=True)
    g0_raw: Callable[[Array], Array] = eqx.field(static=True)
    Mf: Array
    Mg: Array
    sat_eps: Array | None

    def __init__(
        self,
        n: int,
        f0: Callable[[Array], Array],
        g0: Callable[[Array], Array],
        Mf: float | None = None,
        Mg: float | None = None,
        sat_eps: float | None = None,
    ):
        self.n = int(V.scalar("NominalModel.n", n, low=1, low_open=False, integer=True))
        self.f0_raw = V.callable_("NominalModel.f0", f0)
        self.g0_raw = V.callable_("NominalModel.g0", g0)
        self.Mf = device_array(np.inf if Mf is None else check("nominal.Mf", Mf, "NominalModel.Mf"))
        self.Mg = device_array(np.inf if Mg is None else check("nominal.Mg", Mg, "NominalModel.Mg"))
        self.sat_eps = (
            None
            if sat_eps is None
            else device_array(check("nominal.sat_eps", sat_eps, "NominalModel.sat_eps"))
        )
        x = device_array(np.zeros(self.n))
        _shape("NominalModel.f0", lambda: self.f0_raw(x), ())
        _shape("NominalModel.g0", lambda: self.g0_raw(x), ())

    def with_sat_eps(self, sat_eps: Any) -> NominalModel:
        """This model with the smoothing width ``sat_eps`` (what :class:`~esorl.ControlLaw` does
        to a model built without one: it takes the ESO's)."""
        width = device_array(check("nominal.sat_eps", sat_eps, "NominalModel.sat_eps"))
        return eqx.tree_at(lambda m: m.sat_eps, self, width, is_leaf=lambda v: v is None)

    def _width(self) -> Array:
        if self.sat_eps is None:
            raise V.fail(
                "NominalModel.sat_eps", None,
                "a width for the smooth saturation (a model inside a ControlLaw takes the ESO's)",
            )  # fmt: skip
        return self.sat_eps

    def f0(self, x: Array) -> Array:
        """Saturated nominal drift ``M_f s(f0(x)/M_f)``."""
        return saturate(self.f0_raw(x), self.Mf, self._width())

    def g0(self, x: Array) -> Array:
        """Saturated nominal control coefficient ``M_g s(g0(x)/M_g)``."""
        return saturate(self.g0_raw(x), self.Mg, self._width())

    def drift(self, x: Array, u0: Array) -> Array:
        """Nominal closed-loop field ``A x + B (f0(x) + g0(x) u0)`` of eq. (23)."""
        last = self.f0(x) + self.g0(x) * u0
        return jnp.concatenate([x[1:], jnp.reshape(last, (1,))])


class Cost(eqx.Module):
    """Instantaneous cost ``r(x, u0) = Q(x) + R u0²`` of eq. (24).

    Parameters
    ----------
    Q : callable or (n, n) array
        Positive-definite state cost: a function ``Q(x)`` or a matrix Q̄ (then Q(x) = xᵀQ̄x).
    R : float
        Control weight R > 0.
    n : int, optional
        Needed to check a matrix Q.

    Attributes
    ----------
    products : Products
        xᵀQ̄x traced as multiply-and-sum (``SUMS``, default) or XLA dots; set together with the
        learner's (:meth:`esorl.Learner.with_dots`, :mod:`esorl._base.products`).
    """

    Q_fn: Callable[[Array], Array] | None = eqx.field(static=True)
    Q_matrix: Array | None
    R: Array
    products: Products

    def __init__(self, Q: Any, R: float, n: int | None = None):
        self.products = SUMS
        self.R = device_array(check("cost.R", R, "Cost.R"))
        if callable(Q):
            self.Q_fn = Q
            self.Q_matrix = None
        else:
            size = n if n is not None else int(np.shape(Q)[0]) if np.ndim(Q) == 2 else -1
            qm = V.positive_definite("Cost.Q", V.matrix("Cost.Q", Q, (size, size)))
            self.Q_matrix = device_array(qm)
            self.Q_fn = None

    def Q(self, x: Array) -> Array:
        """State cost Q(x)."""
        if self.Q_fn is None:
            assert self.Q_matrix is not None
            return self.products.quad(x, self.Q_matrix)
        return jnp.asarray(self.Q_fn(x), dtype=jnp.float64).reshape(())

    def r(self, x: Array, u0: Array) -> Array:
        """``Q(x) + u0ᵀ R u0`` (eq. (24))."""
        return self.Q(x) + self.R * u0 * u0
