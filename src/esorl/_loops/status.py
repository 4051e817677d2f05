"""The status of a run: did the solve finish, did the state stay in X, does the learned policy work.

One function, :func:`assess`, judges every run, single (:class:`~esorl.SimulationResult`, the
sampled loop) or a member of a batch (:class:`~esorl._studies.batch.BatchResult`), from the same
inputs: the solver's own status (:func:`solver_status`), the saved state x(t) against the set X, and
the weights at the last saved time. A summary batch
(:func:`~esorl._studies.batch.simulate_summary`) decides the members of a block that pass every
check at once (:func:`clean_verdicts`: the same verdicts, over the member axis) and calls
:func:`assess` for the others.

The outcome is data: a tuple of :class:`~esorl._loops.verdicts.Failure` records (their
:class:`~esorl._loops.verdicts.Kind`, time and value; ``summary.json``'s ``failures``), and the
status their words (:func:`~esorl._loops.verdicts.status_text`), made only for output. Each rule
is one function of :mod:`esorl._loops.verdicts` on NumPy or jax.numpy arrays, which every path
calls (this module, :func:`clean_verdicts`, the reductions inside a summary batch's solve).

Failures (each one makes the status say so; ``"ok"`` only when none holds, and ``esorl run`` then
exits 1):

- the solve diverged or stopped early (:func:`solver_status`; the cause diffrax reports);
- the state left X and did not come back (:func:`set_excursions`): it is outside X at some saved
  time of the last :data:`TAIL` (10 %) of the run, or at the end;
- the observer lost track (:mod:`esorl._loops.observer_health`): the innovation y - x̂_1 above
  the bound of the ESO theory, or x̂_{n+1} beyond 2 M_{n+1}, over the last 10 % of the run
  (docs/observer-health.md); a sampled run whose plant solver stopped after x left X names the
  excursion first;
- the loop rings (:func:`esorl._loops.observer_health.ringing`): x̂_{n+1}, and with it u's
  cancellation term, changes faster on the mean over the last 10 % than any total uncertainty
  within M_{n+1} can make it (2 l_{n+1} ‖f‖_1 M_{n+1}/ε, plus the noise's share);
- the learned policy does not stabilise the nominal model (:func:`policy_checks`): the nominal
  closed loop under û0(·, Θc) (eq. (23), (26)) linearised at x = 0 is not Hurwitz;
- no control authority (:func:`trajectory_checks`): at a saved time with x in X the plant's
  g(x, z, ω(t), t) is zero or of the other sign than the nominal g0(x) (then |g - g0| >= |g0|
  there and A3, eq. (29), fails: u acts not at all or the wrong way), or g0(x) = 0 (the nominal
  model has none);
- A4 (eq. (30)) is zero (:func:`a4_failure`): Σ μ_i μ_iᵀ over the data points is singular to
  rounding at the final weights (fewer data points than weights, or a basis whose gradients do
  not span R^l there), so some direction of Θ is never excited and not learned.

A stop of the solver is named with its cause (:func:`nonfinite_cause`): when ω(t), the plant's f
or g, or the nominal f0, g0 is NaN or infinite at the state where the solve stopped, the status
says which one and at what t.

Warnings (``warnings``; the status stays ``"ok"``): an excursion out of X after which the state is
back inside for the last 10 % of the run and at the end (the ESO's peaking, eq. (28), can push x out
for a moment at the start); the ESO's peaking not cut by an output bound M (observer M not
given, and the estimation error x_i - x̂_i larger than X itself, with the peaks of |x| and |u|);
f0 or g0 beyond its bound M_f, M_g (or not finite) at a state inside X, so the nominal model
used is the saturated M_f s(f0/M_f) there (Remark 1, against Remark 8's M_f >= sup_X |f0|);
V̂ = Θcᵀφ not positive on the data points; the observer's innovation above its bound after the
start-up peaking but not over the last 10 %; with a reference Θ*, a final max|Θc - Θ*| above
1 % of max|Θ*| (:func:`reference_warning`).

``converged`` (:func:`converged`) means the run worked: the status is ``"ok"`` and the weights
converged (:func:`weights_converged`, the learning's own verdict), which needs both checks of
the learned policy (V̂ > 0 on the data points but the origin, Hurwitz nominal closed loop) and,
with a reference Θ*, max|Θc - Θ*| <= 1 % of max|Θ*|; without one, a grid Bellman-error RMS
(eq. (49)) <= 1 % of the RMS of Q(x^i) over the data points (the Bellman error relative to the
running cost it balances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._base.options import SolverOptions
from esorl._base.runtime import device_array
from esorl._core.learning import Learner
from esorl._loops.interface import AbstractLoop
from esorl._loops.observer_health import observer_health, observer_limits
from esorl._loops.types import SOLVER_RESULTS, RawSolution, watched, watched_names
from esorl._loops.verdicts import (
    A4_REL_TOL,
    PLANT_STOPS,
    TAIL,
    Failure,
    Kind,
    a4_zero,
    kind_of_text,
    model_violations,
    outside_set,
    set_violation,
    status_text,
)

#: Relative tolerance of ``converged``: on the weights (of max|Θ*|) or on the Bellman error.
CONVERGED_REL_TOL = 0.01

#: The keys :func:`assess` adds to a summary (besides ``status``, ``warnings``, ``converged``).
CHECK_KEYS = (
    "x_returned_to_set",
    "x_left_set_final_at",
    "v_positive_on_grid",
    "v_min_on_grid",
    "policy_max_real_eig",
    "policy_stabilising",
    "bellman_rms_rel_final",
    "innovation_bound",
    "innovation_max_tail",
)

#: The check keys a batch's table shows as columns (:func:`esorl._studies.batch._columns`).
TABLE_KEYS = (
    "x_returned_to_set", "policy_stabilising", "policy_max_real_eig", "v_positive_on_grid",
    "v_min_on_grid",
)  # fmt: skip

_ROOT_FIND = "the root find locating the {event} did not converge (diffrax: {name})"
_CAUSES = {
    "max_steps_reached": "the step budget max_steps = {max_steps} was used up ({steps} steps)",
    "dt_min_reached": "the step size fell below the step controller's minimum",
    "max_steps_rejected": "the step controller rejected too many steps",
    "nonlinear_max_steps_reached": _ROOT_FIND,
    "nonlinear_divergence": _ROOT_FIND,
    "nonfinite": "the solve produced non-finite values (NaN or inf)",
}


def _float(v: Any) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def solver_failure(
    loop: AbstractLoop, raw: RawSolution, t_end: float, t_final: float, opts: SolverOptions
) -> Failure | None:
    """None (the solve finished), or the failure ``"diverged at t = … s: x1 = …"`` or
    ``"solver stopped at t = … s …: cause"``.

    The cause of a stop is diffrax's ``sol.result`` (:attr:`RawSolution.result`), in words.
    """
    plant = loop.plant
    l = loop.controller.learner.size
    if bool(raw.diverged):
        flat = np.concatenate([np.asarray(a, dtype=float).reshape(-1) for a in watched(raw.y_end)])
        names = watched_names(plant.n, plant.p, l)
        lim = opts.divergence_bound * (1 - 1e-7)
        bad = [i for i, v in enumerate(flat) if not abs(v) < lim]
        shown = ", ".join(f"{names[i]} = {flat[i]:.3g}" for i in bad[:4])
        more = f" (+{len(bad) - 4} more)" if len(bad) > 4 else ""
        head = f"diverged at t = {t_end:.4g} s"
        tail = (
            f"{shown}{more} (|value| > divergence_bound = {opts.divergence_bound:g} or not finite)"
        )
        value = _float(flat[bad[0]]) if bad else None
        data = {"state": names[bad[0]]} if bad else {}
        return Failure(Kind.DIVERGED, f"{head}: {tail}", t_end, value, data, (head, tail))
    if bool(raw.result_ok):
        return None
    code = int(raw.result)
    name = SOLVER_RESULTS[code] if code < len(SOLVER_RESULTS) else "unnamed result"
    event = (
        "Γ-freeze event (‖Γ‖ = ς1, eq. (16))"
        if opts.gamma_switch != "indicator" and not math.isfinite(float(raw.t_gamma))
        else "divergence event"
    )
    cause = _CAUSES.get(name, "diffrax: {name}").format(
        name=name, event=event, max_steps=opts.max_steps, steps=int(raw.num_steps)
    )
    head = f"solver stopped at t = {t_end:.4g} s before t_final = {t_final:g} s"
    return Failure(
        Kind.SOLVER_STOPPED, f"{head}: {cause}", t_end, None, {"result": name}, (head, cause)
    )


def solver_status(
    loop: AbstractLoop, raw: RawSolution, t_end: float, t_final: float, opts: SolverOptions
) -> str:
    """``"ok"`` or the words of :func:`solver_failure`."""
    f = solver_failure(loop, raw, t_end, t_final, opts)
    return "ok" if f is None else f.text


#: ‖x‖ at the end of a stopped run above GROWTH · max(1, ‖x(0)‖): the state grew without bound.
GROWTH = 100.0


def growth_failure(t: np.ndarray, x: np.ndarray) -> Failure | None:
    """``"x grew without bound: ‖x‖ = 481 at t = 3.1 s (0.5 at t = 0)"``, when ‖x‖ at the last
    saved time exceeds :data:`GROWTH` max(1, ‖x(0)‖) (or is not finite): a sampled run whose
    plant solver then stopped ran away first (without a set X to say it left)."""
    n0 = float(np.linalg.norm(x[0]))
    n1 = float(np.linalg.norm(x[-1]))
    if n1 <= GROWTH * max(1.0, n0):
        return None
    text = (
        f"x grew without bound: ‖x‖ = {n1:.3g} at t = {t[-1]:.4g} s ({n0:.3g} at t = {t[0]:.4g} s)"
    )
    return Failure(Kind.GREW, text, float(t[-1]), _float(n1), {"x0_norm": n0})


def as_failure(solver: str | Failure | None) -> Failure | None:
    """A solver's outcome as a :class:`Failure` (a status text: of the kind it starts with)."""
    if solver is None or isinstance(solver, Failure):
        return solver
    if solver == "ok":
        return None
    kind = kind_of_text(solver)
    k = next((m for m in Kind if m.value == kind), Kind.SOLVER_STOPPED)
    head, sep, tail = solver.partition(": ")
    return Failure(k, solver, None, None, {}, (head, tail) if sep else ())


