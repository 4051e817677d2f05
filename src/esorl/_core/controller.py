"""The ESO-based RL control law: ESO (eq. (eso), (28)) + learning (eq. (15)-(17)) + control
law (eq. (27)).

The controller is one component with its own state, :class:`ControllerState`. Its pure functional
core (:meth:`ControlLaw.control` and :meth:`ControlLaw.derivative`) serves both the continuous-time
closed loop of :func:`esorl.simulate` and sampled loops.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.options import check_gamma0
from esorl._base.runtime import device_array
from esorl._core.basis import Basis
from esorl._core.learning import DEFAULT_LAW, AbstractLaw, Learner, LearningGains
from esorl._core.observer import ESO, eso_output
from esorl._core.plant import Cost, NominalModel

#: The discount state of the paper's law: none (a zero-size array, so that the flat state vector
#: of eq. (15)-(17) is the paper's x̂, Θ_v, Θ_c, Γ exactly).
NO_DISCOUNT = np.zeros(0)


class ControllerState(NamedTuple):
    """State of the controller: ESO estimate x̂ (n+1), critic Θ_v, actor Θ_c, gain Γ and the
    discount α of the law ``"pi"`` (shape (1,); shape (0,), no state, for the paper's law)."""

    xhat: Array
    theta_v: Array
    theta_c: Array
    Gamma: Array
    alpha: Array | np.ndarray = NO_DISCOUNT


class ControlLaw(eqx.Module):
    """ESO + simulation-of-experience actor-critic + compensating control law (Fig. 1).

    Parameters
    ----------
    nominal : NominalModel
        Known f0, g0 (with optional smooth saturation M_f, M_g).
    cost : Cost
        Q(x), R of eq. (24).
    eso : ESO
        Observer gains L, ε and output bounds M_i.
    basis : Basis
        φ(x).
    points : array, shape (N, n)
        Data points x^i (for example :func:`esorl.grid`).
    gains : LearningGains
        Adaptation gains.
    law, pi_rate : str or AbstractLaw, float
        The learning law (``"pi"``, the default: policy iteration; ``"paper"``: eq. (15)-(17); or a
        law object) and the rate k of the former's actor (see :class:`~esorl.Learner`).
    """

    eso: ESO
    learner: Learner

    def __init__(
        self,
        nominal: NominalModel,
        cost: Cost,
        eso: ESO,
        basis: Basis,
        points: Array | np.ndarray,
        gains: LearningGains | None = None,
        law: str | AbstractLaw = DEFAULT_LAW,
        pi_rate: float = 5.0,
    ):
        if eso.order != nominal.n + 1:
            raise V.fail("ESO.L", np.asarray(eso.L).tolist(), f"n+1 = {nominal.n + 1} gains")
        if nominal.sat_eps is None:  # NominalModel's default: the ESO's width (as the TOML's)
            nominal = nominal.with_sat_eps(eso.sat_eps)
        self.eso = eso
        self.learner = Learner(
            nominal, cost, basis, points, gains or LearningGains(), law=law, pi_rate=pi_rate
        )

    @property
    def n(self) -> int:
        """Relative degree n."""
        return self.learner.nominal.n

    @property
    def nominal(self) -> NominalModel:
        return self.learner.nominal

    def init_state(
        self,
        xhat: Array | np.ndarray | list[float] | None = None,
        theta_v: Array | np.ndarray | list[float] | float = 0.0,
        theta_c: Array | np.ndarray | list[float] | float | None = None,
        Gamma: Array | np.ndarray | float = 100.0,
        alpha: float | None = None,
    ) -> ControllerState:
        """Initial state. Scalars broadcast (``Gamma=100`` means Γ(0) = 100 I).

        ``theta_c`` defaults to ``theta_v`` (Θ_c(0) = Θ_v(0), as in the paper). ``alpha``, the
        law's own state (the discount α(0) of the law ``"pi"``), defaults to the law's
        ``initial_extra`` at x̄(0) and Θ_c(0) (:meth:`esorl.PiLaw.alpha0`); the paper's law has
        no state of its own.
        """
        l = self.learner.size
        m = self.n + 1
        xh = np.zeros(m) if xhat is None else V.vector("xhat", xhat, m, what="x̂_1..x̂_{n+1}")
        tv = _weights("theta_v", theta_v, l)
        tc = tv if theta_c is None else _weights("theta_c", theta_c, l)
        if np.ndim(Gamma) == 0:
            G = V.positive("Gamma0", Gamma) * np.eye(l)
        else:
            G = V.positive_definite("Gamma0", V.matrix("Gamma0", Gamma, (l, l)))
        check_gamma0(np.linalg.eigvalsh(G)[-1], self.learner.gains.gamma_bound)
        s = ControllerState(device_array(xh), device_array(tv), device_array(tc), device_array(G))
        lr = self.learner
        if lr.law.extra_size == 0:
            if alpha is not None:
                raise V.fail("alpha", alpha, f"no discount: the law {lr.law.name!r} has none")
            return s
        if alpha is None:
            a = lr.law.initial_extra(lr, eso_output(self.eso, s.xhat)[:-1], s.theta_c, s.Gamma)
        else:
            a = device_array(V.scalar("alpha", alpha, low=0.0, low_open=False))
        return s._replace(alpha=jnp.reshape(a, (lr.law.extra_size,)))

    def xbar(self, state: ControllerState) -> Array:
        """Saturated ESO output x̄ (eq. (28)), n+1 components."""
        return self.eso.output(state.xhat)

    def policy(self, state: ControllerState) -> Array:
        """Nominal optimal-control estimate û0(x̄, Θ_c) (eq. (26))."""
        return self.learner.policy(self.xbar(state)[:-1], state.theta_c)

    def control(self, state: ControllerState) -> Array:
        """Control u = û0(x̄, Θ_c) - x̄_{n+1}/g0(x̄) (eq. (27))."""
        xb = self.xbar(state)
        x = xb[:-1]
        return self.learner.policy(x, state.theta_c) - xb[-1] / self.nominal.g0(x)

    def derivative(
        self,
        state: ControllerState,
        y: Array,
        u: Array,
        gamma_active: Array | bool | None = None,
    ) -> ControllerState:
        """Time derivative of the controller state given the output y and the applied u.

        The ESO (eq. (eso)) is driven by y and u; the learning laws (15)-(17) by x̄.
        ``gamma_active`` is the indicator of eq. (16) (``None``: evaluated from Γ).
        """
        nom = self.nominal
        d_xhat = self.eso.derivative(
            state.xhat, y, nom.f0(state.xhat[:-1]), nom.g0(state.xhat[:-1]), u
        )
        xb = self.xbar(state)[:-1]
        lr = self.learner
        extra = jnp.asarray(state.alpha)
        has = lr.law.extra_size > 0
        dv, dG, dc = lr.derivative(
            xb, state.theta_v, state.theta_c, state.Gamma, gamma_active, extra if has else None
        )
        d_extra = lr.extra_derivative(state.theta_c, state.Gamma, extra)
        return ControllerState(d_xhat, dv, dc, dG, d_extra)


def _weights(name: str, value: Any, l: int) -> np.ndarray:
    if np.ndim(value) == 0:
        return np.full(l, V.scalar(name, value))
    return V.vector(name, value, l, what="one weight per basis function")
