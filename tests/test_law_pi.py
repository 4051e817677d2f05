"""The learning law ``"pi"`` (policy iteration in continuous time) converges where eq. (15)-(17) do not.

Ground truth from outside the code: SciPy's CARE for the linear nominal models (the 4th-order chain
of issue 12, Example 2) and the analytic V* = 1.5 x1² + 2 x1 x2 + x2² of Example 1.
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

ROOT = Path(__file__).resolve().parents[1]
CHAIN = """
name = "chain4"
[plant]
n = 4
f = "-(x1 + 3*x2 + 3*x3 + 2*x4) + 0.2*sin(x1) + w"
g = "2.4"
disturbance = "0.2*sin(t)"
[nominal]
f0 = "-(x1 + 3*x2 + 3*x3 + 2*x4)"
g0 = "2"
[cost]
Q = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
R = 1.0
[observer]
poles = [-1, -1, -1, -1, -1]
eps = 0.01
[learning]
basis = ["x1**2", "x2**2", "x3**2", "x4**2", "x1*x2", "x1*x3", "x1*x4", "x2*x3", "x2*x4", "x3*x4"]
grid = { box = [[-1, 1], [-1, 1], [-1, 1], [-1, 1]], points = 3 }
theta0 = 0.5
law = "pi"
[initial]
x = [0.3, 0.3, 0.3, 0.3]
xhat = [0.3, 0.3, 0.3, 0.3, 0.0]  # no observer peaking: the test is about the learning law
[simulation]
t_final = 4
"""
PAIRS = [(0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]


def _chain_theta_star() -> np.ndarray:
    """Θ* of the chain from SciPy's CARE, written in the basis by hand (P_ii, 2 P_ij)."""
    A = np.diag(np.ones(3), 1)
    A[3] = [-1.0, -3.0, -3.0, -2.0]
    B = np.array([[0.0], [0.0], [0.0], [2.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(4), np.eye(1))
    return np.array([P[i, j] * (1 if i == j else 2) for i, j in PAIRS])


def _config(file: str, **learning) -> dict:
    cfg = tomllib.loads((ROOT / "examples" / file).read_text())
    cfg["learning"].update(learning)
    return cfg


def _rel_err(theta: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(theta - ref).max() / np.abs(ref).max())


@pytest.fixture(scope="module")
def chain() -> dict:
    return tomllib.loads(CHAIN)


def test_the_chain_reaches_the_care_weights_within_1_percent_in_4_s(chain):
    res = esorl.run(load_experiment(chain))
    assert res.status == "ok", res.status
    assert _rel_err(res.series["theta_c"][-1], _chain_theta_star()) < 0.01
    assert np.abs(res.series["x"]).max() <= 1.0  # the state stays in X (the grid's box) throughout


def test_the_papers_law_leaves_the_care_weights_on_the_chain(chain):
    """Eq. (15)-(17) from the same admissible start: after 4 s the weights are far from Θ* (they head
    for an indefinite Riccati solution) although the grid Bellman error keeps falling."""
    cfg = copy.deepcopy(chain)
    cfg["learning"]["law"] = "paper"
    res = esorl.run(load_experiment(cfg))
    assert _rel_err(res.series["theta_c"][-1], _chain_theta_star()) > 0.1


def test_the_policy_evaluation_of_the_optimal_actor_is_the_optimal_critic(chain):
    """At Θc = Θ* the least-squares critic (α = 0) is Θ* itself: CARE is its fixed point."""
    lr = load_experiment(chain).controller.learner
    star = _chain_theta_star()
    crit = np.asarray(lr.law.critic(lr, np.zeros(4), star, 2000.0 * np.eye(10), 0.0))
    assert np.abs(crit - star).max() < 1e-8
    alpha, _ = lr.law.discount(lr, np.zeros(4), star, 2000.0 * np.eye(10))
    assert float(alpha) == 0.0  # an admissible actor needs no discount


def test_example1_with_7_terms_converges_from_the_papers_start():
    """Θ(0) = 0.5 is not admissible (the discount starts > 0), yet the weights reach V*."""
    exp = load_experiment(_config("example1_basis7.toml", law="pi"))
    lr, s0 = exp.controller.learner, exp.state0
    alpha, _ = lr.law.discount(lr, np.zeros(2), s0.theta_c, s0.Gamma)
    assert float(alpha) > 0.0
    res = esorl.run(exp, t_final=6.0)
    assert res.status == "ok", res.status
    v_star = np.array([1.5, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0])  # analytic V* in the 7-term basis
    assert _rel_err(res.series["theta_c"][-1], v_star) < 0.01


def _n1_quartic_by_hand(theta: np.ndarray, x: np.ndarray):
    """V̂, dV̂/dt along the nominal closed loop under û0 and r = Q + R û0² of examples/zoo/
    n1_quartic.toml, by hand (NumPy) from its f0, g0, Q, R = 1 and basis [x², x³, x⁴]."""
    f0 = -0.25 * x - x**3 + (1.5 + 0.5 * np.cos(x)) ** 2 * (0.5 * x**3 + 0.5 * x)
    g0 = 1.5 + 0.5 * np.cos(x)
    V = theta[0] * x**2 + theta[1] * x**3 + theta[2] * x**4
    Vx = 2 * theta[0] * x + 3 * theta[1] * x**2 + 4 * theta[2] * x**3
    u0 = -0.5 * g0 * Vx
    r = 2 * x**6 + 2.5 * x**4 + 0.5 * x**2 + u0**2
    return V, Vx * (f0 + g0 * u0), r


def test_n1_quartic_converges_from_its_only_locally_admissible_start():
    """Θ(0) = 0.5 stabilises the linearisation but stalls half the grid at x1 = -0.83. The
    critic-positivity discount (0.16-0.24) does not make the actor's V̂ a discounted Lyapunov
    function (ℓ < 0), so α(0) is the Lyapunov one, max_i (V̂̇_i + ½ r_i)/V̂_i, computed here by
    hand; from there α only falls, and the weights reach the constructed V* = x1² + 0.5 x1⁴
    (Θ* = [1, 0, 0.5] by the converse-HJB construction, not from esorl) within 1 %."""
    exp = load_experiment(_config("zoo/n1_quartic.toml", law="pi"))
    lr, s0 = exp.controller.learner, exp.state0
    xbar0 = exp.controller.xbar(s0)[:-1]
    a_pos, _ = lr.law.discount(lr, xbar0, s0.theta_c, s0.Gamma)
    ell, _ = lr.law.lyapunov(lr, s0.theta_c, s0.Gamma, a_pos)
    assert 0.0 < float(a_pos) < 1.0 and float(ell) < 0.0
    x = np.linspace(-1.5, 1.5, 7)
    x = x[x != 0]
    V, Vdot, r = _n1_quartic_by_hand(np.full(3, 0.5), x)
    assert float(s0.alpha[0]) == pytest.approx(np.max((Vdot + 0.5 * r) / V), rel=1e-9)
    assert np.min((float(s0.alpha[0]) * V - Vdot) / r) == pytest.approx(0.5, rel=1e-9)
    res = esorl.run(exp, t_final=5.0)
    assert res.status == "ok", res.status
    assert _rel_err(res.series["theta_c"][-1], np.array([1.0, 0.0, 0.5])) < 0.01
    assert np.abs(res.series["x"]).max() <= 1.5  # inside X, the grid's box [-1.5, 1.5]


def test_the_discount_is_a_state_of_law_pi_only():
    """The paper's law carries no discount (a zero-size α, so its flat state is x̂, Θv, Θc, Γ);
    law "pi" carries α(0) = 0 for an actor whose V̂ decreases with margin (Example 2's CARE
    start is the optimum: ℓ = 1 there)."""
    from jax.flatten_util import ravel_pytree

    paper = load_experiment(_config("example1.toml"))
    assert np.shape(paper.state0.alpha) == (0,)
    m, l = 3, 3
    assert ravel_pytree(paper.state0)[0].size == m + 2 * l + l * l
    pi = load_experiment(_config("example2.toml", law="pi", theta0="lqr"))
    assert np.shape(pi.state0.alpha) == (1,) and float(pi.state0.alpha[0]) == 0.0


def test_example2_converges_in_seconds_where_the_papers_law_needs_thousands():
    res = esorl.run(load_experiment(_config("example2.toml", law="pi")), t_final=4.0)
    assert res.status == "ok", res.status
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -10.0, -11.0]])
    B = np.array([[0.0], [0.0], [10.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(3), np.eye(1))
    ref = np.array([P[0, 0], P[1, 1], P[2, 2], 2 * P[0, 1], 2 * P[0, 2], 2 * P[1, 2]])
    assert _rel_err(res.series["theta_c"][-1], ref) < 0.01


def test_theta0_lqr_is_the_analytic_value_of_example1():
    """The CARE value of the linearised nominal model of Example 1 is its exact V*, which the
    7-term basis contains: the LQR start is Θ* with a zero fit residual."""
    exp = load_experiment(_config("example1_basis7.toml", theta0="lqr"))
    v_star = np.array([1.5, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0])
    assert np.abs(np.asarray(exp.state0.theta_c) - v_star).max() < 1e-9
    assert exp.theta0_lqr_fit is not None and exp.theta0_lqr_fit < 1e-12


def test_an_unknown_law_or_start_is_a_config_error():
    with pytest.raises(
        ConfigError, match=r"\[learning\] law: got 'newton'; expected 'paper' or 'pi'"
    ):
        load_experiment(_config("example1.toml", law="newton"))
    with pytest.raises(ConfigError, match=r"\[learning\] theta0: got 'lq'; expected a number"):
        load_experiment(_config("example1.toml", theta0="lq"))
    cfg = copy.deepcopy(_config("example1.toml", pi_rate=-1))
    with pytest.raises(ConfigError, match=r"\[learning\] pi_rate: got -1; expected a number"):
        load_experiment(cfg)


def test_esorl_check_reports_the_discount_the_start_needs_not_rates():
    """Rates say nothing about law "pi" (rate k at every equilibrium): the check reports α(0).
    Example 2's LQR start is the optimum (α(0) = 0); Example 1's 7-term Θ(0) = 0.5 is not
    admissible (α(0) > 0)."""
    from esorl._experiments.diagnostics import learning_checks

    (row,) = learning_checks(load_experiment(_config("example2.toml", law="pi", theta0="lqr")))
    assert row.level == "pass" and row.value.startswith("α(0) = 0,")
    (row,) = learning_checks(load_experiment(_config("example1_basis7.toml", law="pi")))
    assert row.level == "warn" and not row.value.startswith("α(0) = 0,")


# --- the default law: "pi" wherever a file or a caller does not name one ---------------------


def test_a_file_without_a_law_line_gets_law_pi_and_the_papers_files_name_theirs(chain):
    """The chain with no ``law`` line and the quadratic family reaches SciPy's CARE weights (in
    the family's order x1², x1x2, x1x3, ...) within 1 % in 4 s; Learner and ControlLaw default to
    law "pi"; every file that reproduces the paper names law "paper"."""
    from esorl._core.learning import Learner, PaperLaw, PiLaw

    cfg = copy.deepcopy(chain)
    del cfg["learning"]["law"]
    cfg["learning"]["basis"] = {"kind": "polynomial", "degrees": [2]}
    exp = load_experiment(cfg)
    lr = exp.controller.learner
    assert isinstance(lr.law, PiLaw)
    res = esorl.run(exp)
    order = [(i, j) for i in range(4) for j in range(i, 4)]  # the family's (graded lex) order
    by_pair = dict(zip(PAIRS, _chain_theta_star(), strict=True))
    star = np.array([by_pair[p] for p in order])
    assert res.status == "ok", res.status
    assert _rel_err(res.series["theta_c"][-1], star) < 0.01
    bare = Learner(lr.nominal, lr.cost, lr.basis, lr.points, lr.gains)
    assert isinstance(bare.law, PiLaw) and bare.law_name == "pi"
    for f in [*sorted((ROOT / "examples").glob("example*.toml")), ROOT / "examples/chain4.toml"]:
        assert tomllib.loads(f.read_text())["learning"]["law"] == "paper", f
    assert isinstance(load_experiment(ROOT / "examples/example1.toml").controller.learner.law,
                      PaperLaw)  # fmt: skip


def test_law_pis_steps_and_actor_do_not_depend_on_the_rate_of_its_critic_state(chain):
    """Under law "pi" the stored Θv only follows the critic target Θv* (at λc1) for the
    monitors: u, Θc, Γ and α read Θv* itself. Its error is out of the step-size controller's
    norm, so λc1 changes Θv's lag and nothing else: the same steps and the same Θc bit for bit
    (before, Θv's error set the step: issue 25, l = 147). The two Θv still end at the critic
    target, a lag apart. (The rates keep the step cap of Θv, 0.85 · 3.5 / λc1 for Tsit5, above the
    steps the ESO's rate 1/ε = 100 allows.)"""
    runs = []
    for rate in (50.0, 60.0):
        cfg = copy.deepcopy(chain)
        cfg["learning"]["lambda_c1"] = rate
        runs.append(esorl.run(load_experiment(cfg), t_final=1.0))
    a, b = (r.summary() for r in runs)
    assert a["n_steps"] == b["n_steps"], (a["n_steps"], b["n_steps"])
    np.testing.assert_array_equal(runs[0].series["theta_c"], runs[1].series["theta_c"])
    tv50, tv60 = (r.series["theta_v"][-1] for r in runs)  # Θv* - (dΘv*/dt)/λc1: lags apart
    assert 0 < _rel_err(tv50, tv60) < 1e-2, _rel_err(tv50, tv60)
