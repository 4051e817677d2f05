"""Closed-loop simulation of plant (eq. (1)) + controller as one ODE, solved with diffrax.

:class:`ClosedLoop` is the paper's loop (ESO + learning + eq. (27)) as an
:class:`~esorl._loops.interface.AbstractContinuousLoop`; :func:`solve` integrates any such loop (the
comparison's baselines too). The pure core is the loop's ``derivative`` (``t, state ->
derivative``) on a single trajectory.
The switch of eq. (16) (Γ frozen once ‖Γ‖ reaches ς1) is located as an event by default, so that Γ
freezes at exactly ς1 whatever the step size; divergence is an event too and stops the solve.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.flatten_util import ravel_pytree

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._base.options import SolverOptions
from esorl._base.runtime import compile_while, device_array
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import gamma_norm
from esorl._core.plant import Plant
from esorl._loops.interface import AbstractContinuousLoop, law_monitors
from esorl._loops.plants import PlantLike
from esorl._loops.result import SimulationResult, compile_monitors
from esorl._loops.status import compile_checks
from esorl._loops.types import (
    LoopState,
    RawSolution,
    divergence_margin,
    too_large,
)

if TYPE_CHECKING:
    import diffrax as dfx
    import optimistix as optx

#: Names that live in :mod:`esorl._loops.solvers` (diffrax and optimistix are imported only when a
#: solve is traced: a run whose solve comes from the export cache never loads them).
_IN_SOLVERS = ("SOLVERS", "EventBisection", "result_code", "step_control")


def __getattr__(name: str) -> Any:
    if name in _IN_SOLVERS:
        from esorl._loops import solvers

        return getattr(solvers, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class ClosedLoop(AbstractContinuousLoop):
    """Plant + controller: ``u`` (eq. (27)) drives the plant (eq. (1)) and the ESO (eq. (eso)).

    ``J`` integrates two running costs (eq. (24)): ``[∫ Q(x) + R u² dt, ∫ Q(x) + R û0² dt]``, the
    first with the applied u of eq. (27) (the series and summary ``J``), the second with the
    nominal part û0 of eq. (26) (``J_u0``).
    """

    plant: PlantLike
    controller: ControlLaw

    def control(self, t: Array, s: LoopState) -> Array:
        """u = û0(x̄, Θc) - x̄_{n+1}/g0(x̄) (eq. (27))."""
        return self.controller.control(s.ctrl)

    def controller_derivative(
        self, t: Array, s: LoopState, u: Array, gamma_active: Array | bool | None
    ) -> ControllerState:
        """The ESO (eq. (eso)) driven by y = x_1 and u; the learning laws (15)-(17) by x̄."""
        return self.controller.derivative(s.ctrl, self.plant.output(s.x), u, gamma_active)

    def cost_rate(self, t: Array, s: LoopState, u: Array) -> Array:
        """``[r(x, u), r(x, û0)]``, r(x, v) = Q(x) + R v² (eq. (24)): applied u and nominal û0."""
        c = self.controller
        cost = c.learner.cost
        return jnp.stack([cost.r(s.x, u), cost.r(s.x, c.policy(s.ctrl))])

    def monitors(self, t: Array, s: LoopState, u: Array | None = None) -> dict[str, Array]:
        """The law's monitors (:func:`~esorl._loops.interface.law_monitors`)."""
        u = self.control(t, s) if u is None else u
        return law_monitors(self.plant, self.controller, t, s, u)


def step_budget(opts: SolverOptions, t_final: float) -> int:
    """``max_steps`` of one solve: the fixed-step count, or the adaptive budget."""
    if opts.dt is not None:
        return int(math.ceil(t_final / opts.dt)) + 16
    return int(opts.max_steps)


@eqx.filter_jit
def _flat_derivative(
    loop: AbstractContinuousLoop,
    t: Any,
    s: Array,
    active: Array | bool | None,
    unravel: Any,
) -> Array:
    """The loop's ``derivative`` on the flat state vector of the solver.

    Jitted so that the solver's several calls of the vector field (first stage, Runge-Kutta stages,
    dense output, event) inside one trace reuse one trace of it (XLA inlines it again).
    """
    return ravel_pytree(loop.derivative(t, unravel(s), active))[0]


