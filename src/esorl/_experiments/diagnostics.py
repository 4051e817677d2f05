"""Learning-rate diagnostics of an experiment (``esorl check``): the rates of
:mod:`esorl._core.rates` at its initial and ideal weights, and the other equilibria of the
learning laws where they are known (:mod:`esorl._experiments.equilibria`), as report lines.

What the rates can tell: at an equilibrium of the learning laws, how fast the weights settle once
near it (-Re λ of the Jacobian, Γ and x̄ held). What they cannot: Θ(0) is not an equilibrium, so
a negative rate there describes the first instants only and does not predict a failure (a
3rd-order plant with zero dynamics shows a negative rate at Θ(0) and converges); and a slow rate
at Θ* does not mean that a longer run gets there (the weights may go to another equilibrium).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._config.experiment import Experiment
from esorl._core.points import HistoryStack
from esorl._core.rates import rates
from esorl._experiments.equilibria import equilibrium_checks
from esorl._experiments.report import Check, Level


def diagnose(exp: Experiment, Gamma: Array | np.ndarray | float | None = None) -> dict[str, Any]:
    """Rates of an experiment at its initial weights and (if known) at the ideal weights Θ*.

    Returns
    -------
    dict
        ``{"gamma": "ς1 I" or "given", "initial": Rates.as_dict(), "ideal": Rates.as_dict() or
        None}``, Γ held at ``Gamma`` (default ς1 I), grid terms only.
    """
    lr = exp.controller.learner
    s0 = exp.state0
    out: dict[str, Any] = {
        "gamma": "ς1 I" if Gamma is None else "given",
        "initial": rates(lr, s0.theta_v, s0.theta_c, Gamma).as_dict(),
        "ideal": None,
    }
    if exp.theta_ref is not None:
        out["ideal"] = rates(lr, exp.theta_ref, exp.theta_ref, Gamma).as_dict()
    return out


def weight_speed(exp: Experiment) -> float:
    """‖(dΘv/dt, dΘc/dt)‖ at Θ(0), grid terms only, Γ = ς1 I (zero at an equilibrium)."""
    lr = exp.controller.learner
    lr = eqx.tree_at(lambda m: m.gains.lambda_v1, lr, jnp.asarray(0.0))
    G = lr.gains.gamma_bound * jnp.eye(lr.size)
    s0 = exp.state0
    dv, _, dc = lr.derivative(jnp.zeros(lr.nominal.n), s0.theta_v, s0.theta_c, G, False)
    return float(jnp.sqrt(jnp.sum(dv * dv) + jnp.sum(dc * dc)))


def rate_checks(exp: Experiment) -> list[Check]:
    """Report lines for ``esorl check``: the learning rates next to A4 (grid terms, Γ = ς1 I).

    ``ok = False`` when the linearised flow is not contracting, or when the slowest mode needs
    longer than the experiment's horizon to shrink to 1 %. At Θ(0) that is a warning only (not an
    equilibrium); at Θ* a non-contracting flow is a failure and a slow one a warning.
    """
    d = diagnose(exp)
    out: list[Check] = []
    for where in ("initial", "ideal"):
        r = d[where]
        if r is None:
            continue
        ok = r["slowest"] > 0 and r["t_1pct"] <= exp.t_final
        if where == "initial":
            label = "Θ(0)"
            level: Level | None = None if ok else "warn"
            meaning = (
                f"Θ(0) is not an equilibrium (the weights move at {weight_speed(exp):.3g}/s "
                "there): the rates describe the first instants only, and a negative one does not "
                "predict a failure"
            )
        else:
            label = "Θ*"
            level = None if ok else ("fail" if r["slowest"] <= 0 else "warn")
            meaning = (
                "How fast the weights settle once near Θ*; a slow rate does not mean a longer run "
                "gets there: the weights may go to another equilibrium"
            )
        out.append(
            Check(
                f"learning rate at {label} (linearised eq. 15-17, Γ = ς1 I)",
                f"slowest {r['slowest']:.3g}/s, fastest {r['fastest']:.3g}/s",
                f"1 % within t_final = {exp.t_final:g} s",
                bool(ok),
                f"critic slowest {r['critic_slowest']:.3g}/s = λv2 ς1 A4 "
                f"({r['estimate']:.3g}/s, A4 = {r['a4']:.3g}); τ = {r['time_constant']:.3g} s, "
                f"1 % after {r['t_1pct']:.3g} s. {meaning}",
                level,
            )
        )
    return out


def learning_checks(exp: Experiment) -> list[Check]:
    """:func:`rate_checks` and the other equilibria (:func:`equilibrium_checks`); for the law
    ``"pi"``, what tells whether it can start instead (:func:`pi_start_check`). With a history
    stack the data points do not exist before the run (the stack starts empty), so the rates and
    equilibria of the grid terms are not known: one info line says so."""
    sched = exp.points_schedule
    if isinstance(sched, HistoryStack):
        return [
            Check(
                "learning rates and equilibria (linearised eq. 15-17)",
                "not known before the run",
                "the history stack's states excite the basis",
                True,
                f"the stack starts empty and records x̄ every T_r = {sched.record:g} s into "
                f"{sched.points} slots: the grid terms of eq. 15-17 that the rates and the "
                "equilibria are computed from exist only along the run (its a4 series)",
                level="info",
            )
        ]
    if exp.controller.learner.law == "pi":
        return [pi_start_check(exp)]
    return rate_checks(exp) + equilibrium_checks(exp)


def pi_start_check(exp: Experiment) -> Check:
    """The start of the law ``"pi"``: the discount α(0) of the controller state
    (:meth:`~esorl.Learner.pi_alpha0`: the critic positive on the data points and the actor's own
    V̂_c(0) an α-discounted Lyapunov function with margin ℓ0), the critic's positivity margin there
    and whether the gate of the discount law is open (α = 0: the initial actor is admissible,
    plain policy iteration).

    Linearised, this law has the rate k (``pi_rate``) at every equilibrium, so rates tell nothing
    about it (docs/learning.md); what matters is whether the start can be certified.
    """
    lr, s0 = exp.controller.learner, exp.state0
    xbar = exp.controller.xbar(s0)[:-1]
    a = float(np.reshape(np.asarray(s0.alpha), -1)[0])
    crit = lr.pi_critic(xbar, s0.theta_c, s0.Gamma, jnp.asarray(a))
    phi = np.asarray(jax.vmap(lr.basis.phi)(lr.points))
    r2 = np.sum(np.asarray(lr.points) ** 2, axis=1)
    margin = float(np.min(np.where(r2 > 0, phi @ np.asarray(crit) - 0.01 * r2, np.inf)))
    ell, pos = (float(v) for v in lr.pi_lyapunov(s0.theta_c, s0.Gamma, jnp.asarray(a)))
    gate = float(lr.pi_gate(s0.theta_c, s0.Gamma, jnp.asarray(a)))
    ok = margin > 0
    if a == 0.0:
        meaning = "α(0) = 0: the initial actor's evaluation is positive on the grid, plain policy "
        meaning += "iteration"
    else:
        meaning = (
            f"the initial actor needs the discount α = {a:.3g}; α only falls (dα/dt = -κ s α), "
            "while the actor's V̂c is an α-discounted Lyapunov function of its policy on the data "
            f"points (gate s = {gate:.2g} at the start"
            + (
                ""
                if gate > 0
                else "; it opens once policy iteration at α(0) has improved the actor"
            )
            + "). Linearised rates are k = pi_rate at every equilibrium of this law and say "
            "nothing about convergence (docs/learning.md)."
        )
    return Check(
        "law pi: discount at the start (critic positive, actor Lyapunov on the data points)",
        f"α(0) = {a:.3g}, min over x^i of Θv*ᵀφ - 0.01|x|² = {margin:.3g}, "
        f"Lyapunov margin ℓ = {ell:.3g} (pos = {pos:.3g})",
        "a positive critic for some α (α = 0: Θc(0) admissible)",
        ok,
        meaning,
        "pass" if ok and a == 0.0 else ("warn" if ok else "fail"),
    )
