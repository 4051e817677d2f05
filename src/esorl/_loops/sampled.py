"""The controller one sample at a time: :class:`Controller` (``u = ctrl.step(y, dt)``).

Discretisation (stated once, used everywhere)
--------------------------------------------
At the sample time t_k the controller receives the measured output y_k and

1. computes the commanded control u_cmd = û0(x̄, Θc) - x̄_{n+1}/g0(x̄) (eq. (27)) from its state at
   t_k, passes it through the actuator model (rate limit |u - u_{k-1}| <= du_max·dt, then magnitude
   limit |u| <= u_max) and returns the *applied* u_k;
2. advances its state — the ESO (eq. (eso)) and the learning laws (15)-(17) — over
   [t_k, t_k + dt] holding y = y_k and u = u_k (zero-order hold), with ``substeps`` classical RK4
   steps. The saturated u_k drives the ESO, so the observer never winds up against the actuator.

The indicator of eq. (16): while 1{‖Γ‖ <= ς1} is on, each RK4 sub-step is first taken with the Γ law
active; if ‖Γ‖ would pass ς1 within it, the crossing fraction τ of the sub-step is found by
bisection (60 halvings), Γ at τ is rescaled so that ‖Γ‖ = ς1 exactly, the rest of the sub-step is
taken with Γ frozen, and Γ stays frozen from then on — the same switch that
:func:`esorl.simulate` locates as an event in continuous time.

Observer schemes (``observer=``, ``[loop] observer``)
---------------------------------------------------
``"held"``: step 2 above — the continuous ESO integrated with y_k held, so the
estimate at t_{k+1} has seen y only up to y_k (one sample of lag; good while ω_o·h is small).
``"discrete"`` (the default, :data:`DEFAULT_OBSERVER`): the exact zero-order-hold discrete ESO
of :mod:`esorl._core.discrete_observer` in current-estimator form. At t_k the prediction over
the previous sample, ``x̂_k^- = Φ x̂_{k-1} + Γ (f0 + g0 u_{k-1})``, is corrected with y_k
(``x̂_k = x̂_k^- + L_d (y_k - x̂^-_{k,1})``, no prediction and the gain L_d(dt) at the first
step), u_k is computed from x̂_k, and the learning laws (15)-(17) are integrated over
[t_k, t_k + dt] with x̄ = x̄_k held (RK4 sub-steps and the eq. (16) switch as above).
The stored x̂ is then the a-posteriori estimate x̂_k.

The applied input from outside (``Controller.step(y, dt, u_applied)``): ``u_applied`` is the u
that was really applied over the previous sample (after an external saturation or safety layer).
It replaces the controller's own u_{k-1} as the base of the rate limit and, for ``"discrete"``, in
the prediction; for ``"held"`` the previous sample's integration is redone with it (same compiled
function, one more call).

The step is a pure function compiled once per control law and observer scheme (``dt``, ``t``,
the sub-step count and the external input are traced, so any sample time reuses the same compiled
code; the persistent compile cache of :mod:`esorl._base.runtime` keeps it across processes).
:class:`Controller` runs the same discretisation as generated C code by default
(``backend="auto"``: :mod:`esorl._loops.cstep`), the JAX step where no C compiler is found.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import checkpoint as ck
from esorl._base import validate as V
from esorl._base.errors import CheckpointError
from esorl._base.export_cache import cached_jit
from esorl._base.options import DEFAULT_OBSERVER as OPTIONS_DEFAULT_OBSERVER
from esorl._base.options import LOOP_OBSERVERS as OBSERVERS
from esorl._base.options import Actuator
from esorl._config.load import load_experiment
from esorl._core import discrete_observer as dso
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import gamma_norm
from esorl._core.observer_bounds import NOISE_SIGMAS
from esorl._loops import cstep
from esorl._loops.ccode import ExportError
from esorl._loops.observer_health import (
    RING_WINDOW_EPS,
    HealthTrack,
    ObserverLimits,
    RingTrack,
    observer_limits,
    ring_limits,
    track_innovation,
    tracked_failure,
)
from esorl._loops.verdicts import Failure

BISECTIONS = 60
#: The observer scheme of a sampled controller when none is given (``[loop] observer``).
DEFAULT_OBSERVER = OPTIONS_DEFAULT_OBSERVER
_NAN = math.nan
#: Most RK4 sub-steps one sample may take (bounds the work of one ``step``, and so ``dt``).
MAX_SUBSTEPS = 100_000


class StepState(NamedTuple):
    """State of the sampled controller.

    ``ctrl`` (x̂, Θv, Θc, Γ), ``active`` (the eq. (16) indicator, False once Γ froze), ``u`` (the
    last applied control, for the rate limit), ``t_gamma`` (time Γ froze, inf before), ``h_prev``
    (the length of the previous sample, 0 before the first; used by the discrete ESO's prediction).
    """

    ctrl: ControllerState
    active: Array
    u: Array
    t_gamma: Array
    h_prev: Array = jnp.zeros(())


def _axpy(a: Any, x: ControllerState, y: ControllerState) -> ControllerState:
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4(f, s: ControllerState, h: Array) -> ControllerState:
    """One classical RK4 step of ``ds/dt = f(s)`` (autonomous: y and u are held)."""
    k1 = f(s)
    k2 = f(_axpy(h / 2, k1, s))
    k3 = f(_axpy(h / 2, k2, s))
    k4 = f(_axpy(h, k3, s))
    return jax.tree_util.tree_map(
        lambda y, a, b, c, d: y + h / 6 * (a + 2 * b + 2 * c + d), s, k1, k2, k3, k4
    )


def apply_actuator(u_cmd: Array, u_prev: Array, dt: Array, act: Actuator) -> Array:
    """Rate limit then magnitude limit of the commanded control."""
    du = act.du_max * dt
    u = u_prev + jnp.clip(u_cmd - u_prev, -du, du) if math.isfinite(act.du_max) else u_cmd
    return jnp.clip(u, -act.u_max, act.u_max) if math.isfinite(act.u_max) else u


def _substep(
    law: ControlLaw, s: StepState, y: Array, u: Array, h: Array, t: Array, hold_xhat: bool = False,
    frozen: bool = False,
) -> StepState:  # fmt: skip
    gb = law.learner.gains.gamma_bound

    def f(active: bool):
        def d(c):
            dc = law.derivative(c, y, u, active)
            if hold_xhat:  # discrete ESO: only the learning laws run inside the sample
                dc = dc._replace(xhat=jnp.zeros_like(dc.xhat))
            if frozen:  # fixed weights: only the ESO runs (Controller(frozen=True))
                dc = ControllerState(dc.xhat, *(jnp.zeros_like(a) for a in dc[1:]))
            return dc

        return d

    return switched_rk4(f, s, h, t, gb)


def switched_rk4(f: Any, s: StepState, h: Array, t: Array, gb: Any) -> StepState:
    """One RK4 sub-step of ``s.ctrl`` with the eq. (16) switch (module notes): ``f(active)`` is
    the derivative ``ControllerState -> ControllerState`` with the Γ law on or frozen (``active``
    a traced boolean), ``gb`` ς1. Shared by the ESO-RL step and the sampled baselines
    (:mod:`esorl._loops.sampled_baselines`).

    Two RK4 call sites in all: the try over the whole sub-step (the Γ law as ``s.active`` says),
    and, only when ‖Γ‖ passes ς1 within it, one ``while_loop`` that runs the :data:`BISECTIONS`
    halvings and then the rest of the sub-step with Γ frozen through its single call site
    (:func:`_crossing`). The compiled step so holds two copies of the right-hand side instead of
    five: the program, and so the first step of a fresh process that loads it, is that much
    smaller, while a sub-step without a crossing costs one RK4 step as before.
    """
    cand = rk4(f(s.active), s.ctrl, h)
    # ‖Γ‖ (an eigenvalue solve) only while the Γ law is on: frozen sub-steps skip it
    cross = s.active & (gamma_norm(cand.Gamma) > gb)

    def crossed(_):
        lo, rest = _crossing(f, s.ctrl, h, gb)
        return s._replace(ctrl=rest, active=jnp.asarray(False), t_gamma=t + lo * h)

    return jax.lax.cond(cross, crossed, lambda _: s._replace(ctrl=cand), None)


def _crossing(f: Any, c: ControllerState, h: Array, gb: Any) -> tuple[Array, ControllerState]:
    """The eq. (16) switch inside a sub-step from ``c`` whose full step takes ‖Γ‖ past ς1: the
    crossing fraction ``lo`` by :data:`BISECTIONS` halvings of [0, 1] (Γ law on), Γ at ``lo``
    rescaled to ‖Γ‖ = ς1, then the rest ``(1 - lo) h`` with Γ frozen. One ``while_loop`` with one
    RK4 call site (phase 1: a halving; 2: the rest; 3: done). The state at the final ``lo`` is the
    halving's own RK4 step to ``lo`` (``c`` itself while ``lo`` stays 0: an RK4 step of length 0
    gives it exactly), the arithmetic of halving, then stepping to ``lo`` anew."""

    def sel(flag, a, b):
        return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, x, y), a, b)

    def body(st):
        phase, k, lo, hi, base, _out = st
        mid = 0.5 * (lo + hi)
        halving = phase == 1
        x = rk4(f(halving), sel(halving, c, base), jnp.where(halving, mid, 1.0 - lo) * h)
        below = halving & jnp.logical_not(gamma_norm(x.Gamma) > gb)
        k2 = jnp.where(halving, k + 1, k).astype(jnp.int32)
        base2 = sel(below, x, base)  # the state at lo moves with lo
        last = halving & (k2 == BISECTIONS)
        scaled = base2._replace(Gamma=base2.Gamma * (gb / gamma_norm(base2.Gamma)))
        phase2 = jnp.where(halving, jnp.where(last, 2, 1), 3).astype(jnp.int32)
        return (phase2, k2, jnp.where(below, mid, lo), jnp.where(halving & ~below, mid, hi),
                sel(last, scaled, base2), x)  # fmt: skip

    st0 = (jnp.ones((), jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros(()), jnp.ones(()), c, c)
    _p, _k, lo, _hi, _b, rest = jax.lax.while_loop(lambda st: st[0] != 3, body, st0)
    return lo, rest


def step(
    law: ControlLaw, s: StepState, y: Array, t: Array, dt: Array, act: Actuator,
    substeps: int | Array, observer: str = "held", u_last: Array | None = None,
    u_hold: Array | None = None, frozen: bool = False,
) -> tuple[StepState, Array, Array]:  # fmt: skip
    """One sample (pure): returns ``(new state, applied u, commanded u)``; see the module notes.

    ``frozen``: the weights stay fixed (Θv, Θc, Γ, α do not move; only the observer runs).

    ``u_last``: the u applied over the previous sample (default the state's own); ``u_hold``: hold
    this u over the coming sample instead of the actuator's output (the held scheme's redo). Both
    may be ``(flag, value)`` pairs of arrays, the value used where the flag is true (so one
    compiled function serves calls with and without them).
    """
    if observer not in OBSERVERS:
        raise V.fail("observer", observer, "one of " + ", ".join(map(repr, OBSERVERS)))
    up = s.u if u_last is None else _pick(u_last, s.u)
    c = s.ctrl
    if observer == "discrete":
        nom, eso = law.nominal, law.eso
        x = c.xhat
        xpred = dso.predict(eso, x, nom.f0(x[:-1]), nom.g0(x[:-1]), up, s.h_prev)
        hg = jnp.where(s.h_prev > 0, s.h_prev, dt)
        c = c._replace(xhat=dso.correct(eso, xpred, y, hg))
    u_cmd = law.control(c)
    u = apply_actuator(u_cmd, up, dt, act)
    if u_hold is not None:
        u = _pick(u_hold, u)
    h = dt / substeps
    hold = observer == "discrete"

    def body(i, st):
        return _substep(law, st, y, u, h, t + i * h, hold, frozen)

    s0 = s._replace(ctrl=c, u=u) if hold else s._replace(u=u)
    s1 = jax.lax.fori_loop(0, substeps, body, s0)
    if hold:
        s1 = s1._replace(h_prev=jnp.asarray(dt, dtype=float))
    return s1, u, u_cmd


def _pick(opt: Any, default: Array) -> Array:
    if isinstance(opt, tuple):
        flag, value = opt
        return jnp.where(flag, value, default)
    return jnp.asarray(opt, dtype=float)


_step_jit = eqx.filter_jit(step)


def _controller_step(law, s, y, t, dt, act, substeps, observer, last, hold, frozen=False):
    """The Controller's step: the state's finiteness is returned too (checked on the host)."""
    s1, u, u_cmd = step(law, s, y, t, dt, act, substeps, observer, last, hold, frozen)
    leaves = jax.tree_util.tree_leaves((s1.ctrl, u))
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in leaves]))
    return s1, u, u_cmd, ok


#: filter_jit through the export cache (:mod:`esorl._base.export_cache`): with the cache on, a fresh
#: process loads the step's trace (keyed by the law, the observer scheme, ...) instead of tracing.
_controller_step_jit = cached_jit(_controller_step)


def _f(x: float) -> Array:
    """A float64 scalar array that is not weakly typed (so every call has one signature)."""
    return jnp.asarray(np.float64(x))


def _i(x: int) -> Array:
    return jnp.asarray(np.int64(x))


_T, _F = jnp.asarray(np.bool_(True)), jnp.asarray(np.bool_(False))


def _host(x: float) -> np.ndarray:
    """A float64 0-d NumPy array for a step call's scalars (y, t, dt, u_applied): the abstract
    value of :func:`_f` (so the same compiled step), without a device transfer of its own (about
    0.4 µs against 40 µs for ``jnp.asarray``; a step passes five)."""
    return np.asarray(x, dtype=np.float64)


_HT, _NO = np.asarray(True), (np.asarray(False), np.asarray(0.0))
#: What a step call takes for its array arguments: a JAX array, or a NumPy one (:func:`_host`).
Arg = Array | np.ndarray


def initial_step_state(state0: ControllerState, gamma_bound: float) -> StepState:
    c = ControllerState(*(jnp.asarray(a, dtype=float) for a in state0))
    return StepState(
        c,
        jnp.asarray(bool(np.asarray(gamma_norm(c.Gamma)) < gamma_bound)),
        jnp.zeros(()),
        _f(np.inf),  # not weakly typed: the step's output is not, so every step has one signature
        jnp.zeros(()),
    )


@dataclass
class ControllerView:
    """A snapshot of the controller state (numpy), with the monitors computed on demand.

    ``theta_v`` and ``theta_c`` are in the original basis: a law run in a normalised basis
    φ̃_j = φ_j / s_j (``[learning] precondition``) learns Θ̃_j = s_j Θ_j, reported as
    Θ_j = Θ̃_j / s_j (``scale`` = s; ``Gamma`` stays the law's own, in φ̃).
    """

    law: ControlLaw = field(repr=False)
    xhat: np.ndarray
    theta_v: np.ndarray
    theta_c: np.ndarray
    Gamma: np.ndarray
    gamma_active: bool
    u_prev: float
    t_gamma: float | None
    scale: np.ndarray | None = None

    def _law_weights(self, theta: np.ndarray) -> Array:
        return jnp.asarray(theta if self.scale is None else theta * self.scale)

    @property
    def xbar(self) -> np.ndarray:
        """Saturated ESO output x̄ (eq. (28))."""
        return np.asarray(self.law.eso.output(jnp.asarray(self.xhat)))

    @property
    def gamma_norm(self) -> float:
        return float(np.linalg.eigvalsh(0.5 * (self.Gamma + self.Gamma.T))[-1])

    @property
    def a4(self) -> float:
        """The A4 quantity of eq. (30) at the current Θc, Γ."""
        return float(self.law.learner.a4(self._law_weights(self.theta_c), jnp.asarray(self.Gamma)))

    @property
    def bellman_rms(self) -> float:
        """RMS of the grid Bellman errors δ_i (eq. (49))."""
        lr = self.law.learner
        return float(
            lr.grid_bellman_rms(self._law_weights(self.theta_v), self._law_weights(self.theta_c))
        )


class SampledShell:
    """The host side that :class:`Controller` and the sampled baselines
    (:class:`esorl.BaselineController`) share: the sub-step count and the longest sample, input
    checks, and one sample with the previous one redone for an external ``u_applied``.

    A subclass sets ``actuator``, ``substeps``, ``observer`` and ``_eps``, calls :meth:`reset`
    with its initial :class:`StepState`, and gives :meth:`_call`, its compiled step.
    """

    actuator: Actuator
    substeps: int | None
    observer: str
    state0: ControllerState
    t: float
    _eps: float
    _s: StepState
    _prev: tuple[StepState, Arg, float, float] | None
    #: whether ``u_applied`` redoes the previous sample with the held scheme (an ESO to correct)
    _redo_held = True

    def _configure(
        self, state0: ControllerState, actuator: Actuator | None, substeps: int | None,
        observer: str, eps: Any,
    ) -> None:  # fmt: skip
        """The settings every sampled controller checks and keeps (its constructor's)."""
        if observer not in OBSERVERS:
            raise V.fail("observer", observer, "one of " + ", ".join(map(repr, OBSERVERS)))
        self.state0 = state0
        self.actuator = actuator or Actuator()
        self.substeps = (
            None
            if substeps is None
            else int(
                V.scalar("substeps", substeps, low=1, high=MAX_SUBSTEPS, low_open=False,
                         high_open=False, integer=True)
            )
        )  # fmt: skip
        self.observer = observer
        self._eps = float(eps)

    def _reset_to(self, s0: StepState) -> None:
        self._s = s0
        self.t = 0.0
        self._prev = None

    def substeps_for(self, dt: float) -> int:
        """The RK4 sub-steps of a sample of length ``dt`` (as given, else max(4, ⌈5 dt/ε⌉))."""
        if self.substeps is not None:
            return self.substeps
        return max(4, math.ceil(5.0 * dt / self._eps))

    @property
    def dt_max(self) -> float:
        """The longest sample one call accepts (s): :data:`MAX_SUBSTEPS` sub-steps of ε/5."""
        return MAX_SUBSTEPS * self._eps / 5.0

    def _call(self, s: StepState, m: Arg, t: Arg, dt: Arg, k: Arg, last, hold):  # type: ignore[no-untyped-def]
        """The compiled step from ``s`` with measurement ``m``: ``(s1, u, u_cmd, ok)``."""
        raise NotImplementedError

    def _advance(self, m: Arg, shown: Any, dt: float, u_applied: float | None) -> float:
        """One sample of length ``dt`` from the (checked) measurement ``m``; ``shown`` is what
        an error names. See :meth:`Controller.step`."""
        dtv = V.scalar("dt", dt, low=0.0, high=self.dt_max, high_open=False)
        ua = None if u_applied is None else V.scalar("u_applied", u_applied)
        no, k = _NO, np.asarray(self.substeps_for(dtv), dtype=np.int64)
        s = self._s
        if ua is not None and self.observer == "held" and self._redo_held and self._prev:
            ps, pm, pt, pdt = self._prev  # redo the previous sample with the applied input
            kp = np.asarray(self.substeps_for(pdt), dtype=np.int64)
            s, _, _, ok = self._call(ps, pm, _host(pt), _host(pdt), kp, no, (_HT, _host(ua)))
            self._check(ok, "u_applied", ua)
        last = no if ua is None else (_HT, _host(ua))
        s1, u, _, ok = self._call(s, m, _host(self.t), _host(dtv), k, last, no)
        self._check(ok, "y, dt", (shown, dtv))
        self._prev = (s, m, self.t, dtv)
        self._s = s1
        self.t = self.t + dtv
        return float(u)

    def _check(self, ok: Array, name: str, value: Any) -> None:
        if not bool(ok):
            raise V.fail(
                name, value,
                "inputs for which the controller state stays finite (the step was not taken)",
            )  # fmt: skip

    def _warm(self, m: Arg) -> None:
        """Compile the step with a measurement shaped like ``m``; the state is not changed."""
        no = (_F, _f(0.0))
        jax.block_until_ready(self._call(self._s, m, _f(0.0), _f(self._eps), _i(4), no, no))

    # --- checkpoints (the state and settings every sampled controller stores) ------------------
    def _state_arrays(self) -> dict[str, np.ndarray]:
        c = self._s.ctrl
        return {
            "xhat": np.asarray(c.xhat),
            "theta_v": np.asarray(c.theta_v),
            "theta_c": np.asarray(c.theta_c),
            "Gamma": np.asarray(c.Gamma),
            "alpha": np.asarray(c.alpha),  # the discount of law "pi" (size 0 for the paper's)
            "active": np.asarray(self._s.active),
            "u_prev": np.asarray(self._s.u),
            "t_gamma": np.asarray(self._s.t_gamma),
            "h_prev": np.asarray(self._s.h_prev),
            "t": np.asarray(self.t, dtype=float),
            **{f"state0.{k}": np.asarray(v) for k, v in self.state0._asdict().items()},
        }

    def _shell_meta(self) -> dict[str, Any]:
        return {
            "actuator": {"u_max": self.actuator.u_max, "du_max": self.actuator.du_max},
            "substeps": self.substeps,
            "observer": self.observer,
        }

    @staticmethod
    def _shell_options(meta: dict[str, Any]) -> dict[str, Any]:
        """The constructor's ``actuator``, ``substeps`` and ``observer`` from a checkpoint."""
        act = meta.get("actuator", {})
        return {
            "actuator": Actuator(
                float(act.get("u_max", math.inf)), float(act.get("du_max", math.inf))
            ),
            "substeps": None if meta.get("substeps", 4) is None else int(meta.get("substeps", 4)),
            "observer": str(meta.get("observer", "held")),  # (written before the key: held)
        }


class Controller(SampledShell):
    """The ESO-based RL controller as it runs on hardware: ``u = ctrl.step(y, dt)``.

    Parameters
    ----------
    law : ControlLaw
        The pure control law (ESO + learning + eq. (27)).
    state0 : ControllerState, optional
        Initial state (default ``law.init_state()``); :meth:`reset` returns to it.
    actuator : Actuator, optional
        Magnitude and rate limits; the saturated u is what the ESO sees.
    substeps : int, optional
        RK4 sub-steps per sample (see the module notes); ``None`` (default): chosen from each
        call's ``dt``, enough for dt/substeps <= ε/5 and at least 4
        (:meth:`~esorl.LoopOptions.substeps_for`).
    observer : {"discrete", "held"}
        The observer scheme (module notes): the exact discrete ESO in current-estimator form
        (default: it holds the continuous loop's cost up to ω_o·h of a few, docs/sampled.md) or
        the continuous ESO with y held.
    frozen : bool
        Fixed weights (default False: the controller learns): Θv, Θc, Γ and α stay at their
        initial values and only the observer runs; u = û0(x̄, Θc) - x̄_{n+1}/g0(x̄) (eq. (27)).
    backend : {"auto", "c", "jax"}
        Who computes a step. ``"c"``: the controller's C code (:mod:`esorl._loops.ccode`, the code
        of ``esorl export``) compiled once by the system C compiler and called through ctypes
        (:mod:`esorl._loops.cstep`; about 1000 times less overhead than a JAX call per sample);
        it needs a C compiler and a law built from an experiment file (:meth:`from_toml`).
        ``"jax"``: the compiled JAX step. ``"auto"`` (default): C where it is available, else
        JAX; :attr:`backend` says which one is used and :attr:`backend_note` why.
    config : dict, optional
        The experiment's TOML dict (set by :meth:`from_toml`), stored in checkpoints.
    weight_scale : sequence of float, optional
        s of a law in the normalised basis φ̃_j = φ_j / s_j (``[learning] precondition``; set by
        :meth:`from_toml` from the experiment's ``remedy``): :attr:`state` reports the weights in
        the original basis, Θ_j = Θ̃_j / s_j, as :func:`esorl.run_sampled` does.

    Attributes
    ----------
    on_step : callable or None
        Called as ``on_step(controller, y, u)`` after every step (the place for an observer
        health monitor); ``None`` by default.
    """

    def __init__(
        self,
        law: ControlLaw,
        state0: ControllerState | None = None,
        *,
        actuator: Actuator | None = None,
        substeps: int | None = None,
        observer: str = DEFAULT_OBSERVER,
        frozen: bool = False,
        backend: str = "auto",
        config: dict[str, Any] | None = None,
        weight_scale: Any = None,
    ):
        if not isinstance(law, ControlLaw):
            raise V.fail("law", type(law).__name__, "an esorl.ControlLaw")
        if backend not in cstep.BACKENDS:
            raise V.fail("backend", backend, "one of " + ", ".join(map(repr, cstep.BACKENDS)))
        if not isinstance(frozen, bool):
            raise V.fail("frozen", frozen, "True or False")
        self.law = law
        self.weight_scale = (
            None
            if weight_scale is None
            else V.vector("weight_scale", weight_scale, law.learner.size, what="s_j > 0")
        )
        if self.weight_scale is not None and not (self.weight_scale > 0).all():
            raise V.fail("weight_scale", self.weight_scale.tolist(), "s_j > 0")
        s0 = law.init_state() if state0 is None else state0
        self._configure(s0, actuator, substeps, observer, law.eso.eps)
        self.frozen = frozen
        self.config = config
        self.on_step: Any = None
        self._clib: Any = None
        self._js: StepState | None = None
        self._jt = 0.0
        self.backend, self.backend_note = "jax", "backend='jax' asked for"
        if backend != "jax":
            try:
                self._clib = cstep.library(
                    law, s0, config, observer=observer, actuator=self.actuator,
                    substeps=self.substeps, frozen=frozen,
                )  # fmt: skip
                self.backend, self.backend_note = "c", "the compiled C step (esorl._loops.cstep)"
            except (cstep.Unavailable, ExportError, OSError) as err:  # (OSError: dlopen, disk)
                if backend == "c":
                    raise V.fail("backend", backend, f"a C step that builds ({err})") from None
                self.backend_note = f"the JAX step: no C step ({err})"
        self.reset()

    @classmethod
    def from_toml(cls, source: str | Path | dict[str, Any], **kw: Any) -> Controller:
        """Build from an experiment file; ``[loop]`` sets ``u_max``, ``du_max``, ``substeps``
        (default: chosen from each call's dt) and ``observer``."""
        exp = load_experiment(source)
        lo = exp.loop
        kw.setdefault("actuator", lo.actuator)
        kw.setdefault("substeps", lo.substeps)
        kw.setdefault("observer", getattr(lo, "observer", DEFAULT_OBSERVER))
        kw.setdefault("weight_scale", exp.remedy["scale"] if exp.remedy else None)
        return cls(exp.controller, exp.state0, config=exp.config, **kw)

    # --- the state: in the C struct (backend "c") or a StepState (backend "jax") ---------------
    @property  # type: ignore[override]
    def _s(self) -> StepState:
        if self._clib is None:
            assert self._js is not None
            return self._js
        v = self._clib.get_state()
        m, l = self.law.n + 1, self.law.learner.size
        ns = self._clib.nstate
        alpha = v[ns - 1 : ns] if self.law.learner.law.extra_size else []
        cs = ControllerState(
            jnp.asarray(v[:m]), jnp.asarray(v[m : m + l]), jnp.asarray(v[m + l : m + 2 * l]),
            jnp.asarray(np.reshape(v[m + 2 * l : m + 2 * l + l * l], (l, l))),
            jnp.asarray(np.asarray(alpha, dtype=float)),
        )  # fmt: skip
        active, u, tg, hp = v[ns : ns + 4]
        return StepState(cs, jnp.asarray(bool(active)), _f(u), _f(tg), _f(hp))

    @_s.setter
    def _s(self, s: StepState) -> None:
        if self._clib is None:
            self._js = s
        else:
            self._clib.set_state(cstep.state_vector(s, self.t))

    @property  # type: ignore[override]
    def t(self) -> float:
        """The time of the next sample (s): the sum of the dt stepped since :meth:`reset`."""
        if self._clib is None:
            return self._jt
        return float(self._clib.get_state()[-1])

    @t.setter
    def t(self, value: float) -> None:
        if self._clib is None:
            self._jt = float(value)
        else:
            v = self._clib.get_state()
            v[-1] = float(value)
            self._clib.set_state(v)

    # --- running -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state and t = 0."""
        self._jt = 0.0
        self._health = HealthTrack()
        self._ring = RingTrack()
        gb = float(self.law.learner.gains.gamma_bound)
        if self._clib is None:
            self._reset_to(initial_step_state(self.state0, gb))
            return
        # the C step: the state vector from NumPy (no JAX operation on the way to the first step)
        self._clib.reset()
        self._clib.set_state(cstep.initial_vector(self.state0, gb))
        self._prev = None

    def _call(self, s, m, t, dt, k, last, hold):  # type: ignore[no-untyped-def]
        return _controller_step_jit(self.law, s, m, t, dt, self.actuator, k, self.observer, last,
                                    hold, self.frozen)  # fmt: skip

    def step(self, y: float, dt: float, u_applied: float | None = None) -> float:
        """Advance by one sample of length ``dt`` from the measured output ``y``; return u.

        Parameters
        ----------
        y : float
            The measured output y_k at t_k (a finite real number; no bool, no string).
        dt : float
            The length of the coming sample [t_k, t_k + dt] (s), in (0, :attr:`dt_max`].
        u_applied : float, optional
            The input really applied over the previous sample (after an external saturation or
            safety layer), if it differs from the u this controller returned; see the module notes.

        Returns
        -------
        float
            The applied u_k (after the actuator model).

        Raises
        ------
        ConfigError
            For a bad y, dt or u_applied, or when the step would leave the state non-finite (the
            state is then left as it was).
        """
        c = self._clib
        if c is not None:
            # t_k, x̂_1(t_k) and x̂_{n+1}(t_k) read from the C struct (no copy of the state)
            t, x1, xe = c.t_view.value, c.xhat_view[0], c.xhat_view[self.law.n]
            if u_applied is None and isinstance(y, float) and isinstance(dt, float):
                yv = y
                u = c._raw_step(c._ptr, y, dt, _NAN)  # the fast path: one C call
                if c._status.value:
                    self._c_refused(c._status.value, y, dt, None)
            else:
                yv = V.scalar("y", y)
                dtv = V.scalar("dt", dt, low=0.0, high=self.dt_max, high_open=False)
                ua = _NAN if u_applied is None else V.scalar("u_applied", u_applied)
                u = c._raw_step(c._ptr, yv, dtv, ua)
                if c._status.value:
                    self._c_refused(c._status.value, yv, dtv, u_applied)
        else:
            yv = V.scalar("y", y)
            t, xh = self.t, np.asarray(self._s.ctrl.xhat)
            x1, xe = float(xh[0]), float(xh[-1])
            u = self._advance(_host(yv), yv, dt, u_applied)
        lim = self._observer_limits
        self._health = track_innovation(
            self._health, t, yv - x1, xe, lim, self._eps
        )  # the observer's health from y_k - x̂_1(t_k) (esorl._loops.observer_health)
        r = self._ring  # and the ringing of x̂_{n+1} (RingTrack.add, written out: per step)
        last, r.last = r.last, xe
        if last == last:
            d = xe - last
            r.tv += d if d >= 0 else -d
            if t - r.w_start >= self._ring_window:
                r.close(t, self._ring_limits(dt))
        else:
            r.w_start = t
        if self.on_step is not None:
            self.on_step(self, y, u)
        return u

    def _c_refused(self, status: int, y: Any, dt: Any, u_applied: Any) -> None:
        """The ConfigError of a step the C code refused (its state is unchanged)."""
        V.scalar("y", y)
        V.scalar("dt", dt, low=0.0, high=self.dt_max, high_open=False)
        if u_applied is not None:
            V.scalar("u_applied", u_applied)
        self._check(jnp.asarray(False), "y, dt", (y, dt))

    #: The standard deviation of the measurement noise on y, for the observer's health (0: none;
    #: set it before the first step): the innovation's bound gains its share and x̂_{n+1}'s is
    #: not judged (docs/observer-health.md).
    measurement_noise_std: float = 0.0

    @functools.cached_property
    def _observer_limits(self) -> ObserverLimits:
        pts = np.asarray(self.law.learner.points)  # X as the data points' box
        box = np.stack([pts.min(axis=0), pts.max(axis=0)], axis=1)
        sigma = float(self.measurement_noise_std)
        return observer_limits(self.law.eso, box, np.asarray(self.state0.xhat),
                               NOISE_SIGMAS * sigma, noisy=sigma > 0)  # fmt: skip

    @functools.cached_property
    def _ring_window(self) -> float:
        return RING_WINDOW_EPS * self._eps

    def _ring_limits(self, dt: Any) -> ObserverLimits:
        """The limits of the ringing test: with :attr:`measurement_noise_std` the rate bound
        gains the noise's share for samples of ``dt`` (:func:`~esorl._loops.observer_health.
        ring_limits`; computed once per dt)."""
        lim = self._observer_limits
        sigma = float(self.measurement_noise_std)
        if not sigma > 0:
            return lim
        L = tuple(float(v) for v in np.asarray(self.law.eso.L, dtype=float).reshape(-1))
        return ring_limits(lim, L, float(self._eps), sigma, float(dt))

    @property
    def observer_health(self) -> Failure | None:
        """None while the observer tracks; the failure ``"observer lost track at t = … s:
        |y - x̂1| = … against a bound of …"`` once the innovation has stayed above the bound of
        the ESO theory for 50 ε (:func:`esorl._loops.observer_health.tracked_failure`; the data
        points' box stands for X, :attr:`measurement_noise_std` for the noise), or ``"the loop
        rings from t = … s: …"`` once x̂_{n+1} has changed faster than a total uncertainty within
        M_{n+1} can make it for 50 ε (:meth:`~esorl._loops.observer_health.RingTrack.failure`;
        with :attr:`measurement_noise_std`, plus the noise's share for the dt of the calls)."""
        lim = self._observer_limits
        lost = tracked_failure(self._health, self.t, lim, self._eps)
        return lost if lost is not None else self._ring.failure(self.t, lim, self._eps)

    def warmup(self) -> None:
        """Compile the step now (one compilation serves every y, dt, sub-step count and
        ``u_applied``), so that the first real :meth:`step` is fast; the state is not changed.
        (The C step is compiled, or loaded from its cache, when the controller is built.)"""
        if self._clib is None:
            self._warm(_f(0.0))

    @property
    def state(self) -> ControllerView:
        """x̂, x̄, Θv, Θc, Γ and the monitors (A4, grid Bellman RMS) of the current state."""
        st = self._s
        c = st.ctrl
        tg = float(st.t_gamma)
        s = self.weight_scale
        return ControllerView(
            self.law,
            np.asarray(c.xhat),
            np.asarray(c.theta_v) if s is None else np.asarray(c.theta_v) / s,
            np.asarray(c.theta_c) if s is None else np.asarray(c.theta_c) / s,
            np.asarray(c.Gamma),
            bool(st.active),
            float(st.u),
            tg if math.isfinite(tg) else None,
            s,
        )

    # --- checkpoints ---------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        return {
            "config": self.config,
            "law_fingerprint": ck.law_fingerprint(self.law),
            "weight_scale": None if self.weight_scale is None else self.weight_scale.tolist(),
            "frozen": self.frozen,
            "measurement_noise_std": float(self.measurement_noise_std),
            **self._shell_meta(),
        }

    def _health_arrays(self) -> dict[str, np.ndarray]:
        """The observer-health monitor's state (:class:`HealthTrack`, :class:`RingTrack`)."""
        return {
            "health_track": np.asarray(self._health, dtype=float),
            "ring_track": self._ring.as_array(),
        }

    def save(self, path: str | Path) -> Path:
        """Write everything needed to continue learning to ``path`` (atomically)."""
        arrays = {**self._state_arrays(), **self._health_arrays()}
        return ck.write(path, "controller", arrays, self._meta())

    @classmethod
    def load(cls, path: str | Path, law: ControlLaw | None = None) -> Controller:
        """Continue from a checkpoint written by :meth:`save`.

        The control law is rebuilt from the stored TOML configuration, or taken from ``law`` (then
        it must be the law the checkpoint was saved with). Raises :class:`~esorl.CheckpointError`
        for a corrupted or mismatched file.
        """
        arrays, meta = ck.read(path, "controller")
        return cls._restore(path, arrays, meta, law)

    @classmethod
    def _restore(cls, path, arrays, meta, law) -> Controller:  # type: ignore[no-untyped-def]
        config = meta.get("config")
        if law is None:
            if config is None:
                raise CheckpointError(
                    f"checkpoint '{path}': the controller was not built from a TOML file, so its "
                    "control law cannot be rebuilt; pass law= (the ControlLaw it was saved from)"
                )
            try:
                exp = load_experiment(config)
            except Exception as err:
                raise CheckpointError(
                    f"checkpoint '{path}': stored configuration no longer builds ({err})"
                ) from None
            law, scale = exp.controller, exp.remedy["scale"] if exp.remedy else None
        else:
            scale = meta.get("weight_scale")
        ck.check_law(path, meta, law)
        state0, s, t = read_state(path, arrays, law)
        frozen = bool(meta.get("frozen", False))
        ctrl = cls(
            law, state0, config=config, weight_scale=scale, frozen=frozen,
            **cls._shell_options(meta),
        )  # fmt: skip
        ctrl._s, ctrl.t = s, t
        ctrl.measurement_noise_std = float(meta.get("measurement_noise_std", 0.0))
        if "health_track" in arrays:  # (written before the monitor's state: a fresh track)
            ctrl._health = HealthTrack(*ck.need(arrays, path, "health_track", (4,)).tolist())
        if "ring_track" in arrays:
            ctrl._ring = RingTrack(ck.need(arrays, path, "ring_track", (RingTrack.SIZE,)).tolist())
        return ctrl


def read_state(
    path: str | Path, arrays: dict[str, np.ndarray], law: ControlLaw
) -> tuple[ControllerState, StepState, float]:
    """The initial state, the current :class:`StepState` and t stored by a sampled controller's
    checkpoint (:meth:`SampledShell._state_arrays`), for the law ``law``: every array checked for
    its shape, and the invariants of a legitimate run (finite, ‖Γ‖ <= ς1 of eq. (16)) even when the
    file's digest is valid. Raises :class:`~esorl.CheckpointError` naming the array."""
    m, l = law.n + 1, law.learner.size

    def a(name, shape):
        return ck.need(arrays, path, name, shape)

    extra = law.learner.law.extra_size  # the law's own state (α of law "pi")
    shapes = [(m,), (l,), (l,), (l, l)] + ([(extra,)] if extra else [])
    fields = ControllerState._fields[: 5 if extra else 4]
    state0 = ControllerState(
        *(jnp.asarray(a(f"state0.{k}", sh)) for k, sh in zip(fields, shapes, strict=True))
    )
    cs = ControllerState(*(jnp.asarray(a(k, sh)) for k, sh in zip(fields, shapes, strict=True)))
    g0 = float(gamma_norm(state0.Gamma))
    gb = float(law.learner.gains.gamma_bound)
    live = {k: np.asarray(v) for k, v in cs._asdict().items()}
    live.update(u_prev=a("u_prev", ()), t=a("t", ()))  # invariants, even with a valid digest
    ck.check_controller_state(path, live, {k: np.shape(v) for k, v in live.items()}, gb, g0)
    ck.check_controller_state(path, dict(state0._asdict()), {}, math.inf)
    s = StepState(
        cs,
        jnp.asarray(bool(a("active", ()))),
        jnp.asarray(a("u_prev", ())),
        jnp.asarray(a("t_gamma", ())),
        jnp.asarray(arrays["h_prev"] if "h_prev" in arrays else 0.0),
    )
    return state0, s, float(a("t", ()))