def _monitor_only(learner: Any, y0: Any, solver: str) -> tuple[Array | None, Array | None]:
    """The error-norm mask and the step cap of :func:`~esorl._loops.solvers.step_control` for a
    law whose Θv only follows (:attr:`~esorl._core.law.AbstractLaw.theta_v_monitor_only`, the
    law ``"pi"``): Θv out of the norm, h <= f · s / λ_c1 (s: the solver's real stability
    interval :data:`~esorl._loops.solvers.REAL_STABILITY`, f =
    :data:`~esorl._loops.solvers.MONITOR_STEP_FRACTION`; λ_c1 is Θv's own rate, so the solver
    stays stable on it). ``(None, None)`` for every other law and loop.

    Under law ``"pi"`` Θv tracks the critic target Θv* at λ_c1 = 100 while the actor follows
    the same target at k = 5: Θv's local error was 79-99.7 % of the squared scaled error of
    Tsit5's estimate at l = 147 (docs/performance.md), so it set the step of a state nothing
    reads back.
    """
    law = getattr(learner, "law", None)
    if not (getattr(law, "theta_v_monitor_only", False) and isinstance(y0, LoopState)):
        return None, None
    if not isinstance(y0.ctrl, ControllerState):
        return None, None
    ones = jax.tree_util.tree_map(lambda a: jnp.ones(jnp.shape(a), dtype=bool), y0)
    mask = ones._replace(ctrl=ones.ctrl._replace(theta_v=jnp.zeros_like(ones.ctrl.theta_v)))
    from esorl._loops.solvers import MONITOR_STEP_FRACTION, REAL_STABILITY

    cap = MONITOR_STEP_FRACTION * REAL_STABILITY[solver] / learner.gains.lambda_c1
    return ravel_pytree(mask)[0], cap


