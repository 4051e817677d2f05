"""The paper's claims of Section IV, each against the ideal values (analytic V*, CARE)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import esorl
from esorl import load_experiment
from esorl._studies.reproduce import basis7_evidence, reproduce

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

THETA1 = np.array([1.5, 2.0, 1.0])  # V* = 1.5 x1² + 2 x1x2 + x2²


def test_example1_known_basis_converges_to_the_analytic_weights(example1_run):
    """Fig. 6: Θc(20 s) ≈ [1.5, 2, 1] (within 1 % of max|Θ*|), x regulated."""
    assert example1_run.ok
    assert np.abs(example1_run.series["theta_c"][-1] - THETA1).max() < 0.02
    assert np.abs(example1_run.series["x"][-1]).max() < 0.01


def test_two_by_two_grid_violates_a4():
    """Fig. 8 (lower): with 4 data points and 3 weights A4 is zero to rounding."""
    exp = load_experiment(EXAMPLES / "example1_grid2.toml")
    lr = exp.controller.learner
    a4 = float(lr.a4(exp.state0.theta_c, exp.state0.Gamma))
    a4_ideal = float(lr.a4(THETA1, exp.state0.Gamma))
    assert abs(a4) < 1e-15 and abs(a4_ideal) < 1e-15


def test_three_by_three_grid_satisfies_a4():
    """Fig. 8 (upper): the 3x3 grid gives A4 > 0 (identifiable weights)."""
    exp = load_experiment(EXAMPLES / "example1_grid3.toml")
    lr = exp.controller.learner
    assert float(lr.a4(exp.state0.theta_c, exp.state0.Gamma)) > 1e-6
    assert float(lr.a4(THETA1, exp.state0.Gamma)) > 1e-6


def test_two_by_two_grid_weights_do_not_converge():
    """Fig. 7: with the 2x2 grid Θc does not reach Θ* (checked over 10 s), A4 stays ≈ 0."""
    res = esorl.run(load_experiment(EXAMPLES / "example1_grid2.toml"), t_final=10.0)
    assert np.abs(res.series["theta_c"][-1] - THETA1).max() > 0.05
    assert np.abs(res.series["a4"]).max() < 1e-12


def test_basis7_initial_policy_is_not_admissible():
    """Weights 0.5: from no nonzero grid point does the nominal loop reach 0; under Θ* all do."""
    ev = basis7_evidence(t_final=30.0)
    assert ev["initial (0.5)"]["to_origin"] == 0
    assert ev["ideal"]["to_origin"] == 24
    assert ev["ideal"]["grid_bellman_rms"] < 1e-9


def test_basis7_ideal_weights_solve_the_hjb_on_the_grid():
    """Θ* = [1.5, 0, 1, 0, 2, 0, 0] makes every grid Bellman error vanish (eq. (49))."""
    exp = load_experiment(EXAMPLES / "example1_basis7.toml")
    lr = exp.controller.learner
    assert float(lr.grid_bellman_rms(exp.theta_ref, exp.theta_ref)) < 1e-12


def test_reproduce_writes_report_and_figures(tmp_path):
    """``esorl reproduce`` machinery on one light case: rows for the three variants (the paper's
    law stated explicitly, the remedy, law "pi"), figures, JSON; the 2x2 grid violates A4 under
    every law (eq. (30): its A4 quantity is zero to rounding)."""
    out = reproduce(tmp_path, [("example1 2x2", "example1_grid2.toml", 1.0, {})])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert [r["variant"] for r in rep["rows"]] == ["paper", "remedy", "pi"]
    assert (tmp_path / "report.md").is_file()
    assert (tmp_path / "fig01_block_diagram.png").is_file()
    assert (tmp_path / "fig08_a4_paper.png").is_file()
    assert out["rows"][0]["a4_min"] == pytest.approx(0.0, abs=1e-12)
    assert out["rows"][2]["a4_min"] == pytest.approx(0.0, abs=1e-12)
