"""Is the initial policy admissible? The nominal closed loop under û0(·, Θc(0)) from the grid.

Theorem 1 starts from weights whose policy need not be admissible (the paper says so of
Example 1), but where it is not, the learning has to find a stabilising policy on its own, and
with a linear nominal model and a quadratic basis it can settle on a spurious Riccati solution
instead (:mod:`esorl._experiments.riccati`). This module solves

    ẋ = A x + B (f0(x) + g0(x) û0(x, Θc))          (eq. (23) with eq. (26); no ESO, no learning)

from every data point x^i (a seeded subsample when there are many), all at once with
``jax.vmap`` and diffrax (Tsit5, adaptive), and sorts the end states: at the origin, escaped (left
a box ``escape`` times the size of X, or not finite), or elsewhere (stalled at a nonzero
equilibrium, or still moving). :func:`esorl._studies.reproduce.basis7_evidence` is the same
analysis for one example.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._config.experiment import Experiment
from esorl._core.learning import Learner
from esorl._experiments.report import Check

MAX_POINTS = 2000
#: A state within this fraction of X (max_i |x_i| / h_i) that keeps shrinking counts as reaching 0.
NEAR = 0.1


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _closed_loop_jacobian(learner: Learner, theta_c: Array, h: Array) -> Array:
    """Central differences: autodiff of the smooth saturation s(ν) gives s'(0) = 0 at ν = 0
    exactly (sign(0) = 0), which would drop f0 from the Jacobian at the origin."""

    def rhs(x):
        return learner.nominal.drift(x, learner.policy(x, theta_c))

    E = jnp.diag(h)
    return (jax.vmap(rhs)(E) - jax.vmap(rhs)(-E)).T / (2.0 * h)


def linear_rate(learner: Learner, theta_c: Array | np.ndarray, half: np.ndarray) -> float:
    """max Re λ of the nominal closed loop under û0(·, Θc) linearised at the origin (central
    differences with steps 1e-6 h_i)."""
    h = 1e-6 * np.asarray(half, dtype=float)
    J = np.asarray(_closed_loop_jacobian(learner, np.asarray(theta_c, dtype=float), h))
    return float(np.linalg.eigvals(J).real.max())


@cached_jit  # filter_jit, its trace kept by the export cache: one program per experiment
def _final_states(
    learner: Learner, theta_c: Array, x0: Array, half: Array, horizon: float, escape: float
) -> tuple[Array, Array, Array, Array]:
    """End state, largest |x_i| / half_i along the way (saved on 1001 times), |ẋ| at the end and
    the state at half the horizon."""
    import diffrax as dfx  # only when traced: a warm esorl check runs the export cache's program

    def rhs(t, x, args):
        return learner.nominal.drift(x, learner.policy(x, theta_c))

    def out(t, y, args, **kw):
        return escape - jnp.max(jnp.abs(y) / half)

    ts = jnp.linspace(0.0, horizon, 1001)

    def one(x):
        sol = dfx.diffeqsolve(
            dfx.ODETerm(rhs),
            dfx.Tsit5(),
            0.0,
            horizon,
            0.01,
            x,
            saveat=dfx.SaveAt(ts=ts),
            stepsize_controller=dfx.PIDController(rtol=1e-7, atol=1e-10),
            max_steps=50000,
            throw=False,
            event=dfx.Event(out),
        )
        ys = jnp.where(jnp.isfinite(sol.ys), sol.ys, jnp.inf)
        last = jnp.max(jnp.where(jnp.isfinite(ys[:, :1]), jnp.arange(ts.size)[:, None], 0))
        xf = ys[last]
        peak = jnp.max(jnp.where(jnp.isfinite(ys), jnp.abs(ys) / half, 0.0))
        done = sol.result == dfx.RESULTS.successful
        speed = jnp.abs(rhs(0.0, xf, None))
        return xf, jnp.where(done, peak, jnp.maximum(peak, escape)), speed, ys[ts.size // 2]

    return jax.vmap(one)(x0)


def initial_policy(
    exp: Experiment,
    theta_c: Array | np.ndarray | None = None,
    horizon: float | None = None,
    *,
    tol: float = 1e-3,
    escape: float = 25.0,
    max_points: int = MAX_POINTS,
    seed: int = 0,
) -> dict[str, Any]:
    """Where the nominal closed loop under û0(·, Θc) goes from the data points.

    Parameters
    ----------
    theta_c : array, optional
        The actor weights (default Θc(0) of the experiment).
    horizon : float, optional
        Seconds (default min(t_final, 30)).
    tol : float
        At the origin: max_i |x_i| / h_i < ``tol`` at the end (h_i the half-width of X); or
        still converging there: the closed loop linearised at 0 is Hurwitz (max Re λ = -a), the
        end state is within ``NEAR`` of it and has shrunk since T/2 by at least exp(-a T/4).
    escape : float
        Escaped: max_i |x_i| / h_i reached ``escape`` (the solve stops there), or not finite.

    Returns
    -------
    dict
        ``points`` (nonzero data points solved from), ``to_origin`` (of which ``converging``
        still on the way), ``linear_rate`` (max Re λ at 0), ``escaped``, ``elsewhere``,
        ``stalled`` (elsewhere with max|ẋ_i| < 1e-3: at or near a nonzero equilibrium),
        ``left_X`` (of those that reach the origin, how many leave X on the way, seen on 1001 save
        times), ``end_states`` (up to 6 distinct end states elsewhere, rounded), ``horizon``,
        ``subsampled``.
    """
    lr = exp.controller.learner
    th = exp.state0.theta_c if theta_c is None else jnp.asarray(theta_c, dtype=float)
    T = float(min(exp.t_final, 30.0) if horizon is None else horizon)
    box = np.asarray(exp.set_box, dtype=float)
    half = np.maximum(np.abs(box).max(axis=1), 1e-12)
    pts = np.asarray(lr.points)
    pts = pts[np.abs(pts).max(axis=1) > 1e-12 * half.max()]
    sub = pts.shape[0] > max_points
    if sub:
        pts = pts[np.random.default_rng(seed).choice(pts.shape[0], max_points, replace=False)]
    xf, peak, speed, xm = (
        np.asarray(a) for a in _final_states(lr, np.asarray(th, dtype=float), pts, half, T, escape)
    )
    size = (np.abs(xf) / half).max(axis=1)
    esc = (peak >= escape) | ~np.isfinite(size)
    at0 = ~esc & (size < tol)
    # still converging: the origin is locally attracting and the state, already near it, keeps
    # shrinking at least as fast as the linearisation's slowest rate allows (within a factor 2)
    lam = linear_rate(lr, th, half)
    decay = np.exp(0.5 * lam * T / 2) if lam < 0 else 1.0
    mid = np.where(np.isfinite(xm), np.abs(xm) / half, np.inf).max(axis=1)
    near = ~esc & ~at0 & (lam < 0) & (size < NEAR) & (size <= decay * mid)
    home = at0 | near
    away = ~esc & ~home
    stalled = away & (speed.max(axis=1) < 1e-3)
    ends = np.unique(np.round(xf[away], 2), axis=0)[:6] if away.any() else np.zeros((0, 0))
    return {
        "points": int(pts.shape[0]),
        "to_origin": int(home.sum()),
        "converging": int(near.sum()),
        "linear_rate": lam,
        "escaped": int(esc.sum()),
        "elsewhere": int(away.sum()),
        "stalled": int(stalled.sum()),
        "left_X": int((home & (peak > 1.0 + 1e-9)).sum()),
        "end_states": ends.tolist(),
        "horizon": T,
        "subsampled": sub,
    }


def admissibility_check(exp: Experiment) -> Check:
    """The report line: the fraction of data points from which û0(·, Θc(0)) reaches the origin."""
    r = initial_policy(exp)
    n = r["points"]
    frac = r["to_origin"] / max(n, 1)
    where = []
    if r["escaped"]:
        where.append(f"{r['escaped']} escape (|x_i| > 25 h_i or diverge)")
    if r["elsewhere"]:
        ends = ", ".join("[" + ", ".join(f"{v:.3g}" for v in e) + "]" for e in r["end_states"])
        where.append(
            f"{r['elsewhere']} end elsewhere ({r['stalled']} at rest: max|ẋ_i| < 1e-3): {ends}"
        )
    if r["converging"]:
        where.append(f"{r['converging']} of those reaching 0 are still on the way at the horizon")
    if r["left_X"]:
        where.append(f"{r['left_X']} of those reaching 0 leave X on the way")
    sample = f"{n} nonzero data points" + (" (seeded subsample)" if r["subsampled"] else "")
    ok = r["to_origin"] == n
    return Check(
        "initial policy admissible (û0(·, Θc(0)), nominal model)",
        f"{r['to_origin']} of {n} reach 0 ({100 * frac:.0f} %)",
        f"all reach 0 within {r['horizon']:g} s",
        ok,
        "; ".join(where)
        + ("; " if where else "")
        + f"ẋ = Ax + B(f0 + g0 û0) from the {sample}, no ESO, no learning (Tsit5); linearised "
        f"at 0: max Re λ = {r['linear_rate']:.3g}. A policy that "
        "is not admissible does not by itself predict a failure (the paper starts Example 1 from "
        "one), but it is where the weights can settle on a spurious solution",
        None if ok else "warn",
    )