# --- non-finite values of the model ----------------------------------------------------------
@cached_jit  # filter_jit, its trace kept by the export cache
def _model_terms(
    loop: AbstractLoop, t: Array | np.ndarray, x: Array | np.ndarray, z: Array | np.ndarray
) -> tuple[Array, Array, Array, Array, Array]:
    """ω(t), f, g (the plant's, at (x, z, ω(t), t)) and the unsaturated f0(x), g0(x) per sample."""
    plant = loop.plant
    nom = loop.controller.learner.nominal

    def one(ti: Array, xi: Array, zi: Array) -> tuple[Array, ...]:
        w = plant.disturbance(ti)
        return w, plant.f(xi, zi, w, ti), plant.g(xi, zi, w, ti), nom.f0_raw(xi), nom.g0_raw(xi)

    return jax.vmap(one)(jnp.asarray(t), jnp.asarray(x), jnp.asarray(z))  # type: ignore[return-value]


_TERM_NAMES = ("the disturbance ω(t)", "the plant's f", "the plant's g", "the nominal f0",
               "the nominal g0")  # fmt: skip


def nonfinite_cause(loop: AbstractLoop, t_stop: float, x: Any, z: Any, window: float) -> str | None:
    """Which of ω, f, g, f0, g0 is NaN or infinite where a solve stopped, and from what t.

    The terms are evaluated at the state ``(x, z)`` of the stop, at t = ``t_stop`` and at times
    after it up to ``t_stop + window`` (the step the solver could not take), the first
    non-finite one named: ``"the disturbance ω(t) is not finite from t = 0.3 s (ω = nan)"``.
    None when all are finite there.
    """
    x = np.asarray(x, dtype=float).reshape(-1)
    z = np.asarray(z, dtype=float).reshape(-1)
    if not (np.isfinite(x).all() and np.isfinite(z).all()):
        return None  # the state itself is not finite: the divergence status says so
    scale = max(abs(t_stop), 1.0)
    offsets = np.concatenate([[0.0], scale * np.logspace(-15, -3, 13), np.linspace(0, 1, 65)[1:]])
    ts = t_stop + np.unique(np.concatenate([offsets[:14], window * offsets[14:]]))
    k = ts.size
    terms = _model_terms(
        loop, jnp.asarray(ts), jnp.asarray(np.tile(x, (k, 1))), jnp.asarray(np.tile(z, (k, 1)))
    )
    vals = np.stack([np.asarray(a, dtype=float).reshape(k) for a in terms])  # (5, k)
    bad = ~np.isfinite(vals)
    if not bad.any():
        return None
    first = int(np.argmax(bad.any(axis=0)))
    which = int(np.argmax(bad[:, first]))
    short = ("ω", "f", "g", "f0", "g0")[which]
    at = "" if which == 0 else f" at x = [{', '.join(f'{a:.3g}' for a in x)}]"
    return (
        f"{_TERM_NAMES[which]} is not finite from t = {ts[first]:.6g} s{at} "
        f"({short} = {vals[which, first]:g})"
    )


