"""The controller one sample at a time: :class:`Controller` (``u = ctrl.step(y, dt)``).

Discretisation (stated once, used everywhere)
--------------------------------------------
At the sample time t_k the controller receives the measured output y_k and

1. computes the commanded control u_cmd = û0(x̄, Θc) - x̄_{n+1}/g0(x̄) (eq. 27) from its state at
   t_k, passes it through the actuator model (rate limit |u - u_{k-1}| <= du_max·dt, then magnitude
   limit |u| <= u_max) and returns the *applied* u_k;
2. advances its state — the ESO (eq. ``eso``) and the learning laws (15)-(17) — over
   [t_k, t_k + dt] holding y = y_k and u = u_k (zero-order hold), with ``substeps`` classical RK4
   steps. The saturated u_k drives the ESO, so the observer never winds up against the actuator.

The indicator of eq. (16): while 1{‖Γ‖ <= ς1} is on, each RK4 sub-step is first taken with the Γ law
active; if ‖Γ‖ would pass ς1 within it, the crossing fraction τ of the sub-step is found by
bisection (60 halvings), Γ at τ is rescaled so that ‖Γ‖ = ς1 exactly, the rest of the sub-step is
taken with Γ frozen, and Γ stays frozen from then on — the same switch that
:func:`esorl.simulate` locates as an event in continuous time.

The step is a pure function compiled once per control law (``dt`` and ``t`` are traced, so any
sample time reuses the same compiled code).
"""

from __future__ import annotations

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
from esorl._base.options import Actuator
from esorl._config.load import load_experiment
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import gamma_norm

BISECTIONS = 60


class StepState(NamedTuple):
    """State of the sampled controller.

    ``ctrl`` (x̂, Θv, Θc, Γ), ``active`` (the eq. 16 indicator, False once Γ froze), ``u`` (the last
    applied control, for the rate limit), ``t_gamma`` (time Γ froze, inf before).
    """

    ctrl: ControllerState
    active: Array
    u: Array
    t_gamma: Array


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


def _substep(law: ControlLaw, s: StepState, y: Array, u: Array, h: Array, t: Array) -> StepState:
    gb = law.learner.gains.gamma_bound

    def f(active: bool):
        return lambda c: law.derivative(c, y, u, active)

    def frozen(_):
        return s._replace(ctrl=rk4(f(False), s.ctrl, h))

    def live(_):
        cand = rk4(f(True), s.ctrl, h)

        def cross(_):
            def bisect(_, lohi):
                lo, hi = lohi
                mid = 0.5 * (lo + hi)
                over = gamma_norm(rk4(f(True), s.ctrl, mid * h).Gamma) > gb
                return jnp.where(over, lo, mid), jnp.where(over, mid, hi)

            lo, _hi = jax.lax.fori_loop(0, BISECTIONS, bisect, (jnp.zeros(()), jnp.ones(())))
            mid = rk4(f(True), s.ctrl, lo * h)
            mid = mid._replace(Gamma=mid.Gamma * (gb / gamma_norm(mid.Gamma)))
            rest = rk4(f(False), mid, (1.0 - lo) * h)
            return StepState(rest, jnp.asarray(False), s.u, t + lo * h)

        over = gamma_norm(cand.Gamma) > gb
        return jax.lax.cond(over, cross, lambda _: s._replace(ctrl=cand), None)

    return jax.lax.cond(s.active, live, frozen, None)


def step(
    law: ControlLaw, s: StepState, y: Array, t: Array, dt: Array, act: Actuator, substeps: int
) -> tuple[StepState, Array, Array]:
    """One sample (pure): returns ``(new state, applied u, commanded u)``; see the module notes."""
    u_cmd = law.control(s.ctrl)
    u = apply_actuator(u_cmd, s.u, dt, act)
    h = dt / substeps

    def body(i, st):
        return _substep(law, st, y, u, h, t + i * h)

    s1 = jax.lax.fori_loop(0, substeps, body, s._replace(u=u))
    return s1, u, u_cmd


