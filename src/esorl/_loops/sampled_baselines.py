"""The baselines one sample at a time (:func:`sampled_baseline`), and every row of ``esorl compare``
in the sampled loop (:func:`sampled_runs`).

The controllers are those of :mod:`esorl._loops.baselines` — the oracle, classic linear ADRC,
LQR + ESO and RL without the observer — each defined once there by its control
(:meth:`~esorl._loops.baselines.BaselineLoop.law_control`) and the derivative of its state
(:meth:`~esorl._loops.baselines.BaselineLoop.law_derivative`) as functions of what it measures
(:attr:`~esorl._loops.baselines.BaselineLoop.measures`). The continuous loops of ``esorl compare``
and the sampled controllers here call the same two functions.

Discretisation: that of :mod:`esorl._loops.sampled` (the ESO-RL :class:`~esorl.Controller`),
applied to each baseline's own state. At t_k the controller receives its measurement m_k and

1. with ``observer="discrete"`` (baselines with an ESO: ADRC, LQR + ESO) the exact zero-order-hold
   discrete ESO of :mod:`esorl._core.discrete_observer` predicts x̂ over the previous sample with
   the baseline's own observer model (LQR + ESO: the saturated f0(x̂), g0(x̂) of eq. (eso); ADRC:
   f0 = 0, g0 = b0) and corrects it with y_k (current-estimator form);
2. computes the commanded u from its state (and m_k), passes it through the actuator model
   (:func:`~esorl._loops.sampled.apply_actuator`: rate then magnitude limit) and returns the
   applied u_k;
3. integrates its state over [t_k, t_k + dt] with m_k and u_k held by RK4 sub-steps: the
   continuous ESO (``"held"``), the learning laws (15)-(17) at the held x_k with the eq. (16)
   switch (RL without observer; :func:`~esorl._loops.sampled.switched_rk4`), nothing (oracle).

What each kind measures (the ``y`` of :meth:`BaselineController.step`):

* ``"adrc"``, ``"lqr_eso"``: the output y = x_1 (a number), like the ESO-RL controller;
* ``"no_observer"``: the plant state x (n numbers);
* ``"oracle"``: the plant state x and the zero-dynamics state z, stacked (n + p numbers), and it
  knows the true plant's f, g and ω(t) at its clock t: u_k = (f0 + g0 u0*(x_k) - f)/g at
  (x_k, z_k, t_k), exact cancellation of x_{n+1} at the sample times (held in between).

The step is one pure function compiled once per baseline and observer scheme (``dt``, ``t``, the
sub-step count and the external input are traced, as for the ESO-RL controller), so every sample
time reuses it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import checkpoint as ck
from esorl._base import validate as V
from esorl._base.errors import CheckpointError
from esorl._base.export_cache import cached_jit
from esorl._base.options import (
    DEFAULT_OBSERVER,
    LOOP_OBSERVERS,
    Actuator,
    LoopOptions,
    SolverOptions,
)
from esorl._config.experiment import Experiment
from esorl._config.load import load_experiment
from esorl._core import discrete_observer as dso
from esorl._core.controller import ControllerState
from esorl._core.discrete_observer import sample_time_warning
from esorl._loops.baselines import (
    BaselineLoop,
    make_adrc,
    make_lqr_eso,
    make_oracle,
    no_observer_loop,
)
from esorl._loops.plants import PlantVariant
from esorl._loops.result import loop_series
from esorl._loops.sampled import (
    Arg,
    SampledShell,
    StepState,
    _f,
    _host,
    _pick,
    apply_actuator,
    initial_step_state,
    read_state,
    rk4,
    step,
    switched_rk4,
)
from esorl._loops.sampled_loop import (
    CHUNK,
    SAMPLED_OPTIONS,
    Carry,
    SampledLoop,
    _concat,
    _final_record,
    _grid,
    _run_chunk_jit,
    _stopped,
    hold_plant_result,
)
from esorl._loops.types import LoopState

#: The sampled baselines: kind -> what it is.
KINDS = {
    "oracle": "u0* of the nominal problem + exact cancellation, measuring x and z",
    "adrc": "classic linear ADRC (bandwidth gains), measuring y",
    "lqr_eso": "LQR on the nominal linearisation + ESO cancellation (eq. (27)), measuring y",
    "no_observer": "the actor-critic (15)-(17), (26) at the measured x, no compensation",
}
#: The row names of ``esorl compare`` that name a kind differently.
ALIASES = {"rl_no_eso": "no_observer"}


def make_baseline(
    exp: Experiment,
    kind: str,
    *,
    omega_c: float | None = None,
    u0_star: Any = None,
    kappa: float = 1.0,
) -> tuple[BaselineLoop, str]:
    """The baseline ``kind`` (:data:`KINDS`) of the experiment, and a note on how it was built.

    ``kappa`` blends the plant the oracle cancels (1: the experiment's plant; 0: its nominal
    model); ``omega_c`` is ADRC's bandwidth (default the LQR's, :func:`~esorl._loops.baselines.
    lqr_bandwidth`); ``u0_star`` the oracle's policy (default as in ``esorl compare``).
    """
    k = ALIASES.get(kind, kind) if isinstance(kind, str) else kind
    if k not in KINDS:
        raise V.fail("kind", kind, "one of " + ", ".join(map(repr, KINDS)))
    ctrl = exp.controller
    bp = PlantVariant.blended(exp.plant, ctrl.nominal, kappa)
    if k == "oracle":
        return make_oracle(bp, ctrl, theta_ref=exp.theta_ref, box=exp.set_box, u0_star=u0_star)
    if k == "adrc":
        adrc = make_adrc(bp, ctrl, omega_c)
        return adrc, f"b0 = {float(adrc.b0):.6g}, ω_c = {float(adrc.omega_c):.6g}"
    if k == "lqr_eso":
        lqr = make_lqr_eso(bp, ctrl)
        return lqr, f"K = {np.round(np.asarray(lqr.K), 6).tolist()}"
    return no_observer_loop(bp, ctrl), "laws (15)-(17) at the measured x"


# --- the pure step ------------------------------------------------------------------------------


def baseline_step(
    loop: BaselineLoop, s: StepState, m: Array, t: Array, dt: Array, act: Actuator,
    substeps: int | Array, observer: str = "held", u_last: Any = None, u_hold: Any = None,
) -> tuple[StepState, Array, Array]:  # fmt: skip
    """One sample of a baseline (pure): ``(new state, applied u, commanded u)``.

    ``m`` is the measurement (:attr:`~esorl._loops.baselines.BaselineLoop.measures`); the other
    arguments are those of :func:`esorl._loops.sampled.step` (module notes).
    """
    if observer not in LOOP_OBSERVERS:
        raise V.fail("observer", observer, "one of " + ", ".join(map(repr, LOOP_OBSERVERS)))
    up = s.u if u_last is None else _pick(u_last, s.u)
    c = s.ctrl
    discrete = observer == "discrete" and loop.has_observer
    if discrete:
        eso = loop.controller.eso
        f0, g0 = loop.observer_model(c.xhat)
        xpred = dso.predict(eso, c.xhat, f0, g0, up, s.h_prev)
        hg = jnp.where(s.h_prev > 0, s.h_prev, dt)
        c = c._replace(xhat=dso.correct(eso, xpred, m, hg))
    u_cmd = loop.law_control(t, m, c)
    u = apply_actuator(u_cmd, up, dt, act)
    if u_hold is not None:
        u = _pick(u_hold, u)
    s1 = s._replace(ctrl=c, u=u)
    if loop.learns or (loop.has_observer and not discrete):
        h = dt / substeps

        def f(active: bool):
            def d(cc: ControllerState) -> ControllerState:
                dc = loop.law_derivative(t, m, cc, u, active)
                return dc._replace(xhat=jnp.zeros_like(dc.xhat)) if discrete else dc

            return d

        if loop.learns:
            gb = loop.controller.learner.gains.gamma_bound

            def body(i, st):
                return switched_rk4(f, st, h, t + i * h, gb)
        else:

            def body(i, st):
                return st._replace(ctrl=rk4(f(False), st.ctrl, h))

        s1 = jax.lax.fori_loop(0, substeps, body, s1)
    if discrete:
        s1 = s1._replace(h_prev=jnp.asarray(dt, dtype=float))
    return s1, u, u_cmd


def _checked_step(loop, s, m, t, dt, act, substeps, observer, last, hold):
    s1, u, u_cmd = baseline_step(loop, s, m, t, dt, act, substeps, observer, last, hold)
    leaves = jax.tree_util.tree_leaves((s1.ctrl, u))
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in leaves]))
    return s1, u, u_cmd, ok


_checked_step_jit = cached_jit(_checked_step)


# --- the stateful controller ---------------------------------------------------------------------


@dataclass
class BaselineView:
    """A snapshot of a sampled baseline's state (numpy).

    ``xhat``: the ESO estimate (ADRC, LQR + ESO; else None); ``theta_v``, ``theta_c``, ``Gamma``:
    the learner's (RL without observer; else None); ``gamma_active``, ``t_gamma``: the eq. (16)
    switch (learners); ``u_prev``: the last applied u.
    """

    kind: str
    measures: str
    xhat: np.ndarray | None
    theta_v: np.ndarray | None
    theta_c: np.ndarray | None
    Gamma: np.ndarray | None
    gamma_active: bool
    u_prev: float
    t_gamma: float | None


class BaselineController(SampledShell):
    """A baseline of ``esorl compare`` as it would run on hardware: ``u = ctrl.step(y, dt)``.

    The same API as :class:`esorl.Controller` (``step(y, dt, u_applied=None)``, :meth:`reset`,
    :meth:`warmup`, :attr:`state`, :attr:`t`); build one with :func:`esorl.sampled_baseline`.

    Parameters
    ----------
    loop : BaselineLoop
        The baseline (:func:`make_baseline`).
    kind : str
        Its name (:data:`KINDS`).
    state0 : ControllerState, optional
        Initial state (x̂(0) of the ESO kinds, Θ(0), Γ(0) of RL without observer); default the
        law's ``init_state()``; :meth:`reset` returns to it.
    actuator : Actuator, optional
        Magnitude and rate limits (the applied u is what the ESO sees).
    substeps : int, optional
        RK4 sub-steps per sample; default max(4, ⌈5 dt/ε⌉) for each call's dt.
    observer : {"discrete", "held"}
        The observer scheme of the ESO kinds (module notes; default the discrete ESO); no effect
        for ``"oracle"`` and ``"no_observer"``, which have no ESO.
    config : dict, optional
        The experiment's TOML dict (:func:`sampled_baseline` passes it), stored by :meth:`save`
        so that :meth:`load` can rebuild the baseline; ``omega_c`` ADRC's bandwidth as given.
    """

    def __init__(
        self,
        loop: BaselineLoop,
        kind: str,
        state0: ControllerState | None = None,
        *,
        actuator: Actuator | None = None,
        substeps: int | None = None,
        observer: str = DEFAULT_OBSERVER,
        config: dict[str, Any] | None = None,
        omega_c: float | None = None,
    ):
        if not isinstance(loop, BaselineLoop):
            raise V.fail("loop", type(loop).__name__, "a baseline loop (make_baseline)")
        if actuator is not None and not isinstance(actuator, Actuator):
            raise V.fail("actuator", type(actuator).__name__, "an esorl Actuator")
        self.loop = loop
        self.kind = kind
        s0 = loop.controller.init_state() if state0 is None else state0
        self._configure(s0, actuator, substeps, observer, loop.controller.eso.eps)
        self.config = config
        self.omega_c = None if omega_c is None else float(omega_c)
        self._redo_held = loop.has_observer  # u_applied redoes a held sample only with an ESO
        self.reset()

    @property
    def measures(self) -> str:
        """What ``y`` of :meth:`step` is: ``"y"`` (y = x_1), ``"x"`` (x, n numbers) or ``"xz"``
        (x and z stacked, n + p numbers)."""
        return self.loop.measures

    def reset(self) -> None:
        """Back to the initial state and t = 0."""
        self._reset_to(
            initial_step_state(self.state0, float(self.loop.controller.learner.gains.gamma_bound))
        )

    def _call(self, s, m, t, dt, k, last, hold):  # type: ignore[no-untyped-def]
        return _checked_step_jit(self.loop, s, m, t, dt, self.actuator, k, self.observer, last,
                                 hold)  # fmt: skip

    def _measurement(self, y: Any) -> Arg:
        p = self.loop.plant
        if self.measures == "y":
            return _host(V.scalar("y", y))
        if self.measures == "x":
            v = V.vector("y", y, p.n, what=f"the plant state x: {self.kind} measures x")
        else:
            v = V.vector("y", y, p.n + p.p, what=f"x and z stacked: {self.kind} measures both")
        return np.asarray(v, dtype=np.float64)

    def step(self, y: Any, dt: float, u_applied: float | None = None) -> float:
        """Advance by one sample of length ``dt`` from the measurement ``y``; return u.

        Parameters
        ----------
        y : float or array_like
            The measurement at t_k (:attr:`measures`): y = x_1 for ADRC and LQR + ESO, the plant
            state x for RL without observer, x and z stacked for the oracle.
        dt : float
            The length of the coming sample (s), in (0, :attr:`dt_max`].
        u_applied : float, optional
            The input really applied over the previous sample, if it differs from the u this
            controller returned (as for :meth:`esorl.Controller.step`).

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
        return self._advance(self._measurement(y), y, dt, u_applied)

    def warmup(self) -> None:
        """Compile the step now (one compilation serves every y, dt, sub-step count and
        ``u_applied``); the state is not changed."""
        p = self.loop.plant
        size = {"y": None, "x": p.n, "xz": p.n + p.p}[self.measures]
        self._warm(_f(0.0) if size is None else jnp.zeros(size, dtype=jnp.float64))

    @property
    def state(self) -> BaselineView:
        """x̂ (ESO kinds), Θv, Θc, Γ (RL without observer), the switch and the last u."""
        c = self._s.ctrl
        tg = float(self._s.t_gamma)
        learns = self.loop.learns
        return BaselineView(
            self.kind,
            self.measures,
            np.asarray(c.xhat) if self.loop.has_observer else None,
            np.asarray(c.theta_v) if learns else None,
            np.asarray(c.theta_c) if learns else None,
            np.asarray(c.Gamma) if learns else None,
            bool(self._s.active) if learns else False,
            float(self._s.u),
            tg if (learns and math.isfinite(tg)) else None,
        )

    # --- checkpoints ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the state and settings to ``path`` (atomically; :mod:`esorl._base.checkpoint`):
        x̂, Θv, Θc, Γ, the eq. (16) switch, the last u, t, the initial state, the actuator,
        sub-steps, observer scheme, the kind, ω_c and the experiment's configuration."""
        meta = {
            "config": self.config,
            "baseline": self.kind,  # ("kind" is the checkpoint's, CHECKPOINT_KIND)
            "omega_c": self.omega_c,
            "law_fingerprint": baseline_fingerprint(self.loop),
            **self._shell_meta(),
        }
        return ck.write(path, CHECKPOINT_KIND, self._state_arrays(), meta)

    @classmethod
    def load(cls, path: str | Path, loop: BaselineLoop | None = None) -> BaselineController:
        """Continue from a checkpoint written by :meth:`save`.

        The baseline is rebuilt from the stored configuration, kind and ω_c (as
        :func:`sampled_baseline` built it), or taken from ``loop`` (then it must be the one the
        checkpoint was saved with: a baseline built with a custom ``u0_star`` stores no
        configuration and needs it). Raises :class:`~esorl.CheckpointError` for a corrupted or
        mismatched file, naming what is wrong.
        """
        arrays, meta = ck.read(path, CHECKPOINT_KIND)
        kind, config = str(meta.get("baseline")), meta.get("config")
        if kind not in KINDS:
            raise CheckpointError(
                f"checkpoint '{path}': kind {kind!r}; expected one of {', '.join(KINDS)}"
            )
        if loop is None:
            if config is None:
                raise CheckpointError(
                    f"checkpoint '{path}': the baseline was not built from a TOML file (or with a "
                    "custom u0_star), so it cannot be rebuilt; pass loop= (the baseline it was "
                    "saved from)"
                )
            try:
                loop, _ = make_baseline(load_experiment(config), kind, omega_c=meta.get("omega_c"))
            except Exception as err:
                raise CheckpointError(
                    f"checkpoint '{path}': stored configuration no longer builds ({err})"
                ) from None
        if baseline_fingerprint(loop) != meta.get("law_fingerprint"):
            raise CheckpointError(
                f"checkpoint '{path}': was written for a different {kind} baseline (gains, ε, "
                "plant or cost differ); load it with the baseline it was saved from"
            )
        state0, s, t = read_state(path, arrays, loop.controller)
        ctrl = cls(loop, kind, state0, config=config, omega_c=meta.get("omega_c"),
                   **cls._shell_options(meta))  # fmt: skip
        ctrl._s, ctrl.t = s, t
        return ctrl