@dataclass(frozen=True)
class TrajectoryChecks:
    """The model along the saved trajectory: control authority and the bounds M_f, M_g."""

    failures: list[Failure]
    warnings: list[str]


def _vec(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(a).reshape(-1)) + "]"


def trajectory_checks(
    loop: AbstractLoop,
    t: np.ndarray,
    x: np.ndarray,
    z: np.ndarray | None,
    box: np.ndarray,
    *,
    plant_g: bool = True,
    terms: tuple[Any, ...] | None = None,
) -> TrajectoryChecks:
    """Control authority and the saturation of f0, g0 at the saved states inside X.

    Failure when, at a saved (t, x, z) with x in X, g(x, z, ω(t), t) · g0(x) <= 0 (the plant's
    control gain is zero or of the other sign than the nominal one: |g - g0| >= |g0|, so A3,
    eq. (29), fails there) or g0(x) = 0. Warning when |f0(x)| > M_f or |g0(x)| > M_g there, or
    either is not finite: the model is then the saturated M s(f0/M) (Remark 1). Without ``z``
    (``plant_g`` false) the plant's g is not judged, only g0. ``terms``: ω, f, g, f0, g0 at these
    samples (:func:`block_terms`), when a batch computed them for all its members at once.
    """
    if z is None:
        z = np.zeros((t.size, loop.plant.p))
    nom = loop.controller.learner.nominal
    inside = ~outside_set(x, box)
    if not inside.any():
        return TrajectoryChecks([], [])
    # evaluated at every saved time (one compiled shape, see compile_checks), judged inside X
    if terms is None:
        terms = _model_terms(loop, t, x, np.asarray(z, dtype=float))  # NumPy: no eager copy
    _, _, g_all, f0_all, g0_all = (np.asarray(a, dtype=float).reshape(-1) for a in terms)
    ti, xi = t[inside], x[inside]
    g, f0, g0 = g_all[inside], f0_all[inside], g0_all[inside]
    failures: list[Failure] = []
    warnings: list[str] = []
    Mf, Mg = float(nom.Mf), float(nom.Mg)
    with np.errstate(invalid="ignore"):
        zero_g0, wrong, over_f0, over_g0 = model_violations(g, f0, g0, Mf, Mg)
    wrong = wrong & plant_g
    if zero_g0.any():
        k = int(np.argmax(zero_g0))
        text = (
            f"no control authority: the nominal g0 = 0 at t = {ti[k]:.4g} s, x = {_vec(xi[k])} "
            "(x in X; u = û0 - x̄_{n+1}/g0 of eq. (27) divides by it)"
        )
        failures.append(
            Failure(Kind.NO_CONTROL_AUTHORITY, text, float(ti[k]), 0.0,
                    {"quantity": "g0", "x": xi[k].tolist()})
        )  # fmt: skip
    elif wrong.any():
        k = int(np.argmax(wrong))
        how = "zero" if g[k] == 0.0 else "of the other sign"
        text = (
            f"no control authority: the plant's g = {g[k]:.3g} ({how}) while g0 = {g0[k]:.3g} "
            f"at t = {ti[k]:.4g} s, x = {_vec(xi[k])} (x in X): u acts "
            f"{'not at all' if g[k] == 0.0 else 'the wrong way'}: |g - g0| >= |g0| there, so "
            "A3 (eq. (29), k_g < 1) fails"
        )
        failures.append(
            Failure(Kind.NO_CONTROL_AUTHORITY, text, float(ti[k]), float(g[k]),
                    {"quantity": "g", "g0": float(g0[k]), "x": xi[k].tolist()})
        )  # fmt: skip
    for name, val, bound, over in (("f0", f0, Mf, over_f0), ("g0", g0, Mg, over_g0)):
        if over.any():
            k = int(np.argmax(np.where(np.isfinite(val), np.abs(val), np.inf)))
            m = f"M_{name[0]} = {bound:g}"
            warnings.append(
                f"{name} beyond its bound inside X: |{name}| = {abs(val[k]):.3g} at t = "
                f"{ti[k]:.4g} s, x = {_vec(xi[k])} > {m} ({int(over.sum())} of {over.size} "
                f"saved states in X): the model used there is the saturated "
                f"{m.split(' ')[0]} s({name}/{m.split(' ')[0]}) (Remark 1); Remark 8 asks "
                f"{m.split(' ')[0]} >= sup_X |{name}|"
            )
    return TrajectoryChecks(failures, warnings)


def peaking_warning(
    loop: AbstractLoop, t: np.ndarray, x: np.ndarray, xhat: np.ndarray, u: np.ndarray | None,
    box: np.ndarray,
) -> str | None:  # fmt: skip
    """The ESO's peaking reached the plant: no output bound M_i (eq. (28)) on a component whose
    estimation error max|x_i - x̂_i| exceeds sup_X |x_i|, while x left X. With the peaks."""
    M = np.asarray(loop.controller.eso.M, dtype=float).reshape(-1)[: x.shape[1]]
    sup = np.abs(box).max(axis=1)
    err = np.abs(x - xhat[:, : x.shape[1]])
    worst = np.where(np.isfinite(err), err, 0.0).max(axis=0)
    peaked = ~np.isfinite(M) & (worst > sup)
    if not peaked.any():
        return None
    i = int(np.argmax(np.where(peaked, worst / sup, -np.inf)))
    k = int(np.argmax(err[:, i]))
    ax = np.abs(x).max(axis=1)
    kx = int(np.argmax(ax))
    shown = (
        f"max|x_{i + 1} - x̂_{i + 1}| = {worst[i]:.3g} at t = {t[k]:.4g} s (sup_X |x_{i + 1}| = "
        f"{sup[i]:g}), max|x| = {ax[kx]:.3g} at t = {t[kx]:.4g} s"
    )
    if u is not None and np.size(u):
        au = np.abs(np.asarray(u, dtype=float).reshape(-1))
        ku = int(np.argmax(au))
        shown += f", max|u| = {au[ku]:.3g} at t = {t[ku]:.4g} s"
    return (
        f"the ESO's peaking reaches the plant: {shown}; the observer output is not saturated "
        f"(observer M not given for x_{i + 1}; eq. (28) bounds x̄ by M)"
    )


