"""The rate diagnostic: the linearised learning laws (15)-(17) with the state and Γ held."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from esorl import load_experiment, rates
from esorl._core.rates import jacobian
from esorl._experiments.diagnostics import rate_checks

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# Θ* of Example 2 from SciPy's CARE (paper-notes), basis [x1², x2², x3², x1x2, x1x3, x2x3]
THETA2 = np.array([2.26694, 2.35801, 0.04695, 3.13904, 0.20000, 0.25339])


@pytest.fixture(scope="module")
def example2():
    return load_experiment(EXAMPLES / "example2.toml")


def test_example2_ideal_weights_are_the_care_solution(example2):
    """Θ* computed at load time with solve_continuous_are equals the paper's V* (corrected sign)."""
    np.testing.assert_allclose(example2.theta_ref, THETA2, atol=1e-5)


def test_critic_block_is_minus_gamma_times_the_a4_matrix(example1):
    """∂(dΘv/dt)/∂Θv = -(λv2/N) Γ Σ μ_i μ_iᵀ/ρ_i (eq. (15), δ_i linear in Θv), hand-built here."""
    lr = example1.controller.learner
    th = jnp.asarray([1.5, 2.0, 1.0])
    G = 2000.0 * jnp.eye(3)
    J = jacobian(lr, th, th, G)
    gi = lr.grid_terms(th, th, G)
    mu, rho = np.asarray(gi.mu), np.asarray(gi.rho)
    S = (mu / rho[:, None]).T @ mu
    expected = -float(lr.gains.lambda_v2) / len(mu) * 2000.0 * S
    np.testing.assert_allclose(J[:3, :3], expected, rtol=1e-10, atol=1e-12)
    # the actor pulls towards the critic at rate λc1 + λc2 (eq. (17))
    assert np.allclose(np.diag(J[3:, 3:]), -100.1, atol=0.5)


def test_example2_slowest_critic_rate_is_about_6e_minus_4_per_second(example2):
    """The independent estimate: at Θ*, Γ = ς1 I, the slowest rate is λv2 ς1 A4 ≈ 6e-4 /s."""
    r = rates(example2.controller.learner, THETA2)
    assert 5e-4 < r.slowest < 7e-4
    assert r.critic_slowest == pytest.approx(r.estimate, rel=1e-6)
    assert r.t_1pct > 4000  # thousands of seconds to 1 %: the 20 s of the paper cannot suffice


def test_example1_rates_are_fast(example1):
    """Known basis, 5x5 grid: slowest rate about 1/s at [1.5, 2, 1] (1 % within a few s)."""
    r = rates(example1.controller.learner, np.array([1.5, 2.0, 1.0]))
    assert 0.5 < r.slowest < 2.0
    assert r.t_1pct < 10


def test_two_by_two_grid_has_a_zero_rate():
    """With 4 points and 3 weights A4 is zero to rounding: a critic mode does not decay at all."""
    exp = load_experiment(EXAMPLES / "example1_grid2.toml")
    r = rates(exp.controller.learner, np.array([1.5, 2.0, 1.0]))
    assert abs(r.critic_slowest) < 1e-9 * r.critic_fastest


def test_rate_checks_report_lines(example2):
    lines = rate_checks(example2)
    assert [c.ok for c in lines] == [False, False]
    assert "slowest" in lines[1].value
