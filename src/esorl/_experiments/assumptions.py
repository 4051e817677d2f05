"""The assumptions of the run that ``esorl check`` checks besides A3, A4 and the gain conditions.

Each function returns report lines (:class:`~esorl._experiments.report.Check`) with their numbers
(docs/assumptions.md lists every assumption, a plant that violates it, and what the check and the
run say):

- :func:`disturbance_check`: A1, ω and ω̇ bounded: sampled over [0, 2 t_final], finite, and not
  growing (max |ω| over the second half at most :data:`W_GROWTH` times that over the first);
- :func:`zero_dynamics_checks`: ż = f_z(x, z, ω, t) (eq. (1), A2: the zero dynamics are
  bounded-input bounded-state with input (x, ω)): the linearisation ∂f_z/∂z at x = 0, z = 0,
  w = ω(0) is Hurwitz (FAIL when an eigenvalue has a positive real part, WARN when the largest
  real part is 0: the linearisation does not decide), and a sampled test: from z(0), with x held
  at each of a grid of points of X and w = ω(t), z stays bounded over the horizon (FAIL when ‖z‖
  grows beyond :data:`Z_GROWTH` max(1, ‖z(0)‖) or is not finite);
- :func:`total_uncertainty_check`: M_{n+1} against the total uncertainty x_{n+1} = Δf + Δg u
  (eq. (8)) over X × Z × [0, t_final] with u = û0 - x_{n+1}/g0 (eq. (27) once x̄_{n+1} = x_{n+1}:
  x_{n+1} = (Δf + Δg û0) g0/g), for the initial policy Θc(0) and the learned one (Θ* when the
  file gives [reference]): FAIL when it exceeds M_{n+1} at x(0), WARN when somewhere in X;
- :func:`initial_state_checks`: x(0) inside X, x̂(0) finite and inside the output bounds M_i;
- :func:`integrability_checks`: the ESO's gains l_i/ε^i finite, and ε against the step budget:
  an explicit solver needs at least t_final ρ(E) / (ε r) steps (r: its stability interval on the
  negative real axis), a fixed step dt <= r ε / ρ(E); below that the run can only fail.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._base.export_cache import cached_closure, cached_jit
from esorl._config.experiment import Experiment
from esorl._core.learning import Learner
from esorl._core.observer import observer_matrix
from esorl._core.plant import Plant
from esorl._experiments.gain_ratio import disturbance_at, z_samples
from esorl._experiments.report import Check, Level, sample_box

#: ‖z(t)‖ above Z_GROWTH · max(1, ‖z(0)‖) over the horizon, x held in X: not bounded (FAIL).
Z_GROWTH = 100.0

#: max |ω| (or |ω̇|) over [t_final, 2 t_final] above W_GROWTH times that over [0, t_final] (and
#: above 1e-12): not bounded (FAIL).
W_GROWTH = 2.0

#: Steps of the fixed-step RK4 of the sampled zero-dynamics test over the horizon.
Z_STEPS = 4000

#: The stability interval [-r, 0] of each explicit solver on the negative real axis (about).
STABILITY = {"euler": 2.0, "heun": 2.0, "midpoint": 2.0, "ralston": 2.0, "bosh3": 2.5,
             "tsit5": 3.5, "dopri5": 3.3, "dopri8": 6.0}  # fmt: skip


def _vec(a: Any) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(a, dtype=float).reshape(-1)) + "]"


# --- A1: the disturbance ------------------------------------------------------------------------
@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _disturbance_and_rate(plant: Plant, ts: Any) -> tuple[Any, Any]:
    """ω(t) and ω̇(t) at each of the times ``ts`` (one compiled program)."""
    return jax.vmap(plant.disturbance)(ts), jax.vmap(jax.grad(plant.disturbance))(ts)


def disturbance_check(exp: Experiment) -> Check:
    """A1: ω and ω̇ bounded (module notes)."""
    T = float(exp.t_final)
    ts = jnp.linspace(0.0, 2 * T, 8001)
    w, dw = (np.asarray(a) for a in _disturbance_and_rate(exp.plant, ts))
    first, second = slice(0, 4001), slice(4001, None)
    bad = []
    for name, v in (("ω", w), ("ω̇", dw)):
        a1, a2 = float(np.abs(v[first]).max()), float(np.abs(v[second]).max())
        if not (np.isfinite(v).all() and (a2 <= W_GROWTH * a1 or a2 <= 1e-12)):
            bad.append(f"{name}: max {a1:.3g} on [0, {T:g}], {a2:.3g} on [{T:g}, {2 * T:g}]")
    ok = not bad
    return Check(
        "A1: ω and ω̇ bounded",
        f"max|ω| = {np.abs(w[first]).max():.4g}, max|ω̇| = {np.abs(dw[first]).max():.4g} on "
        f"[0, {T:g}]",
        f"finite, not growing (second half <= {W_GROWTH:g}x the first)",
        ok,
        "" if ok else "; ".join(bad) + ": the disturbance grows, so no compact W exists",
    )


# --- the zero dynamics ----------------------------------------------------------------------------
@cached_jit  # filter_jit, its trace kept by the export cache
def _fz_jacobian(plant: Plant, z: Any) -> Any:
    """∂f_z/∂z at x = 0, z (= 0), w = ω(0), t = 0."""
    w0 = plant.disturbance(jnp.asarray(0.0))
    return jax.jacfwd(lambda z: plant.fz(jnp.zeros(plant.n), z, w0, jnp.asarray(0.0)))(z)


def zero_dynamics_checks(exp: Experiment) -> list[Check]:
    """The linearisation of ż = f_z at the origin and the sampled boundedness test (module
    notes)."""
    plant = exp.plant
    p = plant.p
    if p == 0:
        return [Check("zero dynamics", "none (p = 0)", "BIBS (A2)", True, level="info")]
    J = np.asarray(_fz_jacobian(plant, np.zeros(p))).reshape(p, p)
    out: list[Check] = []
    if not np.isfinite(J).all():
        out.append(Check("zero dynamics: linearisation at 0", f"∂f_z/∂z = {J.tolist()}",
                         "Hurwitz", False, "not finite at x = 0, z = 0"))  # fmt: skip
    else:
        top = float(np.linalg.eigvals(J).real.max())
        level: Level = "pass" if top < 0 else ("warn" if top == 0 else "fail")
        note = {
            "pass": "",
            "warn": "marginal: the linearisation does not decide; the sampled test below does",
            "fail": "z grows near the origin: the zero dynamics are not stable (A2)",
        }[level]
        out.append(Check("zero dynamics: linearisation at 0 (A2)",
                         f"max Re λ(∂f_z/∂z) = {top + 0.0:.4g} at x = 0, z = 0, w = ω(0)",
                         "< 0 (Hurwitz)", top < 0, note, level))  # fmt: skip
    out.append(_zero_dynamics_sampled(exp))
    return out


def _z_peaks(plant: Plant, z0: Any, h: float, X: Any) -> Any:
    """max ‖z(t)‖ over :data:`Z_STEPS` RK4 steps of ``h`` from ``z0``, x held at each row of X."""

    def rhs(t: Any, x: Any, z: Any) -> Any:
        return plant.fz(x, z, plant.disturbance(t), t)

    def one(x: Any) -> Any:
        def step(c: Any, k: Any) -> Any:
            z, top = c
            t = k * h
            k1 = rhs(t, x, z)
            k2 = rhs(t + h / 2, x, z + h / 2 * k1)
            k3 = rhs(t + h / 2, x, z + h / 2 * k2)
            k4 = rhs(t + h, x, z + h * k3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            nz = jnp.linalg.norm(z)
            return (z, jnp.where(jnp.isfinite(nz), jnp.maximum(top, nz), jnp.inf)), None

        (zT, top), _ = jax.lax.scan(step, (jnp.asarray(z0), jnp.linalg.norm(z0)),
                                     jnp.arange(Z_STEPS))  # fmt: skip
        return top

    return jax.vmap(one)(X)


def _zero_dynamics_sampled(exp: Experiment) -> Check:
    plant = exp.plant
    box = np.asarray(exp.set_box, dtype=float)
    X = sample_box(box, max_points=400)
    z0 = np.asarray(exp.z0, dtype=float).reshape(-1)
    T = float(exp.t_final)
    tops = np.asarray(cached_closure(_z_peaks, plant, z0, T / Z_STEPS)(X))  # constants, X
    k = int(np.argmax(np.where(np.isfinite(tops), tops, np.inf)))
    worst = float(tops[k])
    limit = Z_GROWTH * max(1.0, float(np.linalg.norm(z0)))
    ok = bool(np.isfinite(worst) and worst <= limit)
    return Check(
        "zero dynamics: z bounded over X (A2, BIBS)",
        f"max ‖z(t)‖ = {worst:.4g} over t in [0, {T:g}] from z(0) = {_vec(z0)}, x held at "
        f"{X.shape[0]} points of X (worst x = {_vec(np.asarray(X[k]))})",
        f"<= {Z_GROWTH:g} max(1, ‖z(0)‖) = {limit:.4g}",
        ok,
        ""
        if ok
        else "z grows without bound for x in X: the zero dynamics are not bounded-input "
        "bounded-state (A2), and the run will leave X or diverge",
    )


# --- the total uncertainty against M_{n+1} --------------------------------------------------------
def _xext(plant: Plant, lr: Learner, tc: Any, xs: Any, zs: Any, ts: Any) -> Any:
    """x_{n+1} = (Δf + Δg û0(x, Θc)) g0/g at each (x, z, t) (module notes)."""
    nom = lr.nominal

    def one(x: Any, z: Any, t: Any) -> Any:
        w = plant.disturbance(t)
        g0 = nom.g0(x)
        df = plant.f(x, z, w, t) - nom.f0(x)
        g = plant.g(x, z, w, t)
        return (df + (g - g0) * lr.policy(x, tc)) * g0 / g

    return jax.vmap(one)(xs, zs, ts)


def total_uncertainty_bound(exp: Experiment, theta_c: Any) -> tuple[float, np.ndarray, float]:
    """sup |x_{n+1}| over X × Z × [0, t_final] (sampled) for the policy û0(·, ``theta_c``), the
    state where it is largest, and |x_{n+1}| at x(0), z(0), t = 0 (module notes)."""
    plant = exp.plant
    lr = exp.controller.learner
    xext = cached_closure(_xext, plant, lr, jnp.asarray(theta_c, dtype=float))  # constants
    box = np.asarray(exp.set_box, dtype=float)
    X = sample_box(box, max_points=2000)
    Z = z_samples(plant.p, exp.z_bound)
    dense = np.linspace(0.0, exp.t_final, 4001)  # and the times where ω is extreme
    w = np.asarray(disturbance_at(plant, dense))
    T = np.unique(np.concatenate([np.linspace(0.0, exp.t_final, 33),
                                  dense[[int(np.argmin(w)), int(np.argmax(w))]]]))  # fmt: skip
    xs = np.repeat(X, Z.shape[0] * T.size, axis=0)
    zs = np.tile(np.repeat(Z, T.size, axis=0), (X.shape[0], 1))
    ts = np.tile(T, X.shape[0] * Z.shape[0])
    v = np.abs(np.asarray(xext(xs, zs, ts)))
    v = np.where(np.isfinite(v), v, np.inf)
    k = int(np.argmax(v))
    z0 = np.asarray(exp.z0, dtype=float).reshape(1, -1)
    x0 = np.asarray(exp.x0, dtype=float).reshape(1, -1)
    # x(0), z(0), t = 0 as constants too: XLA folds it op by op, as eagerly (no fused multiply-add
    # between f and f0, whose difference is 0 when Δf is): 0 stays 0
    start = cached_closure(_xext, plant, lr, jnp.asarray(theta_c, dtype=float), x0, z0, np.zeros(1))
    at0 = float(np.abs(np.asarray(start()))[0])
    return float(v[k]), xs[k], at0


def total_uncertainty_check(exp: Experiment) -> list[Check]:
    """M_{n+1} >= sup |x_{n+1}| for the initial and the learned policy (module notes)."""
    M = float(np.asarray(exp.controller.eso.M, dtype=float)[-1])
    pols: list[tuple[str, Any]] = [("Θc(0)", exp.state0.theta_c)]
    if exp.theta_ref is not None:
        pols.append(("Θ* ([reference])", exp.theta_ref))
    out = []
    level: Level
    for label, th in pols:
        sup, at, at0 = total_uncertainty_bound(exp, th)
        if not math.isfinite(M):
            level, ok, note = (
                "warn",
                False,
                (
                    "observer M_{n+1} not given: x̄_{n+1} is not bounded, and the observer's health "
                    "has no bound to be judged against (docs/observer-health.md)"
                ),
            )
        elif not at0 <= M:
            level, ok, note = (
                "fail",
                False,
                (
                    "above M_{n+1} already at x(0): x̄_{n+1} = M_{n+1} s(x̂_{n+1}/M_{n+1}) cannot "
                    "cancel it (eq. (27), (28))"
                ),
            )
        elif not sup <= M:
            level, ok, note = (
                "warn",
                False,
                (
                    f"above M_{{n+1}} at x = {_vec(at)} in X: x̄_{{n+1}} saturates there and the "
                    "cancellation of eq. (27) is partial (Remark 8 asks M_{n+1} >= sup |x_{n+1}|)"
                ),
            )
        else:
            level, ok, note = "pass", True, ""
        out.append(Check(
            f"M_{{n+1}} >= sup |x_{{n+1}}| over X, policy {label} (eq. (8), (28))",
            f"sup |Δf + Δg u| = {sup:.4g} (at x(0): {at0:.4g}), M_{{n+1}} = {M:g}",
            "M_{n+1} >= sup |x_{n+1}|", ok, note, level,
        ))  # fmt: skip
    return out


# --- the initial state ----------------------------------------------------------------------------
def initial_state_checks(exp: Experiment) -> list[Check]:
    """x(0) inside X (and finite), x̂(0) finite and inside the output bounds M_i."""
    box = np.asarray(exp.set_box, dtype=float)
    x0 = np.asarray(exp.x0, dtype=float).reshape(-1)
    inside = bool(np.isfinite(x0).all() and (x0 >= box[:, 0]).all() and (x0 <= box[:, 1]).all())
    xh = np.asarray(exp.state0.xhat, dtype=float).reshape(-1)
    M = np.asarray(exp.controller.eso.M, dtype=float).reshape(-1)
    bound = float(exp.options.divergence_bound)
    finite = bool(np.isfinite(xh).all() and (np.abs(xh) < bound).all())
    within = finite and bool((np.abs(xh) <= M).all())
    return [
        Check("x(0) inside X", f"x(0) = {_vec(x0)}, X = {box.tolist()}", "x(0) in X", inside,
              "" if inside else "the run starts outside the set the learning and the "
              "assumptions are stated on"),
        Check("x̂(0) finite and inside the output bounds M_i (eq. (28))",
              f"x̂(0) = {_vec(xh)}, M = {_vec(M)}", "|x̂_i(0)| <= M_i", within,
              "" if finite else f"not finite or beyond divergence_bound = {bound:g}: the run "
              "stops at t = 0",
              None if within or not finite else "warn"),
    ]  # fmt: skip


# --- what the solver can integrate ----------------------------------------------------------------
def integrability_checks(exp: Experiment) -> list[Check]:
    """The ESO's gains l_i/ε^i finite, and ε against the solver's step budget (module notes)."""
    eso = exp.controller.eso
    eps = float(eso.eps)
    L = np.asarray(eso.L, dtype=float)
    with np.errstate(over="ignore", divide="ignore"):
        gains = L / eps ** np.arange(1, L.size + 1)
    finite = bool(np.isfinite(gains).all() and np.abs(gains).max() < 1e300)
    out = [Check("ESO gains l_i/ε^i finite", f"max l_i/ε^i = {np.abs(gains).max():.4g}",
                 "finite (< 1e300)", finite,
                 "" if finite else f"ε = {eps:g} is too small for float64")]  # fmt: skip
    opts = exp.options
    r = STABILITY.get(opts.solver, 2.0)
    rho = float(np.abs(np.linalg.eigvals(observer_matrix(L))).max())
    T = float(exp.t_final)
    if opts.dt is not None:
        lim = r * eps / rho
        ok = opts.dt <= lim
        why = "" if ok else "the ESO is unstable in the solver: the run diverges"
        out.append(Check(f"fixed step dt vs ε ({opts.solver})",
                         f"dt = {opts.dt:g}, r ε / ρ(E) = {lim:.4g}", "dt <= r ε / ρ(E)", ok,
                         why))  # fmt: skip
    else:
        need = T * rho / (eps * r) if finite else math.inf
        ok = need <= opts.max_steps
        eps_min = T * rho / (r * opts.max_steps)
        out.append(Check(f"steps the ESO needs vs max_steps ({opts.solver})",
                         f"at least t_final ρ(E) / (ε r) = {need:.4g} steps; max_steps = "
                         f"{opts.max_steps}", f"<= max_steps (ε >= {eps_min:.3g})", ok,
                         "" if ok else "the run can only stop on its step budget"))  # fmt: skip
    return out


def assumption_checks(exp: Experiment) -> list[Check]:
    """Every line of this module, in the report's order."""
    return [
        disturbance_check(exp),
        *initial_state_checks(exp),
        *integrability_checks(exp),
        *zero_dynamics_checks(exp),
        *total_uncertainty_check(exp),
    ]