_step_jit = eqx.filter_jit(step)


def initial_step_state(state0: ControllerState, gamma_bound: float) -> StepState:
    c = ControllerState(*(jnp.asarray(a, dtype=float) for a in state0))
    return StepState(
        c,
        jnp.asarray(bool(np.asarray(gamma_norm(c.Gamma)) < gamma_bound)),
        jnp.zeros(()),
        jnp.asarray(jnp.inf),
    )


@dataclass
class ControllerView:
    """A snapshot of the controller state (numpy), with the monitors computed on demand."""

    law: ControlLaw = field(repr=False)
    xhat: np.ndarray
    theta_v: np.ndarray
    theta_c: np.ndarray
    Gamma: np.ndarray
    gamma_active: bool
    u_prev: float
    t_gamma: float | None

    @property
    def xbar(self) -> np.ndarray:
        """Saturated ESO output x̄ (eq. 28)."""
        return np.asarray(self.law.eso.output(jnp.asarray(self.xhat)))

    @property
    def gamma_norm(self) -> float:
        return float(np.linalg.eigvalsh(0.5 * (self.Gamma + self.Gamma.T))[-1])

    @property
    def a4(self) -> float:
        """The A4 quantity of eq. (30) at the current Θc, Γ."""
        return float(self.law.learner.a4(jnp.asarray(self.theta_c), jnp.asarray(self.Gamma)))

    @property
    def bellman_rms(self) -> float:
        """RMS of the grid Bellman errors δ_i (eq. 49)."""
        lr = self.law.learner
        return float(lr.grid_bellman_rms(jnp.asarray(self.theta_v), jnp.asarray(self.theta_c)))


