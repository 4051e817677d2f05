"""Mixed rates: a continuous plant (diffrax between samples) under the controller sampled at h.

At each sample t_k = k h: y_k = x_1(t_k) + n_k (measurement noise, seeded), the controller takes one
step (:mod:`esorl._loops.sampled`: u_k from its state at t_k, then the ESO and the learning laws
over [t_k, t_k + h] with y_k and u_k held; or, with ``[loop] observer = "discrete"``, the discrete
ESO corrected with y_k first), and the plant (eq. (1)) is integrated over
[t_k, t_k + h] by diffrax (Tsit5, adaptive, at most ``[loop] plant_max_steps`` steps per sample)
with u = u_k held. The running costs are
``J`` = ∫ Q(x) + R u² dt of the applied (held) u_k and ``J_u0`` = ∫ Q(x) + R û0_k² dt of the
nominal part (eq. (24), (26)).

Noise: white (n_k i.i.d. N(0, σ²)) or band-limited (first-order Gauss-Markov with corner frequency
ω_b rad/s: n_k = a n_{k-1} + sqrt(1 - a²) σ ξ_k, a = exp(-ω_b h), stationary std σ); ξ_k is drawn
from ``fold_in(PRNGKey(seed), k)``, so a resumed run sees the same noise as an uninterrupted one.

This module is the pure chunked loop (:class:`SampledLoop`, an
:class:`~esorl._loops.interface.AbstractLoop`: one sample is :meth:`SampledLoop.sample`, a chunk of
save intervals one compiled call) and its driver :func:`simulate_sampled`; the checkpoint files are
:mod:`esorl._loops.sampled_checkpoint`'s, the series and the result :mod:`esorl._loops.result`'s.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import checkpoint as ck
from esorl._base import validate as V
from esorl._base.options import DEFAULT_OBSERVER, Actuator, LoopOptions, SolverOptions
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.discrete_observer import sample_time_warning
from esorl._core.observer_bounds import NOISE_SIGMAS, noise_rate
from esorl._loops.interface import AbstractLoop, law_monitors
from esorl._loops.plants import PlantLike
from esorl._loops.result import SimulationResult, loop_series
from esorl._loops.sampled import (
    Controller,
    StepState,
    apply_actuator,
    initial_step_state,
    step,
)
from esorl._loops.sampled_checkpoint import Checkpointing, load_loop, save_loop
from esorl._loops.simulate import initial_loop_state
from esorl._loops.types import LoopState
from esorl._loops.verdicts import Failure, Kind

#: Save intervals per compiled call when no checkpoints are written.
CHUNK = 128

#: The solver options of the sampled loop when none are given: only ``save_dt``, ``rtol``, ``atol``
#: (of the plant's adaptive Tsit5 solve inside each sample, tighter than the continuous loop's
#: defaults) and ``divergence_bound`` are used.
SAMPLED_OPTIONS = SolverOptions(rtol=1e-8, atol=1e-10)


class Carry(NamedTuple):
    """State of the sampled loop between samples: plant, J, controller, noise, alive, t_end."""

    x: Array
    z: Array
    J: Array
    cs: StepState
    noise: Array
    alive: Array
    t_end: Array
    cause: Array = jnp.zeros((), dtype=jnp.int32)


#: Why a sampled run stopped (``Carry.cause``): the plant solver's step budget per sample was used
#: up, the plant solver failed otherwise, a state left the divergence bound (or is not finite).
CAUSE_BUDGET, CAUSE_SOLVER, CAUSE_BOUND = 1, 2, 3


class Record(NamedTuple):
    """What is saved at the start of each save interval (``u``: the applied control; ``ctrl``
    the controller at t_k as u_k was computed from it, :meth:`SampledLoop.estimate`)."""

    t: Array
    x: Array
    z: Array
    J: Array
    ctrl: ControllerState
    u: Array
    u_cmd: Array
    y: Array


def hold_plant(
    plant: PlantLike, cost: Any, x: Array, z: Array, J: Array, u: Array, u_cost: Array, t: Array,
    h: Array, rtol: float, atol: float, max_steps: int = 256,
) -> tuple[Array, Array, Array, Array]:  # fmt: skip
    """Integrate the plant (eq. (1)) over [t, t + h] with u held (zero-order hold), pure.

    ``J`` accumulates ∫ Q(x) + R u_cost² dt (eq. (24)), elementwise when ``u_cost`` is a vector of
    held controls (``J`` of the same shape). Returns ``(x, z, J, solved)``; diffrax Tsit5 with
    an adaptive step inside the sample.
    """

    x1, z1, J1, result = hold_plant_result(
        plant, cost, x, z, J, u, u_cost, t, h, rtol, atol, max_steps
    )
    return x1, z1, J1, result == dfx.RESULTS.successful


def hold_plant_result(
    plant: PlantLike, cost: Any, x: Array, z: Array, J: Array, u: Array, u_cost: Array, t: Array,
    h: Array, rtol: float, atol: float, max_steps: int, rate: Any = None,
) -> tuple[Array, Array, Array, Any]:  # fmt: skip
    """:func:`hold_plant` returning diffrax's result code instead of ``solved`` (so that a used-up
    step budget, ``RESULTS.max_steps_reached``, can be told from other failures).

    ``rate``: optional ``rate(t, x, z) -> dJ/dt`` replacing the running cost Q(x) + R u_cost²
    (``esorl compare``'s sampled mode integrates its three costs so; ``cost``, ``u_cost`` unused).
    """

    def rhs(tt, s, args):
        dx, dz = plant.derivative(tt, s[0], s[1], u)
        if rate is not None:
            return dx, dz, rate(tt, s[0], s[1])
        return dx, dz, cost.Q(s[0]) + cost.R * u_cost * u_cost

    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), dfx.Tsit5(), t, t + h, h, (x, z, J), saveat=dfx.SaveAt(t1=True),
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=max_steps,
        throw=False, adjoint=dfx.ForwardMode(),  # plain while loops: see simulate.solve
    )  # fmt: skip
    assert sol.ys is not None
    x1, z1, J1 = (a_[-1] for a_ in sol.ys)
    return x1, z1, J1, sol.result


class SampledLoop(AbstractLoop):
    """The continuous plant under the controller sampled at ``h`` (see the module notes)."""

    plant: PlantLike
    controller: ControlLaw
    h: Array
    noise_std: Array
    noise_a: Array
    key: Array
    bound: Array
    actuator: Actuator = eqx.field(static=True)
    substeps: Array  # traced (an int64 scalar): any sub-step count runs the same compiled loop
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    observer: str = eqx.field(static=True, default=DEFAULT_OBSERVER)
    plant_max_steps: int = eqx.field(static=True, default=4096)

    def control(self, t: Array, s: LoopState) -> Array:
        """The commanded u of eq. (27) from the controller state (before the actuator)."""
        return self.controller.control(s.ctrl)

    def monitors(self, t: Array, s: LoopState, u: Array | None = None) -> dict[str, Array]:
        """The law's monitors (:func:`~esorl._loops.interface.law_monitors`) under the applied
        ``u`` (the recorded one: it depends on the actuator's state too)."""
        u = self.control(t, s) if u is None else u
        return law_monitors(self.plant, self.controller, t, s, u)

    def noise_at(self, c: Carry, k: Array) -> Array:
        """The measurement noise n_k of sample k (module notes), from n_{k-1} = ``c.noise``."""
        xi = jax.random.normal(jax.random.fold_in(self.key, k), ())
        a = self.noise_a
        return a * c.noise + jnp.sqrt(1.0 - a * a) * self.noise_std * xi

    def advance(
        self, c: Carry, cs: StepState, x1: Array, z1: Array, J1: Array, result: Any, nz: Array,
        t_next: Array,
    ) -> Carry:  # fmt: skip
        """The carry after one sample: the new state where the sample went well (solver
        successful, every state inside the divergence bound), else the old one with the cause."""
        solved = result == dfx.RESULTS.successful
        leaves = jax.tree_util.tree_leaves((x1, z1, cs.ctrl))
        big = jnp.any(jnp.stack([jnp.any(~(jnp.abs(v) < self.bound)) for v in leaves]))
        ok = c.alive & solved & ~big
        why = jnp.where(
            result == dfx.RESULTS.max_steps_reached,
            CAUSE_BUDGET,
            jnp.where(~solved, CAUSE_SOLVER, CAUSE_BOUND),
        ).astype(jnp.int32)
        cause = jnp.where(c.alive & ~ok, why, c.cause).astype(jnp.int32)
        new = Carry(x1, z1, J1, cs, nz, ok, t_next, cause)
        out = jax.tree_util.tree_map(lambda n_, o_: jnp.where(ok, n_, o_), new, c)
        return out._replace(alive=ok, cause=cause)

    def sample(self, c: Carry, k: Array) -> tuple[Carry, tuple[Array, Array, Array, Array]]:
        """One sample period starting at t_k = k h (pure): the carry after it and (u_k, the
        commanded u, y_k, x̂_k)."""
        h = self.h
        t = k * h
        law = self.controller
        nz = self.noise_at(c, k)
        y = self.plant.output(c.x) + nz
        cs, u, u_cmd = step(law, c.cs, y, t, h, self.actuator, self.substeps, self.observer)
        xhat_k = self.estimate(c.cs, cs)
        u0 = law.policy(c.cs.ctrl._replace(xhat=xhat_k))  # û0 from x̂_k and Θc(t_k)
        x1, z1, J1, result = hold_plant_result(
            self.plant, law.learner.cost, c.x, c.z, c.J, u, jnp.stack([u, u0]), t, h, self.rtol,
            self.atol, self.plant_max_steps,
        )  # fmt: skip
        return self.advance(c, cs, x1, z1, J1, result, nz, t + h), (u, u_cmd, y, xhat_k)

    def estimate(self, before: StepState, after: StepState) -> Array:
        """x̂_k, the estimate at t_k that u_k was computed from: for the discrete ESO the one
        corrected with y_k (the state after the step), for the held one the state before it."""
        return after.ctrl.xhat if self.observer == "discrete" else before.ctrl.xhat


def _empty_records(loop: SampledLoop, c: Carry, cap: int) -> Record:
    l = loop.controller.learner.size
    nm = loop.controller.n + 1
    z = jnp.zeros
    return Record(
        z(cap),
        z((cap, c.x.shape[0])),
        z((cap, c.z.shape[0])),
        z((cap,) + c.J.shape),
        ControllerState(
            z((cap, nm)),
            z((cap, l)),
            z((cap, l)),
            z((cap, l, l)),
            z((cap,) + jnp.shape(c.cs.ctrl.alpha)),  # the discount of law "pi" (else size 0)
        ),  # fmt: skip
        z(cap),
        z(cap),
        z(cap),
    )


def _run_chunk(loop: SampledLoop, c: Carry, k0: Array, n_outer: Array, m: Array, cap: int):
    """``n_outer`` (<= ``cap``) save intervals of ``m`` samples from sample ``k0``.

    Records are taken at the start of each interval. Only ``cap`` is static, so one compilation
    serves every sample time, horizon and save interval.
    """
    buf = _empty_records(loop, c, cap)

    def outer(j, st):
        c, buf = st
        k = k0 + j * m

        def inner(i, cs):
            cc, first = cs
            cc2, out = loop.sample(cc, k + i)
            first = jax.tree_util.tree_map(lambda a, b: jnp.where(i == 0, b, a), first, out)
            return cc2, first

        zero = jnp.zeros(())
        first0 = (zero, zero, zero, c.cs.ctrl.xhat)
        c2, (u, u_cmd, y, xhat_k) = jax.lax.fori_loop(0, m, inner, (c, first0))
        # the controller at t_k as u_k saw it: x̂_k (for the discrete ESO corrected with y_k)
        rec = Record(k * loop.h, c.x, c.z, c.J, c.cs.ctrl._replace(xhat=xhat_k), u, u_cmd, y)
        buf = jax.tree_util.tree_map(lambda b, v: b.at[j].set(v), buf, rec)
        return c2, buf

    return jax.lax.fori_loop(0, n_outer, outer, (c, buf))


_run_chunk_jit = eqx.filter_jit(_run_chunk)


def _grid(t_final: float, h: float, save_dt: float) -> tuple[int, int]:
    K = int(round(t_final / h))
    if K < 1 or abs(K * h - t_final) > 1e-9 * max(1.0, t_final):
        raise V.fail("t_final", t_final, f"a whole multiple of sample_time = {h:g}")
    target = max(1, min(K, int(round(save_dt / h))))
    m = max(d for d in range(1, target + 1) if K % d == 0)
    return K, m


def _concat(records: list[Record]) -> Record:
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *records)


def simulate_sampled(
    plant: PlantLike,
    controller: Controller | ControlLaw,
    x0: Any,
    z0: Any = None,
    h: float | None = None,
    t_final: float = 20.0,
    *,
    state0: ControllerState | None = None,
    loop: LoopOptions | None = None,
    options: SolverOptions = SAMPLED_OPTIONS,
    theta_ref: Any = None,
    set_box: Any = None,
    name: str = "sampled",
    checkpoint: Checkpointing | None = None,
) -> SimulationResult:
    """Continuous plant + controller sampled at ``h``; returns a :class:`~esorl.SimulationResult`.

    Parameters
    ----------
    plant : Plant or PlantVariant
        The true plant (eq. (1)), integrated by diffrax between samples.
    controller : Controller or ControlLaw
        A :class:`Controller` (its current state, actuator and sub-steps are used, unless ``loop``
        sets them) or a law (started from ``state0``, default ``law.init_state()``).
    x0, z0 : array_like
        Initial plant state.
    h : float, optional
        Sample time (default ``loop.sample_time``).
    t_final : float
        Horizon (s), a whole multiple of ``h``.
    state0 : ControllerState, optional
        Initial controller state of a law.
    loop : LoopOptions, optional
        Sub-steps (default: enough for h/substeps <= ε/5), measurement noise on y and actuator
        limits (default none), the observer scheme (``"discrete"``, default: the exact discrete
        ESO, :mod:`esorl._core.discrete_observer`; or ``"held"``) and the plant solver's step
        budget per sample ``plant_max_steps`` (default 4096; a run that uses it up stops with a
        status that names it): the ``[loop]`` table.
    options : SolverOptions
        ``save_dt``, the tolerances ``rtol``, ``atol`` of the plant's solve inside a sample and
        ``divergence_bound`` (default :data:`SAMPLED_OPTIONS`: rtol 1e-8, atol 1e-10); the other
        fields are not used.
    theta_ref, set_box : array_like, optional
        Θ* and the compact set X, for the summary (as in :func:`esorl.simulate`).
    name : str
        Name of the run.
    checkpoint : Checkpointing, optional
        Write loop checkpoints (plant, controller, noise, series so far) and/or resume from one
        (:class:`~esorl._loops.sampled_checkpoint.Checkpointing`).

    Notes
    -----
    The series are those of :func:`esorl.simulate` at the start of each save interval (``u`` is the
    applied, saturated control; ``u_cmd`` the commanded one; ``y_meas`` the noisy measurement).
    """
    lo = loop or LoopOptions()
    if h is None and lo.sample_time is None:
        raise V.fail("sample_time", None, "the sample time h of the loop (s)")
    h = V.positive("sample_time", lo.sample_time if h is None else h)
    T = V.positive("t_final", t_final)
    ckp = checkpoint or Checkpointing()
    noise, actuator = lo.noise, lo.actuator
    if isinstance(controller, Controller):
        if controller.frozen:
            raise V.fail(
                "controller", "a Controller with frozen weights",
                "a learning one (the sampled loop runs the learning laws; step a frozen "
                "Controller yourself)",
            )  # fmt: skip
        law, s0 = controller.law, controller._s
        actuator = controller.actuator if actuator == Actuator() else actuator
        nsub = lo.substeps or controller.substeps_for(h)
        observer = controller.observer if lo.observer == DEFAULT_OBSERVER else lo.observer
    else:
        law = controller
        cs0 = law.init_state() if state0 is None else state0
        s0 = initial_step_state(cs0, float(law.learner.gains.gamma_bound))
        nsub = lo.substeps_for(float(law.eso.eps), h)
        observer = lo.observer
    y0 = initial_loop_state(plant, law, x0, z0, s0.ctrl)
    K, m = _grid(T, h, options.save_dt)
    n_save = K // m
    bw = noise.bandwidth
    sl = SampledLoop(
        plant,
        law,
        jnp.asarray(h),
        jnp.asarray(float(noise.std)),
        jnp.asarray(0.0 if bw is None else math.exp(-bw * h)),
        jax.random.PRNGKey(int(noise.seed)),
        jnp.asarray(float(options.divergence_bound)),
        actuator,
        jnp.asarray(np.int64(nsub)),
        float(options.rtol),
        float(options.atol),
        observer,
        int(lo.plant_max_steps),
    )
    settings = {
        "sample_time": h,
        "m": m,
        "substeps": int(nsub),
        "noise": [float(noise.std), int(noise.seed), bw],
        "actuator": [actuator.u_max, actuator.du_max],
        "rtol": options.rtol,
        "atol": options.atol,
        "divergence_bound": float(options.divergence_bound),
        "observer": observer,
        "plant_max_steps": int(lo.plant_max_steps),
        "law_fingerprint": ck.law_fingerprint(law),
    }
    carry = Carry(y0.x, y0.z, y0.J, s0, jnp.zeros(()), jnp.asarray(True), jnp.zeros(()))
    done, recs = 0, []
    if ckp.resume is not None:
        like = _empty_records(sl, carry, 0)
        carry, done, rec0 = load_loop(
            ckp.resume, carry, like, settings, t_final=T, config=ckp.config,
            gamma_bound=float(law.learner.gains.gamma_bound),
        )  # fmt: skip
        recs.append(rec0)
    every = ckp.every
    # a checkpoint interval is at most the run (its buffer is sized to the run, not to `every`)
    cap = CHUNK if every is None else max(1, min(n_save, int(round(min(every, T) / (m * h)))))
    t0 = time.perf_counter()
    while done < n_save:
        n = min(cap, n_save - done)
        carry, buf = _run_chunk_jit(
            sl, carry, jnp.asarray(done * m, dtype=jnp.int64), jnp.asarray(n), jnp.asarray(m), cap
        )
        recs.append(jax.tree_util.tree_map(lambda b, n=n: np.asarray(b)[:n], buf))
        done += n
        if every is not None:
            assert ckp.path is not None
            save_loop(ckp.path, carry, done, _concat(recs), settings, ckp.config, t_final=T)
    jax.block_until_ready(carry)
    wall = time.perf_counter() - t0
    last = _final_record(sl, carry, n_save * m * h)
    rec = _concat([*recs, jax.tree_util.tree_map(lambda b: np.asarray(b)[None], last)])
    return _result(sl, rec, carry, T, wall, K, theta_ref, set_box, name, settings)


def _final_record(loop: SampledLoop, c: Carry, t: float) -> Record:
    u_cmd = loop.control(jnp.asarray(t), LoopState(c.x, c.z, c.cs.ctrl, c.J))
    u = apply_actuator(u_cmd, c.cs.u, loop.h, loop.actuator)
    return Record(jnp.asarray(t), c.x, c.z, c.J, c.cs.ctrl, u, u_cmd, loop.plant.output(c.x))


def stop_failure(loop: SampledLoop, cause: int, t_end: float) -> Failure:
    """The failure of a sampled run that stopped at ``t_end``, naming the cause."""
    if cause == CAUSE_BUDGET:
        text = (
            f"plant solver stopped at t = {t_end:.4g} s (sampled loop): the step budget of "
            f"{loop.plant_max_steps} steps per sample was used up in the sample starting there "
            f"(a stiff plant or too long a sample: raise [loop] plant_max_steps)"
        )
        return Failure(Kind.PLANT_SOLVER_STOPPED, text, t_end, None,
                       {"plant_max_steps": loop.plant_max_steps})  # fmt: skip
    if cause == CAUSE_SOLVER:
        text = f"plant solver failed at t = {t_end:.4g} s (sampled loop)"
        return Failure(Kind.PLANT_SOLVER_FAILED, text, t_end)
    return Failure(Kind.DIVERGED, f"diverged at t = {t_end:.4g} s (sampled loop)", t_end)


def _stopped(loop: SampledLoop, cause: int, t_end: float) -> str:
    """The status words of :func:`stop_failure`."""
    return stop_failure(loop, cause, t_end).text


def measurement_bound(loop: SampledLoop, t: np.ndarray, y: np.ndarray, box: Any) -> float:
    """A bound on the error of the measured y_k as the observer sees it: the noise (5σ, white
    or band-limited alike) and the hold (y_k held over a sample while x_1 moves: h sup_X |x_2|
    for n >= 2; for n = 1, or without X, h times the fastest change of the saved y)."""
    h = float(loop.h)
    hold = 0.0
    if box is not None and loop.plant.n >= 2:
        hold = h * float(np.abs(np.asarray(box, dtype=float)[1]).max())
    else:
        dy = np.abs(np.diff(np.asarray(y, dtype=float).reshape(-1))) / np.maximum(np.diff(t), h)
        dy = dy[np.isfinite(dy)]
        hold = h * float(dy.max()) if dy.size else 0.0
    return NOISE_SIGMAS * float(loop.noise_std) + hold


def saved_noise_rate(loop: SampledLoop, t: np.ndarray) -> float:
    """The mean rate white noise of the loop's σ gives x̂_{n+1} on the saved grid
    (:func:`~esorl._core.observer_bounds.noise_rate`; 0 without noise)."""
    std, h = float(loop.noise_std), float(loop.h)
    if not std > 0 or np.size(t) < 2:
        return 0.0
    every = max(1, round(float(np.median(np.diff(t))) / h))
    eso = loop.controller.eso
    return noise_rate(np.asarray(eso.L, dtype=float), float(eso.eps), std, h, every)


def _result(
    loop: SampledLoop, rec: Record, carry: Carry, T: float, wall: float, K: int, theta_ref: Any,
    set_box: Any, name: str, settings: dict[str, Any],
) -> SimulationResult:  # fmt: skip
    """The run's result: the series of :func:`~esorl._loops.result.loop_series` (with the applied
    u) plus the commanded control ``u_cmd`` and the measurement ``y_meas``."""
    alive = bool(carry.alive)
    t_end = float(carry.t_end) if not alive else float(rec.t[-1])
    k = int(np.sum(rec.t <= t_end + 1e-12))
    ys = LoopState(rec.x, rec.z, rec.ctrl, rec.J)
    series = loop_series(loop, rec.t, ys, k, us=rec.u)
    series.update({"u_cmd": np.asarray(rec.u_cmd)[:k], "y_meas": np.asarray(rec.y)[:k]})
    res = SimulationResult.from_series(
        loop, series, status=None if alive else stop_failure(loop, int(carry.cause), t_end),
        t_end=t_end, t_final=T, wall_s=wall, n_steps=K, t_gamma=float(carry.cs.t_gamma),
        theta_ref=theta_ref, set_box=set_box, name=name,
        measurement=measurement_bound(loop, series["t"], series["y_meas"], set_box),
        noisy=float(loop.noise_std) > 0, noise_rate=saved_noise_rate(loop, series["t"]),
    )  # fmt: skip
    res.meta.update({k_: v for k_, v in settings.items() if k_ != "law_fingerprint"})
    too_long = sample_time_warning(loop.controller.eso, float(loop.h), loop.observer)
    if too_long is not None:
        res.warnings.append(too_long)
    return res
