"""Why the learning is slow: the linearised learning laws (15)-(17) with the state held.

In simulation of experience (Section III-A) the critic and the actor learn from the Bellman errors
δ_i extrapolated to the data points x^i (eq. (49)). With the state x̄ and the gain Γ held, eq. (15)
and (17) are an autonomous ODE in the weights w = (Θ_v, Θ_c):

    ẇ = F(w),   F = (dΘ_v/dt, dΘ_c/dt) of :meth:`esorl.Learner.derivative`.

Its Jacobian J = ∂F/∂w at the current or the ideal weights (computed with ``jax.jacfwd``) gives the
local convergence rates -Re λ(J) (1/s). The slowest rate bounds how fast the weights can settle:
an error shrinks no faster than exp(-rate · t), so reaching 1 % takes about ln(100)/rate seconds.

For the critic block alone (Θ_c held), ∂(dΘ_v/dt)/∂Θ_v = -(λ_v2/N) Γ Σ μ_i μ_iᵀ/ρ_i, so with
Γ = ς1 I its slowest rate is exactly λ_v2 ς1 · A4, where A4 = (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) is the
quantity of assumption A4 (eq. (30)). A4 > 0 says the weights are identifiable; A4 · λ_v2 ς1 says
how fast.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._core.learning import Learner


@dataclass
class Rates:
    """Local convergence rates of the learning laws at one linearisation point.

    Attributes
    ----------
    slowest, fastest : float
        min and max of -Re λ(J) over the coupled (Θ_v, Θ_c) flow (1/s). ``slowest <= 0`` means
        the linearised flow is not contracting there (a non-decaying or growing mode).
    critic_slowest, critic_fastest : float
        The same for the critic block ∂(dΘ_v/dt)/∂Θ_v alone (Θ_c held).
    a4 : float
        (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) at the linearisation point (eq. (30)).
    estimate : float
        λ_v2 ‖Γ‖ · A4, the critic's slowest rate if Γ = ‖Γ‖ I.
    time_constant : float
        1 / slowest (s); inf if not contracting.
    t_1pct : float
        ln(100) / slowest, the time for the slowest mode to shrink to 1 % (s).
    eigenvalues : ndarray
        All eigenvalues of J (complex).
    """

    slowest: float
    fastest: float
    critic_slowest: float
    critic_fastest: float
    a4: float
    estimate: float
    time_constant: float
    t_1pct: float
    eigenvalues: np.ndarray

    def as_dict(self) -> dict[str, Any]:
        d = {k: float(v) for k, v in self.__dict__.items() if k != "eigenvalues"}
        d["eigenvalues_real"] = np.sort(self.eigenvalues.real).tolist()
        return d


def _grid_only(learner: Learner) -> Learner:
    """The learner with λ_v1 = 0: only the data-grid terms of eq. (15)-(17) act."""
    return eqx.tree_at(lambda lr: lr.gains.lambda_v1, learner, jnp.asarray(0.0))


def jacobian(
    learner: Learner,
    theta_v: Array | np.ndarray,
    theta_c: Array | np.ndarray,
    Gamma: Array | np.ndarray,
    xbar: Array | np.ndarray | None = None,
) -> np.ndarray:
    """J = ∂(dΘ_v/dt, dΘ_c/dt)/∂(Θ_v, Θ_c), shape (2l, 2l), with x̄ and Γ held.

    Parameters
    ----------
    xbar : array, optional
        A held trajectory point x̄: the trajectory terms of eq. (15), (17) are included there.
        ``None`` uses the grid terms only (the state at rest at the origin gives the same, since
        μ(0) = 0).
    """
    lr = learner if xbar is not None else _grid_only(learner)
    xb = np.zeros(learner.nominal.n) if xbar is None else np.asarray(xbar, dtype=float)
    w = np.concatenate([np.asarray(theta_v, dtype=float), np.asarray(theta_c, dtype=float)])
    return np.asarray(_jacobian(lr, xb, w, np.asarray(Gamma, dtype=float)))  # NumPy in: no eager op


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def a4_program(lr: Learner, theta_c: Array, G: Array) -> Array:
    """:meth:`~esorl._core.bellman.LearningData.a4` (eq. (30)) as one compiled program."""
    return lr.a4(theta_c, G)


@cached_jit  # filter_jit, its trace kept by the export cache
def _jacobian(lr: Learner, xb: Array, w: Array, G: Array) -> Array:
    """The Jacobian of the weight flow, compiled as one program (eagerly, every operation of the
    learning laws is compiled on its own: seconds on the first call)."""
    l = lr.size

    def flow(w: Array) -> Array:
        dv, _, dc = lr.derivative(xb, w[:l], w[l:], G, False)
        return jnp.concatenate([dv, dc])

    return jax.jacfwd(flow)(w)


def rates(
    learner: Learner,
    theta_v: Array | np.ndarray,
    theta_c: Array | np.ndarray | None = None,
    Gamma: Array | np.ndarray | float | None = None,
    xbar: Array | np.ndarray | None = None,
) -> Rates:
    """Linearise the learning laws at (Θ_v, Θ_c) with Γ and x̄ held; see the module docstring.

    Parameters
    ----------
    theta_v, theta_c : array
        Linearisation point (``theta_c`` defaults to ``theta_v``, e.g. both at Θ*).
    Gamma : array or float, optional
        The held gain; a scalar means Γ = Gamma·I; default ς1 I (Γ frozen at its bound, which
        eq. (16) with the paper's β reaches within a fraction of a second).
    xbar : array, optional
        Include the trajectory terms at this held x̄ (default: grid terms only).
    """
    l = learner.size
    tv = np.asarray(theta_v, dtype=float)
    tc = tv if theta_c is None else np.asarray(theta_c, dtype=float)
    if Gamma is None:
        Gamma = float(learner.gains.gamma_bound)
    G = np.asarray(Gamma, dtype=float)
    if G.ndim == 0:
        G = G * np.eye(l)
    J = jacobian(learner, tv, tc, G, None if xbar is None else np.asarray(xbar, dtype=float))
    ev = np.linalg.eigvals(J)
    ev_c = np.linalg.eigvals(J[:l, :l])
    a4 = float(a4_program(learner, tc, G))
    slow = float(-ev.real.max())
    gnorm = float(np.linalg.eigvalsh(np.asarray(0.5 * (G + G.T)))[-1])
    return Rates(
        slowest=slow,
        fastest=float(-ev.real.min()),
        critic_slowest=float(-ev_c.real.max()),
        critic_fastest=float(-ev_c.real.min()),
        a4=a4,
        estimate=float(learner.gains.lambda_v2) * gnorm * a4,
        time_constant=1.0 / slow if slow > 0 else float("inf"),
        t_1pct=float(np.log(100.0) / slow) if slow > 0 else float("inf"),
        eigenvalues=ev,
    )