class Controller:
    """The ESO-based RL controller as it runs on hardware: ``u = ctrl.step(y, dt)``.

    Parameters
    ----------
    law : ControlLaw
        The pure control law (ESO + learning + eq. 27).
    state0 : ControllerState, optional
        Initial state (default ``law.init_state()``); :meth:`reset` returns to it.
    actuator : Actuator, optional
        Magnitude and rate limits; the saturated u is what the ESO sees.
    substeps : int
        RK4 sub-steps per sample (see the module notes).
    config : dict, optional
        The experiment's TOML dict (set by :meth:`from_toml`), stored in checkpoints.
    """

    def __init__(
        self,
        law: ControlLaw,
        state0: ControllerState | None = None,
        *,
        actuator: Actuator | None = None,
        substeps: int = 4,
        config: dict[str, Any] | None = None,
    ):
        if not isinstance(law, ControlLaw):
            raise V.fail("law", type(law).__name__, "an esorl.ControlLaw")
        self.law = law
        self.state0 = law.init_state() if state0 is None else state0
        self.actuator = actuator or Actuator()
        self.substeps = int(V.scalar("substeps", substeps, low=1, low_open=False, integer=True))
        self.config = config
        self.reset()

    @classmethod
    def from_toml(cls, source: str | Path | dict[str, Any], **kw: Any) -> Controller:
        """Build from an experiment file; ``[loop]`` sets ``u_max``, ``du_max``, ``substeps``."""
        exp = load_experiment(source)
        lo = exp.loop
        kw.setdefault("actuator", lo.actuator)
        kw.setdefault("substeps", lo.substeps_for(float(exp.controller.eso.eps), lo.sample_time))
        return cls(exp.controller, exp.state0, config=exp.config, **kw)

    # --- running -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state and t = 0."""
        self._s = initial_step_state(self.state0, float(self.law.learner.gains.gamma_bound))
        self.t = 0.0

    def step(self, y: float, dt: float) -> float:
        """Advance by one sample of length ``dt`` from the measured output ``y``; return u."""
        dt = V.positive("dt", dt)
        yv = V.scalar("y", y)
        s, u, _ = _step_jit(
            self.law,
            self._s,
            jnp.asarray(yv),
            jnp.asarray(self.t),
            jnp.asarray(dt),
            self.actuator,
            self.substeps,
        )
        self._s = s
        self.t = self.t + dt
        return float(u)

    @property
    def state(self) -> ControllerView:
        """x̂, x̄, Θv, Θc, Γ and the monitors (A4, grid Bellman RMS) of the current state."""
        c = self._s.ctrl
        tg = float(self._s.t_gamma)
        return ControllerView(
            self.law,
            np.asarray(c.xhat),
            np.asarray(c.theta_v),
            np.asarray(c.theta_c),
            np.asarray(c.Gamma),
            bool(self._s.active),
            float(self._s.u),
            tg if math.isfinite(tg) else None,
        )

    # --- checkpoints ---------------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        c = self._s.ctrl
        return {
            "xhat": np.asarray(c.xhat),
            "theta_v": np.asarray(c.theta_v),
            "theta_c": np.asarray(c.theta_c),
            "Gamma": np.asarray(c.Gamma),
            "active": np.asarray(self._s.active),
            "u_prev": np.asarray(self._s.u),
            "t_gamma": np.asarray(self._s.t_gamma),
            "t": np.asarray(self.t, dtype=float),
            **{f"state0.{k}": np.asarray(v) for k, v in self.state0._asdict().items()},
        }

    def _meta(self) -> dict[str, Any]:
        return {
            "config": self.config,
            "law_fingerprint": ck.law_fingerprint(self.law),
            "actuator": {"u_max": self.actuator.u_max, "du_max": self.actuator.du_max},
            "substeps": self.substeps,
        }

    def save(self, path: str | Path) -> Path:
        """Write everything needed to continue learning to ``path`` (atomically)."""
        return ck.write(path, "controller", self._arrays(), self._meta())

    @classmethod
    def load(cls, path: str | Path, law: ControlLaw | None = None) -> Controller:
        """Continue from a checkpoint written by :meth:`save`.

        The control law is rebuilt from the stored TOML configuration, or taken from ``law`` (then
        it must be the law the checkpoint was saved with). Raises :class:`~esorl.CheckpointError`
        for a corrupted or mismatched file.
        """
        arrays, meta = ck.read(path, "controller")
        return cls._restore(path, arrays, meta, law, "")

    @classmethod
    def _restore(cls, path, arrays, meta, law, prefix: str) -> Controller:
        config = meta.get("config")
        if law is None:
            if config is None:
                raise CheckpointError(
                    f"checkpoint '{path}': the controller was not built from a TOML file, so its "
                    "control law cannot be rebuilt; pass law= (the ControlLaw it was saved from)"
                )
            try:
                law = load_experiment(config).controller
            except Exception as err:
                raise CheckpointError(
                    f"checkpoint '{path}': stored configuration no longer builds ({err})"
                ) from None
        ck.check_law(path, meta, law)
        m, l = law.n + 1, law.learner.size

        def a(name, shape):
            return ck.need(arrays, path, prefix + name, shape)

        state0 = ControllerState(
            *(
                jnp.asarray(a(f"state0.{k}", sh))
                for k, sh in zip(ControllerState._fields, [(m,), (l,), (l,), (l, l)], strict=True)
            )
        )
        act = meta.get("actuator", {})
        ctrl = cls(
            law,
            state0,
            actuator=Actuator(
                float(act.get("u_max", math.inf)), float(act.get("du_max", math.inf))
            ),
            substeps=int(meta.get("substeps", 4)),
            config=config,
        )
        cs = ControllerState(
            jnp.asarray(a("xhat", (m,))),
            jnp.asarray(a("theta_v", (l,))),
            jnp.asarray(a("theta_c", (l,))),
            jnp.asarray(a("Gamma", (l, l))),
        )
        ctrl._s = StepState(
            cs,
            jnp.asarray(bool(a("active", ()))),
            jnp.asarray(a("u_prev", ())),
            jnp.asarray(a("t_gamma", ())),
        )
        ctrl.t = float(a("t", ()))
        return ctrl
