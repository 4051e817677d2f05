"""Law ``"pi"`` is invariant to the scale of the cost (issue 25, item 5).

Scaling Q and R by c leaves the optimal policy as it is and scales V* (so Θ*) by c. Every
threshold of the law is relative (to V̂ on the data points, or to the running cost), so the law's
derivative is homogeneous: dΘ/dt scales by c, the discount α and its derivative do not change.
Ground truth: SciPy's CARE of the linearised pendulum arm, Example 1's analytic V*.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import esorl
from esorl import load_experiment
from esorl._experiments.diagnostics import learning_checks

ROOT = Path(__file__).resolve().parents[1]
#: The motor-driven pendulum arm of issue 25: a fast actuator (g0 = 35) and cheap control
#: (R = 0.01), so V* is small where x1 = 0 (V*(0, 3) = 0.026) although Q is not.
ARM = """
name = "pendulum_arm"
[plant]
n = 2
f = "12*sin(x1) - 0.8*x2 - 0.3*tanh(x2/0.05) + w"
g = "40 + 8*cos(x1)"
disturbance = "0.5*sin(2*t)"
[nominal]
f0 = "10*sin(x1) - 0.5*x2"
g0 = "35"
[cost]
Q = "10*x1**2 + x2**2"
R = 0.01
[observer]
poles = [-1, -1, -1]
eps = 0.01
M = [0.9, 4.5, 60]
[learning]
basis = { kind = "polynomial", degrees = [2] }
grid = { box = [[-0.6, 0.6], [-3, 3]], points = 5 }
theta0 = "lqr"
[initial]
x = [0.3, 0.0]
xhat = [0.3, 0.0, 0.0]
[simulation]
t_final = 2
"""
CHAIN = (ROOT / "examples" / "chain4.toml").read_text().replace('law = "paper"', 'law = "pi"')


def _arm_theta_star() -> np.ndarray:
    """CARE of the arm's nominal model linearised at 0, in the basis [x1², x1x2, x2²]."""
    A = np.array([[0.0, 1.0], [10.0, -0.5]])
    B = np.array([[0.0], [35.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.diag([10.0, 1.0]), np.array([[0.01]]))
    return np.array([P[0, 0], 2 * P[0, 1], P[1, 1]])


def _scaled(cfg: dict, c: float) -> dict:
    cfg = copy.deepcopy(cfg)
    Q = cfg["cost"]["Q"]
    cfg["cost"]["Q"] = f"{c!r}*({Q})" if isinstance(Q, str) else (np.asarray(Q) * c).tolist()
    cfg["cost"]["R"] = float(cfg["cost"]["R"]) * c
    th = cfg["learning"].get("theta0", 0.0)
    if not isinstance(th, str):
        cfg["learning"]["theta0"] = (np.asarray(th, dtype=float) * c).tolist()
    return cfg


def _plants() -> dict[str, dict]:
    ex1 = tomllib.loads((ROOT / "examples" / "example1.toml").read_text())
    ex1["learning"]["law"] = "pi"
    return {"arm": tomllib.loads(ARM), "example1": ex1, "chain4": tomllib.loads(CHAIN)}


@pytest.mark.parametrize("plant", ["arm", "example1", "chain4"])
def test_scaling_the_cost_by_c_scales_the_weights_law_by_c_and_nothing_else(plant):
    """At random controller states: dΘv/dt, dΘc/dt scale by c, α(0), dα/dt and dΓ/dt do not,
    for c from 1e-4 to 1e4 (three plants: nonlinear arm, Example 1, a linear 4th-order chain)."""
    cfg = _plants()[plant]
    base = load_experiment(cfg)
    lr0 = base.controller.learner
    rng = np.random.default_rng(0)
    n, l = lr0.nominal.n, lr0.size
    xs = rng.uniform(-0.5, 0.5, size=(3, n))
    thetas = [np.asarray(base.state0.theta_c) * (1 + 0.2 * rng.normal(size=l)) for _ in xs]
    G = jnp.asarray(base.state0.Gamma)
    for c in (1e-4, 1e4):
        exp = load_experiment(_scaled(cfg, c))
        lr = exp.controller.learner
        a0, a = float(base.state0.alpha[0]), float(exp.state0.alpha[0])
        assert a == pytest.approx(a0, rel=1e-9, abs=1e-12)
        for x, th in zip(xs, thetas, strict=True):
            th, x = jnp.asarray(th), jnp.asarray(x)
            alpha = jnp.asarray([0.5 * a0 + 0.1])
            d0 = lr0.derivative(x, th, th, G, True, alpha)
            d1 = lr.derivative(x, c * th, c * th, G, True, alpha)
            for k in (0, 2):  # dΘv, dΘc
                np.testing.assert_allclose(np.asarray(d1[k]) / c, d0[k], rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(np.asarray(d1[1]), d0[1], rtol=1e-9)  # dΓ
            e0 = float(lr0.extra_derivative(th, G, alpha)[0])
            e1 = float(lr.extra_derivative(c * th, G, alpha)[0])
            assert e1 == pytest.approx(e0, rel=1e-8, abs=1e-12)


def test_the_pendulum_arm_as_written_converges_from_the_lqr_start():
    """Issue 25's arm (Q = 10 x1² + x2², R = 0.01): ``esorl check`` does not fail the start (the
    exact solution passes the relative positivity test), the run stays within 1 % of the CARE
    weights and ends "ok"; with Q, R times 1e4 the run is the same with Θ times 1e4."""
    cfg = tomllib.loads(ARM)
    exp = load_experiment(cfg)
    (row,) = learning_checks(exp)
    assert row.level != "fail" and row.ok, row.value
    star = _arm_theta_star()
    res = esorl.run(exp, t_final=1.0)
    assert res.status == "ok", res.status
    err = np.abs(res.series["theta_c"] - star).max(axis=1) / np.abs(star).max()
    assert err.max() < 0.01
    big = esorl.run(load_experiment(_scaled(cfg, 1e4)), t_final=1.0)
    assert big.status == "ok", big.status
    np.testing.assert_allclose(big.series["theta_c"][-1] / 1e4, res.series["theta_c"][-1], 1e-6)
    np.testing.assert_allclose(big.series["x"][-1], res.series["x"][-1], rtol=1e-6, atol=1e-9)
