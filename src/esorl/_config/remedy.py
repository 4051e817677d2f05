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
   four times slower than it (time-scale separation of eq. 17). λ_v2 is never lowered.
"""

from __future__ import annotations

import copy
from typing import Any

import equinox as eqx
import jax
import numpy as np

from esorl._config.experiment import Experiment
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


def rescaled_config(cfg: dict[str, Any], exp: Experiment, scale: np.ndarray) -> dict[str, Any]:
    """Step 1 of the remedy: the configuration in the normalised basis φ̃_j = φ_j / s_j.

    Parameters
    ----------
    cfg : dict
        A parsed experiment (``[learning] precondition`` already removed).
    exp : Experiment
        ``cfg`` built (:func:`esorl._config.experiment.build`).
    scale : array
        s = :func:`basis_scale` of its learner.

    Returns
    -------
    dict
        A new configuration: explicit basis φ̃, Θ(0) and Θ* in it (Θ̃_j = s_j Θ_j).
    """
    lr = exp.controller.learner
    s = np.asarray(scale, dtype=float)
    out = copy.deepcopy(cfg)
    L = out["learning"]
    L["basis"] = [f"({b})/{float(sj)!r}" for b, sj in zip(cfg["learning"]["basis"], s, strict=True)]
    L.setdefault("basis_names", list(lr.basis.names))
    L["theta0"] = (np.asarray(exp.state0.theta_v) * s).tolist()
    L["theta_c0"] = (np.asarray(exp.state0.theta_c) * s).tolist()
    if exp.theta_ref is not None:
        ref = dict(out.get("reference", {}))
        ref.pop("care", None)
        ref["theta"] = (np.asarray(exp.theta_ref) * s).tolist()
        out["reference"] = ref
    return out


def tuned_config(
    cfg: dict[str, Any], exp: Experiment, scale: np.ndarray
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Step 2 of the remedy: λ_v2 raised so the fastest critic rate is a quarter of λ_c1.

    Parameters
    ----------
    cfg, exp : dict, Experiment
        The output of :func:`rescaled_config` and its build.
    scale : array
        The basis scale s of step 1 (:func:`basis_scale` of the original learner).

    Returns
    -------
    (dict, dict)
        The final configuration and ``{"scale": s, "lambda_v2": (old, new),
        "fastest_critic_rate": (old, new)}``; a run of it maps back to the original basis with
        :meth:`esorl.SimulationResult.to_original_basis`.
    """
    lr2 = exp.controller.learner
    r = rates(lr2, exp.state0.theta_v, exp.state0.theta_c)
    lv2 = float(lr2.gains.lambda_v2)
    target = ACTOR_SEPARATION * float(lr2.gains.lambda_c1)
    new = lv2 * max(1.0, target / r.critic_fastest) if r.critic_fastest > 0 else lv2
    out = copy.deepcopy(cfg)
    out["learning"]["lambda_v2"] = new
    info = {
        "scale": np.asarray(scale).tolist(),
        "lambda_v2": [lv2, new],
        "fastest_critic_rate": [r.critic_fastest, r.critic_fastest * new / lv2],
    }
    return out, info
