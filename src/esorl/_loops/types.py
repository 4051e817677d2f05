"""The closed loop's state and solution, and the quantities watched for divergence.

The types every loop shares, below both the solve (:mod:`esorl._loops.simulate`) and the result
(:mod:`esorl._loops.result`): :class:`LoopState` (plant eq. (1) + controller + running cost eq.
(24)), :class:`RawSolution` (what the compiled solve returns), and the divergence check on x, z,
Θv, Θc (the solve's event and the result's status name the same components).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from esorl._core.controller import ControllerState


class LoopState(NamedTuple):
    """State of the closed loop: plant x, z (eq. (1)), the controller state and the cost J.

    ``J`` is the running integral of the loop's cost rate (eq. (24) for the paper's loop; the
    comparison's loops integrate three costs, see :mod:`esorl._loops.baselines`).
    """

    x: Array
    z: Array
    ctrl: ControllerState
    J: Array


#: diffrax's ``RESULTS`` by name, in the order of the code :attr:`RawSolution.result` carries
#: (``len(SOLVER_RESULTS)``: a result not named here).
SOLVER_RESULTS = (
    "successful",
    "event_occurred",
    "max_steps_reached",
    "dt_min_reached",
    "max_steps_rejected",
    "nonlinear_max_steps_reached",
    "nonlinear_divergence",
    "nonfinite",
    "singular",
    "breakdown",
    "stagnation",
    "conlim",
    "nonfinite_input",
    "internal_error",
)


class RawSolution(NamedTuple):
    """Arrays returned by the compiled solve (one trajectory)."""

    ys: LoopState  # saved at ts (inf after a stop)
    y_end: LoopState  # state at t_end
    t_end: Array
    t_gamma: Array  # time at which Γ froze (eq. (16); inf if it never did)
    diverged: Array
    result_ok: Array
    num_steps: Array
    result: Array  # diffrax's result of the first phase that failed (index in SOLVER_RESULTS)


def watched(y: LoopState) -> tuple[Array, ...]:
    """The components checked for divergence: x, z, Θv, Θc.

    Γ is bounded by eq. (16) itself, x̂ peaks by design during the ESO transient (and enters the
    loop only through the saturated x̄ of eq. (28)), and J is a running integral.
    """
    return (y.x, y.z, y.ctrl.theta_v, y.ctrl.theta_c)


def watched_names(n: int, p: int, l: int) -> list[str]:
    """Names of the components checked for divergence, in the order of :func:`watched`."""
    names = [f"x{i + 1}" for i in range(n)] + [f"z{i + 1}" for i in range(p)]
    names += [f"theta_v[{i}]" for i in range(l)] + [f"theta_c[{i}]" for i in range(l)]
    return names


def too_large(y: LoopState, bound: float) -> Array:
    """True when a watched component is not below ``bound`` (or is not finite).

    A small relative margin makes an event located by root finding at exactly the bound count.
    """
    b = bound * (1.0 - 1e-7)
    return jnp.any(jnp.stack([jnp.any(~(jnp.abs(v) < b)) for v in watched(y)]))


def divergence_margin(y: LoopState, bound: float) -> Array:
    """``bound - max |component|``: crosses zero when the state diverges (event function)."""
    leaves = watched(y)
    return bound - jnp.max(jnp.stack([jnp.max(jnp.abs(v), initial=0.0) for v in leaves]))
