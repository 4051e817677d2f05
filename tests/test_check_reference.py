"""`[reference] care = true` on a nonlinear nominal model gives the weights of the linearisation
only; esorl check says so (and says nothing when the nominal model is linear)."""

from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path

from typer.testing import CliRunner

from esorl import load_experiment
from esorl._cli.app import app
from esorl._experiments.checks import reference_check

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


BASE = tomllib.loads((EXAMPLES / "example1.toml").read_text())


def _care(f0_extra: str = ""):
    cfg = copy.deepcopy(BASE)
    cfg["reference"] = {"care": True}
    cfg["nominal"]["f0"] += f0_extra
    cfg["plant"]["f"] += f0_extra
    return load_experiment(cfg)


def test_care_on_a_nonlinear_nominal_model_is_a_warning():
    """f0 + 0.3 x1³: the HJB's V* is no longer the quadratic of the linearisation."""
    row = reference_check(_care(" + 0.3*x1**3"))
    assert row is not None and row.level == "warn" and not row.ok
    assert "linearised" in row.note and "exact only near the origin" in row.note
    assert float(row.value.split("max ")[1].split(",")[0]) > 1e-2


def test_care_on_example1_happens_to_be_exact():
    """Example 1's V* = 1.5x1² + 2x1x2 + x2² is quadratic and solves the HJB exactly (the paper's
    construction), so it is also the CARE value of the linearisation: the line says so."""
    row = reference_check(_care())
    assert row is not None and row.level == "info" and row.ok
    assert float(row.value.split("max ")[1].split(",")[0]) < 1e-10


def test_care_on_a_linear_nominal_model_needs_no_warning():
    assert reference_check(load_experiment(EXAMPLES / "example2.toml")) is None


def test_the_check_command_shows_the_level_of_each_line():
    res = CliRunner().invoke(app, ["check", str(EXAMPLES / "example1.toml"), "--json"])
    assert res.exit_code == 0, res.output
    rows = {c["name"]: c for c in json.loads(res.output)}
    beta = rows["eq. (47): β > ς1 χ1‖Θ‖ + ς1 λc1"]
    assert beta["level"] == "warn" and beta["ok"] is False
    assert rows["A3: k_g (eq. (29))"]["level"] == "pass"
    assert {c["level"] for c in rows.values()} <= {"pass", "fail", "warn", "info"}
    table = CliRunner().invoke(app, ["check", str(EXAMPLES / "example1.toml")])
    assert table.exit_code == 0 and "warn" in table.output
