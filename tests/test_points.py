"""Data point sets whose size does not grow as aⁿ (issue 15): Sobol, Halton, uniform, Smolyak.

Reference values from outside the code: the Smolyak sizes 1 + 2n and 2n² + 2n + 1 of the nested
Clenshaw-Curtis sparse grid (counted by hand), the rank argument for A4 (N < l points cannot span
R^l; on the 2ⁿ corners x1² - x2² vanishes, so a quadratic basis has A4 = 0 there), and SciPy's
CARE for the chain's weights.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import esorl
from esorl import ConfigError, load_experiment
from esorl._core import points as P

ROOT = Path(__file__).resolve().parents[1]
CHAIN4 = ROOT / "examples" / "chains" / "chain4_sobol.toml"
BOX4 = [[-1.0, 1.0], [-2.0, 0.5], [0.0, 3.0], [-1.0, 1.0]]


@pytest.mark.parametrize("make", [P.sobol, P.halton, P.uniform])
@pytest.mark.parametrize("N", [1, 10, 37, 64])
def test_quasi_random_sets_have_n_points_inside_the_box_and_are_seeded(make, N):
    box = np.asarray(BOX4)
    pts = make(box, N, seed=3)
    assert pts.shape == (N, 4)
    assert (pts >= box[:, 0]).all() and (pts <= box[:, 1]).all()
    assert np.array_equal(pts, make(box, N, seed=3))  # deterministic
    if N > 1:
        assert not np.array_equal(pts, make(box, N, seed=4))  # the seed matters
        assert len(np.unique(pts, axis=0)) == N


def test_sobol_points_fill_the_box_evenly():
    """A quasi-random set covers each half of every axis with about half of its points."""
    box = np.asarray(BOX4)
    pts = P.sobol(box, 256, seed=0)
    mid = box.mean(axis=1)
    frac = (pts < mid).mean(axis=0)
    assert np.allclose(frac, 0.5, atol=0.02)


@pytest.mark.parametrize("n", [2, 4, 6, 8])
def test_smolyak_sizes_are_polynomial_in_n(n):
    box = np.tile([-1.0, 1.0], (n, 1))
    assert P.smolyak(box, 0).shape == (1, n)  # the centre
    assert P.smolyak(box, 1).shape == (1 + 2 * n, n)  # + the 2n face centres
    pts = P.smolyak(box, 2)
    assert pts.shape == (2 * n * n + 2 * n + 1, n)  # + (±1, ±1) per pair + (±1/√2) per axis
    assert len(np.unique(pts, axis=0)) == len(pts)
    assert (np.abs(pts) <= 1.0).all()
    assert np.any(np.all(pts == 0.0, axis=1))


def test_smolyak_in_two_dimensions_is_the_known_29_point_grid():
    pts = P.smolyak([[0.0, 2.0], [-3.0, 1.0]], 3)
    assert pts.shape == (29, 2)  # 1, 5, 13, 29 points at levels 0..3 in 2-D
    assert pts[:, 0].min() == 0.0 and pts[:, 0].max() == 2.0
    assert pts[:, 1].min() == -3.0 and pts[:, 1].max() == 1.0


def _chain(grid: dict, **simulation) -> dict:
    cfg = tomllib.loads(CHAIN4.read_text())
    cfg["learning"]["grid"] = grid
    cfg["simulation"].update(simulation)
    return cfg


BOX = [[-1, 1]] * 4


@pytest.mark.parametrize(
    "grid, N, ratio",
    [
        ({"kind": "sobol", "box": BOX, "points": 10, "seed": 0}, 10, 1e-10),  # N = l
        ({"kind": "sobol", "box": BOX, "points": 20, "seed": 0}, 20, 1e-5),
        ({"kind": "halton", "box": BOX, "points": 12}, 12, 1e-5),
        ({"kind": "uniform", "box": BOX, "points": 30, "seed": 5}, 30, 1e-5),
        ({"kind": "smolyak", "box": BOX, "level": 2}, 41, 1e-5),
        ({"kind": "grid", "box": BOX, "points": 3}, 81, 1e-5),
    ],
)
def test_the_toml_builds_each_point_set_and_a4_is_positive_for_n_at_least_l(grid, N, ratio):
    """A4 > 0, far above rounding (the sets of the next test give 1e-17 of the top eigenvalue);
    with N = l exactly it is positive but the regressors can be ill-conditioned, so N of a few
    times l is what the examples use."""
    exp = load_experiment(_chain(grid))
    lr = exp.controller.learner
    assert lr.points.shape == (N, 4) and N >= lr.size
    gi = lr.grid_terms(np.zeros(lr.size), exp.state0.theta_c, exp.state0.Gamma)
    S = np.asarray(gi.mu).T @ np.asarray(gi.mu / gi.rho[:, None])
    top = np.linalg.eigvalsh(0.5 * (S + S.T))[-1] / N
    assert float(lr.a4(exp.state0.theta_c, exp.state0.Gamma)) > ratio * top


@pytest.mark.parametrize(
    "grid",
    [
        {"kind": "sobol", "box": BOX, "points": 9},  # N = 9 < l = 10: rank <= 9
        {"kind": "smolyak", "box": BOX, "level": 1},  # 9 points
        {"box": BOX, "points": 2},  # the 2^4 corners: x1² - x2² = 0 on all of them
    ],
)
def test_a4_vanishes_where_the_points_cannot_identify_a_quadratic_form(grid):
    exp = load_experiment(_chain(grid))
    lr = exp.controller.learner
    gi = lr.grid_terms(np.zeros(lr.size), exp.state0.theta_c, exp.state0.Gamma)
    S = np.asarray(gi.mu).T @ np.asarray(gi.mu / gi.rho[:, None])
    top = np.linalg.eigvalsh(0.5 * (S + S.T))[-1] / lr.points.shape[0]
    assert float(lr.a4(exp.state0.theta_c, exp.state0.Gamma)) <= 1e-12 * top


def test_esorl_check_reports_a4_for_a_sobol_set():
    exp = load_experiment(_chain({"kind": "sobol", "box": BOX, "points": 30}))
    rows = {c.name: c for c in esorl.check_experiment(exp)}
    a4 = rows["A4 at Θc(0), Γ(0) (eq. (30))"]
    assert a4.ok and float(a4.value) > 0
    assert rows["data points N vs basis size l"].value == "N = 30, l = 10"


@pytest.mark.parametrize(
    "grid, key",
    [
        ({"kind": "lattice", "box": BOX, "points": 10}, "grid.kind"),
        ({"kind": "sobol", "box": BOX, "points": 0}, "grid.points"),
        ({"kind": "sobol", "box": BOX, "points": 2.5}, "grid.points"),
        ({"kind": "sobol", "box": BOX, "points": 10, "seed": -1}, "grid.seed"),
        ({"kind": "smolyak", "box": BOX, "level": -1}, "grid.level"),
        ({"kind": "smolyak", "box": BOX, "points": 10}, "points"),
        ({"kind": "halton", "box": [[-1, 1]] * 3, "points": 10}, "grid.box"),
        ({"kind": "halton", "box": [[1, -1]] * 4, "points": 10}, "grid.box"),
        ({"kind": "sobol", "box": BOX}, "points"),
    ],
)
def test_bad_point_sets_are_config_errors_naming_the_key(grid, key):
    with pytest.raises(ConfigError, match=key):
        load_experiment(_chain(grid))


def _care_theta(n: int) -> np.ndarray:
    """Θ* of the chain x⁽ⁿ⁾ = -Σ C(n, k) x_{k+1} + 2 u, Q = I, R = 1, from SciPy's CARE."""
    from math import comb

    A = np.diag(np.ones(n - 1), 1)
    A[-1] = [-comb(n, k) for k in range(n)]
    B = np.zeros((n, 1))
    B[-1] = 2.0
    Pm = scipy.linalg.solve_continuous_are(A, B, np.eye(n), np.eye(1))
    pairs = [(i, i) for i in range(n)] + [(i, j) for i in range(n) for j in range(i + 1, n)]
    return np.array([Pm[i, j] * (1 if i == j else 2) for i, j in pairs])


def test_the_example_files_hold_the_care_weights():
    for n in (4, 6, 8):
        cfg = tomllib.loads((ROOT / "examples" / "chains" / f"chain{n}_sobol.toml").read_text())
        ref = np.asarray(cfg["reference"]["theta"])
        assert len(ref) == n * (n + 1) // 2
        assert np.allclose(ref, _care_theta(n), rtol=1e-9, atol=1e-10)
        assert cfg["learning"]["grid"]["points"] == 3 * len(ref)


def test_chain4_with_30_sobol_points_reaches_the_care_weights_within_1_percent():
    """n = 4, l = 10, N = 30 (the 3⁴ grid has 81): law "pi" from Θ(0) = 0, real uncertainty in
    f, g and a disturbance, 3 s."""
    cfg = copy.deepcopy(_chain({"kind": "sobol", "box": BOX, "points": 30, "seed": 0}))
    cfg["simulation"]["t_final"] = 3.0
    res = esorl.run(load_experiment(cfg))
    assert res.status == "ok", res.status
    ref = _care_theta(4)
    err = np.abs(res.series["theta_c"][-1] - ref).max() / np.abs(ref).max()
    assert err < 0.01, err
    assert np.abs(res.series["x"]).max() <= 1.0  # the state stays in X
