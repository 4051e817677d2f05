"""Does the basis fit? The HJB residual that policy iteration reaches in a basis (``esorl check``).

The law ``"pi"`` without the loop: on the data points x^i of eq. (49), with x̄ held at 0, the
critic of :class:`~esorl._core.law_pi.PiLaw` (the least-squares policy evaluation) is applied as a
full step, Θ ← Θv*(Θ, α) (the Newton-Kleinman step of the HJB of eq. (24)), the discount α falling
as the law's gate allows, from the LQR start (the CARE value of the nominal model linearised at
0, projected on the basis: :func:`~esorl._core.reference.lqr_weights`). Where the iteration ends,
the HJB residual δ(x, Θ, Θ) (eq. (7) at Θv = Θc = Θ) is measured on a validation set that is not
the data points: a scrambled Sobol set in X of at least 4·l points, seed :data:`FIT_SEED`,
relative to the RMS of Q over the same points (:func:`hjb_residual_rel`). With V* in the span of
the basis the residual is zero to rounding; a basis that cannot represent V* leaves the residual
of its Galerkin fixed point (weighted by 1/ρ_i, docs/learning.md).

:func:`fit_checks` gives the report lines (the file's basis and, with ``scan``, the polynomial
families of :data:`SCAN_DEGREES`); :func:`run_fit` the summary fields of a finished run
(``hjb_residual_rel`` and, above :data:`FIT_WARN`, a warning naming the family that fits better).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.errors import ConfigError
from esorl._base.export_cache import cached_jit
from esorl._base.options import RULES
from esorl._base.runtime import device_array
from esorl._config.experiment import Experiment
from esorl._core.basis import Basis
from esorl._core.bellman import LearningData
from esorl._core.law_pi import PiLaw
from esorl._core.learning import Learner
from esorl._core.points import sobol
from esorl._core.reference import lqr_weights
from esorl._experiments.report import Check

#: The seed of the scrambled Sobol validation set (not 0, the default of a file's Sobol data points,
#: which would make the validation points the data points).
FIT_SEED = 25
#: The validation set holds at least this many points (and at least 4·l).
MIN_VALIDATION = 64
#: A residual above this fraction of Q's RMS is a warning (a family that fits better is named).
FIT_WARN = 0.05
#: The degree sets of ``esorl check --basis-scan``.
SCAN_DEGREES: tuple[tuple[int, ...], ...] = ((2,), (2, 4), (2, 4, 6))
#: At most this many policy-iteration steps; the discount falls by (1 - 0.9 s) per step.
MAX_ITERATIONS = 60
#: The iteration stops once α = 0 and max|ΔΘ| <= this fraction of max|Θ|.
STEP_TOL = 1e-13


@dataclass(frozen=True)
class Fit:
    """What policy iteration reached in one basis."""

    label: str  # "the file's basis" or "degrees [2, 4]"
    size: int  # l
    residual_rel: float | None  # RMS δ / RMS Q on the validation set (None: not computed)
    validation_points: int
    iterations: int
    alpha_final: float
    theta: np.ndarray | None
    skipped: str | None = None  # why it was not computed


def validation_points(box: np.ndarray, size: int, data: np.ndarray | None = None) -> np.ndarray:
    """A scrambled Sobol set (seed :data:`FIT_SEED`) in the box X of 2^m >= max(4 l,
    :data:`MIN_VALIDATION`) points, without the points within 1e-9 of a data point."""
    b = np.asarray(box, dtype=float)
    pts = sobol(b, 2 ** math.ceil(math.log2(max(4 * size, MIN_VALIDATION))), FIT_SEED)
    if data is not None and len(data):
        scale = np.maximum(b[:, 1] - b[:, 0], 1e-300)
        d = np.abs((pts[:, None, :] - np.asarray(data)[None, :, :]) / scale).max(axis=2)
        pts = pts[d.min(axis=1) > 1e-9]
    return pts


def _rms(lr: LearningData, theta: Array, pts: Array) -> tuple[Array, Array]:
    """RMS of δ(x, Θ, Θ) (eq. (7): the HJB residual at V̂ = Θᵀφ, û0(·, Θ)) and of Q over ``pts``."""
    zero = jnp.zeros((lr.size, lr.size))
    d = jax.vmap(lambda x: lr.terms(x, theta, theta, zero).delta)(pts)
    q = jax.vmap(lr.cost.Q)(pts)
    return jnp.sqrt(jnp.mean(d * d)), jnp.sqrt(jnp.mean(q * q))


_residuals = cached_jit(_rms)  # filter_jit, its trace kept by the export cache


def _ratio(rms_d: float, rms_q: float) -> float | None:
    if not np.isfinite(rms_d):
        return None
    return rms_d / rms_q if rms_q > 0 else rms_d


def hjb_residual_rel(lr: LearningData, theta: Any, pts: np.ndarray) -> float | None:
    """RMS over ``pts`` of the HJB residual δ(x, Θ, Θ) relative to the RMS of Q(x) (None where
    the weights or the residual are not finite)."""
    th = np.asarray(theta, dtype=float)
    if not np.isfinite(th).all():
        return None
    rms_d, rms_q = (float(v) for v in _residuals(lr, device_array(th), device_array(pts)))
    return _ratio(rms_d, rms_q)


class _Iteration(NamedTuple):
    theta: Array
    alpha: Array
    k: Array
    step: Array


@cached_jit  # filter_jit, its trace kept by the export cache: one program per basis
def _fit_program(
    lr: LearningData, theta0: Array, Gamma: Array, pts: Array
) -> tuple[Array, Array, Array, Array, Array, Array, Array]:
    """A4's range at Θ(0), the whole policy iteration (:func:`policy_iteration`) and the
    residuals of :func:`hjb_residual_rel` where it ends, in one compiled program."""
    law = PiLaw()
    zero = jnp.zeros(lr.nominal.n)
    gi = lr.grid_terms(jnp.zeros(lr.size), theta0, Gamma)
    S = jnp.einsum("ni,nj->ij", gi.mu / gi.rho[:, None], gi.mu) / lr.points.shape[0]
    ev = jnp.linalg.eigvalsh(0.5 * (S + S.T))

    def going(c: _Iteration) -> Array:
        small = c.step <= STEP_TOL * jnp.maximum(jnp.max(jnp.abs(c.theta)), 1e-300)
        done = (c.alpha == 0.0) & small
        return (c.k < MAX_ITERATIONS) & ~done & jnp.isfinite(c.step)

    def step(c: _Iteration) -> _Iteration:
        new = law.critic(lr, zero, c.theta, Gamma, c.alpha)
        s = law.gate(lr, new, Gamma, c.alpha)
        a = c.alpha * (1.0 - 0.9 * s)
        a = jnp.where(a < 1e-12, 0.0, a)
        return _Iteration(new, a, c.k + 1, jnp.max(jnp.abs(new - c.theta)))

    start = _Iteration(
        theta0, law.alpha0(lr, zero, theta0, Gamma), jnp.asarray(0), jnp.asarray(1e300)
    )
    end = jax.lax.while_loop(going, step, start)
    rms_d, rms_q = _rms(lr, end.theta, pts)
    return ev[0], ev[-1], end.theta, end.k, end.alpha, rms_d, rms_q


def policy_iteration(lr: LearningData, theta0: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Offline policy iteration on the data points from ``theta0`` (module notes), Γ = ς1 I:
    Θ ← Θv*(Θ, α) (the critic of :class:`~esorl._core.law_pi.PiLaw` at x̄ = 0), α ← α (1 - 0.9 s)
    with the gate s of the discount law (0 below 1e-12), from α(0) of the law; at most
    :data:`MAX_ITERATIONS` steps, until α = 0 and max|ΔΘ| <= :data:`STEP_TOL` max|Θ|.

    Returns the weights where it ends, the number of steps and the final discount α.
    """
    G = float(lr.gains.gamma_bound) * jnp.eye(lr.size)
    out = _fit_program(lr, jnp.asarray(theta0, dtype=float), G, jnp.zeros((1, lr.nominal.n)))
    return np.asarray(out[2]), int(out[3]), float(out[4])


