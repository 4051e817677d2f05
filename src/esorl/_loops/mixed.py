"""Mixed rates: a continuous plant (diffrax between samples) under the controller sampled at h.

At each sample t_k = k h: y_k = x_1(t_k) + n_k (measurement noise, seeded), the controller takes one
step (:mod:`esorl._loops.sampled`: u_k from its state at t_k, then the ESO and the learning laws
over
[t_k, t_k + h] with y_k and u_k held), and the plant (eq. 1) is integrated over [t_k, t_k + h] by
diffrax (Tsit5, adaptive) with u = u_k held. The running cost J integrates Q(x) + R û0_k².

Noise: white (n_k i.i.d. N(0, σ²)) or band-limited (first-order Gauss-Markov with corner frequency
ω_b rad/s: n_k = a n_{k-1} + sqrt(1 - a²) σ ξ_k, a = exp(-ω_b h), stationary std σ); ξ_k is drawn
from ``fold_in(PRNGKey(seed), k)``, so a resumed run sees the same noise as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import checkpoint as ck
from esorl._base import validate as V
from esorl._base.errors import CheckpointError, ConfigError
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.plant import Plant
from esorl._experiments.experiment import LOOP_KEYS
from esorl._loops.sampled import (
    Actuator,
    Controller,
    StepState,
    apply_actuator,
    initial_step_state,
    step,
)

#: Save intervals per compiled call when no checkpoints are written.
CHUNK = 128


@dataclass(frozen=True)
class Noise:
    """Measurement noise on y: std σ, seed, and corner frequency ω_b (rad/s; ``None``: white)."""

    std: float = 0.0
    seed: int = 0
    bandwidth: float | None = None

    def __post_init__(self) -> None:
        V.scalar("noise_std", self.std, low=0.0, low_open=False)
        V.scalar("noise_seed", self.seed, low=0, low_open=False, integer=True)
        if self.bandwidth is not None:
            V.positive("noise_bandwidth", self.bandwidth)


@dataclass(frozen=True)
class LoopOptions:
    """The ``[loop]`` table: sample time, RK4 sub-steps, noise and actuator limits."""

    sample_time: float | None = None
    substeps: int | None = None
    noise: Noise = field(default_factory=Noise)
    actuator: Actuator = field(default_factory=Actuator)

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> LoopOptions:
        t = cfg.get("loop", {})
        if not isinstance(t, dict):
            raise ConfigError(f"[loop]: got {t!r}; expected a table")
        V.keys("[loop]", t, LOOP_KEYS)
        with V.context("[loop]"):
            h = t.get("sample_time")
            sub = t.get("substeps")
            return cls(
                None if h is None else V.positive("sample_time", h),
                None if sub is None else int(V.scalar("substeps", sub, low=1, integer=True)),
                Noise(
                    float(V.scalar("noise_std", t.get("noise_std", 0.0))),
                    int(V.scalar("noise_seed", t.get("noise_seed", 0), integer=True)),
                    t.get("noise_bandwidth"),
                ),
                Actuator(
                    V.positive("u_max", t["u_max"]) if "u_max" in t else math.inf,
                    V.positive("du_max", t["du_max"]) if "du_max" in t else math.inf,
                ),
            )

    def substeps_for(self, law: ControlLaw, h: float | None) -> int:
        """The sub-step count: as given, else enough for h/substeps <= ε/5 (at least 4)."""
        if self.substeps is not None:
            return self.substeps
        if h is None:
            return 4
        return max(4, math.ceil(5.0 * h / float(law.eso.eps)))


class Carry(NamedTuple):
    x: Array
    z: Array
    J: Array
    cs: StepState
    noise: Array
    alive: Array
    t_end: Array


class Record(NamedTuple):
    t: Array
    x: Array
    z: Array
    J: Array
    ctrl: ControllerState
    u: Array
    u_cmd: Array
    y: Array


def hold_plant(
    plant: Plant, cost: Any, x: Array, z: Array, J: Array, u: Array, u_cost: Array, t: Array,
    h: Array, rtol: float, atol: float, max_steps: int = 256,
) -> tuple[Array, Array, Array, Array]:  # fmt: skip
    """Integrate the plant (eq. 1) over [t, t + h] with u held (zero-order hold), pure.

    ``J`` accumulates ∫ r(x, u_cost) dt (eq. 24). Returns ``(x, z, J, solved)``; diffrax Tsit5 with
    an adaptive step inside the sample.
    """

    def rhs(tt, s, args):
        dx, dz = plant.derivative(tt, s[0], s[1], u)
        return dx, dz, cost.r(s[0], u_cost)

    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), dfx.Tsit5(), t, t + h, h, (x, z, J), saveat=dfx.SaveAt(t1=True),
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=max_steps,
        throw=False,
    )  # fmt: skip
    assert sol.ys is not None
    x1, z1, J1 = (a_[-1] for a_ in sol.ys)
    return x1, z1, J1, sol.result == dfx.RESULTS.successful


class SampledLoop(eqx.Module):
    plant: Plant
    law: ControlLaw
    h: Array
    noise_std: Array
    noise_a: Array
    key: Array
    bound: Array
    actuator: Actuator = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)

    def sample(self, c: Carry, k: Array) -> tuple[Carry, tuple[Array, Array, Array]]:
        """One sample period starting at t_k = k h (pure)."""
        h = self.h
        t = k * h
        xi = jax.random.normal(jax.random.fold_in(self.key, k), ())
        a = self.noise_a
        nz = a * c.noise + jnp.sqrt(1.0 - a * a) * self.noise_std * xi
        y = self.plant.output(c.x) + nz
        u0 = self.law.policy(c.cs.ctrl)
        cs, u, u_cmd = step(self.law, c.cs, y, t, h, self.actuator, self.substeps)
        x1, z1, J1, solved = hold_plant(
            self.plant, self.law.learner.cost, c.x, c.z, c.J, u, u0, t, h, self.rtol, self.atol,
            max_steps=256,
        )  # fmt: skip
        leaves = jax.tree_util.tree_leaves((x1, z1, cs.ctrl))
        big = jnp.any(jnp.stack([jnp.any(~(jnp.abs(v) < self.bound)) for v in leaves]))
        ok = c.alive & solved & ~big
        new = Carry(x1, z1, J1, cs, nz, ok, t + h)
        out = jax.tree_util.tree_map(lambda n_, o_: jnp.where(ok, n_, o_), new, c)
        return out._replace(alive=ok), (u, u_cmd, y)


def _run_chunk(loop: SampledLoop, c: Carry, k0: Array, n_outer: Array, m: Array, cap: int):
    """``n_outer`` (<= ``cap``) save intervals of ``m`` samples from sample ``k0``.

    Records are taken at the start of each interval. Only ``cap`` is static, so one compilation
    serves every sample time, horizon and save interval.
    """
    l = loop.law.learner.size
    nm = loop.law.n + 1
    z = jnp.zeros
    buf = Record(
        z(cap),
        z((cap, c.x.shape[0])),
        z((cap, c.z.shape[0])),
        z(cap),
        ControllerState(z((cap, nm)), z((cap, l)), z((cap, l)), z((cap, l, l))),
        z(cap),
        z(cap),
        z(cap),
    )

    def outer(j, st):
        c, buf = st
        k = k0 + j * m

        def inner(i, cs):
            cc, first = cs
            cc2, out = loop.sample(cc, k + i)
            first = jax.tree_util.tree_map(lambda a, b: jnp.where(i == 0, b, a), first, out)
            return cc2, first

        zero = jnp.zeros(())
        c2, (u, u_cmd, y) = jax.lax.fori_loop(0, m, inner, (c, (zero, zero, zero)))
        rec = Record(k * loop.h, c.x, c.z, c.J, c.cs.ctrl, u, u_cmd, y)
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


def simulate_sampled(
    plant: Plant,
    controller: Controller | ControlLaw,
    x0: Any,
    z0: Any = None,
    h: float = 1e-3,
    t_final: float = 20.0,
    *,
    state0: ControllerState | None = None,
    noise: Noise | None = None,
    actuator: Actuator | None = None,
    substeps: int | None = None,
    save_dt: float = 0.01,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    divergence_bound: float = 1e6,
    theta_ref: Any = None,
    set_box: Any = None,
    name: str = "sampled",
    checkpoint_every: float | None = None,
    checkpoint_path: str | Path | None = None,
    resume: str | Path | None = None,
    config: dict[str, Any] | None = None,
):
    """Continuous plant + controller sampled at ``h``; returns a :class:`~esorl.SimulationResult`.

    Parameters
    ----------
    plant : Plant
        The true plant (eq. 1), integrated by diffrax between samples.
    controller : Controller or ControlLaw
        A :class:`Controller` (its current state, actuator and sub-steps are used) or a law
        (started from ``state0``, default ``law.init_state()``).
    x0, z0 : array_like
        Initial plant state.
    h : float
        Sample time.
    noise : Noise, optional
        Measurement noise on y (default none).
    actuator : Actuator, optional
        Magnitude and rate limits (default: the controller's, else none).
    checkpoint_every, checkpoint_path : float, path, optional
        Write a loop checkpoint (plant, controller, noise, series so far) every ``checkpoint_every``
        seconds of simulated time to ``checkpoint_path`` (atomically).
    resume : path, optional
        Continue from such a checkpoint; the result is bit-for-bit the uninterrupted run.
    config : dict, optional
        The experiment's TOML dict, stored in checkpoints.

    The series are those of :func:`esorl.simulate` at the start of each save interval (``u`` is the
    applied, saturated control; ``u_cmd`` the commanded one; ``y_meas`` the noisy measurement).
    """
    from esorl._loops.result import SimulationResult
    from esorl._loops.simulate import initial_loop_state

    h = V.positive("sample_time", h)
    T = V.positive("t_final", t_final)
    noise = noise or Noise()
    if isinstance(controller, Controller):
        law, s0 = controller.law, controller._s
        actuator = actuator or controller.actuator
        substeps = substeps or controller.substeps
    else:
        law = controller
        cs0 = law.init_state() if state0 is None else state0
        s0 = initial_step_state(cs0, float(law.learner.gains.gamma_bound))
    actuator = actuator or Actuator()
    nsub = substeps or LoopOptions().substeps_for(law, h)
    y0 = initial_loop_state(plant, law, x0, z0, s0.ctrl)
    K, m = _grid(T, h, save_dt)
    n_save = K // m
    bw = noise.bandwidth
    loop = SampledLoop(
        plant,
        law,
        jnp.asarray(h),
        jnp.asarray(float(noise.std)),
        jnp.asarray(0.0 if bw is None else math.exp(-bw * h)),
        jax.random.PRNGKey(int(noise.seed)),
        jnp.asarray(float(divergence_bound)),
        actuator,
        int(nsub),
        float(rtol),
        float(atol),
    )
    settings = {
        "sample_time": h,
        "m": m,
        "substeps": int(nsub),
        "noise": [float(noise.std), int(noise.seed), bw],
        "actuator": [actuator.u_max, actuator.du_max],
        "rtol": rtol,
        "atol": atol,
        "divergence_bound": float(divergence_bound),
        "law_fingerprint": ck.law_fingerprint(law),
    }
    carry = Carry(y0.x, y0.z, y0.J, s0, jnp.zeros(()), jnp.asarray(True), jnp.zeros(()))
    done, recs = 0, []
    if resume is not None:
        carry, done, recs = _load_loop(resume, carry, settings)
    cap = CHUNK if checkpoint_every is None else max(1, int(round(checkpoint_every / (m * h))))
    if checkpoint_every is not None and checkpoint_path is None:
        raise V.fail("checkpoint_path", None, "a file path when checkpoint_every is given")
    t0 = time.perf_counter()
    while done < n_save:
        n = min(cap, n_save - done)
        carry, buf = _run_chunk_jit(
            loop, carry, jnp.asarray(done * m, dtype=jnp.int64), jnp.asarray(n), jnp.asarray(m), cap
        )
        recs.append(jax.tree_util.tree_map(lambda b, n=n: np.asarray(b)[:n], buf))
        done += n
        if checkpoint_every is not None:
            _save_loop(checkpoint_path, carry, done, recs, settings, config)
    jax.block_until_ready(carry)
    wall = time.perf_counter() - t0
    rec = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *recs)
    last = _final_record(loop, carry, n_save * m * h)
    rec = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, np.asarray(b)[None]]), rec, last)
    return _result(
        SimulationResult, loop, rec, carry, T, wall, K, theta_ref, set_box, name, settings
    )


def _final_record(loop: SampledLoop, c: Carry, t: float) -> Record:
    u_cmd = loop.law.control(c.cs.ctrl)
    u = apply_actuator(u_cmd, c.cs.u, loop.h, loop.actuator)
    return Record(jnp.asarray(t), c.x, c.z, c.J, c.cs.ctrl, u, u_cmd, loop.plant.output(c.x))


def _result(cls, loop, rec: Record, carry: Carry, T, wall, K, theta_ref, set_box, name, settings):
    from esorl._loops.result import _monitors_batch
    from esorl._loops.simulate import ClosedLoop, LoopState

    alive = bool(carry.alive)
    t_end = float(carry.t_end) if not alive else float(rec.t[-1])
    k = int(np.sum(rec.t <= t_end + 1e-12))
    ys = LoopState(jnp.asarray(rec.x), jnp.asarray(rec.z), rec.ctrl, jnp.asarray(rec.J))
    cl = ClosedLoop(loop.plant, loop.law)
    mon = {a: np.asarray(b) for a, b in _monitors_batch(cl, jnp.asarray(rec.t), ys).items()}
    x_ext = np.asarray(_x_ext(loop.plant, loop.law, jnp.asarray(rec.t), ys, jnp.asarray(rec.u)))
    series = {
        "t": np.asarray(rec.t),
        "x": np.asarray(rec.x),
        "z": np.asarray(rec.z),
        "xhat": np.asarray(rec.ctrl.xhat),
        "theta_v": np.asarray(rec.ctrl.theta_v),
        "theta_c": np.asarray(rec.ctrl.theta_c),
        "J": np.asarray(rec.J),
        **mon,
        "u": np.asarray(rec.u),
        "u_cmd": np.asarray(rec.u_cmd),
        "y_meas": np.asarray(rec.y),
        "x_ext": x_ext,
        "eso_error": np.concatenate([np.asarray(rec.x), x_ext[:, None]], axis=1)
        - np.asarray(rec.ctrl.xhat),
    }
    series = {a: b[:k] for a, b in series.items()}
    status = "ok" if alive else f"diverged at t = {t_end:.4g} s (sampled loop)"
    tg = float(carry.cs.t_gamma)
    res = cls(
        series=series,
        status=status,
        t_end=t_end,
        t_final=float(T),
        wall_s=wall,
        n_steps=K,
        gamma_freeze_t=tg if math.isfinite(tg) else None,
        gamma_bound=float(loop.law.learner.gains.gamma_bound),
        basis_names=loop.law.learner.basis.names,
        theta_ref=None if theta_ref is None else np.asarray(theta_ref, dtype=float),
        set_box=None if set_box is None else np.asarray(set_box, dtype=float),
        name=name,
    )
    res.meta.update({k_: v for k_, v in settings.items() if k_ != "law_fingerprint"})
    return res


@eqx.filter_jit
def _x_ext(plant: Plant, law: ControlLaw, ts: Array, ys, us: Array) -> Array:
    def one(t, x, z, u):
        w = plant.disturbance(t)
        nom = law.nominal
        return plant.f(x, z, w, t) + plant.g(x, z, w, t) * u - nom.f0(x) - nom.g0(x) * u

    return jax.vmap(one)(ts, ys.x, ys.z, us)


# --- loop checkpoints ------------------------------------------------------------------------
def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"{prefix}{i}": np.asarray(v) for i, v in enumerate(leaves)}


def _save_loop(path, carry: Carry, done: int, recs: list, settings: dict, config) -> None:
    rec = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *recs)
    arrays = {**_flatten("carry.", carry), **_flatten("rec.", rec), "done": np.asarray(done)}
    ck.write(path, "loop", arrays, {"settings": settings, "config": config})


def _load_loop(path, template: Carry, settings: dict):
    arrays, meta = ck.read(path, "loop")
    stored = meta.get("settings", {})
    for key, val in settings.items():
        if stored.get(key) != (list(val) if isinstance(val, tuple) else val):
            raise CheckpointError(
                f"checkpoint '{path}': {key} = {stored.get(key)!r} in the checkpoint, "
                f"{val!r} in this run; resume with the settings it was written with"
            )
    leaves, tdef = jax.tree_util.tree_flatten(template)
    new = []
    for i, leaf in enumerate(leaves):
        a = ck.need(arrays, path, f"carry.{i}", np.shape(leaf))
        new.append(jnp.asarray(a, dtype=jnp.asarray(leaf).dtype))
    carry = jax.tree_util.tree_unflatten(tdef, new)
    done = int(ck.need(arrays, path, "done", ()))
    n_rec = len([k for k in arrays if k.startswith("rec.")])
    z = jnp.zeros(())
    rec_tdef = jax.tree_util.tree_structure(
        Record(z, z, z, z, ControllerState(z, z, z, z), z, z, z)
    )
    if n_rec != rec_tdef.num_leaves:  # type: ignore[attr-defined]
        raise CheckpointError(f"checkpoint '{path}': series records are incomplete")
    rec = jax.tree_util.tree_unflatten(rec_tdef, [arrays[f"rec.{i}"] for i in range(n_rec)])
    if np.shape(rec.t) != (done,):
        raise CheckpointError(f"checkpoint '{path}': {np.shape(rec.t)[0]} records for {done}")
    return carry, done, [rec]


def run_experiment(
    exp: Any,
    *,
    t_final: float | None = None,
    sample_time: float | None = None,
    checkpoint_every: float | None = None,
    checkpoint_path: str | Path | None = None,
    resume: str | Path | None = None,
):
    """Run an :class:`~esorl._experiments.experiment.Experiment` as a sampled loop using its
    ``[loop]`` table.

    ``sample_time`` overrides ``[loop] sample_time`` (one of them is required).
    """
    lo = LoopOptions.from_config(exp.config)
    h = sample_time if sample_time is not None else lo.sample_time
    if h is None:
        raise ConfigError("[loop] sample_time: missing; expected the sample time of the loop (s)")
    return simulate_sampled(
        exp.plant,
        exp.controller,
        exp.x0,
        exp.z0,
        h,
        exp.t_final if t_final is None else t_final,
        state0=exp.state0,
        noise=lo.noise,
        actuator=lo.actuator,
        substeps=lo.substeps_for(exp.controller, h),
        save_dt=exp.options.save_dt,
        divergence_bound=exp.options.divergence_bound,
        theta_ref=exp.theta_ref,
        set_box=exp.set_box,
        name=exp.name,
        checkpoint_every=checkpoint_every,
        checkpoint_path=checkpoint_path,
        resume=resume,
        config=exp.config,
    )