# --- the set X --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Excursion:
    """Saved samples ``start..stop-1`` outside X; ``worst``: the sample, component most outside."""

    start: int
    stop: int
    worst: tuple[int, int]


@dataclass(frozen=True)
class SetExcursions:
    """The excursions of x(t) out of the box X = Π [lo_j, hi_j], judged on the saved samples."""

    t: np.ndarray
    x: np.ndarray
    excursions: tuple[Excursion, ...]
    back: bool  # inside X over the last TAIL of the run and at the end

    @property
    def first_exit_t(self) -> float | None:
        """The first saved time at which x is outside X (``x_left_set_at``), or None."""
        return float(self.t[self.excursions[0].start]) if self.excursions else None

    @property
    def final_exit_t(self) -> float | None:
        """Start of the final excursion when the state did not come back, else None."""
        return None if self.back else float(self.t[self.excursions[-1].start])

    def _worst(self, k: int, box: np.ndarray) -> int:
        return int(np.argmax(set_violation(self.x[k], box)))

    def _at(self, k: int, box: np.ndarray) -> str:
        j = self._worst(k, box)
        return f"x{j + 1} = {self.x[k, j]:.3g}"

    def failure_record(self, box: np.ndarray) -> Failure | None:
        """The failure ``"left X at t = 7.76 s: x4 = 1.02 …"`` when the state did not come
        back (``t``: when it left, ``value``: the component most outside then)."""
        if self.back:
            return None
        e = self.excursions[-1]
        k_end = self.t.size - 1
        where = (
            f"still outside at t = {self.t[k_end]:.4g} s: {self._at(k_end, box)}"
            if e.stop == self.t.size
            else f"outside X during the last {TAIL:.0%} of the run"
        )
        text = f"left X at t = {self.t[e.start]:.4g} s: {self._at(e.start, box)} ({where})"
        j = self._worst(e.start, box)
        je = self._worst(k_end, box)
        data = {"state": f"x{j + 1}", "t_last": float(self.t[k_end]),
                "x_last": _float(self.x[k_end, je]), "state_last": f"x{je + 1}"}  # fmt: skip
        return Failure(Kind.LEFT_X, text, float(self.t[e.start]), _float(self.x[e.start, j]), data)

    def failure(self, box: np.ndarray) -> str | None:
        """The words of :meth:`failure_record`, or None."""
        f = self.failure_record(box)
        return None if f is None else f.text

    def warning(self) -> str | None:
        """The excursions the state came back from, with their times and worst values."""
        done = self.excursions if self.back else self.excursions[:-1]
        if not done:
            return None
        parts = []
        for e in done[:3]:
            k, j = e.worst
            back_t = self.t[e.stop]
            parts.append(
                f"t = {self.t[e.start]:.4g}-{back_t:.4g} s (x{j + 1} = {self.x[k, j]:.3g} "
                f"at t = {self.t[k]:.4g} s)"
            )
        more = f" (+{len(done) - 3} more)" if len(done) > 3 else ""
        return (
            f"x left X and came back: {', '.join(parts)}{more}; inside X over the last "
            f"{TAIL:.0%} of the run"
            if self.back
            else f"x left X and came back before its final excursion: {', '.join(parts)}{more}"
        )


def set_excursions(t: np.ndarray, x: np.ndarray, box: Any) -> SetExcursions:
    """The excursions of the saved x(t) out of ``box`` ((n, 2) bounds) and whether x came back.

    "Came back" means: inside X at every saved time of the last :data:`TAIL` of the run
    (t >= t0 + 0.9 (t_end - t0)) and at the end.
    """
    b = np.asarray(box, dtype=float)
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    viol = set_violation(x, b)  # > 0 outside, (T, n)
    out = outside_set(x, b)
    viol = np.where(np.isfinite(viol), viol, np.inf)
    edges = np.diff(np.concatenate([[0], out.astype(np.int8), [0]]))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    excursions = []
    for s, e in zip(starts, stops, strict=True):
        k, j = np.unravel_index(int(np.argmax(viol[s:e])), viol[s:e].shape)
        excursions.append(Excursion(int(s), int(e), (int(s + k), int(j))))
    tail = t >= t[0] + (1.0 - TAIL) * (t[-1] - t[0]) if t.size else np.zeros(0, bool)
    back = not (out[tail].any() or (out.size > 0 and out[-1]))
    return SetExcursions(t, x, tuple(excursions), back)


# --- the learned policy ---------------------------------------------------------------------------
def _closed_loop_field(learner: Learner, x: Array, theta_c: Array) -> Array:
    """A x + B (f0(x) + g0(x) û0(x, Θc)), the nominal closed loop of eq. (23) under eq. (26).

    f0 unsaturated: the smooth saturation of Remark 1 is the identity where |f0| < M_f (so near
    x = 0), and JAX differentiates s(ν) = sign(ν)|ν| to 0 at exactly ν = 0.
    """
    nom = learner.nominal
    last = nom.f0_raw(x) + nom.g0(x) * learner.policy(x, theta_c)
    return jnp.concatenate([x[1:], jnp.reshape(last, (1,))])