def solve(
    loop: AbstractContinuousLoop,
    y0: LoopState,
    ts: Array,
    t_final: Array,
    opts: SolverOptions,
    max_steps: int,
    batched: bool = False,
    t_start: Array | float = 0.0,
    gamma_active0: Array | bool = True,
    split_phases: bool = False,
) -> RawSolution:
    """Solve the closed loop on ``[t_start, t_final]`` saving at ``ts`` (pure; jit and vmap it).

    Any :class:`~esorl._loops.interface.AbstractContinuousLoop` (the paper's :class:`ClosedLoop`,
    a comparison baseline): the Γ-freeze event of eq. (16) uses the ς1 of ``loop.controller``.
    ``batched``: the solve is traced under ``vmap`` over members, so the small products of the
    vector field are traced as XLA dots (faster there; :meth:`~esorl.Learner.with_dots`, see
    :mod:`esorl._base.products`).
    ``t_start``, ``gamma_active0``: a solve that goes on from ``y0`` at ``t_start`` (a segment of
    :mod:`esorl._loops.segmented`), with the indicator of eq. (16) still on (``True``) or already
    off (Γ frozen before ``t_start``: the first phase then runs frozen, the second is empty).
    ``split_phases``: the two phases of eq. (16) as two solver loops instead of two iterations of
    one scan: the same numbers bit for bit, about a third more compile time, and the frozen phase's
    loop has no eigenvalue solve (a LAPACK call keeps XLA from compiling a loop body whole even on
    a branch that does not run): Example 1's steps about a quarter cheaper. For batches, where the
    compile is paid once for many members.
    """
    import diffrax as dfx

    from esorl._loops.solvers import SOLVERS, EventBisection, result_code, step_control

    solver = SOLVERS[opts.solver]()
    bound = opts.divergence_bound
    learner = loop.controller.learner
    gb = learner.gains.gamma_bound
    # The solver works on one flat vector: its per-step arithmetic (stages, error norm, step
    # update) is then a few fused operations instead of one per leaf of LoopState (a third less
    # wall time on Example 1). The norm is the same RMS over all components either way.
    flat0, unravel = ravel_pytree(y0)
    ctrl, dt0 = step_control(opts, *_monitor_only(learner, y0, opts.solver))
    loop = loop.with_grid_cache()
    if batched:
        dotted = loop.controller.learner.with_dots()
        loop = eqx.tree_at(lambda m: m.controller.learner, loop, dotted)

    def rhs(active: Array | bool | None, lp: AbstractContinuousLoop) -> dfx.ODETerm:
        def f(t: Any, s: Array, args: Any) -> Array:
            return _flat_derivative(lp, t, s, active, unravel)

        return dfx.ODETerm(f)

    expand = bool(getattr(getattr(learner, "law", None), "expand_frozen_rho", False))

    def frozen_loop(active: Array | bool, y: Array) -> AbstractContinuousLoop:
        """The loop of a phase that starts at ``y``: for a law with ``expand_frozen_rho``,
        its learner keeps μ_iᵀΓμ_i for Γ(start) (:meth:`~esorl.Learner.with_frozen_gamma`),
        used while the phase is the frozen one (``active`` false: Γ stays Γ(start))."""
        if not expand or active is True:
            return loop
        on = True if active is False else ~jnp.asarray(active)
        lr = loop.controller.learner.with_frozen_gamma(unravel(y).ctrl.Gamma, on)
        return eqx.tree_at(lambda m: m.controller.learner, loop, lr)

    def diverge_cond(t, y, args, **kw):
        return divergence_margin(unravel(y), bound)

    def saveat(times: Array) -> dfx.SaveAt:
        return dfx.SaveAt(subs=[dfx.SubSaveAt(ts=times), dfx.SubSaveAt(t1=True)])

    def last(sol: dfx.Solution) -> tuple[Array, Array]:
        assert sol.ts is not None and sol.ys is not None
        return sol.ts[1][-1], sol.ys[1][-1]

    def finished(sol: dfx.Solution) -> Array:
        ok = (sol.result == dfx.RESULTS.successful) | (sol.result == dfx.RESULTS.event_occurred)
        return jnp.asarray(ok)

    # flip=True: every event here is a downward crossing (ς1 - ‖Γ‖ or the divergence margin goes
    # from > 0 to <= 0), the case in which Bisection's default flip="detect" finds True. Giving it
    # skips detect's check that the root lies in [lower, upper], an error_if that fails under vmap
    # for the members without an event (diffrax root-finds them too, on a function that is 0 at
    # the upper end) and, unless EQX_ON_ERROR=nan, would raise for the whole batch.
    root: optx.AbstractRootFinder = EventBisection(  # type: ignore[call-arg]
        rtol=1e-12, atol=1e-12, flip=True
    )

    # adjoint=ForwardMode: plain while loops for the step loop and the Runge-Kutta stages instead
    # of diffrax's default checkpointed ones, whose reverse-mode machinery (a custom VJP, the loop
    # body closure-converted) traces the step three times. Nothing differentiates a solve in
    # reverse mode; the outputs are the same bit for bit (single runs and batches), and the
    # solve's trace is about 0.1-0.3 s shorter.
    def run(
        active: Array | bool | None, t0: Any, t1: Any, y: Array, times: Array, cond: Any,
        lp: AbstractContinuousLoop = loop,
    ) -> Any:  # fmt: skip
        return dfx.diffeqsolve(
            rhs(active, lp), solver, t0, t1, dt0, y, saveat=saveat(times),
            stepsize_controller=ctrl, event=dfx.Event(cond, root_finder=root),
            max_steps=max_steps, throw=False, adjoint=dfx.ForwardMode(),
        )  # fmt: skip

    if opts.gamma_switch == "indicator":
        sol = run(None, t_start, t_final, flat0, ts, diverge_cond)
        t_end, y_end = last(sol)
        y_end_s = unravel(y_end)
        return RawSolution(
            jax.vmap(unravel)(sol.ys[0]),
            y_end_s,
            t_end,
            jnp.asarray(jnp.inf),
            too_large(y_end_s, bound),
            finished(sol),
            sol.stats["num_steps"],
            result_code(sol.result),
        )

    # The two phases of eq. (16) are the two iterations of one scan, so the solver loop is traced
    # and compiled once (about a third less compile time than two diffeqsolve calls; the outputs
    # are bitwise the same). Phase 1: the indicator is 1 until ‖Γ‖ first reaches ς1 (located
    # exactly by the event); phase 2: from then on ‖Γ‖ > ς1 would switch the law off, so Γ stays
    # frozen at ς1. In phase 2 the event function min(inf, margin) is the divergence margin.
    def phase(carry: Any, active: Array | bool) -> tuple[Any, Any]:
        t_start, t_stop, y, times = carry

        def cond(t, y, args, **kw):
            s = unravel(y)
            margin = divergence_margin(s, bound)
            if active is False:  # the frozen phase of a split solve: no eigvalsh in its loop
                return margin
            g = jax.lax.cond(  # ‖Γ‖ (an eigvalsh) only in phase 1
                active,
                lambda: (gb - gamma_norm(s.ctrl.Gamma)).astype(margin.dtype),
                lambda: jnp.asarray(jnp.inf, dtype=margin.dtype),
            )
            return jnp.minimum(g, margin)

        sol = run(active, t_start, t_stop, y, times, cond, frozen_loop(active, y))
        t1, y1 = last(sol)
        s1 = unravel(y1)
        ok = finished(sol)
        froze = (t1 < t_final) & ~too_large(s1, bound) & jnp.all(jnp.isfinite(s1.ctrl.Gamma))
        t_stop2 = jnp.where(froze & ok, t_final, t1)
        nxt = (t1, t_stop2, y1, jnp.clip(ts, t1, t_stop2))
        out = (sol.ys[0], t1, y1, ok, froze, sol.stats["num_steps"], result_code(sol.result))
        return nxt, out

    init = (jnp.asarray(t_start, dtype=float), jnp.asarray(t_final, dtype=float), flat0, ts)
    phases = (
        jnp.array([True, False])
        if gamma_active0 is True
        else jnp.stack([jnp.asarray(gamma_active0, dtype=bool), jnp.asarray(False)])
    )
    if split_phases:  # the scan's two iterations written out (phase 2 traced with active=False)
        a0 = gamma_active0 if gamma_active0 is True else jnp.asarray(gamma_active0, dtype=bool)
        c1, o1 = phase(init, a0)
        _, o2 = phase(c1, False)
        outs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), o1, o2)
    else:
        _, outs = jax.lax.scan(phase, init, phases)
    ys2, t_ends, y_ends, oks, froze, steps, codes = outs
    t1 = t_ends[0]
    ys = jnp.where((ts <= t1)[:, None], ys2[0], ys2[1])
    y_end = unravel(y_ends[1])
    return RawSolution(
        jax.vmap(unravel)(ys),
        y_end,
        t_ends[1],
        jnp.where(froze[0], t1, jnp.inf),
        too_large(y_end, bound),
        oks[0] & oks[1],
        steps[0] + steps[1],
        jnp.where(oks[0], codes[1], codes[0]),
    )


