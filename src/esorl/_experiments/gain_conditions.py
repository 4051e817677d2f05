"""The sufficient gain conditions of eq. (47), with the numbers they are made of.

    β > ς1 χ1 ‖Θ‖ + ς1 λc1,   λv2 > 5 λv1 / (4 c γ ς0),   λc1 > 3 χ1 ‖Θ‖,

    χ1 = λv1 / (8 √(γ ς0)) sup_X ‖G_t‖ + λv2 / (8 √(γ ς0)) max_i ‖G_i‖       (after eq. (46)).

- c is the A4 quantity (1/N) λmin Σ μ_i μ_iᵀ/ρ_i of eq. (30) at Θc(0), Γ(0) (eq. (30) asks its
  infimum over t, which no check before the run can know).
- ς0 is the lower bound ς0 I <= Γ(t) of eq. (54), derived from eq. (16): while the indicator is on,
  d(Γ⁻¹)/dt = -β Γ⁻¹ + λv1 μμᵀ/ρ², and ρ = 1 + γ μᵀΓμ >= 1 + γ ‖μ‖²/‖Γ⁻¹‖ gives
  ‖μ‖²/ρ² <= ‖Γ⁻¹‖/(4γ), so d‖Γ⁻¹‖/dt <= (λv1/(4γ) - β) ‖Γ⁻¹‖. With β >= λv1/(4γ), ‖Γ⁻¹‖ never
  exceeds its start (and Γ is frozen when the indicator is off): ς0 = λmin Γ(0). Otherwise eq. (16)
  gives only ς0(t) = λmin Γ(0) exp(-(λv1/(4γ) - β) t), used at t = t_final.
- G_t, G_i = φ_x B g0 R⁻¹ g0 Bᵀ φ_xᵀ (eq. (17)) have norm g0(x)²/R ‖φ_x(x) B‖²: sup over a sample
  of X (its box) and max over the data points.
- ‖Θ‖ from ``[reference]``; without one, the CARE value of the linearised nominal model in the
  basis when the basis holds it, else ‖Θc(0)‖ (said in the report).

The conditions are sufficient (Theorem 1's proof), not necessary: the paper's own gains violate the
first by three orders of magnitude (ς1 λc1 = 2·10⁵ against β = 100) and Example 1 converges.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.errors import ConfigError
from esorl._base.export_cache import cached_jit
from esorl._config.experiment import Experiment
from esorl._core.basis import grid
from esorl._core.learning import Learner
from esorl._core.rates import a4_program
from esorl._core.reference import care, weights_in_basis
from esorl._experiments.report import Check, sample_box

SUFFICIENT = (
    "sufficient, not necessary (Theorem 1, eq. (46)-(47)): a violation does not predict a failure"
)


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _g_norm(learner: Learner, pts: Array) -> Array:
    def one(x):
        b = learner.basis.jacobian(x)[:, -1]
        return learner.nominal.g0(x) ** 2 / learner.cost.R * jnp.sum(b * b)

    return jax.vmap(one)(pts)


def g_norm(learner: Learner, pts: np.ndarray) -> np.ndarray:
    """‖G(x)‖ = g0(x)²/R ‖φ_x(x) B‖² at each point (G_t, G_i of eq. (17))."""
    return np.asarray(_g_norm(learner, np.asarray(pts, dtype=float)))


def theta_norm(exp: Experiment) -> tuple[float, str]:
    """‖Θ‖ and where it comes from (see the module docstring)."""
    if exp.theta_ref is not None:
        return float(np.linalg.norm(exp.theta_ref)), "[reference]"
    lr = exp.controller.learner
    try:
        P, _ = care(lr.nominal, lr.cost)
        th = weights_in_basis(P, lr.basis, grid(exp.set_box, 4))
        return float(np.linalg.norm(th)), "no [reference]: CARE of the linearised nominal model"
    except (ConfigError, ValueError, np.linalg.LinAlgError):
        th0 = np.asarray(exp.state0.theta_c)
        return float(np.linalg.norm(th0)), "no [reference], basis without xᵀPx: ‖Θc(0)‖"


def ingredients(exp: Experiment) -> dict[str, Any]:
    """c, ς0, ς1, χ1, ‖Θ‖ and the gains: everything eq. (47) is made of."""
    lr = exp.controller.learner
    k = lr.gains
    lv1, lv2, lc1 = float(k.lambda_v1), float(k.lambda_v2), float(k.lambda_c1)
    gam, beta, s1 = float(k.gamma), float(k.beta), float(k.gamma_bound)
    G0 = np.asarray(exp.state0.Gamma)
    l0 = float(np.linalg.eigvalsh(0.5 * (G0 + G0.T))[0])
    growth = lv1 / (4 * gam) - beta
    s0 = l0 if growth <= 0 else l0 * float(np.exp(-growth * exp.t_final))
    box_pts = sample_box(exp.set_box, max_points=4000)
    both = g_norm(lr, np.concatenate([box_pts, np.asarray(lr.points)]))  # one program, one call
    gt, gi = float(both[: len(box_pts)].max()), float(both[len(box_pts) :].max())
    root = float(np.sqrt(gam * s0))
    chi1 = (lv1 * gt + lv2 * gi) / (8 * root) if root > 0 else float("inf")  # ς0 may underflow
    th, th_src = theta_norm(exp)
    c = float(a4_program(lr, exp.state0.theta_c, exp.state0.Gamma))
    c_frozen = float(a4_program(lr, exp.state0.theta_c, s1 * np.eye(lr.size)))
    return {
        "lambda_v1": lv1, "lambda_v2": lv2, "lambda_c1": lc1, "gamma": gam, "beta": beta,
        "sigma1": s1, "sigma0": s0, "sigma0_uniform": growth <= 0, "chi1": chi1,
        "sup_Gt": gt, "max_Gi": gi, "theta_norm": th, "theta_source": th_src,
        "c": c, "c_at_sigma1": c_frozen,
    }  # fmt: skip


def gain_condition_checks(exp: Experiment) -> list[Check]:
    """The report lines: what eq. (47) is made of, then its three inequalities (the paper's law
    only: with another ``[learning] law`` one line says that eq. (47) does not apply)."""
    law = exp.controller.learner.law.name
    if law != "paper":
        return [
            Check(
                "eq. (47) (gain conditions)",
                "not applicable",
                "law = 'paper'",
                True,
                f"[learning] law = {law!r}: eq. (47) is Theorem 1's condition for eq. (15)-(17)",
                "info",
            )
        ]
    d = ingredients(exp)
    s1, chi1, th, c, s0 = d["sigma1"], d["chi1"], d["theta_norm"], d["c"], d["sigma0"]
    if d["sigma0_uniform"]:
        s0_src = "λmin Γ(0) (eq. (16) keeps ‖Γ⁻¹‖ <= ‖Γ⁻¹(0)‖ since β >= λv1/(4γ))"
    else:
        s0_src = (
            "λmin Γ(0) exp(-(λv1/(4γ) - β) t_final): β < λv1/(4γ), eq. (16) gives no lower bound "
            "for all t"
        )
    out = [
        Check(
            "eq. (47) inputs",
            f"c = {c:.3g}, ς0 = {s0:.3g}, ς1 = {s1:.3g}, χ1 = {chi1:.3g}, ‖Θ‖ = {th:.3g}",
            "c > 0, ς0 > 0",
            bool(c > 0 and s0 > 0),
            f"c = A4 (eq. (30)) at Θc(0), Γ(0) (at Γ = ς1 I: {d['c_at_sigma1']:.3g}); "
            f"ς0 = {s0_src}; "
            f"χ1 = (λv1 sup_X‖G_t‖ + λv2 max_i‖G_i‖)/(8√(γς0)), sup‖G_t‖ = {d['sup_Gt']:.3g} "
            f"(a sample of X), max‖G_i‖ = {d['max_Gi']:.3g}; ‖Θ‖ from {d['theta_source']}",
            None if c > 0 and s0 > 0 else "warn",
        )
    ]
    beta_rhs = (s1 * chi1 * th, s1 * d["lambda_c1"])
    den = 4 * c * d["gamma"] * s0  # 0 when ς0 underflows (β << λv1/(4γ) over a long t_final)
    v2_rhs = 5 * d["lambda_v1"] / den if den > 0 else float("inf")
    rows = [
        (
            "eq. (47): β > ς1 χ1‖Θ‖ + ς1 λc1",
            d["beta"],
            "β",
            sum(beta_rhs),
            f"ς1χ1‖Θ‖ = {beta_rhs[0]:.3g}, ς1λc1 = {beta_rhs[1]:.3g}. The paper's own gains "
            "(β = 100, ς1 = 2000, λc1 = 100) violate it: ς1λc1 = 2·10⁵",
        ),
        ("eq. (47): λv2 > 5λv1/(4cγς0)", d["lambda_v2"], "λv2", v2_rhs, ""),
        ("eq. (47): λc1 > 3χ1‖Θ‖", d["lambda_c1"], "λc1", 3 * chi1 * th, ""),
    ]
    for name, lhs, sym, rhs, extra in rows:
        ok = bool(lhs > rhs)
        ratio = f" (short by a factor {rhs / lhs:.3g})" if not ok and lhs > 0 else ""
        out.append(
            Check(
                name,
                f"{sym} = {lhs:.4g} vs {rhs:.4g}{ratio}",
                f"{sym} > {rhs:.4g}",
                ok,
                (extra + "; " if extra else "") + SUFFICIENT,
                None if ok else "warn",
            )
        )
    return out
