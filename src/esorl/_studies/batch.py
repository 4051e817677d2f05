"""Batched closed-loop simulation: one compiled solve over all the members of a batch.

Every member is the closed loop of an experiment (plant eq. (1), ESO, learning laws eq. (15)-(17),
control eq. (27)) with some array-valued settings changed: the initial state, the disturbance
amplitude, the learning gains, the ESO parameters, the initial weights (or their random seed).
:func:`esorl._loops.simulate.solve` is pure, so the batch axis is added in one place
(:func:`_batch_impl`): ``jax.lax.map`` over the members (by default one at a time, each with its
own solver loop; or vmapped chunks) inside ``shard_map`` over the host devices. Each member keeps
its own adaptive step size, Γ-freeze event (eq. (16)) and divergence event, so a member that
diverges stops alone and is flagged in the ``status`` column without touching the others.

:func:`simulate_summary` is the same batch for large studies: the members' series are reduced to
their table row on the device, block by block, and only the rows and final states are kept.

Settings that change array shapes (grid size, basis) cannot share a batch:
:mod:`esorl._studies.sweep`
groups members by shape and runs one batch per group.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.export_cache import CachedJit, Unkeyable, cached_jit, fingerprint
from esorl._base.options import (
    DEFAULT_THETA0_UNIFORM,
    GAIN_KEYS,
    RULES,
    check_gamma0,
    check_horizon,
    default_sat_eps,
)
from esorl._core.observer import is_hurwitz
from esorl._core.plant import Plant
from esorl._loops.observer_health import ObserverLimits, observer_limits, observer_quiet
from esorl._loops.plants import PlantVariant
from esorl._loops.result import SimulationResult
from esorl._loops.simulate import (
    ClosedLoop,
    SolverOptions,
    initial_loop_state,
    save_times,
    solve,
    step_budget,
)
from esorl._loops.status import (
    TABLE_KEYS,
    Assessment,
    PolicyChecks,
    _model_terms,
    _policy_terms,
    assess,
    block_terms,
    clean_verdicts,
    converged,
    policy_from_terms,
    solver_failure,
    trajectory_terms,
    weights_converged,
)
from esorl._loops.types import LoopState, RawSolution
from esorl._loops.verdicts import TAIL, failure_kinds, model_violations, outside_set

#: Member keys that can vary inside one batch (TOML-style names) -> short description.
KEYS: dict[str, str] = {
    "initial.x": "x(0), n values",
    "initial.z": "z(0), p values",
    "initial.xhat": "x̂(0), n+1 values",
    "learning.theta0": "Θv(0) (and Θc(0) unless learning.theta_c0 is given), l values",
    "learning.theta_c0": "Θc(0), l values",
    "learning.Gamma0": "Γ(0) = value·I",
    "learning.seed": "seed of Θv(0) = Θc(0) ~ U(lo, hi)^l (lo, hi from learning.theta0.uniform)",
    **{f"learning.{k}": "learning gain (eq. (15)-(17))" for k in GAIN_KEYS},
    "observer.eps": "ESO ε (also the saturation widths that default to it)",
    "observer.L": "ESO gains L, n+1 values",
    "observer.M": "ESO output bounds M_i (eq. (28)), n+1 values",
    "nominal.Mf": "saturation bound of f0 (Remark 1)",
    "nominal.Mg": "saturation bound of g0 (Remark 1)",
    "cost.R": "control weight R (eq. (24))",
    "plant.disturbance_scale": "factor on the disturbance ω(t) (1 = as in the experiment)",
}


def _gain_leaf(name: str) -> Callable[[ClosedLoop], Any]:
    return lambda lp: getattr(lp.controller.learner.gains, name)


_MODULE_LEAF: dict[str, Callable[[ClosedLoop], Any]] = {
    **{f"learning.{k}": _gain_leaf(k) for k in GAIN_KEYS},
    "observer.eps": lambda lp: lp.controller.eso.eps,
    "observer.L": lambda lp: lp.controller.eso.L,
    "observer.M": lambda lp: lp.controller.eso.M,
    "observer.sat_eps": lambda lp: lp.controller.eso.sat_eps,
    "nominal.Mf": lambda lp: lp.controller.learner.nominal.Mf,
    "nominal.Mg": lambda lp: lp.controller.learner.nominal.Mg,
    "nominal.sat_eps": lambda lp: lp.controller.learner.nominal.sat_eps,
    "cost.R": lambda lp: lp.controller.learner.cost.R,
    "plant.disturbance_scale": lambda lp: lp.plant.scale,  # type: ignore[union-attr]
}


def _member(
    loop: ClosedLoop, y0: LoopState, vals: Mapping[str, Array]
) -> tuple[ClosedLoop, LoopState]:
    """The loop and initial state of one member (unbatched values)."""
    for key, v in vals.items():
        if key in _MODULE_LEAF:
            loop = eqx.tree_at(_MODULE_LEAF[key], loop, v)
    c = y0.ctrl
    if "learning.theta0" in vals:
        c = c._replace(theta_v=vals["learning.theta0"], theta_c=vals["learning.theta0"])
    if "learning.theta_c0" in vals:
        c = c._replace(theta_c=vals["learning.theta_c0"])
    if "learning.Gamma0" in vals:
        c = c._replace(Gamma=vals["learning.Gamma0"] * jnp.eye(c.Gamma.shape[0]))
    if "initial.xhat" in vals:
        c = c._replace(xhat=vals["initial.xhat"])
    y = y0._replace(ctrl=c)
    if "initial.x" in vals:
        y = y._replace(x=vals["initial.x"])
    if "initial.z" in vals:
        y = y._replace(z=vals["initial.z"])
    return loop, y


class Study(eqx.Module):
    """What every member of a batch shares, one frozen record passed to the compiled solves: the
    base loop and its initial state, the save times and horizon, the solver options and step
    budget, the devices and the members vectorised together (:func:`_over_members`)."""

    loop: ClosedLoop
    y0: LoopState
    ts: Array
    t_final: Array
    opts: SolverOptions = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    n_dev: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True)

    @property
    def vectorised(self) -> bool:
        """Members advance together in a vmapped solve (``chunk > 1``)."""
        return self.chunk > 1


class Reductions(eqx.Module):
    """What a summary block reduces each member's series to besides its final state
    (:func:`_one_summary`): the set X, the reference Θ* and the tolerance of the convergence
    time, and whether x̂(t) is kept (for the peaking warning)."""

    box: Array | None
    ref: Array | None
    tol: float = eqx.field(static=True, default=0.01)
    keep_xhat: bool = eqx.field(static=True, default=False)


def _one(study: Study, vals: Mapping[str, Array]) -> tuple[RawSolution, Array]:
    lp, y = _member(study.loop, study.y0, vals)
    ts = study.ts
    # split_phases: the frozen phase's loop without the eigenvalue solve (bit for bit the same on
    # Example 1; steps a third cheaper, for a third more compile: paid once per batch)
    raw = solve(lp, y, ts, study.t_final, study.opts, study.max_steps,
                batched=study.vectorised, split_phases=True)  # fmt: skip
    valid = ts <= raw.t_end + 1e-12
    ctrl = jax.tree_util.tree_map(
        lambda a: jnp.where(valid.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0.0), raw.ys.ctrl
    )
    u = jax.vmap(lp.controller.control)(ctrl)
    u_absmax = jnp.max(jnp.where(valid, jnp.abs(u), 0.0))
    return raw, u_absmax


def _map(member: Callable[[Any], Any], vs: dict[str, Array], chunk: int) -> Any:
    """``jax.lax.map(member, vs, batch_size=chunk)``, written out: lax.map's own batching reshapes
    with -1, which fails on the zero-size leaves of the state (the paper's law has no discount)."""
    if chunk == 1:
        return jax.lax.map(member, vs)
    n = next(iter(vs.values())).shape[0]
    q, r = divmod(n, chunk)
    main = {k: v[: q * chunk].reshape((q, chunk) + v.shape[1:]) for k, v in vs.items()}
    out = jax.lax.map(jax.vmap(member), main)
    out = jax.tree_util.tree_map(lambda a: a.reshape((q * chunk,) + a.shape[2:]), out)
    if r:
        rest = jax.vmap(member)({k: v[q * chunk :] for k, v in vs.items()})
        out = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), out, rest)
    return out


