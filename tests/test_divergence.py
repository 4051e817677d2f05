"""A diverging run stops with a status saying when and which state, and keeps what it has."""

import copy
import json
import tomllib
from pathlib import Path

import numpy as np

import esorl
from esorl import load_experiment

BASE = tomllib.loads(
    (Path(__file__).resolve().parents[1] / "examples" / "example1.toml").read_text()
)


def test_a_plant_whose_control_sign_is_wrong_diverges_and_is_reported(tmp_path):
    """g = -(cos 2x1 + 2) while g0 = cos 2x1 + 2: k_g = 2 > 1 violates A3, so the compensation
    pushes the wrong way and x grows; the solve stops when |x| reaches the divergence bound."""
    cfg = copy.deepcopy(BASE)
    cfg["plant"]["g"] = "-(cos(2*x1) + 2)"
    cfg["simulation"].update(t_final=10.0, divergence_bound=100.0)
    exp = load_experiment(cfg)
    checks = {c.name: c for c in esorl.check_experiment(exp)}
    assert not checks["A3: k_g (eq. (29))"].ok
    r = esorl.run(exp)
    assert r.status.startswith("diverged at t = ")
    assert "x1" in r.status or "x2" in r.status or "xhat" in r.status
    assert 0 < r.t_end < 10.0
    # and the cause is named: g = -g0 pushes the wrong way (issue 13)
    assert "; no control authority: the plant's g = " in r.status
    assert "(of the other sign) while g0 = " in r.status and "u acts the wrong way" in r.status
    # what was computed before the stop is kept, finite, and saved
    assert r.series["t"][-1] <= r.t_end
    assert np.isfinite(r.series["x"]).all() and len(r.series["t"]) > 10
    r.save(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == r.status
    assert summary["t_end"] == r.t_end
