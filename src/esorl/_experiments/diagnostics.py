"""Learning-rate diagnostics of an experiment (``esorl check``): the rates of
:mod:`esorl._core.rates` at its initial and ideal weights, as report lines."""

from __future__ import annotations

from typing import Any

import numpy as np
from jax import Array

from esorl._config.experiment import Experiment
from esorl._core.rates import rates
from esorl._experiments.checks import Check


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


def rate_checks(exp: Experiment) -> list[Check]:
    """Report lines for ``esorl check``: the learning rates next to A4 (grid terms, Γ = ς1 I).

    A line fails (``ok = False``) when the linearised flow is not contracting, or when the slowest
    mode needs longer than the experiment's horizon to shrink to 1 % (a warning that the weights
    cannot converge within ``t_final``, whatever the rest of the loop does).
    """
    d = diagnose(exp)
    out: list[Check] = []
    for where in ("initial", "ideal"):
        r = d[where]
        if r is None:
            continue
        label = "Θ(0)" if where == "initial" else "Θ*"
        ok = r["slowest"] > 0 and r["t_1pct"] <= exp.t_final
        out.append(
            Check(
                f"learning rate at {label} (linearised eq. 15-17, Γ = ς1 I)",
                f"slowest {r['slowest']:.3g}/s, fastest {r['fastest']:.3g}/s",
                f"1 % within t_final = {exp.t_final:g} s",
                bool(ok),
                f"critic slowest {r['critic_slowest']:.3g}/s = λv2 ς1 A4 "
                f"({r['estimate']:.3g}/s, A4 = {r['a4']:.3g}); τ = {r['time_constant']:.3g} s, "
                f"1 % after {r['t_1pct']:.3g} s",
            )
        )
    return out