def _batch_impl(study: Study, vals: dict[str, Array]) -> Any:
    """All members: ``chunk`` of them at a time vectorised by vmap, the chunks one after another
    (``jax.lax.map``; ``chunk = 1``: every member alone, with its own solver loop)."""
    return _over_members(lambda v: _one(study, v), vals, study.n_dev, study.chunk)


def _over_members(member, vals, n_dev, chunk):
    """The batch axis, added in this one place: ``member`` over every row of ``vals``, ``chunk``
    members at a time vectorised by vmap, the chunks one after another, sharded over ``n_dev``
    host devices."""

    def fn(vs):
        per_device = next(iter(vs.values())).shape[0]
        if chunk > 1 and chunk >= per_device:  # chunk 1: one member loop for any member count
            return jax.vmap(member)(vs)
        return _map(member, vs, chunk)

    if n_dev <= 1:
        return fn(vals)
    sharding = member_sharding(n_dev)
    mesh, spec = sharding.mesh, sharding.spec
    return jax.shard_map(fn, mesh=mesh, in_specs=(spec,), out_specs=spec, check_vma=False)(vals)


def member_sharding(n_dev: int) -> Any:
    """The members' axis split over the first ``n_dev`` host devices (the ``shard_map`` of
    :func:`_over_members`), as a ``NamedSharding``."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    return NamedSharding(Mesh(np.asarray(jax.devices()[:n_dev]), ("members",)),
                         PartitionSpec("members"))  # fmt: skip


def member_feed(vals: Mapping[str, np.ndarray], size: int, n_dev: int) -> dict[str, Array]:
    """The members' values padded to ``size`` rows (the last member repeated) and committed to
    their split over ``n_dev`` devices (:func:`member_sharding`, as the ``shard_map`` inside reads
    them; the export cache records the split, which a later process needs to call the program it
    keeps)."""
    feed = {}
    for k, v in vals.items():
        feed[k] = np.concatenate([v, np.repeat(v[-1:], size - v.shape[0], axis=0)])
    return jax.device_put(feed, member_sharding(n_dev) if n_dev > 1 else None)


_batch_jit = cached_jit(_batch_impl)  # filter_jit, its trace kept by the export cache


@dataclass
class BatchResult:
    """Outcome of :func:`simulate_batch`: the stacked raw solutions and a per-member summary.

    Attributes
    ----------
    members : dict
        The varied values, one row per member.
    ts : ndarray
        Save times.
    raw : RawSolution
        Batched arrays (leading axis = member); saved states after a member's stop are masked.
    u_absmax : ndarray
        max |u| over the saved points of each member.
    wall_s : float
        Wall time of the batched solve (excluding the compile when ``compile_s`` is separate).
    set_box : ndarray or None
        The set X as (n, 2) bounds, for the members' status (None: no check of the set).
    """

    members: dict[str, np.ndarray]
    ts: np.ndarray
    raw: RawSolution
    u_absmax: np.ndarray
    t_final: float
    options: SolverOptions
    theta_ref: np.ndarray | None
    wall_s: float
    loop: ClosedLoop
    y0: LoopState
    n_devices: int = 1
    meta: dict[str, Any] = field(default_factory=dict)
    set_box: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(np.asarray(self.raw.t_end).shape[0])

    @property
    def status(self) -> list[str]:
        """The status of each member: ``"ok"`` or what went wrong, by the rules of a single run
        (:func:`esorl._loops.status.assess`: the solve, the set X, the learned policy), the very
        string ``result(i).status`` gives."""
        return [v.status for v in self.verdicts()]

    def verdicts(self) -> list[Assessment]:
        """Each member's :class:`~esorl._loops.status.Assessment` (status, warnings, checks)."""
        if self._verdicts is None:
            self._verdicts = [self._verdict(i) for i in range(self.size)]
        return self._verdicts

    def _member_loop(self, i: int) -> ClosedLoop:
        vals = {k: jnp.asarray(np.asarray(v)[i]) for k, v in self._vals.items()}
        return _member(self.loop, self.y0, vals)[0]

    def _last_saved(self, i: int) -> int:
        """Index of member ``i``'s last saved time (the saved states after its stop are inf)."""
        return int((self.ts <= float(self.raw.t_end[i]) + 1e-12).sum()) - 1

    def _verdict(self, i: int) -> Assessment:
        """What :meth:`SimulationResult.from_raw` gives :func:`assess` for member ``i``: the saved
        x up to the stop and the weights at the last saved time."""
        raw = jax.tree_util.tree_map(lambda a: np.asarray(a)[i], self.raw)
        loop = self._member_loop(i)
        t_end = float(raw.t_end)
        k = self._last_saved(i)
        solver = solver_failure(loop, raw, t_end, self.t_final, self.options)
        c = raw.ys.ctrl
        return assess(
            loop, solver, self.ts[: k + 1], raw.ys.x[: k + 1], self.set_box, c.theta_v[k],
            c.theta_c[k], z=raw.ys.z[: k + 1], xhat=c.xhat[: k + 1], theta_ref=self.theta_ref,
        )  # fmt: skip

    def _errors(self) -> list[float | None]:
        """max|Θc - Θ*| / max|Θ*| at each member's last saved time (None without Θ*)."""
        out: list[float | None] = []
        for i in range(self.size):
            err = None
            if self.theta_ref is not None:
                tc = np.asarray(self.raw.ys.ctrl.theta_c[i, self._last_saved(i)])
                err = float(np.abs(tc - self.theta_ref).max() / np.abs(self.theta_ref).max())
            out.append(err)
        return out

    def converged(self) -> list[bool]:
        """Per member, :func:`esorl._loops.status.converged` (weights converged and status
        ``"ok"``) on its checks and its error at the last saved time, as
        :meth:`esorl.SimulationResult.converged`."""
        return [converged(v.checks, e, v.status)
                for v, e in zip(self.verdicts(), self._errors(), strict=True)]  # fmt: skip

    def weights_converged(self) -> list[bool]:
        """Per member, the learning's own verdict (:func:`esorl._loops.status.
        weights_converged`), whatever the status."""
        return [weights_converged(v.checks, e)
                for v, e in zip(self.verdicts(), self._errors(), strict=True)]  # fmt: skip

    def theta_c(self) -> np.ndarray:
        """Final actor weights Θc(t_end), shape (B, l)."""
        return np.asarray(self.raw.y_end.ctrl.theta_c)

    def theta_error_rel(self) -> np.ndarray | None:
        """Final max_j |Θc_j - Θ*_j| / max|Θ*| per member."""
        if self.theta_ref is None:
            return None
        ref = self.theta_ref
        return np.abs(self.theta_c() - ref).max(axis=1) / np.abs(ref).max()

    def convergence_time(self, rel_tol: float = 0.01) -> np.ndarray | None:
        """Time after which max|Θc - Θ*| stays <= rel_tol·max|Θ*| (NaN if never), per member.

        Same definition as :meth:`esorl.SimulationResult.convergence_time`.
        """
        if self.theta_ref is None:
            return None
        tc = np.asarray(self.raw.ys.ctrl.theta_c)
        err = np.abs(tc - self.theta_ref).max(axis=2)
        t_end = np.asarray(self.raw.t_end)
        valid = self.ts[None, :] <= t_end[:, None] + 1e-12
        bad = ~(err <= rel_tol * np.abs(self.theta_ref).max()) | ~valid
        out = np.full(bad.shape[0], np.nan)
        for i, row in enumerate(bad):
            above = np.nonzero(row)[0]
            if above.size == 0:
                out[i] = self.ts[0]
            elif above[-1] < row.size - 1:
                out[i] = self.ts[above[-1] + 1]
        return out

    def table(self):
        """One row per member: varied values, status, errors, convergence time, J, max|u|, and the
        checks of a single run's summary (``converged``, ``x_left_set_at``, ``policy_stabilising``,
        ``warnings`` joined by "; ", ...).

        Returns a pandas DataFrame if pandas is installed, else a dict of columns.
        """
        return _frame(
            _columns(
                self.members,
                self.verdicts(),
                self._errors(),
                Ends(
                    t_end=np.asarray(self.raw.t_end),
                    theta_c=self.theta_c(),
                    err=self.theta_error_rel(),
                    t_conv=self.convergence_time(0.01),
                    J=np.asarray(self.raw.y_end.J),
                    u_absmax=self.u_absmax,
                    x_end=np.asarray(self.raw.y_end.x),
                    t_gamma=np.asarray(self.raw.t_gamma),
                    n_steps=np.asarray(self.raw.num_steps),
                ),
            )
        )

    def result(self, i: int, name: str | None = None) -> SimulationResult:
        """Member ``i`` as a full :class:`~esorl.SimulationResult` (series, monitors, summary)."""
        loop = self._member_loop(i)
        raw = jax.tree_util.tree_map(lambda a: a[i], self.raw)
        res = SimulationResult.from_raw(
            loop,
            self.ts,
            raw,
            self.t_final,
            self.wall_s / max(1, self.size),
            self.options,
            theta_ref=self.theta_ref,
            set_box=self.set_box,
            name=name or f"member{i}",
        )
        res.meta["member"] = i
        res.meta.update({k: np.asarray(v)[i].tolist() for k, v in self.members.items()})
        return res

    _vals: dict[str, np.ndarray] = field(default_factory=dict)
    _verdicts: list[Assessment] | None = field(default=None, repr=False, compare=False)


