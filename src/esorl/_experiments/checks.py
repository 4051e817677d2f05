"""Checks before simulating: A3 (eq. (29)), A4 (eq. (30)), E Hurwitz, the Remark 8 bounds, the gain
conditions of eq. (47), the admissibility of the initial policy and the reference's validity.

The pieces live in their own modules (:mod:`~esorl._experiments.gain_ratio` A3,
:mod:`~esorl._experiments.gain_conditions` eq. (47), :mod:`~esorl._experiments.admissibility`);
the learning rates and the other equilibria are in :mod:`esorl._experiments.diagnostics`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._config.experiment import Experiment
from esorl._core.learning import Learner
from esorl._core.observer import observer_matrix
from esorl._core.points import HistoryStack, RandomPoints, check_segments
from esorl._experiments.admissibility import admissibility_check
from esorl._experiments.assumptions import assumption_checks
from esorl._experiments.gain_conditions import gain_condition_checks
from esorl._experiments.gain_ratio import control_gain_ratio, disturbance_range
from esorl._experiments.report import Check, sample_box
from esorl._experiments.sample_time import sample_time_check
from esorl._loops.baselines import is_linear_nominal
from esorl._loops.segmented import a4_of_draws

__all__ = ["Check", "check_experiment", "control_gain_ratio", "disturbance_range", "sample_box"]


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _start_terms(lr: Learner, theta_c: Array, Gamma: Array) -> tuple[Array, Array, Array]:
    """A4 (eq. (30)) at Θc, Γ, and the μ_i, ρ_i it is made of (one compiled program)."""
    gi = lr.grid_terms(jnp.zeros(lr.size), theta_c, Gamma)
    return lr.a4(theta_c, Gamma), gi.mu, gi.rho


@cached_jit  # filter_jit, its trace kept by the export cache
def _box_values(lr: Learner, Xs: Array) -> tuple[Array, Array, Array]:
    """f0, g0 (raw, unsaturated) and Q at each row of ``Xs``."""
    nom = lr.nominal
    return jax.vmap(nom.f0_raw)(Xs), jax.vmap(nom.g0_raw)(Xs), jax.vmap(lr.cost.Q)(Xs)


@cached_jit  # filter_jit, its trace kept by the export cache
def _grid_errors(lr: Learner, theta: Array) -> tuple[Array, Array]:
    """δ_i at Θv = Θc = ``theta`` on the data grid and Q at its points."""
    gi = lr.grid_terms(theta, theta, jnp.zeros((lr.size, lr.size)))
    return gi.delta, jax.vmap(lr.cost.Q)(lr.points)


def reference_check(exp: Experiment) -> Check | None:
    """``[reference] care = true`` on a nonlinear nominal model: Θ* is the linearisation's only."""
    ref = exp.config.get("reference", {}) if isinstance(exp.config, dict) else {}
    box = np.asarray(exp.set_box, dtype=float)
    lr = exp.controller.learner
    if not (isinstance(ref, dict) and ref.get("care")) or exp.theta_ref is None:
        return None
    if is_linear_nominal(lr.nominal, box):
        return None
    d, q = _grid_errors(lr, np.asarray(exp.theta_ref, dtype=float))
    delta = np.abs(np.asarray(d))
    qmax = float(np.abs(np.asarray(q)).max())
    exact = bool(delta.max() <= 1e-8 * (1.0 + qmax))
    what = (
        "here they happen to solve the HJB on the grid (its Bellman errors vanish), so Θ* is "
        "V*'s weights as far as the grid can tell"
        if exact
        else "exact only near the origin: the errors against Θ* and the rate at Θ* measure the "
        "distance to that, not to V*; give [reference] theta when V* is known"
    )
    return Check(
        "[reference] care = true, nonlinear nominal model",
        f"grid Bellman error at Θ*: max {delta.max():.3g}, RMS {np.sqrt(np.mean(delta**2)):.3g} "
        f"(max Q on the grid {qmax:.3g})",
        "Θ* solves the HJB (a linear nominal model, or zero Bellman errors)",
        exact,
        "Θ* is the CARE value function of the nominal model linearised at 0, projected on the "
        f"basis; {what}",
        "info" if exact else "warn",
    )


