"""What a loop's plant can be, and the total uncertainty of eq. (8) — the one definition of it.

A loop drives either an :class:`~esorl.Plant` (eq. (1)) or a :class:`PlantVariant` of one: the
comparison's disturbed and disturbance-free variants (blend κ, :mod:`esorl._studies.compare`) and a
batch member's disturbance scale (:mod:`esorl._studies.batch`) are the same type, with the same
interface as the plant (``n``, ``p``, ``f``, ``g``, ``fz``, ``disturbance``, ``derivative``,
``output``).

The total uncertainty (eq. (8)), ``x_{n+1} = Δf + Δg u = f(x, z, ω) + g(x, z, ω) u - f0(x) - g0(x)
u``, is taken with respect to the nominal model *as the controller uses it*: f0 and g0 smoothly
saturated at M_f, M_g (Remark 1, :meth:`~esorl.NominalModel.f0`). That is the quantity the ESO's
extended state x̂_{n+1} estimates (its model term is the saturated f0(x̂) + g0(x̂) u, eq. (eso))
and the one eq. (27) cancels, so the ``x_ext`` series and the ESO error x_{n+1} - x̂_{n+1} of every
loop (``esorl run``, the sampled loop, ``esorl compare``) use :func:`total_uncertainty`.
"""

from __future__ import annotations

from typing import TypeAlias

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from esorl._base import validate as V
from esorl._core.plant import NominalModel, Plant


class PlantVariant(eqx.Module):
    """A plant (eq. (1)) with its uncertainty blended out and/or its disturbance scaled.

    ``f = f0 + κ (f_true - f0)``, ``g = g0 + κ (g_true - g0)`` with the unsaturated f0, g0 of the
    nominal model (eq. (2)), and ``ω = κ s ω_true``. κ = 1 is the true plant, κ = 0 the plant
    replaced by its nominal model (Δf = Δg = 0, ω = 0; z still evolves by ``f_z(x, z, 0)`` but no
    longer enters x). Without ``kappa`` (``None``) f and g are the plant's own, untouched; without
    ``scale`` ω is not scaled. Both are array leaves, so variants share one compiled solve
    (``jax.vmap`` over κ or s).

    Parameters
    ----------
    plant : Plant
        The true plant.
    nominal : NominalModel, optional
        Its nominal model (needed with ``kappa``).
    kappa : array, optional
        The blend κ between the nominal model (0) and the true plant (1).
    scale : array, optional
        The factor s on the disturbance ω(t).
    """

    plant: Plant
    nominal: NominalModel | None = None
    kappa: Array | None = None
    scale: Array | None = None

    def __check_init__(self) -> None:
        if self.kappa is not None and self.nominal is None:
            raise V.fail("PlantVariant.nominal", None, "the nominal model (a blend kappa is given)")

    @classmethod
    def blended(cls, plant: Plant, nominal: NominalModel, kappa: Array | float) -> PlantVariant:
        """The true plant (κ = 1) or the plant replaced by its nominal model (κ = 0)."""
        return cls(plant, nominal, kappa=jnp.asarray(kappa, dtype=float))

    @classmethod
    def scaled(cls, plant: Plant, scale: Array | float) -> PlantVariant:
        """The plant with its disturbance ω(t) multiplied by ``scale``."""
        return cls(plant, scale=jnp.asarray(scale, dtype=float))

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def p(self) -> int:
        return self.plant.p

    def disturbance(self, t: Array) -> Array:
        """ω(t), times s and κ where given."""
        w = self.plant.disturbance(t)
        if self.scale is not None:
            w = self.scale * w
        if self.kappa is not None:
            w = self.kappa * w
        return w

    def _blend(self, true: Array, nominal: Array | None) -> Array:
        """κ true + (1 - κ) nominal, written as nominal + κ (true - nominal); the plant's own
        value, untouched, without a blend."""
        if self.kappa is None or nominal is None:
            return true
        return nominal + self.kappa * (true - nominal)

    def f(self, x: Array, z: Array, w: Array, t: Array) -> Array:
        nominal = None if self.kappa is None or self.nominal is None else self.nominal.f0_raw(x)
        return self._blend(self.plant.f(x, z, w, t), nominal)

    def g(self, x: Array, z: Array, w: Array, t: Array) -> Array:
        nominal = None if self.kappa is None or self.nominal is None else self.nominal.g0_raw(x)
        return self._blend(self.plant.g(x, z, w, t), nominal)

    def fz(self, x: Array, z: Array, w: Array, t: Array) -> Array:
        return self.plant.fz(x, z, w, t)

    def derivative(self, t: Array, x: Array, z: Array, u: Array) -> tuple[Array, Array]:
        """eq. (1) with this variant's f, g and ω: returns ``(ẋ, ż)``."""
        w = self.disturbance(t)
        xn_dot = self.f(x, z, w, t) + self.g(x, z, w, t) * u
        return jnp.concatenate([x[1:], jnp.reshape(xn_dot, (1,))]), self.fz(x, z, w, t)

    def output(self, x: Array) -> Array:
        """``y = x_1``."""
        return self.plant.output(x)


#: The plant a loop drives: the plant itself or a variant of it.
PlantLike: TypeAlias = Plant | PlantVariant


def total_uncertainty(
    plant: PlantLike, nominal: NominalModel, t: Array, x: Array, z: Array, u: Array
) -> Array:
    """The total uncertainty x_{n+1} = Δf + Δg u of eq. (8) at (t, x, z) under the control u.

    ``f(x, z, ω(t)) + g(x, z, ω(t)) u - f0(x) - g0(x) u`` with the saturated f0, g0 of Remark 1:
    what the ESO's x̂_{n+1} estimates (see the module notes).
    """
    w = plant.disturbance(t)
    return plant.f(x, z, w, t) + plant.g(x, z, w, t) * u - nominal.f0(x) - nominal.g0(x) * u


def equivalent_nominal_control(
    plant: PlantLike, nominal: NominalModel, t: Array, x: Array, z: Array, u: Array
) -> Array:
    """The equivalent nominal control u0_eq: f0(x) + g0(x) u0_eq = f + g u (unsaturated f0, g0).

    The control that would make the nominal system of eq. (2) — the one whose value function V*
    (eq. (5)) the comparison's oracle uses — follow the same trajectory as the plant under u, so
    that ∫ r(x, u0_eq) dt >= V*(x(0)) - V*(x(T)) for every controller (eq. (24)).
    """
    w = plant.disturbance(t)
    f0, g0 = nominal.f0_raw(x), nominal.g0_raw(x)
    return u + (plant.f(x, z, w, t) - f0 + (plant.g(x, z, w, t) - g0) * u) / g0
