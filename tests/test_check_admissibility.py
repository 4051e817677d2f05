"""Is the initial policy admissible? The nominal closed loop under û0(·, Θc(0)) from the grid.

Ground truth by hand: along x2 = 0 the nominal closed loop of Example 1 with the 7-term basis and
all weights 0.5 has ẋ2 = x1 (g0²(1 - x1)/4 - 1) (φ_x B at x2 = 0 is [0, 0, 0, 0, x1, 0, x1²]),
so its nonzero equilibria solve g0(x1)² (1 - x1) = 4, g0 = cos 2x1 + 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from esorl import load_experiment
from esorl._experiments.admissibility import admissibility_check, initial_policy

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def basis7():
    return load_experiment(EXAMPLES / "example1_basis7.toml")


@pytest.fixture(scope="module")
def chain4():
    return load_experiment(EXAMPLES / "chain4.toml")


def _equilibria_on_x1_axis() -> list[float]:
    def h(x1):
        return (np.cos(2 * x1) + 2) ** 2 * (1 - x1) - 4

    xs = np.linspace(-2, 2, 4001)
    v = h(xs)
    pairs = zip(xs, xs[1:], v, v[1:], strict=False)
    return [brentq(h, a, b) for a, b, va, vb in pairs if va * vb < 0]


def test_example1_basis7_start_is_not_admissible_16_of_24_grid_points_escape(basis7):
    r = initial_policy(basis7)
    assert r["points"] == 24 and r["to_origin"] == 0
    assert r["escaped"] == 16
    assert r["elsewhere"] == 8
    # the 8 others stall at x1 ≈ 0.43 or -1.12, x2 = 0: the roots of g0²(1 - x1) = 4 in X
    # (the third root in X, x1 = -1.875, is an unstable equilibrium: nothing stays there)
    roots = _equilibria_on_x1_axis()
    assert len(roots) == 3
    ends = {min(roots, key=lambda x: abs(x - e[0])) for e in r["end_states"]}
    assert {round(x, 2) for x in ends} == {0.43, -1.12}
    for end in r["end_states"]:
        assert abs(end[1]) < 0.02
        assert min(abs(end[0] - x) for x in roots) < 0.02


def test_example1_start_is_not_admissible_either_as_the_paper_says(example1):
    """Θc(0) = 0.5: the closed loop linearised at 0 is A = [[0, 1], [1.25, -1.5]] (by hand:
    f0 ≈ 3.5x1 + 3x2, g0 û0 ≈ -4.5(0.5x1 + x2)), eigenvalue (-1.5 + √7.25)/2 > 0."""
    r = initial_policy(example1)
    assert r["linear_rate"] == pytest.approx((-1.5 + np.sqrt(7.25)) / 2, rel=1e-6)
    assert r["to_origin"] == 0
    row = admissibility_check(example1)
    assert not row.ok and row.level == "warn"
    assert "does not by itself predict a failure" in row.note


def test_the_ideal_weights_give_an_admissible_policy(basis7):
    r = initial_policy(basis7, theta_c=basis7.theta_ref)
    assert r["to_origin"] == r["points"] == 24


def test_the_chain_start_is_admissible_though_slow(chain4):
    """Θc(0) = 0.5 on the chain: u0 = -0.5(x1 + x2 + x3 + 2x4), so x'''' = -(2x1 + 4x2 + 4x3 +
    4x4): characteristic polynomial s⁴ + 4s³ + 4s² + 4s + 2 (by hand)."""
    r = initial_policy(chain4)
    assert r["linear_rate"] == pytest.approx(np.roots([1, 4, 4, 4, 2]).real.max(), rel=1e-6)
    assert r["to_origin"] == r["points"] == 80
    row = admissibility_check(chain4)
    assert row.ok and row.level == "pass"