@cached_jit  # filter_jit, its trace kept by the export cache
def _policy_terms(
    learner: Learner, theta_v: Array, theta_c: Array
) -> tuple[Array, Array, Array, Array]:
    """V̂ at the data points, ∂/∂x of the nominal closed loop at 0, the grid Bellman RMS, rms Q."""
    pts = learner.points
    v = jax.vmap(learner.basis.phi)(pts) @ theta_c
    a_cl = jax.jacfwd(lambda x: _closed_loop_field(learner, x, theta_c))(jnp.zeros(pts.shape[1]))
    q = jax.vmap(learner.cost.Q)(pts)
    return v, a_cl, learner.grid_bellman_rms(theta_v, theta_c), jnp.sqrt(jnp.mean(q * q))


def compile_checks(
    learner: Learner, loop: AbstractLoop | None = None, ts: np.ndarray | None = None
) -> None:
    """Compile the functions of :func:`policy_checks` and :func:`a4_failure` for ``learner``
    ahead of their call (into JAX's cache), and with ``loop`` and the save times ``ts`` that of
    :func:`trajectory_checks`: :func:`esorl.simulate` does it while XLA compiles the solve on
    another thread."""
    w = device_array(np.zeros(learner.size))
    _policy_terms.lower(learner, w, w).compile()  # type: ignore[attr-defined]
    _mu_eigenvalues.lower(learner, w).compile()  # type: ignore[attr-defined]
    if loop is not None and ts is not None:
        k = len(ts)
        x, z = device_array(np.zeros((k, loop.plant.n))), device_array(np.zeros((k, loop.plant.p)))
        _model_terms.lower(loop, device_array(ts, float), x, z).compile()  # type: ignore[attr-defined]


@dataclass(frozen=True)
class PolicyChecks:
    """The learned V̂ = Θcᵀφ and policy û0(·, Θc) at the end of a run (None: not computable)."""

    v_min: float | None  # min of V̂ over the data points but the origin
    v_argmin: list[float] | None
    max_real_eig: float | None  # of the linearised nominal closed loop at x = 0
    bellman_rms_rel: float | None  # grid Bellman RMS / rms of Q over the data points

    @property
    def v_positive(self) -> bool | None:
        return None if self.v_min is None else self.v_min > 0.0

    @property
    def stabilising(self) -> bool | None:
        return None if self.max_real_eig is None else self.max_real_eig < 0.0


def policy_checks(learner: Learner, theta_v: Any, theta_c: Any) -> PolicyChecks:
    """(a) V̂ = Θcᵀφ > 0 on the data points but the origin; (b) the nominal closed loop
    A_cl = ∂/∂x [A x + B (f0 + g0 û0(x, Θc))] at x = 0 (``jax.jacfwd``) Hurwitz; and the grid
    Bellman RMS relative to the RMS of Q(x^i)."""
    tv = np.asarray(theta_v, dtype=float)
    tc = np.asarray(theta_c, dtype=float)
    if not (np.isfinite(tv).all() and np.isfinite(tc).all()):
        return PolicyChecks(None, None, None, None)
    terms = _policy_terms(learner, device_array(tv), device_array(tc))
    return policy_from_terms(np.asarray(learner.points), *(np.asarray(a) for a in terms))


def _away(pts: np.ndarray) -> np.ndarray:
    """The data points other than the origin (V̂ is judged there)."""
    scale = max(float(np.abs(pts).max()), 1e-300)
    return np.linalg.norm(pts, axis=1) > 1e-12 * scale


def policy_from_terms(
    pts: np.ndarray, v: np.ndarray, a_cl: np.ndarray, rms: Any, q: Any
) -> PolicyChecks:
    """:class:`PolicyChecks` from the terms of :func:`policy_checks` (V̂ at the data points
    ``pts``, A_cl, the grid Bellman RMS, rms Q), computed elsewhere (a batch computes them inside
    its compiled solve, for finite weights)."""
    away = _away(pts)
    v_min = v_arg = None
    if away.any() and np.isfinite(v[away]).all():
        i = int(np.argmin(np.where(away, v, np.inf)))
        v_min, v_arg = float(v[i]), pts[i].tolist()
    eig = None
    if np.isfinite(a_cl).all():
        eig = float(np.linalg.eigvals(a_cl).real.max())
    rel = _float(rms / q) if q > 0 else _float(rms)
    return PolicyChecks(v_min, v_arg, eig, rel)


@cached_jit  # filter_jit, its trace kept by the export cache
def _mu_eigenvalues(learner: Learner, theta_c: Array | np.ndarray) -> Array:
    """The eigenvalues of Σ μ_i μ_iᵀ over the data points at Θc (A4 of eq. (30) without the
    ρ_i > 0, which do not change its rank)."""
    l = learner.size
    mu = learner.grid_terms(jnp.zeros(l), jnp.asarray(theta_c), jnp.zeros((l, l))).mu
    S = mu.T @ mu
    return jnp.linalg.eigvalsh(0.5 * (S + S.T))


@eqx.filter_jit
def block_terms(loop: AbstractLoop, t: Array, x: Array, theta_c: Array) -> tuple[Any, Array]:
    """For B members at once: :func:`_model_terms` at one saved sample each (``t`` (B,), ``x``
    (B, n), z = 0) and the A4 eigenvalues of :func:`_mu_eigenvalues` at each one's Θc (B, l)
    (non-finite weights replaced by 0: :func:`a4_failure` does not judge them). One call per block
    of a batch instead of two compiled calls per member."""
    z = jnp.zeros((t.shape[0], loop.plant.p))
    ok = jnp.all(jnp.isfinite(theta_c), axis=1, keepdims=True)
    tc = jnp.where(ok, theta_c, 0.0)
    eig = jax.vmap(lambda c: _mu_eigenvalues(loop.controller.learner, c))(tc)
    return _model_terms(loop, t, x, z), eig


def trajectory_terms(loop: AbstractLoop, t: Any, x: Any, z: Any = None) -> tuple[np.ndarray, ...]:
    """:func:`_model_terms` at every saved sample of B members at once (``t`` (T,), ``x``
    (B, T, n), ``z`` (B, T, p), default 0): ω, f, g, f0, g0, each (B, T, ...). One compiled call
    for a block's members judged on every saved state (:func:`trajectory_checks`), instead of
    one per member (``terms[j][i, :k]`` for member ``i``'s first ``k`` samples)."""
    x = np.asarray(x, dtype=float)
    B, T = x.shape[0], x.shape[1]
    tt = np.broadcast_to(np.asarray(t, dtype=float), (B, T)).reshape(-1)
    p = loop.plant.p
    z = np.zeros((B * T, p)) if z is None else np.asarray(z, dtype=float).reshape(B * T, p)
    out = _model_terms(loop, tt, x.reshape(B * T, -1), z)
    return tuple(np.asarray(a).reshape((B, T) + np.shape(a)[1:]) for a in out)


