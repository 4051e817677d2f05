"""The remedy for slow learning: a grid-normalised basis and a critic gain from the rate diagnostic.

``[learning] precondition = true`` (default off: the paper's laws, bit-identical).

Why. With the state held (simulation of experience) the critic law (15) is linear in Θ_v with rate
matrix (λ_v2/N) Γ Σ μ_i μ_iᵀ/ρ_i (:mod:`esorl._core.rates`). With the paper's β the gain Γ
reaches ς1 I within a fraction of a second, and ρ_i = 1 + γ μ_iᵀΓμ_i >> 1 then normalises each
regressor,
so the rates no longer depend on ς1: their sum is at most λ_v2/γ and only their spread matters.
When the basis functions have very different sizes over the data grid (Example 2: x3 ∈ [-5, 5]
beside x1, x2 ∈ [-1, 1], so x3² is 25 times x1²), λmin of Σ μ_i μ_iᵀ/ρ_i is tiny and the slowest
critic mode needs thousands of seconds.

What. Two steps, both computed from the basis, the grid and the gains, nothing per example:

1. Normalise the basis over the data grid, φ̃_j = φ_j / s_j with s_j = rms over the grid of φ_j
   (so Γ = ς1 I weighs every function alike). The same V and policy: Θ̃_j = s_j Θ_j, applied to
   Θ(0) and Θ*; results are mapped back, Θ_j = Θ̃_j / s_j, so reports are in the original basis.
2. Scale λ_v2 so that the fastest critic rate of the linearised grid law at Θ(0), Γ = ς1 I, is
   λ_c1/4: the critic is then as fast as the actor's tracking (rate λ_c1) allows while staying
   four times slower than it (time-scale separation of eq. (17)). λ_v2 is never lowered.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from esorl._config.experiment import Experiment
from esorl._core.basis import Basis
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.points import HistoryStack
from esorl._core.rates import rates

#: The fastest critic rate of the remedy, as a fraction of λ_c1 (see the module docstring).
ACTOR_SEPARATION = 0.25


@eqx.filter_jit
def _on_points(basis: Any, points: Any) -> Any:
    return jax.vmap(basis.phi)(points)


def basis_scale(learner: Any) -> np.ndarray:
    """s_j = sqrt(mean over the data points of φ_j(x^i)²) (1 for a function that is 0 there)."""
    Phi = np.asarray(_on_points(learner.basis, learner.points))
    s = np.sqrt(np.mean(Phi**2, axis=0))
    return np.where(s > 0, s, 1.0)


@dataclass(frozen=True)
class ScaledPhi:
    """The normalised basis φ̃(x) = φ(x) / s of step 1: a hashable function (the basis is a static
    field of :class:`~esorl.Basis`), fingerprinted by its fields (the export cache)."""

    phi: Callable[[Any], Any]
    scale: tuple[float, ...]

    def __call__(self, x: Any) -> Any:
        return self.phi(x) / jnp.asarray(self.scale)


def _restart(law: ControlLaw, exp: Experiment, theta_v: Any, theta_c: Any) -> ControllerState:
    """The initial state of ``law`` with these weights, x̂(0) and Γ(0) of ``exp``; the discount
    α(0) of law ``"pi"`` recomputed in the new basis (Γ is in the basis' coordinates), except on
    a history stack, whose α(0) is the largest discount in every basis."""
    st = exp.state0
    keep = law.learner.law_name == "pi" and isinstance(exp.points_schedule, HistoryStack)
    alpha = float(np.asarray(st.alpha)[0]) if keep else None
    return law.init_state(st.xhat, np.asarray(theta_v), np.asarray(theta_c), st.Gamma, alpha)


def precondition(exp: Experiment) -> Experiment:
    """The remedy (module notes): ``exp`` in the grid-normalised basis with λ_v2 from the rates.

    One path for the TOML (``[learning] precondition = true``, :func:`esorl.load_experiment`) and
    Python (:func:`esorl.experiment` with ``precondition=True``).

    Returns
    -------
    Experiment
        The same experiment with the basis φ̃_j = φ_j / s_j (s = :func:`basis_scale`), Θv(0),
        Θc(0) and Θ* as Θ̃_j = s_j Θ_j, λ_v2 raised so that the fastest critic rate of the
        linearised grid law at Θ(0), Γ = ς1 I, is ``ACTOR_SEPARATION`` λ_c1 (never lowered), and
        ``remedy = {"scale": s, "lambda_v2": (old, new), "fastest_critic_rate": (old, new)}``;
        :func:`esorl.run` maps its results back to the original basis
        (:meth:`esorl.SimulationResult.to_original_basis`).
    """
    lr = exp.controller.learner
    s = basis_scale(lr)
    basis = Basis(ScaledPhi(lr.basis.phi, tuple(float(v) for v in s)), lr.basis.n, lr.basis.names)
    mid = eqx.tree_at(lambda c: c.learner.basis, exp.controller, basis)
    st = exp.state0
    state = _restart(mid, exp, np.asarray(st.theta_v) * s, np.asarray(st.theta_c) * s)
    r = rates(mid.learner, state.theta_v, state.theta_c)
    lv2 = float(lr.gains.lambda_v2)
    target = ACTOR_SEPARATION * float(lr.gains.lambda_c1)
    new = lv2 * max(1.0, target / r.critic_fastest) if r.critic_fastest > 0 else lv2
    law = eqx.tree_at(lambda c: c.learner.gains.lambda_v2, mid, jnp.asarray(new))
    info = {
        "scale": s.tolist(),
        "lambda_v2": [lv2, new],
        "fastest_critic_rate": [r.critic_fastest, r.critic_fastest * new / lv2],
    }
    ref = None if exp.theta_ref is None else np.asarray(exp.theta_ref) * s
    return replace(exp, controller=law, state0=_restart(law, exp, state.theta_v, state.theta_c),
                   theta_ref=ref, remedy=info)  # fmt: skip
