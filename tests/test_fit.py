"""Does the basis fit? The HJB residual that policy iteration reaches in a basis (issue 25, 4).

Ground truth from outside the code: the analytic V* of Example 1 and the converse-HJB plant
examples/plants/p2_quartic.toml, whose V* = 1.25 x1² + 0.5 x1x2 + 0.25 x2² + 0.25 x1⁴ and Θ*
come from sympy (examples/plants/make_plants.py), HJB residual 4e-15.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

import esorl
from esorl import load_experiment
from esorl._experiments.fit import (
    FIT_WARN,
    fit_basis,
    fit_checks,
    hjb_residual_rel,
    validation_points,
)

ROOT = Path(__file__).resolve().parents[1]
QUARTIC = ROOT / "examples" / "plants" / "p2_quartic.toml"


@pytest.fixture(scope="module")
def quadratic_only():
    """The quartic plant given only the quadratic family (its V* has an x1⁴ term)."""
    cfg = tomllib.loads(QUARTIC.read_text())
    cfg["learning"]["basis"] = {"kind": "polynomial", "degrees": [2]}
    cfg.pop("reference")
    return load_experiment(cfg)


def test_the_validation_set_is_a_fixed_sobol_set_of_at_least_4l_points_off_the_data(example1):
    box = example1.set_box
    pts = validation_points(box, 30, np.asarray(example1.controller.learner.points))
    assert len(pts) >= 4 * 30 and len(pts) == 128
    assert (pts >= box[:, 0]).all() and (pts <= box[:, 1]).all()
    data = np.asarray(example1.controller.learner.points)
    assert np.abs(pts[:, None, :] - data[None]).max(axis=2).min() > 1e-9  # not the data points
    np.testing.assert_array_equal(pts, validation_points(box, 30, data))  # fixed seed


def test_example_1s_known_basis_fits_and_policy_iteration_reaches_the_analytic_weights(example1):
    fit = fit_basis(example1)
    assert fit.theta is not None and fit.residual_rel is not None
    np.testing.assert_allclose(fit.theta, [1.5, 2.0, 1.0], rtol=0, atol=1e-10)
    assert fit.residual_rel < 1e-10 and fit.alpha_final == 0.0
    lr = example1.controller.learner
    val = validation_points(example1.set_box, 3)
    assert hjb_residual_rel(lr, [1.5, 2.0, 1.0], val) < 1e-12  # the analytic V* solves the HJB
    assert hjb_residual_rel(lr, [1.5, 2.0, 1.1], val) > 1e-3


def test_check_says_the_quadratic_family_leaves_a_residual_and_names_degrees_2_4(quadratic_only):
    """degrees [2]: a residual of the order of 10 % (a warning); the scan finds [2, 4] at the
    rounding level and policy iteration there ends at the constructed Θ* to 1e-10."""
    own, *scan = fit_checks(quadratic_only, basis_scan=True)
    assert own.level == "warn" and not own.ok
    pct = float(own.value.split(" %")[0])
    assert 100 * FIT_WARN < pct < 50, own.value
    assert "degrees = [2, 4] }" in own.note
    assert [c.name for c in scan] == [
        "basis scan: degrees [2]",
        "basis scan: degrees [2, 4]",
        "basis scan: degrees [2, 4, 6]",
    ]
    assert float(scan[1].value.split(" %")[0]) < 1e-8  # percent: < 1e-10 of Q's RMS
    ref = tomllib.loads(QUARTIC.read_text())["reference"]["theta"]
    full = fit_basis(load_experiment(QUARTIC))
    assert full.theta is not None
    np.testing.assert_allclose(full.theta, ref, rtol=0, atol=1e-10)


def test_a_run_reports_the_residual_at_its_final_weights_and_warns_above_5_percent(
    quadratic_only,
):
    res = esorl.run(quadratic_only, t_final=0.5)
    s = res.summary()
    assert s["hjb_residual_rel"] > FIT_WARN
    assert any("degrees [2, 4] fits better" in w for w in s["warnings"]), s["warnings"]
    cfg = copy.deepcopy(quadratic_only.config)
    cfg["learning"]["basis"] = {"kind": "polynomial", "degrees": [2, 4]}
    cfg["learning"]["theta0"] = tomllib.loads(QUARTIC.read_text())["reference"]["theta"]
    good = esorl.run(load_experiment(cfg), t_final=0.5).summary()
    assert good["hjb_residual_rel"] < 1e-6 and not any("HJB" in w for w in good["warnings"])


def test_esorl_check_has_the_fit_line_and_the_basis_scan():
    """``esorl check --basis-scan``: Example 1's known basis fits (its V* is quadratic), and the
    scan's degree [2] family is the same basis; exit code 0."""
    import json

    from typer.testing import CliRunner

    from esorl._cli.app import app

    res = CliRunner().invoke(app, ["check", str(ROOT / "examples/example1.toml"), "--basis-scan",
                                   "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = {c["name"]: c for c in json.loads(res.output)}
    fit = rows["basis fit: HJB residual after policy iteration on the data points"]
    assert fit["level"] == "pass" and fit["ok"]
    assert rows["basis scan: degrees [2]"]["ok"]
    assert float(rows["basis scan: degrees [2]"]["value"].split(" %")[0]) < 1e-8