def _start(lr: LearningData, fallback: np.ndarray | None) -> np.ndarray:
    """The LQR start in the basis, or ``fallback`` (the file's Θc(0)) where CARE has no
    stabilising solution."""
    try:
        theta, _ = lqr_weights(lr.nominal, lr.cost, lr.basis, np.asarray(lr.points))
        return theta
    except (ConfigError, ValueError, np.linalg.LinAlgError):
        if fallback is None:
            raise
        return fallback


def fit_basis(exp: Experiment, basis: Basis | None = None, label: str = "the file's basis") -> Fit:
    """Offline policy iteration in ``basis`` (default: the file's) on the experiment's data
    points, and its HJB residual on the validation set."""
    base = exp.controller.learner
    fallback = None if basis is not None else np.asarray(exp.state0.theta_c)
    basis = basis or base.basis
    pts = np.asarray(base.points)
    l, N = basis.size, pts.shape[0]
    if N < l:
        why = f"fewer data points (N = {N}) than basis functions (l = {l})"
        return Fit(label, l, None, 0, 0, 0.0, None, why)
    lr = Learner(base.nominal, base.cost, basis, pts, base.gains, law="pi")
    if base.weights is not None:
        lr = lr.with_weights(base.weights)
    start = jnp.asarray(_start(lr, fallback), dtype=float)
    G = np.eye(l) * float(lr.gains.gamma_bound)  # NumPy: no eager JAX operation to compile
    val = validation_points(exp.set_box, l, pts)
    a4, top, theta, k, alpha, rms_d, rms_q = _fit_program(lr, start, G, np.asarray(val))
    a4, top = float(a4), float(top)
    if not a4 > 1e-9 * max(top, 1e-300):
        why = (
            f"not identifiable from these {N} data points: A4 (eq. (30)) fails in this basis "
            f"(λmin = {a4:.2g}, {a4 / max(top, 1e-300):.1g} of λmax)"
        )
        return Fit(label, l, None, 0, 0, 0.0, None, why)
    th = np.asarray(theta)
    rel = _ratio(float(rms_d), float(rms_q)) if np.isfinite(th).all() else None
    return Fit(label, l, rel, len(val), int(k), float(alpha), th)