def _as_rows(key: str, value: Any, size: int | None, B: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if size is None and arr.ndim != 1:
        raise V.fail(
            key, f"an array of shape {arr.shape}", f"one number per member ({key} is a number)"
        )
    if size is not None and (arr.ndim != 2 or arr.shape[1] != size):
        raise V.fail(key, f"an array of shape {arr.shape}", f"an array of shape (members, {size})")
    if B is not None and arr.shape[0] != B:
        raise V.fail(key, f"{arr.shape[0]} members", f"{B} members like the other keys")
    bad = ~np.isfinite(arr)
    if bad.any() and key not in ("observer.M", "nominal.Mf", "nominal.Mg"):
        i = int(np.argmax(bad.reshape(len(arr), -1).any(axis=1)))
        raise V.fail(key, f"{arr[i].tolist()} for member {i}", "finite numbers")
    return arr


def _prepare(
    exp, members: Mapping[str, Any]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Validate the member values; return (shown values, values fed to the solve)."""
    if not members:
        raise V.fail("members", dict(members), "at least one key of esorl._studies.batch.KEYS")
    V.keys("members", dict(members), list(KEYS))
    if getattr(exp, "points_schedule", None) is not None:  # one segmented solve per run (H4)
        kind = exp.points_schedule.describe()["kind"]
        raise V.fail("[learning] grid.kind", kind, "fixed data points in a batch or sweep")
    ctrl = exp.controller
    l = ctrl.learner.size
    sizes = member_sizes(exp)
    shown: dict[str, np.ndarray] = {}
    B: int | None = None
    for key, value in members.items():
        arr = _as_rows(key, value, sizes.get(key), B)
        B = arr.shape[0]
        shown[key] = arr
    assert B is not None
    if B < 1:
        raise V.fail("members", 0, "at least one member")
    vals = dict(shown)
    for key, arr in vals.items():
        if key in RULES:
            RULES[key].check_rows(key, arr)
    if "observer.L" in vals:
        for row in np.unique(vals["observer.L"], axis=0):
            if not is_hurwitz(row):
                raise V.fail("observer.L", row.tolist(), "gains that make E Hurwitz")
    if "learning.Gamma0" in vals:
        gb = vals.get("learning.gamma_bound", np.full(B, float(ctrl.learner.gains.gamma_bound)))
        check_gamma0(vals["learning.Gamma0"], gb, name="learning.Gamma0")
    if "learning.seed" in vals:
        lo, hi = exp.theta0_uniform or DEFAULT_THETA0_UNIFORM
        seeds = vals.pop("learning.seed")
        th = np.stack([np.random.default_rng(int(s)).uniform(lo, hi, size=l) for s in seeds])
        vals.setdefault("learning.theta0", th)
    if "observer.eps" in vals:
        for key in exp.eps_linked:  # smoothing widths that follow ε (not given in the file)
            vals[key] = default_sat_eps(vals["observer.eps"])
    return shown, vals


def _devices(n_dev: int | None, B: int) -> int:
    avail = len(jax.devices())
    if n_dev is None:
        n_dev = avail
    n_dev = int(V.scalar("devices", n_dev, low=1, low_open=False, integer=True))
    if n_dev > avail:
        raise V.fail(
            "devices",
            n_dev,
            f"at most {avail} (set XLA_FLAGS=--xla_force_host_platform_device_count=2 before "
            "importing jax for 2 CPU devices)",
        )
    return max(1, min(n_dev, B))


def member_sizes(exp: Any) -> dict[str, int]:
    """Length of each vector-valued member key for this experiment (scalars are not listed)."""
    n, p, l = exp.plant.n, exp.plant.p, exp.controller.learner.size
    return {
        "initial.x": n,
        "initial.z": p,
        "initial.xhat": n + 1,
        "learning.theta0": l,
        "learning.theta_c0": l,
        "observer.L": n + 1,
        "observer.M": n + 1,
    }


def simulate_batch(
    source: Any,
    members: Mapping[str, Any],
    *,
    t_final: float | None = None,
    options: SolverOptions | None = None,
    save_dt: float | None = None,
    devices: int | None = None,
    chunk: int = 1,
    set_box: Any = None,
) -> BatchResult:
    """Simulate many members of one experiment in a single compiled solve.

    Parameters
    ----------
    source : Experiment or (Plant, ControlLaw) or (Plant, ControlLaw, x0, z0, state0)
        The base closed loop; with a tuple, members must include ``initial.x`` unless x0 is given.
    members : mapping
        Keys of :data:`KEYS` (TOML names: ``"initial.x"``, ``"learning.lambda_v2"``, ...) to arrays
        whose first axis is the member (shape (B,) for scalars, (B, k) for vectors).
    t_final : float, optional
        Horizon (default the experiment's).
    options : SolverOptions, optional
        Solver options (default the experiment's).
    save_dt : float, optional
        Spacing of the saved series (overrides ``options.save_dt``); memory grows as
        members × (t_final/save_dt) × (size of the loop state).
    devices : int, optional
        Split the batch over this many JAX devices with ``shard_map`` (default: all devices;
        on a CPU that is 1 unless ``XLA_FLAGS=--xla_force_host_platform_device_count=K``).
    chunk : int
        Members solved together by one ``jax.vmap``-ed solve on a device. 1 (default): each
        device runs its members one after another (``jax.lax.map``), each with its own solver
        loop, which XLA compiles into single kernels: the fastest on a CPU (Example 1, 256
        members on 2 devices: 0.53 s, against 1.12 s vmapped; Example 2, 64 members: 1.67 s
        against 2.36 s). Larger: ``jax.lax.map`` over vmapped chunks of that size; at least the
        members per device: one vmap of them all (members advance in lockstep; for accelerators).
    set_box : array_like, optional
        The set X as (n, 2) bounds for the members' status (default the experiment's grid box;
        none for a (Plant, ControlLaw) source).

    Returns
    -------
    BatchResult
        ``.table()`` (one row per member, ``status`` column), ``.result(i)``.
    """
    su = _set_up(source, members, t_final=t_final, options=options, save_dt=save_dt,
                 devices=devices, chunk=chunk, set_box=set_box)  # fmt: skip
    B, study = su.B, su.study
    feed = member_feed(su.vals, B + (-B) % study.n_dev, study.n_dev)
    t0 = time.perf_counter()
    raw, umax = _batch_jit(study, feed)
    jax.block_until_ready((raw, umax))
    wall = time.perf_counter() - t0
    raw = jax.tree_util.tree_map(lambda a: np.asarray(a)[:B], raw)
    return BatchResult(
        members=su.shown,
        ts=su.ts,
        raw=raw,
        u_absmax=np.asarray(umax)[:B],
        t_final=su.T,
        options=study.opts,
        theta_ref=su.exp.theta_ref,
        wall_s=wall,
        loop=study.loop,
        y0=study.y0,
        n_devices=study.n_dev,
        set_box=su.box,
        _vals=su.vals,
    )


@dataclass(frozen=True)
class _SetUp:
    """What :func:`simulate_batch` and :func:`simulate_summary` both build from their arguments
    (:func:`_set_up`): the validated members, the shared :class:`Study`, the save times and X."""

    exp: Any
    shown: dict[str, np.ndarray]  # the members' values as given (the table's columns)
    vals: dict[str, np.ndarray]  # the values fed to the solve
    B: int
    T: float
    ts: np.ndarray
    box: np.ndarray | None
    study: Study


def _set_up(
    source: Any, members: Mapping[str, Any], *, t_final: float | None,
    options: SolverOptions | None, save_dt: float | None, devices: int | None, chunk: Any,
    set_box: Any, per_call: int | None = None,
) -> _SetUp:  # fmt: skip
    """Validate a batch's arguments and build what its members share. ``per_call``: at most
    this many members per compiled call (a summary's block; the devices are at most that)."""
    exp = _as_experiment(source)
    shown, vals = _prepare(exp, members)
    B = next(iter(shown.values())).shape[0]
    opts = options or exp.options
    if save_dt is not None:
        opts = replace(opts, save_dt=V.positive("save_dt", save_dt))
    T = V.positive("t_final", exp.t_final if t_final is None else t_final)
    check_horizon(T, opts)  # saved samples, fixed steps: what fits the machine
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise V.fail("chunk", chunk, "an integer >= 1 (members per vmapped solve)")
    plant = exp.plant
    if "plant.disturbance_scale" in vals:
        plant = PlantVariant.scaled(plant, 1.0)
    loop = ClosedLoop(plant, exp.controller)
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts = save_times(T, opts.save_dt)
    n_dev = _devices(devices, B if per_call is None else min(per_call, B))
    study = Study(loop=loop, y0=y0, ts=jnp.asarray(ts), t_final=jnp.asarray(T), opts=opts,
                  max_steps=step_budget(opts, T), n_dev=n_dev, chunk=int(chunk))  # fmt: skip
    return _SetUp(exp=exp, shown=shown, vals=vals, B=B, T=T, ts=ts, box=_box(exp, set_box),
                  study=study)  # fmt: skip


def _box(exp: Any, set_box: Any) -> np.ndarray | None:
    box = getattr(exp, "set_box", None) if set_box is None else set_box
    if box is None:
        return None
    n = exp.plant.n
    arr = np.asarray(box, dtype=float)
    if arr.shape != (n, 2) or not (arr[:, 0] <= arr[:, 1]).all():
        raise V.fail("set_box", arr.tolist(), f"({n}, 2) bounds [lo, hi] with lo <= hi")
    return arr


@dataclass
class _Bare:
    plant: Plant
    controller: Any
    x0: np.ndarray
    z0: Any
    state0: Any
    t_final: float = 20.0
    options: SolverOptions = field(default_factory=SolverOptions)
    theta_ref: np.ndarray | None = None
    config: dict[str, Any] = field(default_factory=dict)


def _as_experiment(source: Any):
    if hasattr(source, "plant") and hasattr(source, "controller") and hasattr(source, "config"):
        return source
    if isinstance(source, tuple) and len(source) in (2, 5):
        plant, ctrl = source[0], source[1]
        x0 = source[2] if len(source) == 5 else np.zeros(plant.n)
        z0 = source[3] if len(source) == 5 else (None if plant.p == 0 else np.zeros(plant.p))
        s0 = source[4] if len(source) == 5 else ctrl.init_state()
        return _Bare(plant, ctrl, np.asarray(x0, dtype=float), z0, s0)
    raise ConfigError(
        f"source: got {type(source).__name__}; expected an Experiment, (plant, controller) or "
        "(plant, controller, x0, z0, state0)"
    )


def memory_estimate(exp, members: int, save_dt: float, t_final: float | None = None) -> int:
    """Rough bytes of the saved series of a batch (3 buffers: two phases and their merge)."""
    T = exp.t_final if t_final is None else t_final
    l = exp.controller.learner.size
    n, p = exp.plant.n, exp.plant.p
    state = n + p + (n + 1) + 2 * l + l * l + 1
    return int(3 * members * (math.floor(T / save_dt) + 1) * state * 8)


class Ends(NamedTuple):
    """The members' end-of-run columns of a batch's table (:func:`_columns`), one row each."""

    t_end: np.ndarray
    theta_c: np.ndarray  # Θc(t_end), (B, l)
    err: np.ndarray | None  # final max|Θc - Θ*| / max|Θ*|
    t_conv: np.ndarray | None  # 1 % convergence time
    J: np.ndarray  # (B,) or (B, 2): ∫ Q + R u², ∫ Q + R û0²
    u_absmax: np.ndarray
    x_end: np.ndarray
    t_gamma: np.ndarray
    n_steps: np.ndarray


def _columns(
    members: Mapping[str, np.ndarray],
    verdicts: list[Assessment],
    errs: list[float | None],
    ends: Ends,
) -> dict[str, Any]:
    """The columns of a batch's table (:meth:`BatchResult.table`, :meth:`BatchSummary.table`).

    ``errs``: each member's max|Θc - Θ*| / max|Θ*| at its last saved time (None without Θ*),
    for ``converged`` (the run worked), ``weights_converged`` and the reference's warning.
    """
    cols: dict[str, Any] = {}
    for key, v in members.items():
        v = np.asarray(v)
        if v.ndim == 1:
            cols[key] = v
        else:
            for j in range(v.shape[1]):
                cols[f"{key}[{j}]"] = v[:, j]
    cols["status"] = [v.status for v in verdicts]
    cols["failure_kinds"] = [failure_kinds(v.failures) for v in verdicts]
    cols["converged"] = [converged(v.checks, e, v.status)
                         for v, e in zip(verdicts, errs, strict=True)]  # fmt: skip
    cols["weights_converged"] = [weights_converged(v.checks, e)
                                 for v, e in zip(verdicts, errs, strict=True)]  # fmt: skip
    cols["x_left_set_at"] = [np.nan if v.left_set_at is None else v.left_set_at for v in verdicts]
    for key in TABLE_KEYS:
        cols[key] = [v.checks.get(key) for v in verdicts]
    cols["warnings"] = ["; ".join(v.warnings) for v in verdicts]
    t_end, theta_c, err, t_conv, J, u_absmax, x_end, t_gamma, n_steps = ends
    cols["t_end"] = t_end
    for j in range(theta_c.shape[1]):
        cols[f"theta_c[{j}]"] = theta_c[:, j]
    if err is not None:
        cols["theta_err_rel"] = err
        cols["t_converged_1pct"] = t_conv
    J = np.asarray(J)  # [∫ Q + R u², ∫ Q + R û0²] (applied u, nominal part)
    if J.ndim == 2:
        cols["J"], cols["J_u0"] = J[:, 0], J[:, 1]
    else:
        cols["J"] = J
    cols["u_absmax"] = u_absmax
    cols["x_end_norm"] = np.linalg.norm(x_end, axis=1)
    cols["gamma_freeze_t"] = np.where(np.isfinite(t_gamma), t_gamma, np.nan)
    cols["n_steps"] = n_steps
    return cols


def _frame(cols: dict[str, Any]):
    try:
        import pandas as pd
    except ImportError:  # pragma: no cover - pandas is a dependency in practice
        return cols
    return pd.DataFrame(cols)


# --- summary-only batches -------------------------------------------------------------------------
class _Summary(NamedTuple):
    """What the compiled solve of :func:`simulate_summary` returns per member: no saved series but
    x(t) (kept per block, for the members that left X), only reductions of them. A NamedTuple,
    like :class:`~esorl._loops.types.RawSolution`: its tree structure survives pickling, which the
    export cache needs to keep the specialised program (an ``eqx.Module``'s does not)."""

    y_end: LoopState
    t_end: Array
    t_gamma: Array
    diverged: Array
    result_ok: Array
    num_steps: Array
    result: Array
    u_absmax: Array
    theta_v_last: Array  # the weights at the last saved time (what the status checks)
    theta_c_last: Array
    policy: tuple[Array, Array, Array, Array]  # the terms of status.policy_checks there
    left_set: Array  # x outside X at some saved time up to the stop (status.set_excursions)
    model_flag: Array  # a model check of status.trajectory_checks fails at a saved state in X
    t_conv: Array  # convergence time (1 %) as BatchResult.convergence_time; NaN without Θ*
    x: Array  # saved x(t), (T, n)
    z: Array  # saved z(t), (T, p)
    xhat: Array  # saved x̂(t), (T, n+1), for the peaking warning; (0, n+1) when it cannot fire
    innov: Array  # the innovation y - x̂_1 at the saved times (T,), for the observer's health
    xhat_ext: Array  # x̂_{n+1} at the saved times (T,)


def _one_summary(study: Study, red: Reductions, vals: Mapping[str, Array]) -> _Summary:
    raw, u_absmax = _one(study, vals)
    lp, _ = _member(study.loop, study.y0, vals)
    ts, box, ref = study.ts, red.box, red.ref
    valid = ts <= raw.t_end + 1e-12
    k = jnp.maximum(jnp.sum(valid) - 1, 0)
    c = raw.ys.ctrl
    tv, tc = c.theta_v[k], c.theta_c[k]
    finite = jnp.all(jnp.isfinite(tv)) & jnp.all(jnp.isfinite(tc))
    policy = _policy_terms(
        lp.controller.learner, jnp.where(finite, tv, 0.0), jnp.where(finite, tc, 0.0)
    )
    x, z = raw.ys.x, raw.ys.z
    if box is None:
        left = flag = jnp.asarray(False)
    else:
        left = jnp.any(outside_set(x, box, jnp) & valid)
        flag = _model_flag(lp, ts, x, z, box, valid)
    if ref is None:
        t_conv = jnp.asarray(jnp.nan)
    else:
        err = jnp.max(jnp.abs(c.theta_c - ref), axis=1)
        bad = ~(err <= red.tol * jnp.max(jnp.abs(ref))) | ~valid
        idx = jnp.arange(ts.shape[0])
        last_bad = jnp.max(jnp.where(bad, idx, -1))
        nxt = ts[jnp.minimum(last_bad + 1, ts.shape[0] - 1)]
        t_conv = jnp.where(last_bad < 0, ts[0], jnp.where(last_bad < ts.shape[0] - 1, nxt, jnp.nan))
    return _Summary(
        y_end=raw.y_end, t_end=raw.t_end, t_gamma=raw.t_gamma, diverged=raw.diverged,
        result_ok=raw.result_ok, num_steps=raw.num_steps, result=raw.result, u_absmax=u_absmax,
        theta_v_last=tv, theta_c_last=tc, policy=policy, left_set=left, model_flag=flag,
        t_conv=t_conv, x=x, z=z, xhat=c.xhat if red.keep_xhat else c.xhat[:0],
        innov=jnp.where(valid, x[:, 0] - c.xhat[:, 0], 0.0), xhat_ext=c.xhat[:, -1],
    )  # fmt: skip


def _model_flag(lp: ClosedLoop, ts: Array, x: Array, z: Array, box: Array, valid: Array) -> Array:
    """Whether :func:`esorl._loops.status.trajectory_checks` (with the saved z) finds a failure
    or a warning at some saved state inside X: g0 = 0, the plant's g of the other sign or zero,
    |f0| > M_f or |g0| > M_g, or f0, g0 not finite. Such a member is judged on its whole saved
    trajectory, which words it; the others on their first sample."""
    nom = lp.controller.learner.nominal
    _, _, g, f0, g0 = (a.reshape(-1) for a in _model_terms(lp, ts, x, z))
    bad = model_violations(g, f0, g0, nom.Mf, nom.Mg, xp=jnp)
    inside = ~outside_set(x, box, jnp)
    return jnp.any((bad[0] | bad[1] | bad[2] | bad[3]) & inside & valid)


def _summary_impl(study: Study, red: Reductions, vals: dict[str, Array]) -> Any:
    """:func:`_batch_impl` with :func:`_one_summary` per member (``red.keep_xhat``: x̂(t) kept
    too, for the peaking warning of the members that leave X)."""
    return _over_members(lambda v: _one_summary(study, red, v), vals, study.n_dev, study.chunk)


_summary_jit = eqx.filter_jit(_summary_impl)

#: The specialised summary solves of :func:`_specialised` (the last few studies), by fingerprint.
_SPECIALISED: OrderedDict[str, tuple[Callable[[dict[str, Array]], Any], tuple[Any, ...]]] = (
    OrderedDict()
)
_SPECIALISED_KEEP = 4


@eqx.filter_jit
def _grid_cached(loop: ClosedLoop) -> ClosedLoop:
    """The loop with its data grid's constants computed (one compiled program)."""
    return loop.with_grid_cache()


def grid_fixed(keys: Any) -> bool:
    """Whether members that vary ``keys`` share the data grid's constants (:class:`~esorl.
    PointData`: φ_x, f0, g0, Q at the points): every key but the nominal model's bounds."""
    return not any(str(k).startswith("nominal.") for k in keys)


#: Member keys that change what a member's verdict judges (the plant's g through ω, the nominal
#: f0, g0 and their bounds, through μ the A4 eigenvalues: R, and the ESO output bounds of the
#: peaking warning): a study that varies one judges each member with its own loop.
VERDICT_KEYS = (
    "nominal.Mf", "nominal.Mg", "nominal.sat_eps", "cost.R", "plant.disturbance_scale",
    "observer.M", "observer.eps", "observer.L",
)  # fmt: skip


def verdict_keys(keys: Any) -> list[str]:
    """The keys among ``keys`` that change a member's verdict (:data:`VERDICT_KEYS`)."""
    return [str(k) for k in keys if str(k) in VERDICT_KEYS]


def _specialised(study: Study, red: Reductions, fixed: bool) -> Callable[[dict[str, Array]], Any]:
    """:func:`_summary_impl` compiled for this study: everything but the members' values is a
    constant of the program (the loop, x(0) and the other defaults, the save times, the options),
    and, when ``fixed`` (:func:`grid_fixed`), the data grid's constants too, so XLA folds them
    into the right-hand side. Example 1 on one device: 4.1-4.4 -> 3.3-3.5 ms per member (on
    this 2-core VM's two devices only about 1.05x: two members at once run about 1.5x slower each
    than one alone). The numbers are those of the solve with the loop as an argument up to
    rounding (XLA reassociates products of constants): Θc to about 1e-14; the adaptive steps
    then differ, and J and max |u|, which integrate the ESO's peaking, to about 1e-5. One
    compile per study, found again by the study's :func:`~esorl._base.export_cache.fingerprint`
    (a loop it cannot key, e.g. a plant holding an arbitrary Python object: by the identity of
    the plant and the controller, which the entry keeps alive); the last few are kept. A keyed
    program is a :class:`~esorl._base.export_cache.CachedJit`: where the export cache is on, a
    fresh process reads its trace from disk instead of tracing it again (Example 1: 3.3 s)."""
    # the key: the loop as given (its grid constants follow from it), so a study found again
    # neither recomputes them nor hashes them
    loop = study.loop
    rest = (study.y0, study.ts, study.t_final, study.opts, study.max_steps, study.n_dev,
            study.chunk, red, fixed)  # fmt: skip
    keep: tuple[Any, ...] = ()
    try:
        key: str | None = fingerprint((loop, *rest))
    except Unkeyable:
        try:
            key = f"id:{id(loop.plant)}:{id(loop.controller)}:{fingerprint(rest)}"
            keep = (loop.plant, loop.controller)
        except Unkeyable:
            key = None
    if key is not None and key in _SPECIALISED:
        _SPECIALISED.move_to_end(key)
        return _SPECIALISED[key][0]
    const = eqx.tree_at(lambda st: st.loop, study, _grid_cached(loop)) if fixed else study

    def run(vals: dict[str, Array]) -> Any:
        return _summary_impl(const, red, vals)

    fn = CachedJit(run) if key is not None and not keep else jax.jit(run)
    if key is not None:
        _SPECIALISED[key] = (fn, keep)
        while len(_SPECIALISED) > _SPECIALISED_KEEP:
            _SPECIALISED.popitem(last=False)
    return fn


@dataclass
class BatchSummary:
    """Outcome of :func:`simulate_summary`: the per-member table and final states, no series.

    Attributes
    ----------
    frame : pandas.DataFrame
        One row per member, the columns of :meth:`BatchResult.table`.
    y_end : LoopState
        The final states (leading axis = member), as NumPy arrays.
    wall_s : float
        Wall time of all the blocks, the compile and the tables included.
    blocks : int
        Number of member blocks solved.
    block_walls : list of float
        Time from one block's result to the next (the first: from the call, compile included).
    parquet : Path or None
        Where the table was streamed, one row group per block.
    """

    frame: Any
    y_end: LoopState
    wall_s: float
    blocks: int
    block_walls: list[float]
    parquet: Any = None

    @property
    def size(self) -> int:
        return len(self.frame)

    @property
    def status(self) -> list[str]:
        return list(self.frame["status"])

    def table(self):
        """The per-member table (a pandas DataFrame)."""
        return self.frame

    def theta_c(self) -> np.ndarray:
        """Final actor weights Θc(t_end), shape (B, l)."""
        return np.asarray(self.y_end.ctrl.theta_c)


def _row(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda a: a[i], tree)


#: Members per call of :func:`esorl._loops.status.trajectory_terms` in a summary block (those
#: that left X): one compiled shape, and about 1/30 of the memory of the whole block at once.
_TRAJ_CHUNK = 32


def _summary_rows(
    s: Any,
    shown: Mapping[str, np.ndarray],
    n: int,
    judge: Judge,
    ts: np.ndarray,
    vectorised: bool = True,
    member_loops: list[ClosedLoop] | None = None,
    xhat0: np.ndarray | None = None,
) -> tuple[dict[str, Any], list[Assessment]]:
    """Verdicts and columns of one block's ``n`` members (the first ``n`` rows of ``s``).

    The members that pass every check get their verdict for the whole block at once
    (:func:`esorl._loops.status.clean_verdicts`); the others, and all of them with ``vectorised``
    false, one by one through :func:`esorl._loops.status.assess` (the same verdicts either way).
    ``member_loops``: each member's own loop, for a study that varies what the verdict judges
    (:func:`verdict_keys`): the members that are not clean are then judged with their loops, as
    :meth:`BatchResult.verdicts` does, and every member's model terms and A4 eigenvalues come
    from its loop; otherwise all are judged with ``judge.loop``. (Which members are clean does
    not depend on the loop: their model checks along the whole trajectory ran in the solve with
    each member's own loop, ``model_flag``.) ``xhat0``: each member's x̂(0) (default the
    base's), for the start-up peaking of the observer's health.
    """
    if member_loops is not None:
        # the model terms and A4 eigenvalues of each member with its own loop: one call on the
        # whole block per distinct loop (the block's compiled shape), its members' rows kept
        args = (jnp.full(s.x.shape[0], ts[0]), jnp.asarray(s.x)[:, 0, :],
                jnp.asarray(s.theta_c_last))  # fmt: skip
        groups: dict[int, list[int]] = {}
        for i in range(n):
            groups.setdefault(id(member_loops[i]), []).append(i)
        parts: list[Any] = [None] * n
        for rows in groups.values():
            terms_g, eig_g = block_terms(member_loops[rows[0]], *args)
            here = [np.asarray(a) for a in terms_g]
            eig = np.asarray(eig_g)
            for i in rows:
                parts[i] = ([a[i] for a in here], eig[i])
        terms = tuple(np.stack([p[0][j] for p in parts]) for j in range(5))
        eigs = np.stack([p[1] for p in parts])
    else:
        # the model terms at each member's first saved state and the A4 eigenvalues at its
        # final Θc, for the whole (padded) block in one call: per member two calls (1.3 ms)
        terms_b, eigs_b = block_terms(
            judge.loop, jnp.full(s.x.shape[0], ts[0]), jnp.asarray(s.x)[:, 0, :],
            jnp.asarray(s.theta_c_last),
        )  # fmt: skip
        terms = tuple(np.asarray(a)[:n] for a in terms_b)
        eigs = np.asarray(eigs_b)[:n]
    s = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], s)
    if xhat0 is None:
        xhat0 = np.broadcast_to(np.asarray(judge.y0.ctrl.xhat), (n, *np.shape(judge.y0.ctrl.xhat)))
    made: dict[tuple[int, bytes], ObserverLimits] = {}  # one per distinct loop and x̂(0)
    lims = []
    for i in range(n):
        lp = judge.loop if member_loops is None else member_loops[i]
        key = (id(lp), np.asarray(xhat0[i]).tobytes())
        if key not in made:
            made[key] = observer_limits(lp.controller.eso, judge.set_box, xhat0[i])
        lims.append(made[key])
    obs = (
        observer_quiet(ts, s.innov, s.xhat_ext, lims),
        [m.bound for m in lims],
        _innovation_tail(ts, s, n),
    )  # fmt: skip
    if vectorised:
        verdicts = clean_verdicts(
            judge.loop, ~s.diverged & s.result_ok, judge.set_box, s.x[:, 0, :], s.theta_v_last,
            s.theta_c_last, s.policy, terms, eigs, left_set=s.left_set | s.model_flag,
            observer=obs, theta_ref=judge.theta_ref,
        )  # fmt: skip
    else:
        verdicts = [None] * n
    pts = np.asarray(judge.loop.controller.learner.points)
    rest = [i for i in range(n) if verdicts[i] is None]
    traj: dict[int, tuple[np.ndarray, ...]] = {}
    left = (
        [i for i in rest if judge.set_box is not None and _whole_trajectory(s, i)]
        if vectorised and member_loops is None  # (own loops: each member's terms in assess)
        else []
    )
    for c in range(0, len(left), _TRAJ_CHUNK):
        # the model along the saved x(t), z(t) of the members judged on their whole trajectory
        # (trajectory_checks judges every saved state of theirs), _TRAJ_CHUNK members per call
        part = left[c : c + _TRAJ_CHUNK]
        padded = part + [part[-1]] * (_TRAJ_CHUNK - len(part))
        got = trajectory_terms(judge.loop, ts, s.x[padded], s.z[padded])
        for j, i in enumerate(part):
            traj[i] = tuple(a[j] for a in got)
    for i in rest:
        own = None if member_loops is None else member_loops[i]
        verdicts[i] = _summary_verdict(s, i, judge, ts, pts, terms, eigs, traj.get(i), own,
                                       lims[i])  # fmt: skip
    ref = judge.theta_ref
    errs: list[float | None] = [None] * n
    if ref is not None:
        errs = (np.abs(s.theta_c_last - ref).max(axis=1) / np.abs(ref).max()).tolist()
    done: list[Assessment] = verdicts  # type: ignore[assignment]
    tc_end = np.asarray(s.y_end.ctrl.theta_c)
    err_end = t_conv = None
    if ref is not None:
        err_end = np.abs(tc_end - ref).max(axis=1) / np.abs(ref).max()
        t_conv = np.asarray(s.t_conv, dtype=float)
    ends = Ends(
        t_end=s.t_end,
        theta_c=tc_end,
        err=err_end,
        t_conv=t_conv,
        J=np.asarray(s.y_end.J),
        u_absmax=s.u_absmax,
        x_end=np.asarray(s.y_end.x),
        t_gamma=s.t_gamma,
        n_steps=s.num_steps,
    )
    cols = _columns({k: np.asarray(v)[:n] for k, v in shown.items()}, done, errs, ends)
    return cols, done


def _summary_verdict(
    s: Any, i: int, judge: Judge, ts: np.ndarray, pts: np.ndarray, terms: tuple[Any, ...],
    eigs: np.ndarray, traj: tuple[np.ndarray, ...] | None = None, loop: ClosedLoop | None = None,
    limits: ObserverLimits | None = None,
) -> Assessment:  # fmt: skip
    """Member ``i`` of a summary block through :func:`esorl._loops.status.assess` (``traj``:
    the model terms along its saved x(t), :func:`esorl._loops.status.trajectory_terms`; None:
    computed here, when it left X; ``loop``: the member's own loop, default ``judge.loop``)."""
    loop = judge.loop if loop is None else loop
    # solver_status reads the final state only to name the diverged components
    y_i = _row(s.y_end, i) if bool(s.diverged[i]) else None
    # no saved series: solver_failure reads only the end state, the flags and diffrax's result
    raw_i = RawSolution(
        ys=None, y_end=y_i, t_end=s.t_end[i], t_gamma=s.t_gamma[i],  # type: ignore[arg-type]
        diverged=s.diverged[i], result_ok=s.result_ok[i], num_steps=s.num_steps[i],
        result=s.result[i],
    )  # fmt: skip
    t_end = float(s.t_end[i])
    solver = solver_failure(loop, raw_i, t_end, judge.t_final, judge.options)
    tv, tc = s.theta_v_last[i], s.theta_c_last[i]
    if np.isfinite(tv).all() and np.isfinite(tc).all():
        pc = policy_from_terms(pts, *(a[i] for a in s.policy))
    else:
        pc = PolicyChecks(None, None, None, None)  # as status.policy_checks
    xhat_i = None
    # without a set X only a stop's non-finite cause reads the trajectory (its last samples)
    whole = _whole_trajectory(s, i) if judge.set_box is not None else not bool(s.result_ok[i])
    if whole:
        # as the full batch judges a member: every saved state up to the stop, with z (and x̂)
        k = int((ts <= t_end + 1e-12).sum()) - 1
        t_i, x_i, z_i = ts[: k + 1], s.x[i, : k + 1], s.z[i, : k + 1]
        if s.xhat.shape[1] > 0:
            xhat_i = s.xhat[i, : k + 1]
        terms_i = None if traj is None else tuple(a[: k + 1] for a in traj)
    else:  # inside X at every saved time, the model checks passing at all of them (model_flag
        # false): the first sample says as much as all of them
        t_i, x_i, z_i = ts[:1], s.x[i, :1], None
        terms_i = tuple(a[i : i + 1] for a in terms)
    k_obs = int((ts <= t_end + 1e-12).sum())
    observer = None
    if limits is not None:
        observer = (ts[:k_obs], s.innov[i, :k_obs], s.xhat_ext[i, :k_obs], limits)
    return assess(loop, solver, t_i, x_i, judge.set_box, tv, tc, policy=pc, terms=terms_i,
                  a4_eig=eigs[i], z=z_i, xhat=xhat_i, observer=observer,
                  theta_ref=judge.theta_ref)  # fmt: skip


def _innovation_tail(ts: np.ndarray, s: Any, n: int) -> list[float | None]:
    """max |y - x̂_1| over the last 10 % of each member's saved run (``innovation_max_tail``),
    as :func:`esorl._loops.observer_health.observer_health` reads it, for the block at once."""
    k = (ts[None, :] <= np.asarray(s.t_end[:n], dtype=float)[:, None] + 1e-12).sum(axis=1)
    last = ts[np.maximum(k - 1, 0)]
    tail = (ts[None, :] >= ts[0] + (1.0 - TAIL) * (last - ts[0])[:, None]) & (
        np.arange(ts.size)[None, :] < k[:, None]
    )
    a = np.abs(np.asarray(s.innov[:n], dtype=float))
    a = np.where(np.isfinite(a), a, np.inf)
    top = np.where(tail, a, -np.inf).max(axis=1)
    return [float(v) if k_ >= 2 else None for v, k_ in zip(top, k, strict=True)]


def _whole_trajectory(s: Any, i: int) -> bool:
    """Whether summary member ``i`` is judged on its whole saved trajectory (it left X, a model
    check fails at a saved state in X, or its solver stopped): what decides its verdict is then
    not at its first sample."""
    return bool(s.left_set[i]) or bool(s.model_flag[i]) or not bool(s.result_ok[i])


def summary_block_size(members: int, block: int, n_dev: int) -> int:
    """Members per compiled call of :func:`simulate_summary`: the ``ceil(members / block)`` blocks
    made equal (a multiple of ``n_dev``), so the last one is not mostly padding (10 000 members
    in blocks of at most 1024: ten of 1000, not 240 padded members solved for nothing)."""
    k = -(-members // block)
    size = -(-members // k)
    return size + (-size) % n_dev


def simulate_summary(
    source: Any,
    members: Mapping[str, Any],
    *,
    t_final: float | None = None,
    options: SolverOptions | None = None,
    save_dt: float | None = None,
    devices: int | None = None,
    chunk: int = 1,
    block: int = 1024,
    set_box: Any = None,
    parquet: Any = None,
    progress: Callable[[int, int], None] | None = None,
    specialise: bool = True,
) -> BatchSummary:
    """:func:`simulate_batch` for large studies: the members' table and final states only.

    The members are solved ``block`` at a time (one compiled program, every block padded to the
    same size); each block's solve reduces its saved series on the device to the columns of
    :meth:`BatchResult.table` (status by the rules of a single run, :func:`esorl._loops.status.
    assess`; final Θc error, 1 % convergence time, J, max |u|, ...), so memory is bounded by the
    block, not by the number of members. A block's rows are built and written on a worker thread
    while the next block is solved; the members that pass every check get their status for the
    whole block at once (:func:`esorl._loops.status.clean_verdicts`), the others one by one. The
    model checks of a single run along the saved trajectory (control authority, f0 and g0 within
    M_f, M_g inside X) run in the solve with each member's own loop (``model_flag``); a member
    that fails one, left X or stopped is judged on its whole saved x(t), z(t), as
    :meth:`BatchResult.verdicts` judges it, and with its own loop when the study varies what the
    verdict reads (:data:`VERDICT_KEYS`).

    Parameters
    ----------
    source, members, t_final, options, save_dt, devices, chunk, set_box
        As :func:`simulate_batch`.
    block : int
        At most this many members per compiled call (memory: about ``block`` × saved x(t) + the
        summaries); the blocks are made equal (:func:`summary_block_size`).
    parquet : path, optional
        Stream the table to this Parquet file, one row group per block, as blocks finish (needs
        pyarrow: ``pip install esorl[table]``).
    progress : callable, optional
        ``progress(members_done, members_total)`` after each block.
    specialise : bool
        Compile the solve for this study, with everything the members share as constants
        (default; Example 1: 1.25x faster per member on one device, about 1.05x on this 2-core
        VM's two devices, where two members at once run slower each). The numbers then equal
        :func:`simulate_batch`'s up to rounding (Θc to about 1e-14; J and max |u|, through the
        ESO's peaking, to about 1e-5), not bit for bit. ``False``: the very program of
        :func:`simulate_batch`, with the loop as an argument (the same numbers).

    Returns
    -------
    BatchSummary
    """
    block = int(V.scalar("block", block, low=1, low_open=False, integer=True))
    su = _set_up(source, members, t_final=t_final, options=options, save_dt=save_dt,
                 devices=devices, chunk=chunk, set_box=set_box, per_call=block)  # fmt: skip
    exp, shown, vals, B, study = su.exp, su.shown, su.vals, su.B, su.study
    sink = None if parquet is None else _ParquetBlocks(parquet)
    size = summary_block_size(B, block, study.n_dev)
    judge = Judge(loop=study.loop, y0=study.y0, set_box=su.box, t_final=su.T,
                  options=study.opts, theta_ref=exp.theta_ref)  # fmt: skip
    # x̂(t) is kept only where the peaking warning can fire: some ESO output bound M_i not given
    M = np.asarray(exp.controller.eso.M, dtype=float)
    red = Reductions(
        box=None if su.box is None else jnp.asarray(su.box),
        ref=None if exp.theta_ref is None else jnp.asarray(exp.theta_ref),
        tol=0.01,
        keep_xhat=su.box is not None and ("observer.M" in vals or not np.isfinite(M).all()),
    )
    if specialise:
        solve_block = _specialised(study, red, grid_fixed(vals))
    else:

        def solve_block(feed: dict[str, Array]) -> Any:
            return _summary_jit(study, red, feed)

    def dispatch(lo: int) -> Any:
        hi = min(lo + size, B)
        return solve_block(member_feed({k: v[lo:hi] for k, v in vals.items()}, size, study.n_dev))

    import pandas as pd

    keys = verdict_keys(vals)
    rows = _Rows(B, progress)

    def finish(cur: Any, lo: int) -> tuple[int, Any, Any]:
        """Block ``lo``'s rows (and its Parquet row group), on the worker thread."""
        n = min(size, B - lo)
        part = {k: np.asarray(v)[lo : lo + n] for k, v in shown.items()}
        own = None
        if keys:  # each member judged with its own loop (the values that change a verdict)
            own, made = [], {}
            for i in range(n):
                row = tuple(np.asarray(vals[k])[lo + i].tobytes() for k in keys)
                if row not in made:
                    vi = {k: jnp.asarray(np.asarray(vals[k])[lo + i]) for k in keys}
                    made[row] = _member(study.loop, study.y0, vi)[0]
                own.append(made[row])
        xh0 = None
        if "initial.xhat" in vals:
            xh0 = np.asarray(vals["initial.xhat"])[lo : lo + n]
        cols, _ = _summary_rows(cur, part, n, judge, su.ts, member_loops=own, xhat0=xh0)
        frame = pd.DataFrame({"member": np.arange(lo, lo + n), **cols})
        if sink is not None:
            sink.write(frame)
        return n, frame, jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], cur.y_end)

    # A block's rows are built on a worker thread while the caller's thread runs the next
    # block's solve (the compiled call waits for its result, without the GIL).
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="esorl-summary-rows")
    pending = None
    walls = []
    t0 = last = time.perf_counter()
    starts = list(range(0, B, size))
    try:
        for lo in starts:
            cur = dispatch(lo)
            jax.block_until_ready(cur)
            now = time.perf_counter()
            walls.append(now - last)
            last = now
            if pending is not None:
                rows.add(*pending.result())
            pending = pool.submit(finish, cur, lo)
            del cur
        assert pending is not None
        rows.add(*pending.result())
    finally:
        pool.shutdown(wait=True)
        if sink is not None:
            sink.close()
    wall = time.perf_counter() - t0
    frame = pd.concat(rows.frames, ignore_index=True).drop(columns="member")
    y_end = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *rows.ends)
    return BatchSummary(frame, y_end, wall, len(starts), walls, parquet)