def a4_failure(learner: Learner, theta_c: Any, eig: Any = None) -> Failure | None:
    """A4 (eq. (30)) is zero at Θc: λmin(Σ μ_i μ_iᵀ) <= :data:`A4_REL_TOL` · λmax (or λmax = 0).

    Then Σ μ_i μ_iᵀ/ρ_i is singular too: fewer data points than weights (rank <= N < l), or a
    basis whose gradients along the nominal closed loop do not span R^l at the data points. Some
    direction of Θ is never excited (eq. (15)) and is not learned. ``eig``: those eigenvalues, when
    already computed (:func:`block_terms`).
    """
    tc = np.asarray(theta_c, dtype=float)
    if not np.isfinite(tc).all():
        return None
    eig = np.asarray(_mu_eigenvalues(learner, tc) if eig is None else eig)
    if not bool(a4_zero(eig)):
        return None
    lo, hi = float(eig[0]), float(eig[-1])
    n_pts, l = int(learner.points.shape[0]), int(learner.size)
    why = (
        f"N = {n_pts} data point{'s' if n_pts != 1 else ''} for l = {l} weights, rank <= N < l"
        if n_pts < l
        else f"N = {n_pts} data points, l = {l} weights"
    )
    text = (
        f"A4 fails (eq. (30)): λmin(Σ μ_i μ_iᵀ) = {lo:.3g} <= {A4_REL_TOL:g} · λmax = {hi:.3g} at "
        f"the final weights ({why}): some direction of Θ is not excited and not learned"
    )
    return Failure(Kind.A4_FAILS, text, None, lo, {"lambda_max": hi, "points": n_pts, "l": l})


# --- the verdict ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Assessment:
    """The status of a run, its warnings and the check fields of its summary (``CHECK_KEYS``).

    ``failures``: the failures as data (:class:`~esorl._loops.verdicts.Failure`); ``status`` is
    their words (``"ok"`` for none, :func:`~esorl._loops.verdicts.status_text`).
    """

    status: str
    warnings: list[str] = field(default_factory=list)
    checks: dict[str, Any] = field(default_factory=dict)
    left_set_at: float | None = None  # first time x left X (None: never, or no set)
    failures: tuple[Failure, ...] = ()

    @classmethod
    def of(
        cls, failures: list[Failure], warnings: list[str], checks: dict[str, Any],
        left_set_at: float | None = None,
    ) -> Assessment:  # fmt: skip
        """The assessment of these failures (the status made from them)."""
        return cls(status_text(failures), warnings, checks, left_set_at, tuple(failures))


def assess(
    loop: AbstractLoop,
    solver: str | Failure | None,
    t: np.ndarray,
    x: np.ndarray,
    set_box: Any,
    theta_v: Any,
    theta_c: Any,
    policy: PolicyChecks | None = None,
    *,
    z: Any = None,
    xhat: Any = None,
    u: Any = None,
    y: Any = None,
    measurement: float = 0.0,
    noisy: bool = False,
    noise_rate: float = 0.0,
    observer: tuple[Any, Any, Any, Any] | None = None,
    terms: tuple[Any, ...] | None = None,
    a4_eig: Any = None,
    theta_ref: Any = None,
) -> Assessment:
    """The status of a run (see the module docstring for the rules).

    Parameters
    ----------
    loop : AbstractLoop
        The loop that ran (its learner gives the basis, the data points and the nominal model).
    solver : str, Failure or None
        :func:`solver_failure` (None: the solve finished), or its words (:func:`solver_status`,
        ``"ok"``), or a sampled loop's own.
    t, x : array
        Saved times and plant states up to the stop.
    set_box : array or None
        X as (n, 2) bounds; None: no check of the set.
    theta_v, theta_c : array
        The weights at the last saved time.
    policy : PolicyChecks, optional
        :func:`policy_checks` of these weights, when already computed (a batch's members).
    z : array, optional
        Saved zero-dynamics states (T, p): with them the plant's g is checked along the run
        (control authority) and a stop of the solver is named with its non-finite cause. Without
        them (p > 0) g0 alone is checked.
    xhat, u : array, optional
        Saved ESO states (T, n+1) and controls (T,): the observer's health
        (:mod:`esorl._loops.observer_health`) and the peaking warning (``u`` for its peak).
    y, measurement, noisy : optional
        The measured output at the saved times (default x_1: the continuous loop's y), a bound on
        its measurement error (noise, a sampled loop's hold) and whether it carries noise, for
        the observer's health.
    noise_rate : float, optional
        The mean rate the noise gives the saved x̂_{n+1} (:func:`~esorl._core.observer_bounds.
        noise_rate`): with noise, x̂_{n+1}'s rate is judged against the rate bound plus this
        (0: not judged).
    observer : tuple, optional
        ``(t, y - x̂_1, x̂_{n+1}, ObserverLimits)`` at the saved times up to the stop, instead of
        ``xhat`` (a summary batch keeps only these of x̂, and may judge the rest on ``t[:1]``).
    terms, a4_eig : optional
        The model terms at ``t, x`` and the A4 eigenvalues at ``theta_c``, when a batch computed
        them for all its members (:func:`block_terms`); the same verdict either way.
    theta_ref : array, optional
        The reference Θ*: a final max|Θc - Θ*| above 1 % of max|Θ*| is a warning
        (:func:`reference_warning`).
    """
    first = as_failure(solver)
    failures: list[Failure] = [] if first is None else [first]
    warnings: list[str] = []
    checks: dict[str, Any] = dict.fromkeys(CHECK_KEYS)
    left = None
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    p = loop.plant.p
    zz = np.asarray(z, dtype=float) if z is not None else np.zeros((t.size, 0)) if p == 0 else None
    if first is not None and t.size and zz is not None:
        window = float(t[-1] - t[-2]) if t.size > 1 else 1e-3
        cause = nonfinite_cause(loop, float(t[-1]), x[-1], zz[-1], window)
        if cause is not None:
            failures[0] = first.with_cause(cause)
    if set_box is not None and np.size(t):
        ex = set_excursions(t, x, set_box)
        box = np.asarray(set_box, dtype=float)
        left = ex.first_exit_t
        checks["x_returned_to_set"] = ex.back
        checks["x_left_set_final_at"] = ex.final_exit_t
        if (fail := ex.failure_record(box)) is not None:
            if first is not None and first.kind.value in PLANT_STOPS:
                failures.insert(0, fail)  # the state ran away: said before the solver's budget
            else:
                failures.append(fail)
        if (msg := ex.warning()) is not None:
            warnings.append(msg)
        if ex.excursions and xhat is not None:
            xh = np.asarray(xhat, dtype=float)
            if (msg := peaking_warning(loop, t, x, xh, u, box)) is not None:
                warnings.append(msg)
        tc = trajectory_checks(loop, t, x, zz, box, plant_g=zz is not None, terms=terms)
        failures += tc.failures
        warnings += tc.warnings
    if first is not None and first.kind.value in PLANT_STOPS and left is None and t.size > 1:
        if (grew := growth_failure(t, x)) is not None:
            failures.insert(0, grew)  # the state ran away: said before the solver's budget
    if observer is None and xhat is not None and np.size(t) > 1:
        xh = np.asarray(xhat, dtype=float)
        yy = x[:, 0] if y is None else np.asarray(y, dtype=float).reshape(-1)
        lim = observer_limits(
            loop.controller.eso, set_box, xh[0], measurement, noisy, noise_rate=noise_rate
        )
        observer = (t, yy - xh[:, 0], xh[:, -1], lim)
    if observer is not None:
        health = observer_health(*observer)
        checks["innovation_bound"] = _float(health.limits.bound)
        checks["innovation_max_tail"] = health.innovation_max_tail
        if health.failure is not None:
            failures.append(health.failure)
        if health.warning is not None:
            warnings.append(health.warning)
    pc = policy_checks(loop.controller.learner, theta_v, theta_c) if policy is None else policy
    checks.update(
        v_positive_on_grid=pc.v_positive,
        v_min_on_grid=pc.v_min,
        policy_max_real_eig=pc.max_real_eig,
        policy_stabilising=pc.stabilising,
        bellman_rms_rel_final=pc.bellman_rms_rel,
    )
    if pc.stabilising is False:
        text = (
            f"learned policy not stabilising: max Re λ = {pc.max_real_eig:+.3g} "
            "(nominal closed loop at x = 0)"
        )
        failures.append(Failure(Kind.POLICY_NOT_STABILISING, text, None, pc.max_real_eig))
    if (fail := a4_failure(loop.controller.learner, theta_c, a4_eig)) is not None:
        failures.append(fail)
    if pc.v_positive is False:
        warnings.append(
            f"V̂ = Θcᵀφ not positive on the data points: min {pc.v_min:.3g} at x = "
            f"[{', '.join(f'{a:.3g}' for a in pc.v_argmin or [])}]"
        )
    if (msg := reference_warning(theta_error_rel(theta_c, theta_ref))) is not None:
        warnings.append(msg)
    return Assessment.of(failures, warnings, checks, left)