def family_label(degrees: tuple[int, ...]) -> str:
    return "degrees [" + ", ".join(str(d) for d in degrees) + "]"


def scan(exp: Experiment) -> list[Fit]:
    """:func:`fit_basis` for the polynomial families of :data:`SCAN_DEGREES` (every monomial of
    x1..xn of those degrees; those over the 500-function limit are skipped, saying so)."""
    n = exp.controller.nominal.n
    limit = int(RULES["learning.basis_size"].high or 500)
    out = []
    for degs in SCAN_DEGREES:
        size = sum(math.comb(n + d - 1, d) for d in degs)
        label = family_label(degs)
        if size > limit:
            out.append(Fit(label, size, None, 0, 0, 0.0, None, f"l = {size} > {limit}"))
            continue
        out.append(fit_basis(exp, Basis.polynomial(n, degs), label))
    return out


def _describe(f: Fit) -> str:
    if f.residual_rel is None:
        return f"not computed ({f.skipped or 'the iteration diverged'})"
    tail = "" if f.alpha_final == 0.0 else f", the discount stayed at α = {f.alpha_final:.3g}"
    return (
        f"{100 * f.residual_rel:.3g} % of Q's RMS on {f.validation_points} Sobol points "
        f"(l = {f.size}, {f.iterations} policy-iteration steps{tail})"
    )


