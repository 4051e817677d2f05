"""Simulation-of-experience actor-critic learning (Section III-A): :class:`Learner`, the data of
the learning laws (:class:`~esorl._core.bellman.LearningData`: Bellman errors δ_t of eq. (7) and
δ_i of eq. (49), the Γ law of eq. (16), the A4 monitor of eq. (30)) with one learning law.

The laws are classes behind :class:`~esorl._core.law.AbstractLaw`: :class:`PaperLaw` (the
critic and actor laws of eq. (15)-(17)) and :class:`PiLaw` (policy iteration in continuous time,
docs/learning.md). :data:`LAWS` maps the TOML's ``[learning] law = "…"`` to the class.
"""

from __future__ import annotations

import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._core.basis import Basis
from esorl._core.bellman import (
    GRID_DOTS_FROM_L,
    LearningData,
    LearningGains,
    PointData,
    PointTerms,
    check_point_values,
    gamma_norm,
)
from esorl._core.law import AbstractLaw, LawReport
from esorl._core.law_paper import PaperLaw
from esorl._core.law_pi import PI_DISCOUNTS, PI_LYAPUNOV_MARGIN, PiLaw
from esorl._core.plant import Cost, NominalModel

__all__ = [
    "DEFAULT_LAW",
    "GRID_DOTS_FROM_L",
    "LAWS",
    "PI_DISCOUNTS",
    "PI_LYAPUNOV_MARGIN",
    "AbstractLaw",
    "LawReport",
    "Learner",
    "LearningData",
    "LearningGains",
    "PaperLaw",
    "PiLaw",
    "PointData",
    "PointTerms",
    "check_point_values",
    "gamma_norm",
    "make_law",
]

#: The learning laws by the name of the TOML key ``[learning] law``.
LAWS: dict[str, type[AbstractLaw]] = {"paper": PaperLaw, "pi": PiLaw}
#: The law of a file or a caller that does not name one: policy iteration (docs/learning.md). The
#: paper's examples and ``esorl reproduce`` name ``"paper"`` explicitly.
DEFAULT_LAW = "pi"


def make_law(law: str | AbstractLaw = DEFAULT_LAW, pi_rate: float = 5.0) -> AbstractLaw:
    """The law object of ``law``: a name of :data:`LAWS` (``pi_rate``: the rate k of
    :class:`PiLaw`) or a law object, returned as it is."""
    if isinstance(law, AbstractLaw):
        return law
    if not isinstance(law, str) or law not in LAWS:
        raise V.fail("law", law, " or ".join(repr(k) for k in LAWS) + " (or a law object)")
    return PiLaw(pi_rate) if law == "pi" else LAWS[law]()


class Learner(LearningData):
    """The actor-critic of eq. (25)-(26) with a learning law on a data grid.

    Parameters
    ----------
    nominal, cost, basis, points, gains
        As for :class:`~esorl._core.bellman.LearningData`: f0, g0; Q, R; φ; the data points x^i
        of eq. (49), shape (N, n); λ_v1, λ_v2, λ_c1, λ_c2, γ, β, ς1.
    law : str or AbstractLaw
        ``"pi"`` (the default): least-squares policy iteration in continuous time
        (:class:`PiLaw`); ``"paper"``: the critic and actor laws (15)-(17) (:class:`PaperLaw`);
        or a law object.
    pi_rate : float
        k of the ``"pi"`` actor law dΘ_c/dt = -k (Θ_c - Θ_v*) (ignored for a law object).

    Attributes
    ----------
    law : AbstractLaw
        The learning law (its :attr:`~esorl._core.law.AbstractLaw.name` is the TOML's).
    """

    law: AbstractLaw

    def __init__(
        self,
        nominal: NominalModel,
        cost: Cost,
        basis: Basis,
        points: Array | np.ndarray,
        gains: LearningGains,
        law: str | AbstractLaw = DEFAULT_LAW,
        pi_rate: float = 5.0,
    ):
        super().__init__(nominal, cost, basis, points, gains)
        self.law = make_law(law, pi_rate)

    @property
    def law_name(self) -> str:
        """The name of the learning law (the TOML's ``[learning] law``)."""
        return self.law.name

    def derivative(
        self,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None = None,
        alpha: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` of the learning law at the ESO output x̄
        (:meth:`~esorl._core.law.AbstractLaw.derivative`; ``gamma_active``: the indicator of eq.
        16, ``None``: from Γ; ``alpha``: the law's own state, the discount of law ``"pi"``)."""
        return self.law.derivative(self, xbar, theta_v, theta_c, Gamma, gamma_active, alpha)

    def extra_derivative(self, theta_c: Array, Gamma: Array, alpha: Array) -> Array:
        """The derivative of the law's own state (dα/dt of the law ``"pi"``, else zeros)."""
        return self.law.extra_derivative(self, theta_c, Gamma, alpha)
