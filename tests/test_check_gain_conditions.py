"""Eq. (47), the sufficient gain conditions of Theorem 1, checked with their numbers.

Reference values are derived by hand from the paper's definitions (after eq. (46)): for Example 1
with the known basis φ = [x1², x1x2, x2²], φ_x B = ∂φ/∂x2 = [0, x1, 2x2], so
‖G(x)‖ = g0(x)² (x1² + 4x2²) / R, largest on X = [-2, 2]² at x = (0, ±2): 3² · 16 = 144.
"""

from __future__ import annotations

import numpy as np
import pytest

from esorl._experiments.gain_conditions import gain_condition_checks, ingredients


@pytest.fixture(scope="module")
def rows(example1):
    return {c.name: c for c in gain_condition_checks(example1)}


def test_chi1_and_the_other_ingredients_match_a_hand_derivation(example1):
    d = ingredients(example1)
    assert d["sup_Gt"] == pytest.approx(144.0, rel=1e-9)
    assert d["max_Gi"] == pytest.approx(144.0, rel=1e-9)  # (0, ±2) is a point of the 5x5 grid
    assert d["sigma0"] == 100.0  # λmin Γ(0), Γ(0) = 100 I, since β = 100 >= λv1/(4γ) = 0.5
    # χ1 = (λv1 + λv2) · 144 / (8 √(γ ς0)) = 6 · 144 / (8 √50)
    assert d["chi1"] == pytest.approx(6 * 144 / (8 * np.sqrt(50.0)), rel=1e-9)
    assert d["theta_norm"] == pytest.approx(np.sqrt(1.5**2 + 2**2 + 1), rel=1e-12)
    assert d["c"] > 0


def test_the_papers_gains_violate_the_beta_condition_by_three_orders_of_magnitude(rows):
    row = rows["eq. (47): β > ς1 χ1‖Θ‖ + ς1 λc1"]
    # β = 100 against ς1 λc1 = 2000 · 100 = 2·10⁵ before the χ1 term is even added
    rhs = float(row.requirement.split(">")[1])
    assert rhs > 2e5 and rhs / 100.0 > 1e3
    assert not row.ok
    assert row.level == "warn"  # sufficient conditions: a warning, not a failure of the run
    assert "sufficient, not necessary" in row.note and "2·10⁵" in row.note


def test_the_other_two_conditions_are_reported_with_their_numbers(rows):
    d_lc1 = rows["eq. (47): λc1 > 3χ1‖Θ‖"]
    chi1 = 6 * 144 / (8 * np.sqrt(50.0))
    assert float(d_lc1.requirement.split(">")[1]) == pytest.approx(
        3 * chi1 * np.sqrt(7.25), rel=1e-3
    )
    lv2 = rows["eq. (47): λv2 > 5λv1/(4cγς0)"]
    assert lv2.value.startswith("λv2 = 5 vs ")
    assert all(r.level in ("pass", "warn") for r in rows.values())


def _lambda_min_under_worst_mu(beta: float, lam_v1=1.0, gamma=0.5, t_end=2.0, dt=1e-4):
    """Integrate eq. (16) with the μ that shrinks Γ fastest: along Γ's smallest eigenvector with
    ‖μ‖² = ‖Γ⁻¹‖/γ, the maximiser of ‖μ‖²/ρ² (indicator held on)."""
    G = 100.0 * np.eye(3)
    lows = []
    for _ in range(int(t_end / dt)):
        w, V = np.linalg.eigh(G)
        mu = np.sqrt(1.0 / (w[0] * gamma)) * V[:, 0]
        rho = 1.0 + gamma * mu @ G @ mu
        Gm = G @ mu
        G = G + dt * (beta * G - lam_v1 * np.outer(Gm, Gm) / rho**2)
        lows.append(np.linalg.eigvalsh(G)[0])
    return np.array(lows)


def test_the_lower_bound_of_gamma_follows_from_eq16_when_beta_exceeds_lambda_v1_over_4gamma():
    """ς0 = λmin Γ(0) when β >= λv1/(4γ); otherwise Γ can shrink, no faster than
    exp(-(λv1/(4γ) - β) t) (the derivation used by the check)."""
    held = _lambda_min_under_worst_mu(beta=0.5)  # = λv1/(4γ): the worst μ cannot lower λmin
    assert held.min() >= 100.0 * (1 - 1e-6)
    t = 1e-4 * np.arange(1, held.size + 1)
    fall = _lambda_min_under_worst_mu(beta=0.1)
    assert fall[-1] < 100.0 * 0.7  # below λmin Γ(0): no uniform ς0 ...
    assert (fall >= 100.0 * np.exp(-(0.5 - 0.1) * t) * (1 - 1e-3)).all()  # ... but the bound holds
