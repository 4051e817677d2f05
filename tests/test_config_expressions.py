"""TOML conveniences that keep a plant short, and a basis that can be learned at all."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from esorl import ConfigError, load_experiment

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def example2_cfg() -> dict:
    return tomllib.loads((ROOT / "examples/example2.toml").read_text())


def test_named_constants_and_f0_g0_in_the_plant_give_the_same_plant(example2_cfg):
    """Example 2 written with [constants] tau, m, b and f = f0 + 10 w, g = g0 is Example 2."""
    cfg = copy.deepcopy(example2_cfg)
    cfg["constants"] = {"tau": 0.1, "m": 1.0, "b": 1.0}
    cfg["nominal"]["f0"] = "-(b/(tau*m))*x2 - (1/tau + b/m)*x3"
    cfg["nominal"]["g0"] = "1/(tau*m)"
    cfg["plant"]["f"] = "f0 + w/(tau*m)"
    cfg["plant"]["g"] = "g0"
    a, b = load_experiment(example2_cfg), load_experiment(cfg)
    x, z = np.array([0.3, -0.2, 1.1]), np.zeros(0)
    for t in (0.0, 0.7):
        w = a.plant.disturbance(t)
        assert float(b.plant.f(x, z, w, t)) == pytest.approx(float(a.plant.f(x, z, w, t)), 1e-14)
        assert float(b.plant.g(x, z, w, t)) == pytest.approx(float(a.plant.g(x, z, w, t)), 1e-14)
    assert float(b.controller.nominal.f0(x)) == pytest.approx(float(a.controller.nominal.f0(x)))


def test_a_constant_that_shadows_a_state_or_is_not_a_number_is_rejected(example2_cfg):
    cfg = copy.deepcopy(example2_cfg)
    cfg["constants"] = {"x1": 2.0}
    with pytest.raises(
        ConfigError, match=r"\[constants\] x1: got 2.0; expected a name that is not a state"
    ):
        load_experiment(cfg)
    cfg["constants"] = {"k": "fast"}
    with pytest.raises(ConfigError, match=r"\[constants\] k: got 'fast'; expected a real number"):
        load_experiment(cfg)


def test_a_constant_or_repeated_basis_function_is_rejected(example2_cfg):
    cfg = copy.deepcopy(example2_cfg)
    cfg["learning"]["basis"] = ["x1**2", "1", "x3**2", "x1*x2", "x1*x3", "x2*x3"]
    with pytest.raises(
        ConfigError, match=r"\[learning\] basis\[1\]: got '1'; expected a function of the state"
    ):
        load_experiment(cfg)
    cfg["learning"]["basis"] = ["x1**2", "x2**2", "x3**2", "x1*x2", "x2*x1", "x2*x3"]
    with pytest.raises(
        ConfigError,
        match=r"basis\[4\]: got 'x2\*x1'; expected a function not already in the basis \(basis\[3\]\)",
    ):
        load_experiment(cfg)
