"""Closed-loop simulation of plant (eq. 1) + controller as one ODE, solved with diffrax.

The pure core is :meth:`ClosedLoop.derivative` (``t, state -> derivative``) on a single trajectory.
The switch of eq. (16) (Γ frozen once ‖Γ‖ reaches ς1) is located as an event by default, so that Γ
freezes at exactly ς1 whatever the step size; divergence is an event too and stops the solve.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import Array
from jax.flatten_util import ravel_pytree

from esorl._base import validate as V
from esorl._base.products import as_dots
from esorl._base.runtime import compile_while, runtime_errors_as_nan
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import gamma_norm
from esorl._core.plant import Plant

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


class LoopState(NamedTuple):
    """State of the closed loop: plant x, z, the controller state and the accumulated cost J."""

    x: Array
    z: Array
    ctrl: ControllerState
    J: Array


class ClosedLoop(eqx.Module):
    """Plant + controller: ``u`` (eq. 27) drives the plant (eq. 1) and the ESO (eq. eso)."""

    plant: Plant
    controller: ControlLaw

    def derivative(self, t: Array, s: LoopState, gamma_active: Array | bool | None) -> LoopState:
        """Right-hand side of the whole closed loop.

        ``J`` integrates the paper's running cost r(x, û0) = Q(x) + R û0² (eq. 24).
        """
        c = self.controller
        u = c.control(s.ctrl)
        dx, dz = self.plant.derivative(t, s.x, s.z, u)
        dc = c.derivative(s.ctrl, self.plant.output(s.x), u, gamma_active)
        dJ = c.learner.cost.r(s.x, c.policy(s.ctrl))
        return LoopState(dx, dz, dc, dJ)


@dataclass(frozen=True)
class SolverOptions:
    """How the closed-loop ODE is solved.

    Parameters
    ----------
    solver : str
        One of :data:`SOLVERS` (``"tsit5"`` default; adaptive unless ``dt`` is given).
    rtol, atol : float
        Tolerances of the adaptive PID controller.
    dt : float, optional
        Fixed step size; when given, the solve uses a constant step.
    max_steps : int
        Step budget of the solve (adaptive).
    save_dt : float
        Spacing of the saved time series.
    divergence_bound : float
        The solve stops when a component of x, z, Θv or Θc exceeds this magnitude (or is not
        finite).
    gamma_switch : str
        ``"event"``: the indicator of eq. (16) is located as an event (exact freeze at ς1);
        ``"indicator"``: evaluated literally in the right-hand side at every stage.
    """

    solver: str = "tsit5"
    rtol: float = 1e-6
    atol: float = 1e-8
    dt: float | None = None
    max_steps: int = 200_000
    save_dt: float = 0.01
    divergence_bound: float = 1e6
    gamma_switch: str = "event"

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise V.fail("solver", self.solver, f"one of {', '.join(SOLVERS)}")
        V.positive("rtol", self.rtol)
        V.positive("atol", self.atol)
        if self.dt is not None:
            V.positive("dt", self.dt)
        elif self.solver in ("euler", "heun", "midpoint", "ralston"):
            if self.solver == "euler":
                raise V.fail("dt", None, "a fixed step size for the solver 'euler'")
        V.scalar("max_steps", self.max_steps, low=1, low_open=False, integer=True)
        V.positive("save_dt", self.save_dt)
        V.positive("divergence_bound", self.divergence_bound)
        if self.gamma_switch not in ("event", "indicator"):
            raise V.fail("gamma_switch", self.gamma_switch, "'event' or 'indicator'")


def _step_control(opts: SolverOptions) -> tuple[Any, float | None]:
    if opts.dt is not None:
        return dfx.ConstantStepSize(), opts.dt
    return dfx.PIDController(rtol=opts.rtol, atol=opts.atol), None


def step_budget(opts: SolverOptions, t_final: float) -> int:
    """``max_steps`` of one solve: the fixed-step count, or the adaptive budget."""
    if opts.dt is not None:
        return int(math.ceil(t_final / opts.dt)) + 16
    return int(opts.max_steps)


def _watched(y: LoopState) -> tuple[Array, ...]:
    """The components checked for divergence: x, z, Θv, Θc.

    Γ is bounded by eq. (16) itself, x̂ peaks by design during the ESO transient (and enters the
    loop only through the saturated x̄), and J is a running integral.
    """
    return (y.x, y.z, y.ctrl.theta_v, y.ctrl.theta_c)


def _too_large(y: LoopState, bound: float) -> Array:
    """True when a watched component is not below ``bound`` (or is not finite).

    A small relative margin makes an event located by root finding at exactly the bound count.
    """
    leaves = _watched(y)
    b = bound * (1.0 - 1e-7)
    return jnp.any(jnp.stack([jnp.any(~(jnp.abs(v) < b)) for v in leaves]))


def _divergence_margin(y: LoopState, bound: float) -> Array:
    """``bound - max |component|``: crosses zero when the state diverges (event function)."""
    leaves = _watched(y)
    return bound - jnp.max(jnp.stack([jnp.max(jnp.abs(v), initial=0.0) for v in leaves]))


def with_grid_cache(loop: Any) -> Any:
    """The loop with its learner's data-grid constants precomputed (what a solve integrates).

    Any loop ``solve`` takes (``ClosedLoop`` or a comparison baseline) holds its learner at
    ``loop.controller.learner``.
    """
    lr = loop.controller.learner
    return eqx.tree_at(lambda m: m.controller.learner, loop, lr.with_grid_cache())


@eqx.filter_jit
def _flat_derivative(
    loop: ClosedLoop, t: Any, s: Array, active: Array | bool | None, unravel: Any, dots: bool
) -> Array:
    """:meth:`ClosedLoop.derivative` on the flat state vector of the solver.

    Jitted so that the solver's several calls of the vector field (first stage, Runge-Kutta stages,
    dense output, event) inside one trace reuse one trace of it (XLA inlines it again). ``dots``
    (static): the small products as XLA dots (batches) or multiply-and-sum (one trajectory), see
    :mod:`esorl._base.products`.
    """
    with as_dots(dots):
        return ravel_pytree(loop.derivative(t, unravel(s), active))[0]


class RawSolution(NamedTuple):
    """Arrays returned by the compiled solve (one trajectory)."""

    ys: LoopState  # saved at ts (inf after a stop)
    y_end: LoopState  # state at t_end
    t_end: Array
    t_gamma: Array  # time at which Γ froze (inf if it never did)
    diverged: Array
    result_ok: Array
    num_steps: Array


def solve(
    loop: ClosedLoop,
    y0: LoopState,
    ts: Array,
    t_final: Array,
    opts: SolverOptions,
    max_steps: int,
    batched: bool = False,
) -> RawSolution:
    """Solve the closed loop on ``[0, t_final]`` saving at ``ts`` (pure; jit and vmap it).

    ``batched``: the solve is traced under ``vmap`` over members, so the small products of the
    vector field are traced as XLA dots (faster there; see :mod:`esorl._base.products`).
    """
    solver = SOLVERS[opts.solver]()
    ctrl, dt0 = _step_control(opts)
    bound = opts.divergence_bound
    gb = loop.controller.learner.gains.gamma_bound
    # The solver works on one flat vector: its per-step arithmetic (stages, error norm, step
    # update) is then a few fused operations instead of one per leaf of LoopState (a third less
    # wall time on Example 1). The norm is the same RMS over all components either way.
    flat0, unravel = ravel_pytree(y0)
    loop = with_grid_cache(loop)

    def rhs(active: Array | bool | None) -> dfx.ODETerm:
        def f(t: Any, s: Array, args: Any) -> Array:
            return _flat_derivative(loop, t, s, active, unravel, batched)

        return dfx.ODETerm(f)

    def diverge_cond(t, y, args, **kw):
        return _divergence_margin(unravel(y), bound)

    def saveat(times: Array) -> dfx.SaveAt:
        return dfx.SaveAt(subs=[dfx.SubSaveAt(ts=times), dfx.SubSaveAt(t1=True)])

    def last(sol: dfx.Solution) -> tuple[Array, Array]:
        assert sol.ts is not None and sol.ys is not None
        return sol.ts[1][-1], sol.ys[1][-1]

    def finished(sol: dfx.Solution) -> Array:
        ok = (sol.result == dfx.RESULTS.successful) | (sol.result == dfx.RESULTS.event_occurred)
        return jnp.asarray(ok)

    root: optx.AbstractRootFinder = optx.Bisection(rtol=1e-12, atol=1e-12)  # type: ignore[call-arg]

    def run(active: Array | bool | None, t0: Any, t1: Any, y: Array, times: Array, cond: Any):
        return dfx.diffeqsolve(
            rhs(active), solver, t0, t1, dt0, y, saveat=saveat(times),
            stepsize_controller=ctrl, event=dfx.Event(cond, root_finder=root),
            max_steps=max_steps, throw=False,
        )  # fmt: skip

    if opts.gamma_switch == "indicator":
        sol = run(None, 0.0, t_final, flat0, ts, diverge_cond)
        t_end, y_end = last(sol)
        y_end_s = unravel(y_end)
        return RawSolution(
            jax.vmap(unravel)(sol.ys[0]),
            y_end_s,
            t_end,
            jnp.asarray(jnp.inf),
            _too_large(y_end_s, bound),
            finished(sol),
            sol.stats["num_steps"],
        )

    # The two phases of eq. (16) are the two iterations of one scan, so the solver loop is traced
    # and compiled once (about a third less compile time than two diffeqsolve calls; the outputs
    # are bitwise the same). Phase 1: the indicator is 1 until ‖Γ‖ first reaches ς1 (located
    # exactly by the event); phase 2: from then on ‖Γ‖ > ς1 would switch the law off, so Γ stays
    # frozen at ς1. In phase 2 the event function min(inf, margin) is the divergence margin.
    def phase(carry: Any, active: Array) -> tuple[Any, Any]:
        t_start, t_stop, y, times = carry

        def cond(t, y, args, **kw):
            s = unravel(y)
            margin = _divergence_margin(s, bound)
            g = jax.lax.cond(  # ‖Γ‖ (an eigvalsh) only in phase 1
                active,
                lambda: (gb - gamma_norm(s.ctrl.Gamma)).astype(margin.dtype),
                lambda: jnp.asarray(jnp.inf, dtype=margin.dtype),
            )
            return jnp.minimum(g, margin)

        sol = run(active, t_start, t_stop, y, times, cond)
        t1, y1 = last(sol)
        s1 = unravel(y1)
        ok = finished(sol)
        froze = (t1 < t_final) & ~_too_large(s1, bound) & jnp.all(jnp.isfinite(s1.ctrl.Gamma))
        t_stop2 = jnp.where(froze & ok, t_final, t1)
        nxt = (t1, t_stop2, y1, jnp.clip(ts, t1, t_stop2))
        return nxt, (sol.ys[0], t1, y1, ok, froze, sol.stats["num_steps"])

    init = (jnp.asarray(0.0), jnp.asarray(t_final, dtype=float), flat0, ts)
    _, (ys2, t_ends, y_ends, oks, froze, steps) = jax.lax.scan(
        phase, init, jnp.array([True, False])
    )
    t1 = t_ends[0]
    ys = jnp.where((ts <= t1)[:, None], ys2[0], ys2[1])
    y_end = unravel(y_ends[1])
    return RawSolution(
        jax.vmap(unravel)(ys),
        y_end,
        t_ends[1],
        jnp.where(froze[0], t1, jnp.inf),
        _too_large(y_end, bound),
        oks[0] & oks[1],
        steps[0] + steps[1],
    )


def save_times(t_final: float, save_dt: float) -> np.ndarray:
    """Output grid ``0, save_dt, ..., t_final`` (the last point is exactly t_final)."""
    k = max(1, int(round(t_final / save_dt)))
    return np.linspace(0.0, t_final, k + 1)


_solve_jit = eqx.filter_jit(solve)


def initial_loop_state(
    plant: Plant, controller: ControlLaw, x0: Any, z0: Any, cstate: ControllerState
) -> LoopState:
    """Validate and assemble the closed-loop initial state."""
    x = V.vector("x0", x0, plant.n, what="x_1..x_n")
    z = np.zeros(0) if plant.p == 0 and z0 is None else V.vector("z0", z0, plant.p)
    if plant.n != controller.n:
        raise V.fail("Plant.n", plant.n, f"the controller's n = {controller.n}")
    return LoopState(jnp.asarray(x), jnp.asarray(z), cstate, jnp.zeros(()))


def simulate(
    plant: Plant,
    controller: ControlLaw,
    x0: Any,
    z0: Any = None,
    state0: ControllerState | None = None,
    t_final: float = 20.0,
    options: SolverOptions | None = None,
    theta_ref: Any = None,
    set_box: Any = None,
    name: str = "run",
):
    """Simulate the closed loop and return a :class:`~esorl.SimulationResult`.

    Parameters
    ----------
    plant : Plant
        The true plant (eq. 1).
    controller : ControlLaw
        ESO + learning + control law.
    x0, z0 : array_like
        Initial plant state.
    state0 : ControllerState, optional
        Initial controller state (default ``controller.init_state()``).
    t_final : float
        Horizon (s).
    options : SolverOptions, optional
        Solver, tolerances, saving, divergence bound, Γ switch treatment.
    theta_ref : array_like, optional
        Ideal weights Θ*, for the error columns of the summary.
    set_box : array_like, optional
        The compact set X as (n, 2) bounds; the summary reports when x first left it.
    """
    from esorl._loops.result import SimulationResult, compile_monitors

    opts = options or SolverOptions()
    T = V.positive("t_final", t_final)
    cstate = controller.init_state() if state0 is None else state0
    y0 = initial_loop_state(plant, controller, x0, z0, cstate)
    ts = save_times(T, opts.save_dt)
    loop = ClosedLoop(plant, controller)
    t0 = time.perf_counter()
    args = (loop, y0, jnp.asarray(ts), jnp.asarray(T), opts, step_budget(opts, T))
    with runtime_errors_as_nan():  # no host callbacks: the executable can be cached on disk
        lowered = _solve_jit.lower(*args)  # type: ignore[attr-defined]  # equinox types it as solve
    solve_now = compile_while(lowered, lambda: compile_monitors(loop, ts, y0))
    raw = jax.block_until_ready(solve_now(*args))
    wall = time.perf_counter() - t0
    return SimulationResult.from_raw(
        loop, ts, raw, T, wall, opts, theta_ref=theta_ref, set_box=set_box, name=name
    )
