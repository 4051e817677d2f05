"""The loop interface: what every closed loop of esorl provides (as diffrax's ``AbstractSolver``).

:class:`AbstractLoop` is a plant (eq. (1), or a :class:`~esorl._loops.plants.PlantVariant`) and the
experiment's :class:`~esorl.ControlLaw` (nominal model, cost, ESO, learner, ς1), with the control
the loop applies and its monitors. :class:`AbstractContinuousLoop` adds the controller's
derivative and the running cost, from which its :meth:`~AbstractContinuousLoop.derivative` — the
one right-hand side that :func:`esorl._loops.simulate.solve` integrates — is assembled.

Implementations:

* :class:`esorl.ClosedLoop` — the paper's loop: ESO + learning + eq. (27) (continuous);
* the comparison's loops of :mod:`esorl._loops.baselines` (continuous);
* :class:`esorl._loops.sampled_loop.SampledLoop` — the plant continuous, the controller sampled.

A run's series are the saved states and the loop's :meth:`~AbstractLoop.monitors`
(:mod:`esorl._loops.result`), whatever the loop.
"""

from __future__ import annotations

import abc
from typing import Self

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import gamma_norm
from esorl._loops.plants import PlantLike, total_uncertainty
from esorl._loops.types import LoopState


class AbstractLoop(eqx.Module):
    """A plant under a controller built around the experiment's control law.

    Attributes
    ----------
    plant : Plant or PlantVariant
        The plant the loop drives (eq. (1)).
    controller : ControlLaw
        The experiment's law: its nominal model, cost, ESO and learner (and the ς1 of eq. (16),
        used by the Γ-freeze event) serve every loop, whatever control it applies.
    """

    plant: eqx.AbstractVar[PlantLike]
    controller: eqx.AbstractVar[ControlLaw]

    @abc.abstractmethod
    def control(self, t: Array, s: LoopState) -> Array:
        """The control u the controller outputs in the loop state ``s`` at time ``t``."""

    @abc.abstractmethod
    def monitors(self, t: Array, s: LoopState, u: Array | None = None) -> dict[str, Array]:
        """The monitored quantities at (t, s) under the applied control ``u``.

        ``u`` defaults to :meth:`control`; a loop whose applied control is not a function of the
        saved state (the sampled loop's actuator) passes the recorded one. Every value is a scalar
        or a vector; the result's series stack them over the save times.
        """

    def cost_series(self, J: np.ndarray) -> dict[str, np.ndarray]:
        """The saved running costs ``J`` (T, 2) as series: ``J`` = ∫ Q(x) + R u² dt with the
        applied u and ``J_u0`` = ∫ Q(x) + R û0² dt with the nominal part û0 (eq. (24), (26))."""
        return {"J": J[:, 0], "J_u0": J[:, 1]}

    def with_grid_cache(self) -> Self:
        """The loop with its learner's data-grid constants precomputed (what a solve integrates;
        :meth:`~esorl.Learner.with_grid_cache`)."""
        lr = self.controller.learner
        return eqx.tree_at(lambda m: m.controller.learner, self, lr.with_grid_cache())


class AbstractContinuousLoop(AbstractLoop):
    """A loop that is one ODE in :class:`~esorl._loops.types.LoopState` (plant, controller, J)."""

    @abc.abstractmethod
    def controller_derivative(
        self, t: Array, s: LoopState, u: Array, gamma_active: Array | bool | None
    ) -> ControllerState:
        """Time derivative of the controller state under the applied ``u``.

        ``gamma_active`` is the indicator of eq. (16) (``None``: evaluated from Γ).
        """

    @abc.abstractmethod
    def cost_rate(self, t: Array, s: LoopState, u: Array) -> Array:
        """dJ/dt: the running cost(s) the loop integrates (same shape as ``s.J``)."""

    def derivative(self, t: Array, s: LoopState, gamma_active: Array | bool | None) -> LoopState:
        """Right-hand side of the whole closed loop: the plant (eq. (1)) under
        ``u = control(t, s)``, the controller, and the running cost."""
        u = self.control(t, s)
        dx, dz = self.plant.derivative(t, s.x, s.z, u)
        dc = self.controller_derivative(t, s, u, gamma_active)
        return LoopState(dx, dz, dc, self.cost_rate(t, s, u))


def law_monitors(
    plant: PlantLike, law: ControlLaw, t: Array, s: LoopState, u: Array
) -> dict[str, Array]:
    """The monitors of the paper's control law (the series of :data:`esorl._loops.result.SERIES`).

    x̄ (eq. (28)), x_{n+1} (eq. (8), :func:`~esorl._loops.plants.total_uncertainty`), the applied u,
    û0 (eq. (26)), ‖Γ‖, A4 (eq. (30)), the grid Bellman RMS (eq. (49)), δ_t (eq. (7)), the ESO error
    x_i - x̂_i and the running costs r(x, u) of the applied u and r(x, û0) (eq. (24)).
    """
    lr = law.learner
    cs = s.ctrl
    xb = law.xbar(cs)
    u0 = law.policy(cs)
    x_ext = total_uncertainty(plant, law.nominal, t, s.x, s.z, u)
    return {
        "xbar": xb,
        "x_ext": x_ext,
        "u": u,
        "u0": u0,
        "gamma_norm": gamma_norm(cs.Gamma),
        "a4": lr.a4(cs.theta_c, cs.Gamma),
        "bellman_rms": lr.grid_bellman_rms(cs.theta_v, cs.theta_c),
        "delta_t": lr.bellman_error(xb[:-1], cs.theta_v, cs.theta_c),
        "eso_error": jnp.concatenate([s.x, x_ext[None]]) - cs.xhat,
        "cost_rate": lr.cost.r(s.x, u),
        "cost_rate_u0": lr.cost.r(s.x, u0),
    }