def theta_error_rel(theta_c: Any, theta_ref: Any) -> Any:
    """max_j |Θc_j - Θ*_j| / max|Θ*| (over the last axis; None without a reference; the
    absolute error when Θ* = 0)."""
    if theta_ref is None:
        return None
    ref = np.asarray(theta_ref, dtype=float)
    scale = float(np.abs(ref).max())
    with np.errstate(invalid="ignore", over="ignore"):
        err = np.abs(np.asarray(theta_c, dtype=float) - ref).max(axis=-1)
    rel = err / scale if scale > 0 else err
    return float(rel) if np.ndim(rel) == 0 else rel


def clean_verdicts(
    loop: AbstractLoop,
    solver_ok: Any,
    set_box: Any,
    x0: Any,
    theta_v: Any,
    theta_c: Any,
    policy: tuple[Any, Any, Any, Any],
    terms: tuple[Any, ...],
    a4_eig: Any,
    left_set: Any = None,
    observer: tuple[Any, Any, Any] | None = None,
    theta_ref: Any = None,
) -> list[Assessment | None]:
    """The verdicts of a block of B members that pass every check, decided for all at once.

    For each member the very :class:`Assessment` that :func:`assess` gives a member judged on its
    first saved sample (``t[:1]``, ``x0``; no ``z``, as a summary batch calls it for members that
    stayed in X) with ``policy`` = :func:`policy_from_terms` of its terms, ``terms`` and
    ``a4_eig``, when that verdict is ``"ok"`` without a warning: the solver finished
    (``solver_ok``), x0 inside X (and ``left_set`` false: inside at every saved time), no zero or
    wrong-signed control gain and f0, g0 within M_f, M_g at x0 (:func:`trajectory_checks`), finite
    weights, V̂ > 0 on the data points, a Hurwitz linearised nominal loop (:func:`policy_checks`),
    A4 > 0 (:func:`a4_failure`). None for every other member: the caller runs :func:`assess` for
    it, which words the failure or warning.

    The tests are those of :func:`assess` on the same float64 values, written over the member axis
    (the eigenvalues of the B linearised loops by one stacked ``numpy.linalg.eigvals``, the same
    LAPACK routine per matrix), so the statuses, checks and values are the same bit for bit; a
    block costs a few NumPy calls instead of about 0.8 ms of Python per member.

    Parameters
    ----------
    loop : AbstractLoop
        The batch's loop (its learner gives the data points, M_f and M_g).
    solver_ok : array (B,) of bool
        :func:`solver_status` is ``"ok"`` (not diverged, diffrax successful).
    set_box : array or None
        X as (n, 2) bounds (None: no check of the set, as :func:`assess`).
    x0 : array (B, n)
        The first saved state of each member.
    theta_v, theta_c : array (B, l)
        The weights at each member's last saved time.
    policy : tuple
        The terms of :func:`policy_checks` per member: V̂ at the data points (B, N), A_cl
        (B, n, n), the grid Bellman RMS (B,), rms Q (B,).
    terms : tuple
        ω, f, g, f0, g0 at (t0, x0) per member (:func:`block_terms`), each with B rows.
    a4_eig : array (B, l)
        The A4 eigenvalues at each member's Θc (:func:`block_terms`), ascending.
    left_set : array (B,) of bool, optional
        x outside X at some saved time (a member that did is not decided here).
    observer : tuple, optional
        Per member: whether the innovation stayed within its bound after the start-up peaking
        (and x̂_{n+1} within its own, :func:`~esorl._loops.observer_health.observer_quiet`),
        the bound and max |y - x̂_1| over the last 10 % (members not quiet are not decided).
    theta_ref : array, optional
        Θ*: members whose final weights miss it by more than 1 % are not decided (a warning).
    """
    ok = np.asarray(solver_ok, dtype=bool).reshape(-1).copy()
    B = ok.size
    tv = np.asarray(theta_v, dtype=float).reshape(B, -1)
    tc = np.asarray(theta_c, dtype=float).reshape(B, -1)
    ok &= np.isfinite(tv).all(axis=1) & np.isfinite(tc).all(axis=1)
    if left_set is not None:
        ok &= ~np.asarray(left_set, dtype=bool).reshape(-1)
    learner = loop.controller.learner
    if set_box is not None:  # set_excursions and trajectory_checks at the one sample x0
        box = np.asarray(set_box, dtype=float)
        x = np.asarray(x0, dtype=float).reshape(B, -1)
        ok &= ~outside_set(x, box)
        cols = [np.asarray(a, dtype=float).reshape(B, -1) for a in terms[2:5]]
        if any(c.shape[1] != 1 for c in cols):  # not one value per member: judge one by one
            return [None] * B
        g, f0, g0 = (c[:, 0] for c in cols)
        nom = learner.nominal
        with np.errstate(invalid="ignore", over="ignore"):
            zero_g0, wrong, over_f0, over_g0 = model_violations(
                g, f0, g0, float(nom.Mf), float(nom.Mg)
            )
        if loop.plant.p == 0:  # assess judges the plant's g only with z (z = 0 when p = 0)
            ok &= ~wrong
        ok &= ~zero_g0 & ~over_f0 & ~over_g0
    # policy_from_terms over the member axis
    pts = np.asarray(learner.points)
    v, a_cl, rms, q = (np.asarray(a, dtype=float) for a in policy)
    v = v.reshape(B, -1)
    rms, q = rms.reshape(B), q.reshape(B)
    away = _away(pts)
    if not away.any():
        return [None] * B
    ok &= np.isfinite(v[:, away]).all(axis=1)
    k = np.argmin(np.where(away, v, np.inf), axis=1)
    v_min = v[np.arange(B), k]
    ok &= v_min > 0.0
    a_cl = a_cl.reshape(B, pts.shape[1], pts.shape[1])
    ok &= np.isfinite(a_cl).all(axis=(1, 2))
    eig = np.full(B, np.nan)
    if ok.any():
        eig[ok] = np.linalg.eigvals(a_cl[ok]).real.max(axis=1)
    with np.errstate(invalid="ignore"):
        ok &= eig < 0.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rel = np.where(q > 0, rms / q, rms)
    # a4_failure over the member axis
    e = np.asarray(a4_eig, dtype=float).reshape(B, -1)
    with np.errstate(invalid="ignore", over="ignore"):
        ok &= np.isfinite(e).all(axis=1) & ~a4_zero(e)
    if observer is not None:  # observer_health: no innovation above its bound after the peaking
        ok &= np.asarray(observer[0], dtype=bool).reshape(-1)
    if theta_ref is not None:  # reference_warning
        with np.errstate(invalid="ignore"):
            ok &= np.asarray(theta_error_rel(tc, theta_ref)) <= CONVERGED_REL_TOL
    back = True if set_box is not None else None
    out: list[Assessment | None] = [None] * B
    for i in np.nonzero(ok)[0].tolist():
        r = float(rel[i])
        checks = dict.fromkeys(CHECK_KEYS)
        checks.update({
            "x_returned_to_set": back,
            "x_left_set_final_at": None,
            "v_positive_on_grid": True,
            "v_min_on_grid": float(v_min[i]),
            "policy_max_real_eig": float(eig[i]),
            "policy_stabilising": True,
            "bellman_rms_rel_final": r if math.isfinite(r) else None,
            "innovation_bound": None if observer is None else _float(observer[1][i]),
            "innovation_max_tail": None if observer is None else _float(observer[2][i]),
        })  # fmt: skip
        out[i] = Assessment("ok", [], checks, None)
    return out


