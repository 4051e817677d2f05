"""Checks before simulating: A3 (eq. 29), A4 (eq. 30), E Hurwitz and the Remark 8 bounds."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._config.experiment import Experiment
from esorl._core.observer import observer_matrix


@dataclass
class Check:
    """One line of the report: what was checked, the value found, the requirement, pass/fail."""

    name: str
    value: str
    requirement: str
    ok: bool
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "value": self.value,
            "requirement": self.requirement,
            "ok": self.ok,
            "note": self.note,
        }


def sample_box(box: np.ndarray, max_points: int = 20000, max_per_axis: int = 41) -> np.ndarray:
    """A uniform grid over the box with at most ``max_points`` points (endpoints included)."""
    n = box.shape[0]
    a = int(max(2, min(max_per_axis, np.floor(max_points ** (1.0 / n)))))
    axes = [np.linspace(lo, hi, a) for lo, hi in box]
    return np.array(list(itertools.product(*axes)))


def _z_samples(p: int, c_z: float) -> np.ndarray:
    if p == 0:
        return np.zeros((1, 0))
    a = 5 if p <= 3 else 3
    pts = np.array(list(itertools.product(*[np.linspace(-c_z, c_z, a)] * p)))
    return pts[np.linalg.norm(pts, axis=1) <= c_z * (1 + 1e-12)]


def disturbance_range(exp: Experiment, samples: int = 4001) -> tuple[float, float]:
    """[min, max] of ω(t) over t in [0, t_final] (the compact set W of Section III-B), sampled."""
    t = jnp.linspace(0.0, exp.t_final, samples)
    w = np.asarray(jax.vmap(exp.plant.disturbance)(t))
    return float(w.min()), float(w.max())


def control_gain_ratio(exp: Experiment) -> tuple[float, dict[str, Any]]:
    """k_g of eq. (29): max over Ξ = X × Z × W of |g - g0(x)|, over min over X of |g0(x̄)|.

    Both extrema are found by dense sampling followed by a bounded local optimisation
    (SciPy L-BFGS-B) from the best samples; Z is the box of half-width ``z_bound`` intersected with
    the ball (the optimiser works on the box, a slight over-estimate of the ball's maximum).
    """
    from scipy.optimize import minimize

    plant = exp.plant
    nom = exp.controller.nominal
    n, p = plant.n, plant.p
    X = sample_box(exp.set_box, max_points=4000)
    Z = _z_samples(p, exp.z_bound)
    wlo, whi = disturbance_range(exp)
    W = np.linspace(wlo, whi, 11)
    xs, zs, ws = (np.array(v) for v in zip(*itertools.product(X, Z, W), strict=True))

    def mismatch(x, z, w):
        return jnp.abs(plant.g(x, z, w, jnp.zeros(())) - nom.g0(x))

    num = np.asarray(jax.vmap(mismatch)(jnp.asarray(xs), jnp.asarray(zs), jnp.asarray(ws)))
    Xg = sample_box(exp.set_box)
    g0 = np.abs(np.asarray(jax.vmap(nom.g0)(jnp.asarray(Xg))))

    def neg_mismatch(v):
        return -float(mismatch(jnp.asarray(v[:n]), jnp.asarray(v[n : n + p]), jnp.asarray(v[-1])))

    bounds_num = [tuple(b) for b in exp.set_box] + [(-exp.z_bound, exp.z_bound)] * p
    bounds_num += [(wlo, whi)]
    best_num = float(num.max())
    for i in np.argsort(num)[-3:]:
        v0 = np.concatenate([xs[i], zs[i], [ws[i]]])
        res = minimize(neg_mismatch, v0, method="L-BFGS-B", bounds=bounds_num)
        best_num = max(best_num, -float(res.fun))
    best_g0 = float(g0.min())
    for i in np.argsort(g0)[:3]:
        res = minimize(
            lambda v: float(jnp.abs(nom.g0(jnp.asarray(v)))),
            Xg[i],
            method="L-BFGS-B",
            bounds=[tuple(b) for b in exp.set_box],
        )
        best_g0 = min(best_g0, float(res.fun))
    kg = best_num / best_g0
    return kg, {
        "max_mismatch": best_num,
        "min_abs_g0": best_g0,
        "W": [wlo, whi],
        "z_bound": exp.z_bound,
        "samples": int(num.size),
    }


def check_experiment(exp: Experiment) -> list[Check]:
    """Run every check that needs no simulation and return the report lines."""
    ctrl = exp.controller
    lr = ctrl.learner
    nom = ctrl.nominal
    box = exp.set_box
    out: list[Check] = []
    eig = np.linalg.eigvals(observer_matrix(np.asarray(ctrl.eso.L)))
    out.append(
        Check(
            "E Hurwitz (ESO)",
            f"max Re λ(E) = {eig.real.max():.4g}",
            "< 0",
            bool(eig.real.max() < 0),
            f"L = {np.asarray(ctrl.eso.L).tolist()}",
        )
    )
    eps = float(ctrl.eso.eps)
    out.append(Check("ε", f"{eps:g}", "0 < ε < 1", 0 < eps < 1))
    kg, info = control_gain_ratio(exp)
    out.append(
        Check(
            "A3: k_g (eq. 29)",
            f"{kg:.4g}",
            "< 1",
            kg < 1,
            f"max|g-g0| = {info['max_mismatch']:.4g}, min|g0| = {info['min_abs_g0']:.4g}, "
            f"W = [{info['W'][0]:.3g}, {info['W'][1]:.3g}], ‖z‖ <= {info['z_bound']:.3g}",
        )
    )
    a4 = float(lr.a4(exp.state0.theta_c, exp.state0.Gamma))
    gi = lr.grid_terms(jnp.zeros(lr.size), exp.state0.theta_c, exp.state0.Gamma)
    S = np.einsum("ni,nj->ij", np.asarray(gi.mu / gi.rho[:, None]), np.asarray(gi.mu))
    top = float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1]) / lr.points.shape[0]
    ok4 = a4 > 1e-9 * max(top, 1e-300)
    out.append(
        Check(
            "A4 at Θc(0), Γ(0) (eq. 30)",
            f"{a4:.4g}",
            "> 0 (not zero to rounding)",
            ok4,
            f"largest eigenvalue/N = {top:.4g}",
        )
    )
    N, l = lr.points.shape[0], lr.size
    out.append(
        Check("data points N vs basis size l", f"N = {N}, l = {l}", "N >> l (Remark 4)", N >= 2 * l)
    )
    Xs = jnp.asarray(sample_box(box))
    f0 = np.abs(np.asarray(jax.vmap(nom.f0_raw)(Xs)))
    g0 = np.asarray(jax.vmap(nom.g0_raw)(Xs))
    Mf, Mg = float(nom.Mf), float(nom.Mg)
    out.append(
        Check(
            "M_f >= sup_X |f0| (Remark 8)",
            f"sup|f0| = {f0.max():.4g}, M_f = {Mf:g}",
            "M_f >= sup|f0|",
            bool(f0.max() <= Mf),
        )
    )
    out.append(
        Check(
            "M_g >= sup_X |g0| (Remark 8)",
            f"sup|g0| = {np.abs(g0).max():.4g}, M_g = {Mg:g}",
            "M_g >= sup|g0|",
            bool(np.abs(g0).max() <= Mg),
        )
    )
    out.append(
        Check(
            "g0 != 0 on X",
            f"min|g0| = {np.abs(g0).min():.4g}",
            "> 0, one sign",
            bool(np.abs(g0).min() > 0 and (g0.min() > 0 or g0.max() < 0)),
        )
    )
    M = np.asarray(ctrl.eso.M)
    sup_x = np.abs(box).max(axis=1)
    ok52 = bool(np.all(M[:-1] > sup_x))
    out.append(
        Check(
            "M_i > sup_X |x_i| (eq. 52)",
            f"M = {M[:-1].tolist()}, sup|x| = {sup_x.tolist()}",
            "M_i > sup|x_i|",
            ok52,
        )
    )
    q = np.asarray(jax.vmap(lr.cost.Q)(Xs))
    out.append(Check("Q(x) >= 0 on X", f"min Q = {q.min():.4g}", ">= 0", bool(q.min() >= -1e-12)))
    return out
