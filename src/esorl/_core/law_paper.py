"""The paper's learning law: the critic, Γ and actor laws of eq. (15)-(17)."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
from jax import Array

from esorl._core.bellman import LearningData
from esorl._core.law import AbstractLaw


class PaperLaw(AbstractLaw):
    """Eq. (15)-(17) bit for bit (``[learning] law = "paper"``): no state of its own, so the flat
    controller state is the paper's x̂, Θv, Θc, Γ exactly."""

    name: ClassVar[str] = "paper"
    extra_size: ClassVar[int] = 0

    def derivative(
        self,
        lr: LearningData,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None = None,
        extra: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` of eq. (15), (16) and (17) at the ESO output x̄.

        Parameters
        ----------
        gamma_active : bool or array, optional
            The indicator 1{‖Γ‖ <= ς1} of eq. (16). ``None`` evaluates it from Γ literally; the
            closed-loop simulation passes it explicitly to treat the switch as an event.
        extra : array, optional
            Unused (the law has no state of its own).
        """
        k = lr.gains
        N = lr.points.shape[0]
        t = lr.terms(xbar, theta_v, theta_c, Gamma)
        gi = lr.grid_terms(theta_v, theta_c, Gamma)
        # w: N ω_i (a weighted point set, :attr:`weights`); the paper's 1/N without weights
        w = None if lr.weights is None else N * lr.point_weights()
        ratio = gi.delta / gi.rho if w is None else w * gi.delta / gi.rho
        grid_sum = jnp.sum(gi.mu * ratio[:, None], axis=0)
        d_theta_v = lr.products.matvec(
            Gamma, -k.lambda_v1 * t.mu * (t.delta / t.rho) - (k.lambda_v2 / N) * grid_sum
        )
        d_gamma = lr.gamma_law(t, Gamma, gamma_active)
        grid_v = lr.products.dot(gi.mu, theta_v)
        ratio_v = grid_v / gi.rho if w is None else w * grid_v / gi.rho
        actor_grid = jnp.sum(gi.g_theta * ratio_v[:, None], axis=0)
        d_theta_c = (
            -k.lambda_c1 * (theta_c - theta_v)
            - k.lambda_c2 * theta_c
            + k.lambda_v1 / (4.0 * t.rho) * t.g_theta * lr.products.dot(t.mu, theta_v)
            + k.lambda_v2 / (4.0 * N) * actor_grid
        )
        return d_theta_v, d_gamma, d_theta_c
