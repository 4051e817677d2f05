"""diffrax's side of the closed-loop solve: the solvers by name, the event root find, the codes.

Kept out of :mod:`esorl._loops.simulate` so that diffrax and optimistix are imported only when a
solve is traced (:func:`esorl._loops.simulate.solve` imports this module): a warm ``esorl run``,
whose solve, monitors and checks come from the export cache (:mod:`esorl._base.export_cache`),
never loads them (about 0.4 s of its start).
"""

from __future__ import annotations

from typing import Any

import diffrax as dfx
import jax.numpy as jnp
import optimistix as optx
from jax import Array

from esorl._base.options import SOLVER_NAMES, SolverOptions
from esorl._loops.types import SOLVER_RESULTS

SOLVERS: dict[str, type[dfx.AbstractSolver]] = {
    "tsit5": dfx.Tsit5,
    "dopri5": dfx.Dopri5,
    "dopri8": dfx.Dopri8,
    "bosh3": dfx.Bosh3,
    "heun": dfx.Heun,
    "midpoint": dfx.Midpoint,
    "ralston": dfx.Ralston,
    "euler": dfx.Euler,
}
assert tuple(SOLVERS) == SOLVER_NAMES

#: Where each solver's stability function first leaves the unit disc on the negative real axis,
#: -h λ (|R(-h λ)| > 1 beyond; from diffrax's Butcher tableaus, Euler's is 2): the largest step
#: at which a component that decays at the rate λ stays stable without its error in the norm.
REAL_STABILITY = {
    "tsit5": 3.5, "dopri5": 3.3, "dopri8": 5.1, "bosh3": 2.5,
    "heun": 2.0, "midpoint": 2.0, "ralston": 2.0, "euler": 2.0,
}  # fmt: skip
assert tuple(REAL_STABILITY) == SOLVER_NAMES
#: The step cap of a component left out of the error norm, as a fraction of
#: :data:`REAL_STABILITY` / λ: Tsit5 at h λ = 0.85 · 3.5 = 3 damps the homogeneous part of
#: dy/dt = -λ (y - y*(t)) by |R(-3)| = 0.39 a step (e^{-3} = 0.05) and reproduces its
#: particular part exactly where y* is linear in t over the step (y = y* - ẏ*/λ is then linear
#: too).
MONITOR_STEP_FRACTION = 0.85


class EventBisection(optx.Bisection):
    """Bisection that also stops once its bracket is down to two adjacent floats.

    ``optx.Bisection`` stops when the bracket is narrower than ``atol + rtol |t|`` *and* the
    event function is below ``atol`` at the last midpoint. For the Γ-freeze event of eq. (16),
    ς1 - ‖Γ(t)‖, the second test can be unreachable: with ς1 = 2000 one float step of ‖Γ‖ is
    2.3e-13 and ‖Γ‖ grows at β ς1 = 2e5 /s, so between two adjacent floats of t the function
    jumps by several 1e-13, plus the rounding of the eigenvalue solve and of the dense output
    (a 10×10 Γ on the 4th-order chain of issue 12: |ς1 - ‖Γ‖| stays at 1.1e-12 > atol). The
    midpoint then no longer moves, the 256 iterations of the root find run out and diffrax
    stops the solve with ``nonlinear_max_steps_reached``, whatever ``max_steps`` of the solve.
    Here the root find also ends when the midpoint equals an end of the bracket (the event time
    is then known to the resolution of t): a root find that converged before returns the very
    same time (the midpoint stays put once the bracket is two adjacent floats), so runs that
    worked are bitwise unchanged.
    """

    def terminate(self, fn, y, args, options, state, tags):  # type: ignore[no-untyped-def]
        done, result = super().terminate(fn, y, args, options, state, tags)
        mid = state.lower + 0.5 * (state.upper - state.lower)
        at_resolution = ((mid == state.lower) | (mid == state.upper)) & jnp.isfinite(state.error)
        return done | at_resolution, result


def result_code(result: Any) -> Array:
    """The index in :data:`~esorl._loops.types.SOLVER_RESULTS` of diffrax's ``sol.result``
    (``len(SOLVER_RESULTS)`` for a result not named there)."""
    names = [n for n in SOLVER_RESULTS if hasattr(dfx.RESULTS, n)]
    hits = jnp.stack([jnp.asarray(result == getattr(dfx.RESULTS, n)) for n in names])
    codes = jnp.asarray([SOLVER_RESULTS.index(n) for n in names])
    return jnp.where(jnp.any(hits), codes[jnp.argmax(hits)], len(SOLVER_RESULTS))


def step_control(
    opts: SolverOptions, in_norm: Array | None = None, dtmax: Array | None = None
) -> tuple[Any, float | None]:
    """diffrax's step-size controller of ``opts`` and the first step: a constant step ``dt``, or
    the PID controller with ``rtol``, ``atol`` (the first step chosen by diffrax).

    ``in_norm``: a boolean mask of the flat state, the components whose error the controller
    weighs (the others count as error 0 in diffrax's RMS norm, which still divides by the whole
    size); ``dtmax``: the largest step. Both ``None``: diffrax's controller as it is."""
    if opts.dt is not None:
        return dfx.ConstantStepSize(), opts.dt
    if in_norm is None and dtmax is None:
        return dfx.PIDController(rtol=opts.rtol, atol=opts.atol), None
    mask = in_norm

    def norm(e: Any) -> Any:
        return optx.rms_norm(e if mask is None else jnp.where(mask, e, 0.0))

    ctrl = dfx.PIDController(rtol=opts.rtol, atol=opts.atol, norm=norm, dtmax=dtmax)
    return ctrl, None
