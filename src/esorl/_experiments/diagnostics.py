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
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._config.experiment import Experiment
from esorl._core.learning import Learner
from esorl._core.observer import eso_output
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


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _speed(lr: Learner, theta_v: Array, theta_c: Array) -> Array:
    lr = eqx.tree_at(lambda m: m.gains.lambda_v1, lr, jnp.asarray(0.0))
    G = lr.gains.gamma_bound * jnp.eye(lr.size)
    dv, _, dc = lr.derivative(jnp.zeros(lr.nominal.n), theta_v, theta_c, G, False)
    return jnp.sqrt(jnp.sum(dv * dv) + jnp.sum(dc * dc))


def weight_speed(exp: Experiment) -> float:
    """‖(dΘv/dt, dΘc/dt)‖ at Θ(0), grid terms only, Γ = ς1 I (zero at an equilibrium)."""
    s0 = exp.state0
    return float(_speed(exp.controller.learner, s0.theta_v, s0.theta_c))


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
                f"learning rate at {label} (linearised eq. (15)-(17), Γ = ς1 I)",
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
    ``"pi"``, what tells whether it can start instead (its ``start_report``). With a history
    stack the data points do not exist before the run (the stack starts empty), so the rates and
    equilibria of the grid terms are not known: one info line says so."""
    sched = exp.points_schedule
    if isinstance(sched, HistoryStack):
        return [
            Check(
                "learning rates and equilibria (linearised eq. (15)-(17))",
                "not known before the run",
                "the history stack's states excite the basis",
                True,
                f"the stack starts empty and records x̄ every T_r = {sched.record:g} s into "
                f"{sched.points} slots: the grid terms of eq. (15)-(17) that the rates and the "
                "equilibria are computed from exist only along the run (its a4 series)",
                level="info",
            )
        ]
    lr, s0 = exp.controller.learner, exp.state0
    xbar: Any = np.asarray(eso_output(exp.controller.eso, s0.xhat))[:-1]  # ControlLaw.xbar
    report = lr.law.start_report(lr, xbar, s0.theta_c, s0.Gamma, jnp.asarray(s0.alpha))
    if report is not None:  # the law says what matters at its start (law "pi": the discount)
        return [Check(*report)]
    return rate_checks(exp) + equilibrium_checks(exp)
