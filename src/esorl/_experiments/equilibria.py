"""Report lines for the other equilibria of the learning (linear nominal model, quadratic basis).

See :mod:`esorl._experiments.riccati`: each real symmetric Riccati solution P, projected into the
basis (Θ_P), is a point where every grid Bellman error vanishes; its linearised learning rates
(:func:`esorl._core.rates.rates` at Θv = Θc = Θ_P, Γ = ς1 I) say whether the weights are drawn to
it. Eq. (17) with λc2 > 0 and its G terms shifts the exact equilibria slightly away from Θ_P.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from esorl._base.errors import ConfigError
from esorl._config.experiment import Experiment
from esorl._core.basis import grid
from esorl._core.rates import rates
from esorl._core.reference import linearize, state_cost_matrix, weights_in_basis
from esorl._experiments.report import Check
from esorl._experiments.riccati import MAX_N, is_quadratic_basis, riccati_solutions
from esorl._loops.baselines import is_linear_nominal

#: At most this many solutions get a line of their own (the summary line counts them all).
MAX_ROWS = 16


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{a:.3g}" for a in v) + "]"


def equilibrium_checks(exp: Experiment) -> list[Check]:
    """A summary line and one line per Riccati solution, or one line saying why none is listed."""
    lr = exp.controller.learner
    box = np.asarray(exp.set_box, dtype=float)
    n = lr.nominal.n
    linear = is_linear_nominal(lr.nominal, box)
    quadratic = linear and is_quadratic_basis(lr.basis, box)
    if not (linear and quadratic and n <= MAX_N):
        why = [] if linear else ["the nominal model is not linear"]
        why += [] if quadratic or not linear else ["the basis is not homogeneous quadratic"]
        why += [] if n <= MAX_N else [f"n = {n} > {MAX_N}"]
        return [
            Check(
                "other equilibria of the learning",
                "not listed",
                "linear nominal model, quadratic basis",
                True,
                "; ".join(why) + ": the equilibria are not the Riccati solutions, and are not "
                "computed",
                "info",
            )
        ]
    A, B = linearize(lr.nominal)
    Q = state_cost_matrix(lr.cost, n)
    R = np.array([[float(lr.cost.R)]])
    sols, info = riccati_solutions(A, B, Q, R)
    pts = grid(box, 4)
    th0 = np.asarray(exp.state0.theta_c)
    rows: list[tuple[Any, ...]] = []
    stab, attract, spurious, near = 0, 0, 0, (np.inf, -1)
    for k, P in enumerate(sols):
        K = np.linalg.solve(R, B.T @ P)
        cl = float(np.linalg.eigvals(A - B @ K).real.max())
        lam = float(np.linalg.eigvalsh(P)[0])
        try:
            th = weights_in_basis(P, lr.basis, pts)
        except ConfigError:
            rows.append((k, P, lam, cl, None, None))
            continue
        r = rates(lr, th, th)
        stab += cl < 0
        attract += r.slowest > 0
        spurious += r.slowest > 0 and cl >= 0
        dist = float(np.linalg.norm(th - th0))
        near = min(near, (dist, k))
        rows.append((k, P, lam, cl, th, r))
    care_first = bool(sols) and np.abs(sols[0] - info["care"]).max() <= 1e-6 * (
        1 + np.abs(info["care"]).max()
    )
    ok = spurious == 0
    extra = f"; nearest to Θ(0): #{near[1]} (‖Θ_P - Θ(0)‖ = {near[0]:.3g})" if near[1] >= 0 else ""
    if info["repeated"]:
        extra += "; repeated Hamiltonian eigenvalues: the list may be incomplete"
    out = [
        Check(
            "Riccati solutions = equilibria (linear f0, quadratic φ)",
            f"{len(sols)} real symmetric, {stab} stabilising, {attract} attracting",
            "only the stabilising one attracting",
            ok,
            f"AᵀP + PA - PBR⁻¹BᵀP + Q = 0 from the Hamiltonian's invariant subspaces (#0 is "
            f"SciPy's CARE: {'yes' if care_first else 'NO'}); at each Θ_P (Θv = Θc) every grid "
            f"Bellman error vanishes, so a small Bellman RMS does not tell them apart{extra}",
            None if ok else "warn",
        )
    ]
    for k, _P, lam, cl, th, r in rows[:MAX_ROWS]:
        label = f"Riccati solution #{k}" + (" (CARE)" if k == 0 and care_first else "")
        if th is None:
            out.append(Check(label, f"λmin(P) = {lam:.3g}", "in the basis", False,
                             "xᵀPx is not in the span of the basis", "info"))  # fmt: skip
            continue
        out.append(
            Check(
                label,
                f"rates {r.slowest:.3g} to {r.fastest:.3g}/s; λmin(P) = {lam:.3g}; "
                f"max Re λ(A - BK) = {cl:.3g}",
                "attracting: slowest > 0",
                bool(r.slowest > 0),
                f"{'P > 0' if lam > 0 else 'P indefinite'}, "
                f"{'stabilising' if cl < 0 else 'NOT stabilising'}; Θ_P = {_vec(th)}, "
                f"‖Θ_P - Θ(0)‖ = {np.linalg.norm(th - th0):.3g}",
                "info",
            )
        )
    if len(rows) > MAX_ROWS:
        left = f"{len(rows) - MAX_ROWS}"
        out.append(Check("Riccati solutions not listed", left, "", True, "", "info"))
    return out