@dataclass(frozen=True)
class Judge:
    """What the verdict of a summary's member reads besides its own arrays (:func:`_summary_rows`):
    the base loop and initial state, the set X, the horizon, the solver options, Θ*."""

    loop: ClosedLoop
    y0: LoopState
    set_box: np.ndarray | None
    t_final: float
    options: SolverOptions
    theta_ref: np.ndarray | None


class _ParquetBlocks:
    """A summary's table streamed to a Parquet file, one row group per block (the file opened
    with the first block's schema); needs pyarrow (``pip install esorl[table]``)."""

    def __init__(self, path: Any) -> None:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ConfigError(
                f"parquet: got {str(path)!r}; expected pyarrow to be installed "
                "(pip install esorl[table])"
            ) from None
        self.path, self._pa, self._pq = path, pa, pq
        self._writer: Any = None

    def write(self, frame: Any) -> None:
        tab = self._pa.Table.from_pandas(frame, preserve_index=False)
        if self._writer is None:
            self._writer = self._pq.ParquetWriter(str(self.path), tab.schema)
        self._writer.write_table(tab.cast(self._writer.schema))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


class _Rows:
    """The blocks' tables and final states as they finish, in order, with the progress call."""

    def __init__(self, total: int, progress: Callable[[int, int], None] | None) -> None:
        self.total, self.progress = total, progress
        self.frames: list[Any] = []
        self.ends: list[Any] = []
        self.done = 0

    def add(self, n: int, frame: Any, end: Any) -> None:
        self.frames.append(frame)
        self.ends.append(end)
        self.done += n
        if self.progress is not None:
            self.progress(self.done, self.total)