def weights_converged(checks: dict[str, Any], theta_err_rel: float | None) -> bool:
    """The learning's own verdict: both checks of the learned policy hold and the weights (with a
    reference: max|Θc - Θ*| <= 1 % of max|Θ*|) or the grid Bellman error (without one: RMS <= 1 %
    of rms Q(x^i)) are small."""
    if not (checks.get("v_positive_on_grid") and checks.get("policy_stabilising")):
        return False
    if theta_err_rel is not None:
        return bool(theta_err_rel <= CONVERGED_REL_TOL)
    rel = checks.get("bellman_rms_rel_final")
    return rel is not None and bool(rel <= CONVERGED_REL_TOL)


def converged(checks: dict[str, Any], theta_err_rel: float | None, status: str = "ok") -> bool:
    """The run worked: :func:`weights_converged` and the status is ``"ok"`` (a run that
    diverged, left X or lost its observer is not converged, whatever its weights)."""
    return status == "ok" and weights_converged(checks, theta_err_rel)


def reference_warning(theta_err_rel: float | None) -> str | None:
    """With a reference Θ*: the final max|Θc - Θ*| above 1 % of max|Θ*|, as a warning."""
    if theta_err_rel is None or theta_err_rel <= CONVERGED_REL_TOL:
        return None
    if not math.isfinite(theta_err_rel):
        return "the final weights are not finite: no distance to the reference Θ*"
    return (
        f"the learned weights miss the reference: max|Θc - Θ*| = {theta_err_rel:.3g} · max|Θ*| "
        f"at the end (more than {CONVERGED_REL_TOL:g}; [reference])"
    )


def status_kind(status: str) -> str:
    """The kinds of failure in a status text, without times and values (``"left X; diverged"``):
    for a table read back without its ``failure_kinds`` column (:class:`~esorl._loops.verdicts.
    Kind`)."""
    return "; ".join(kind_of_text(part) for part in status.split("; "))