def check_experiment(exp: Experiment) -> list[Check]:
    """Run every check of the experiment before its run and return the report lines.

    Only the admissibility line simulates (the nominal closed loop, no ESO, no learning).
    """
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
            "A3: k_g (eq. (29))",
            f"{kg:.4g}",
            "< 1",
            kg < 1,
            f"max|g-g0| = {info['max_mismatch']:.4g} at t = {info['at']['t']:.4g} "
            f"(w = {info['at']['w']:.3g}), min|g0| = {info['min_abs_g0']:.4g}; over x in X, "
            f"‖z‖ <= {info['z_bound']:.3g}, t in [0, {exp.t_final:g}] with w = ω(t) "
            f"(W = [{info['W'][0]:.3g}, {info['W'][1]:.3g}])",
        )
    )
    a4_, mu, rho = _start_terms(lr, exp.state0.theta_c, exp.state0.Gamma)
    a4 = float(a4_)
    mu, rho = np.asarray(mu), np.asarray(rho)
    S = np.einsum("ni,nj->ij", mu / rho[:, None], mu)
    top = float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1]) / lr.points.shape[0]
    ok4 = a4 > 1e-9 * max(top, 1e-300)
    sched = exp.points_schedule
    if isinstance(sched, HistoryStack):  # no points before the run: the stack fills along it
        out.append(
            Check(
                "A4 of the history stack (eq. (30))",
                "not known before the run",
                "> 0 once the stack holds states that excite the basis",
                True,
                f"N = {sched.points} states x̄ recorded every T_r = {sched.record:g} s (full after "
                f"{(sched.points - 1) * sched.record:g} s), rule {sched.rule!r}; the run's a4 "
                "series gives A4 over time",
                level="info",
            )
        )
    else:
        out.append(
            Check(
                "A4 at Θc(0), Γ(0) (eq. (30))"
                + (", first draw" if isinstance(sched, RandomPoints) else ""),
                f"{a4:.4g}",
                "> 0 (not zero to rounding)",
                ok4,
                f"largest eigenvalue/N = {top:.4g}",
            )
        )
    if isinstance(sched, RandomPoints):
        first, low, k_low = a4_of_draws(
            lr, sched, exp.t_final, exp.state0.theta_c, exp.state0.Gamma
        )
        out.append(
            Check(
                "A4 at Θc(0), Γ(0) over the redrawn points (eq. (30))",
                f"smallest {low:.4g} (draw {k_low}, t = {k_low * sched.redraw:g} s); first "
                f"{first:.4g}",
                "> 0 for every draw in the horizon",
                low > 1e-9 * max(top, 1e-300),
                f"{check_segments(exp.t_final, sched)} draws of N = {sched.points} uniform points, "
                f"every T_d = {sched.redraw:g} s, seed {sched.seed}",
            )
        )
    N, l = lr.points.shape[0], lr.size
    out.append(
        Check("data points N vs basis size l", f"N = {N}, l = {l}", "N >> l (Remark 4)", N >= 2 * l)
    )
    f0_, g0_, q_ = _box_values(lr, sample_box(box))
    f0, g0, q = np.abs(np.asarray(f0_)), np.asarray(g0_), np.asarray(q_)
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
    # M_i = sup_X |x_i| (the paper's own Example 1: M = 2 on X = [-2, 2]²) only makes the smooth
    # saturation act at the edge of X: a warning; M_i below it cuts states inside X: a failure.
    edge = not ok52 and bool(np.all(M[:-1] >= sup_x))
    out.append(
        Check(
            "M_i > sup_X |x_i| (eq. (52))",
            f"M = {M[:-1].tolist()}, sup|x| = {sup_x.tolist()}",
            "M_i > sup|x_i|",
            ok52,
            "M_i = sup_X |x_i|: the output saturation (eq. (28)) acts at the edge of X only"
            if edge
            else "",
            "warn" if edge else None,
        )
    )
    out.append(Check("Q(x) >= 0 on X", f"min Q = {q.min():.4g}", ">= 0", bool(q.min() >= -1e-12)))
    ref = reference_check(exp)
    if ref is not None:
        out.append(ref)
    out += gain_condition_checks(exp)
    out.append(admissibility_check(exp))
    out += assumption_checks(exp)  # x(0), x̂(0), ε vs the solver, zero dynamics, M_{n+1}
    st = sample_time_check(exp)  # [loop] sample_time vs the observer scheme (issue 14)
    if st is not None:
        out.append(st)
    return out
