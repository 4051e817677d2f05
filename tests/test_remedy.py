"""The remedy ``[learning] precondition = true``: grid-normalised basis + λv2 from the rates."""

from __future__ import annotations

import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import esorl
from esorl import load_experiment, rates

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

THETA2 = np.array([2.26694, 2.35801, 0.04695, 3.13904, 0.20000, 0.25339])


def _cfg(name: str, precondition: bool | None) -> dict:
    cfg = tomllib.loads((EXAMPLES / name).read_text())
    if precondition is not None:
        cfg["learning"]["precondition"] = precondition
    return cfg


@pytest.fixture(scope="module")
def example2_remedy():
    return load_experiment(_cfg("example2.toml", True))


def test_off_is_the_paper_law(example1):
    """precondition = false builds exactly the paper's experiment (same derivative, bit for bit)."""
    off = load_experiment(_cfg("example1.toml", False))
    assert off.remedy is None
    s = example1.state0
    x = jnp.asarray([0.3, -0.7])
    a = example1.controller.learner.derivative(x, s.theta_v, s.theta_c, s.Gamma)
    b = off.controller.learner.derivative(x, s.theta_v, s.theta_c, s.Gamma)
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(np.asarray(u), np.asarray(v))


def test_normalised_basis_represents_the_same_value_function(example2_remedy):
    """Θ̃_j φ̃_j = Θ_j φ_j: V̂ with the mapped Θ* equals the CARE value xᵀPx at random points."""
    from esorl import care

    lr = example2_remedy.controller.learner
    P, _ = care(lr.nominal, lr.cost)
    X = np.random.default_rng(1).uniform(-1, 1, size=(50, 3)) * [1, 1, 5]
    v = np.asarray(jax.vmap(lr.basis.phi)(jnp.asarray(X))) @ example2_remedy.theta_ref
    np.testing.assert_allclose(v, np.einsum("ni,ij,nj->n", X, P, X), rtol=1e-9)
    s = np.asarray(example2_remedy.remedy["scale"])
    np.testing.assert_allclose(example2_remedy.theta_ref / s, THETA2, atol=1e-5)


def test_remedy_raises_the_slowest_rate_of_example2(example2_remedy):
    """From ~6e-4 /s to > 0.2 /s at Θ* (1 % within ~20 s), fastest critic rate λc1/4."""
    r = rates(example2_remedy.controller.learner, example2_remedy.theta_ref)
    assert r.slowest > 0.2
    assert r.critic_fastest < 0.3 * 100


def test_with_the_remedy_example2_converges_within_60s(example2_remedy):
    """Closed loop from the paper's initial state and seeded weights: max|Θc-Θ*| <= 1 % of
    max|Θ*| (CARE) well within 60 s (checked on a 12 s run), the state inside X throughout."""
    res = esorl.run(example2_remedy, t_final=12.0)
    assert res.ok
    np.testing.assert_allclose(res.theta_ref, THETA2, atol=1e-5)
    t1 = res.convergence_time(0.01)
    assert t1 is not None and t1 < 12.0
    assert res.left_set_at() is None


def test_remedy_does_not_make_example1_worse(example1_run):
    """Known basis: the remedy also reaches [1.5, 2, 1] within 1 %, no later than the paper."""
    res = esorl.run(load_experiment(_cfg("example1.toml", True)))
    ref = np.array([1.5, 2.0, 1.0])
    assert np.abs(res.series["theta_c"][-1] - ref).max() <= 0.01 * 2
    assert res.convergence_time(0.01) <= example1_run.convergence_time(0.01)
    assert res.left_set_at() is None