#: The ``kind`` of a :class:`BaselineController` checkpoint file.
CHECKPOINT_KIND = "baseline_controller"


def baseline_fingerprint(loop: BaselineLoop) -> str:
    """SHA-256 of the baseline's numbers: its law's (:func:`esorl._base.checkpoint.
    law_fingerprint`) and every array of the loop (gains, plant constants), with its type."""
    h = hashlib.sha256(type(loop).__name__.encode())
    h.update(ck.law_fingerprint(loop.controller).encode())
    for leaf in jax.tree_util.tree_leaves(eqx.filter(loop, eqx.is_array)):
        a = np.ascontiguousarray(np.asarray(leaf, dtype=float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def sampled_baseline(
    source: Experiment | str | Path | dict[str, Any],
    kind: str,
    *,
    omega_c: float | None = None,
    u0_star: Any = None,
    **kw: Any,
) -> BaselineController:
    """A baseline of ``esorl compare`` as a sampled controller with the step API of
    :class:`esorl.Controller`.

    Parameters
    ----------
    source : Experiment, path or dict
        The experiment (an :class:`~esorl.Experiment`, a TOML file or its dict); its ``[loop]``
        table sets ``u_max``, ``du_max``, ``substeps`` and ``observer``, and ``[initial]`` the
        initial controller state, as for :meth:`esorl.Controller.from_toml`.
    kind : {"oracle", "adrc", "lqr_eso", "no_observer"}
        The baseline (module notes; ``"rl_no_eso"``, the compare row's name, is accepted too).
    omega_c : float, optional
        ADRC's controller bandwidth (default: the geometric-mean pole magnitude of the LQR).
    u0_star : callable, optional
        The oracle's u0*(x) (default: CARE for a linear nominal model, else eq. (26) with Θ*).
    **kw
        ``actuator``, ``substeps``, ``observer``, ``state0``: override the experiment's.

    Returns
    -------
    BaselineController
        ``u = ctrl.step(y, dt, u_applied=None)``; ``ctrl.measures`` says what ``y`` is.

    Raises
    ------
    ConfigError
        For a bad kind (naming ``kind``), a bad experiment or option.
    """
    exp = source if isinstance(source, Experiment) else load_experiment(source)
    loop, _ = make_baseline(exp, kind, omega_c=omega_c, u0_star=u0_star)
    lo = exp.loop
    kw.setdefault("actuator", lo.actuator)
    kw.setdefault("substeps", lo.substeps)
    kw.setdefault("observer", lo.observer)
    kw.setdefault("state0", exp.state0)
    kw.setdefault("config", exp.config if u0_star is None else None)  # rebuilt by load()
    kw.setdefault("omega_c", omega_c)
    return BaselineController(loop, ALIASES.get(kind, kind), **kw)


# --- every compare row in the sampled loop -----------------------------------------------------


class SampledCompareLoop(SampledLoop):
    """A row of ``esorl compare`` in the sampled loop: the continuous plant of ``baseline`` under
    the controller sampled at h.

    ``kind`` ``"esorl"``: the ESO-RL step of :mod:`esorl._loops.sampled` (the law
    ``controller``); otherwise :func:`baseline_step` of ``baseline``. The plant is integrated
    as in :class:`~esorl._loops.sampled_loop.SampledLoop` (one diffrax solve per sample, u held;
    :func:`~esorl._loops.sampled_loop.hold_plant_result`), with the comparison's three running
    costs (:meth:`~esorl._loops.baselines.BaselineLoop.cost_rate`: applied u, u0_eq, |x|²). The
    measurement noise n_k is added to y = x_1 (to the first entry of x for the kinds measuring x).
    """

    baseline: BaselineLoop | None = None
    kind: str = eqx.field(static=True, default="esorl", kw_only=True)

    def control(self, t: Array, s: LoopState) -> Array:
        """The commanded u from the loop state (the ESO-RL law's, or the baseline's)."""
        if self.kind == "esorl":
            return self.controller.control(s.ctrl)
        assert self.baseline is not None
        return self.baseline.control(t, s)

    def sample(self, c: Carry, k: Array) -> tuple[Carry, tuple[Array, Array, Array, Array]]:
        """One sample period starting at t_k = k h (pure)."""
        bl = self.baseline
        assert bl is not None
        h = self.h
        t = k * h
        nz = self.noise_at(c, k)
        m = bl.measurement(LoopState(c.x, c.z, c.cs.ctrl, c.J))
        m = m + nz if bl.measures == "y" else m.at[0].add(nz)
        if self.kind == "esorl":
            cs, u, u_cmd = step(
                self.controller, c.cs, m, t, h, self.actuator, self.substeps, self.observer
            )
        else:
            cs, u, u_cmd = baseline_step(
                bl, c.cs, m, t, h, self.actuator, self.substeps, self.observer
            )

        def rate(tt: Array, x: Array, z: Array) -> Array:
            return bl.cost_rate(tt, LoopState(x, z, c.cs.ctrl, c.J), u)

        x1, z1, J1, result = hold_plant_result(
            self.plant, None, c.x, c.z, c.J, u, u, t, h, self.rtol, self.atol,
            self.plant_max_steps, rate=rate,
        )  # fmt: skip
        y = m if bl.measures == "y" else m[0]
        out = (u, u_cmd, y, self.estimate(c.cs, cs))
        return self.advance(c, cs, x1, z1, J1, result, nz, t + h), out


def compare_loop(
    baseline: BaselineLoop, kind: str, h: float, loop: LoopOptions, options: SolverOptions
) -> SampledCompareLoop:
    """The sampled loop of one compare row (``kind`` ``"esorl"`` or a baseline's name)."""
    noise = loop.noise
    bw = noise.bandwidth
    eps = float(baseline.controller.eso.eps)
    return SampledCompareLoop(
        baseline.plant,
        baseline.controller,
        jnp.asarray(h),
        jnp.asarray(float(noise.std)),
        jnp.asarray(0.0 if bw is None else math.exp(-bw * h)),
        jax.random.PRNGKey(int(noise.seed)),
        jnp.asarray(float(options.divergence_bound)),
        loop.actuator,
        jnp.asarray(np.int64(loop.substeps_for(eps, h))),
        float(SAMPLED_OPTIONS.rtol),
        float(SAMPLED_OPTIONS.atol),
        loop.observer,
        int(loop.plant_max_steps),
        baseline,
        kind=kind,
    )


def _with_kappa(sl: SampledCompareLoop, kappa: Array) -> SampledCompareLoop:
    """The loop on the plant variant κ (the same array leaf in the plant and the baseline)."""
    assert sl.baseline is not None
    return eqx.tree_at(
        lambda m: (m.plant.kappa, m.baseline.plant.kappa),  # type: ignore[union-attr]
        sl,
        (kappa, kappa),
    )


def check_sampled(t_final: float, h: float) -> None:
    """Raise :class:`~esorl.ConfigError` (naming ``t_final``) unless t_final is a whole multiple
    of the sample time h."""
    _grid(t_final, h, h)


def sampled_runs(
    sl: SampledCompareLoop,
    kappas: np.ndarray,
    y0s: list[LoopState],
    t_final: float,
    save_dt: float = 1e-3,
) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Run the sampled compare loop from each initial state on each plant variant κ.

    Returns ``(status, series)`` per run, like the continuous ``esorl compare``: the series of
    :func:`~esorl._loops.result.loop_series` of the baseline (``J`` (T, 3): applied u, u0_eq,
    |x|²) saved every ``save_dt`` (rounded to whole samples; every sample when h >= save_dt).
    One compilation serves every run of the loop (κ and the initial state are traced).
    """
    h = float(sl.h)
    K, m = _grid(t_final, h, save_dt)
    n_save = K // m
    gb = float(sl.controller.learner.gains.gamma_bound)
    out = []
    for kappa, y0 in zip(kappas, y0s, strict=True):
        lp = _with_kappa(sl, jnp.asarray(float(kappa)))
        assert lp.baseline is not None
        s0 = initial_step_state(y0.ctrl, gb)
        carry = Carry(
            jnp.asarray(y0.x), jnp.asarray(y0.z), jnp.asarray(y0.J), s0, jnp.zeros(()),
            jnp.asarray(True), jnp.zeros(()),
        )  # fmt: skip
        done, recs = 0, []
        while done < n_save:
            n = min(CHUNK, n_save - done)
            carry, buf = _run_chunk_jit(
                lp, carry, jnp.asarray(done * m, dtype=jnp.int64), jnp.asarray(n),
                jnp.asarray(m), CHUNK,
            )  # fmt: skip
            recs.append(jax.tree_util.tree_map(lambda b, n=n: np.asarray(b)[:n], buf))
            done += n
        last = _final_record(lp, carry, n_save * m * h)
        rec = _concat([*recs, jax.tree_util.tree_map(lambda b: np.asarray(b)[None], last)])
        alive = bool(carry.alive)
        t_end = float(carry.t_end) if not alive else float(rec.t[-1])
        k = int(np.sum(rec.t <= t_end + 1e-12))
        ys = LoopState(rec.x, rec.z, rec.ctrl, rec.J)
        series = loop_series(lp.baseline, rec.t, ys, k, us=rec.u)
        series["u_cmd"] = np.asarray(rec.u_cmd)[:k]
        series["y_meas"] = np.asarray(rec.y)[:k]
        status = "ok" if alive else _stopped(lp, int(carry.cause), t_end)
        out.append((status, series))
    return out


def sampled_warnings(baseline: BaselineLoop, h: float, observer: str) -> str | None:
    """The sample-time warning of the observer scheme (:func:`~esorl._core.discrete_observer.
    sample_time_warning`) for a row with an ESO, else None."""
    if not baseline.has_observer:
        return None
    return sample_time_warning(baseline.controller.eso, h, observer)