def save_times(t_final: float, save_dt: float) -> np.ndarray:
    """Output grid ``0, save_dt, ..., t_final`` (the last point is exactly t_final)."""
    k = max(1, int(round(t_final / save_dt)))
    return np.linspace(0.0, t_final, k + 1)


_solve_jit = eqx.filter_jit(solve)
#: The solve of :func:`simulate` through the export cache (:mod:`esorl._base.export_cache`): a
#: fresh process with the cache on loads its trace instead of tracing; otherwise ``_solve_jit``.
_solve_cached = cached_jit(solve)


def initial_loop_state(
    plant: PlantLike, controller: ControlLaw, x0: Any, z0: Any, cstate: ControllerState
) -> LoopState:
    """Validate and assemble the closed-loop initial state."""
    x = V.vector("x0", x0, plant.n, what="x_1..x_n")
    z = np.zeros(0) if plant.p == 0 and z0 is None else V.vector("z0", z0, plant.p)
    if plant.n != controller.n:
        raise V.fail("Plant.n", plant.n, f"the controller's n = {controller.n}")
    cost = device_array(np.zeros(2))  # [J, J_u0]
    return LoopState(device_array(x), device_array(z), cstate, cost)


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
) -> SimulationResult:
    """Simulate the closed loop and return a :class:`~esorl.SimulationResult`.

    Parameters
    ----------
    plant : Plant
        The true plant (eq. (1)).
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
        The compact set X as (n, 2) bounds; the summary reports when x first left it and the
        status fails a run that left X and stayed out. Default: the box of the controller's data
        points (as a TOML experiment's ``[learning] grid`` gives it).
    """
    opts = options or SolverOptions()
    T = V.positive("t_final", t_final)
    cstate = controller.init_state() if state0 is None else state0
    y0 = initial_loop_state(plant, controller, x0, z0, cstate)
    ts = save_times(T, opts.save_dt)
    loop = ClosedLoop(plant, controller)
    t0 = time.perf_counter()
    args = (loop, y0, device_array(ts), device_array(T), opts, step_budget(opts, T))
    lowered = _solve_cached.lower(*args)

    def ahead() -> None:  # while XLA compiles the solve: the monitors and the final checks
        compile_monitors(loop, ts, y0)
        compile_checks(controller.learner, loop, ts)

    solve_now = compile_while(lowered, ahead)
    raw = jax.block_until_ready(solve_now(*args))
    wall = time.perf_counter() - t0
    return SimulationResult.from_raw(
        loop, ts, raw, T, wall, opts, theta_ref=theta_ref, set_box=set_box, name=name
    )