def better_family(fits: list[Fit], own: float | None) -> Fit | None:
    """The smallest family whose residual is at most :data:`FIT_WARN` (else the one with the
    smallest residual below ``own``)."""
    ok = [f for f in fits if f.residual_rel is not None]
    good = [f for f in ok if f.residual_rel is not None and f.residual_rel <= FIT_WARN]
    if good:
        return min(good, key=lambda f: f.size)
    below = [f for f in ok if own is None or (f.residual_rel or 0.0) < own]
    return min(below, key=lambda f: f.residual_rel or 0.0) if below else None


def fit_checks(exp: Experiment, basis_scan: bool = False) -> list[Check]:
    """The report lines: the residual policy iteration reaches in the file's basis (a warning
    above :data:`FIT_WARN`, naming a family that fits better when the scan finds one) and, with
    ``basis_scan``, one line per family of :data:`SCAN_DEGREES`."""
    if exp.points_schedule is not None:
        return [
            Check(
                "basis fit (offline policy iteration, HJB residual)",
                "not computed",
                f"<= {100 * FIT_WARN:g} % of Q's RMS",
                True,
                "the data points change during the run (random or history points)",
                level="info",
            )
        ]
    own = fit_basis(exp)
    fits = scan(exp) if basis_scan or _over(own) else []
    ok = own.residual_rel is not None and own.residual_rel <= FIT_WARN
    note = (
        "V* is (nearly) in the span of the basis: the learning can reach it"
        if ok
        else "the basis cannot represent V* on X to within "
        f"{100 * FIT_WARN:g} %: the learned policy is the best one of this basis, not the optimum"
    )
    better = better_family(fits, own.residual_rel) if not ok else None
    if better is not None:
        note += (
            f"; {better.label} (l = {better.size}) reaches {100 * (better.residual_rel or 0):.3g} "
            '%: basis = { kind = "polynomial", degrees = '
            + better.label.removeprefix("degrees ")
            + " }"
        )
    out = [
        Check(
            "basis fit: HJB residual after policy iteration on the data points",
            _describe(own),
            f"<= {100 * FIT_WARN:g} % of Q's RMS (validation points, not the data points)",
            ok,
            note,
            level="pass" if ok else "warn",
        )
    ]
    if basis_scan:
        for f in fits:
            out.append(
                Check(
                    f"basis scan: {f.label}",
                    _describe(f),
                    f"<= {100 * FIT_WARN:g} % of Q's RMS",
                    f.residual_rel is not None and f.residual_rel <= FIT_WARN,
                    "every monomial of x1..xn of these total degrees",
                    level="info",
                )
            )
    return out


def _over(f: Fit) -> bool:
    return f.residual_rel is not None and f.residual_rel > FIT_WARN


def run_fit(exp: Experiment, theta_c: Any) -> tuple[float | None, str | None]:
    """``hjb_residual_rel`` of a finished run (its final Θc in the controller's basis, on the
    validation set) and, above :data:`FIT_WARN`, where policy iteration in the same basis does
    not get below it either (the basis does not represent V*), a warning naming the family that
    fits better (:func:`scan`). Where it does, the weights are not at the basis's best: no
    warning, ``converged`` says so."""
    lr = exp.controller.learner
    val = validation_points(exp.set_box, lr.size, np.asarray(lr.points))
    rel = hjb_residual_rel(lr, theta_c, val)
    if rel is None or rel <= FIT_WARN or exp.points_schedule is not None:
        return rel, None
    own = fit_basis(exp)
    if own.residual_rel is not None and own.residual_rel <= FIT_WARN:
        return rel, None  # the basis fits: the weights are not at its best (``converged`` says)
    better = better_family(scan(exp), rel)
    hint = (
        "; no polynomial family of degrees [2], [2, 4], [2, 4, 6] does better on these data points"
        if better is None
        else f"; {better.label} fits better ({100 * (better.residual_rel or 0):.3g} %): "
        'basis = { kind = "polynomial", degrees = ' + better.label.removeprefix("degrees ") + " }"
    )
    return rel, (
        f"the HJB residual at the final weights is {100 * rel:.3g} % of Q's RMS on "
        f"{len(val)} validation points (> {100 * FIT_WARN:g} %): the basis does not represent V*"
        + hint
    )
