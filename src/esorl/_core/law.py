"""The interface of a learning law (Section III-A): one class per law, as diffrax has one class
per solver behind ``AbstractSolver``.

A law is an equinox module (its own numbers, e.g. a rate, are leaves) that, given the shared
:class:`~esorl._core.bellman.LearningData` (nominal model, cost, basis, data points, gains),
says

- what controller state it adds to x̂, Θv, Θc, Γ (:attr:`AbstractLaw.extra_size` numbers, e.g.
  the discount α of the law ``"pi"``) and where that state starts (:meth:`initial_extra`);
- the derivative of Θv, Γ, Θc (:meth:`derivative`) and of its own state
  (:meth:`extra_derivative`) at the ESO output x̄;
- what ``esorl check`` reports about its start (:meth:`start_report`; ``None``: the linearised
  rates and equilibria of eq. (15)-(17), which ``esorl._experiments.diagnostics`` computes).

The TOML key ``[learning] law = "…"`` names the class (:data:`esorl._core.learning.LAWS`); a
third law is a new module with a class like :class:`~esorl._core.law_paper.PaperLaw`.
"""

from __future__ import annotations

import abc
from typing import ClassVar, Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from esorl._core.bellman import LearningData


class LawReport(NamedTuple):
    """One line of ``esorl check`` about a law's start (the fields of
    ``esorl._experiments.report.Check``)."""

    name: str
    value: str
    expected: str
    ok: bool
    meaning: str
    level: Literal["pass", "fail", "warn", "info"]


class AbstractLaw(eqx.Module):
    """A learning law: the derivative of the weights (and of its own state) at x̄."""

    #: The value of the TOML key ``[learning] law``.
    name: ClassVar[str]
    #: How many numbers the law adds to the controller state (``ControllerState.alpha``).
    extra_size: ClassVar[int]
    #: Whether the stored critic Θv only follows the other states (it enters no other
    #: derivative, nor u): then the closed-loop solve leaves it out of the step-size controller's
    #: error norm and caps the step inside the solver's stability interval for Θv's rate λ_c1
    #: (:func:`esorl._loops.simulate.solve`).
    theta_v_monitor_only: ClassVar[bool] = False
    #: Whether the solve's frozen phase of eq. (16) computes ρ_i at the data points from three
    #: numbers per point kept for the frozen Γ (O(N) per right-hand side instead of 2 N l²;
    #: :class:`~esorl._core.bellman.FrozenGamma`): the same ρ_i up to rounding, so off for the
    #: paper's law, whose numbers are kept bit for bit.
    expand_frozen_rho: ClassVar[bool] = False

    @abc.abstractmethod
    def derivative(
        self,
        lr: LearningData,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None,
        extra: Array | None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` at the ESO output x̄ (``gamma_active``: the indicator
        of eq. (16), ``None``: evaluated from Γ; ``extra``: the law's own state, ``None``: chosen
        by the law from the current weights)."""

    def extra_derivative(
        self, lr: LearningData, theta_c: Array, Gamma: Array, extra: Array
    ) -> Array:
        """The derivative of the law's own state (zero for a law without one)."""
        return jnp.zeros_like(extra)

    def initial_extra(self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array) -> Array:
        """The law's own state at the start (:attr:`extra_size` numbers)."""
        return jnp.zeros(self.extra_size)

    def extra_without_data(self) -> float | None:
        """The law's state at the start when the data points do not exist yet (an empty history
        stack; ``None``: :meth:`initial_extra` as always)."""
        return None

    def start_report(
        self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array, extra: Array
    ) -> LawReport | None:
        """What ``esorl check`` says about the start; ``None``: the linearised rates and the
        equilibria of eq. (15)-(17)."""
        return None
