"""``esorl check``'s lines for the assumptions the run depends on (issue 26, item 2), one plant
violating each, against numbers computed by hand here (closed-form solutions of the zero
dynamics, the total uncertainty at x(0), the step count of an explicit solver), and the
saturation bounds that would change the numbers refused naming their key (item 3).
"""

from __future__ import annotations

import math
import tomllib

import pytest
from conftest import EXAMPLES

import esorl
from esorl._base.errors import ConfigError
from esorl._experiments import assumptions as A

EX1_TEXT = (EXAMPLES / "example1.toml").read_text()


def _ex1(*edits: tuple[str, str]) -> esorl.Experiment:
    text = EX1_TEXT
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    return esorl.load_experiment(tomllib.loads(text))


ZD = 'zero_dynamics = ["-(x2**2 + w**2)*z1"]'


def _by_name(checks, start):
    found = [c for c in checks if c.name.startswith(start)]
    assert len(found) == 1, [c.name for c in checks]
    return found[0]


def test_example1_zero_dynamics_are_marginal_at_0_and_bounded():
    """ż = -(x2² + w²) z: ∂f_z/∂z = 0 at x = 0, w = ω(0) = 0 (marginal: WARN), and |z| never
    grows (ż z <= 0): max ‖z‖ = |z(0)| = 1."""
    exp = esorl.load_experiment(EXAMPLES / "example1.toml")
    lin, sampled = A.zero_dynamics_checks(exp)
    assert lin.level == "warn" and "max Re λ(∂f_z/∂z) = 0 " in lin.value
    assert sampled.level == "pass" and sampled.value.startswith("max ‖z(t)‖ = 1 over")


@pytest.mark.parametrize("rate", [0.3, 2.0])
def test_unstable_zero_dynamics_fail_both_lines(rate):
    """ż = a z + 0.2 x1 with x1 held: z(t) = e^{a t}(z0 + 0.2 x1/a) - 0.2 x1/a, largest at
    x1 = 2 (z0 = 1 > 0), t = 20 s."""
    exp = _ex1((ZD, f'zero_dynamics = ["{rate}*z1 + 0.2*x1"]'))
    lin, sampled = A.zero_dynamics_checks(exp)
    assert lin.level == "fail" and f"= {rate:.4g} at x = 0" in lin.value
    c = 0.2 * 2.0 / rate
    exact = math.exp(rate * 20.0) * (1.0 + c) - c
    assert sampled.level == "fail"
    got = float(sampled.value.split("max ‖z(t)‖ = ")[1].split(" ")[0])
    assert got == pytest.approx(exact, rel=1e-3)


def test_a_plant_without_zero_dynamics_says_so():
    exp = esorl.load_experiment(EXAMPLES / "example2.toml")
    (only,) = A.zero_dynamics_checks(exp)
    assert only.level == "info" and only.value == "none (p = 0)"


def test_the_total_uncertainty_of_example2_is_10w_within_m4():
    """Example 2: x4 = Δf + Δg u = 10 ω(t) = 2 sin t (Δg = 0), so sup |x4| = 2 <= M4 = 3."""
    exp = esorl.load_experiment(EXAMPLES / "example2.toml")
    for c in A.total_uncertainty_check(exp):
        assert c.level == "pass"
        assert c.value.startswith("sup |Δf + Δg u| = 2 ")


def test_an_x1_to_the_fifth_fails_m_n_plus_1_at_x0():
    """f + x1⁵ on Example 1: at x(0) = [1.5, 1.5], z(0) = 1, t = 0 (ω = 0, so Δg u = 0):
    x3 = Δf = -x2 + ω + z² + x1⁵ = -1.5 + 0 + 1 + 7.59375 = 7.09375 > M3 = 2."""
    f = 'f = "-x1 - 2.5*x2 + w + z1**2 + 0.5*(x1 + x2)*(cos(2*x1) + 2)**2"'
    exp = _ex1((f, f[:-1] + ' + x1**5"'))
    for c in A.total_uncertainty_check(exp):
        assert c.level == "fail"
        assert "(at x(0): 7.094)" in c.value
    sup, _, at0 = A.total_uncertainty_bound(exp, exp.state0.theta_c)
    assert at0 == pytest.approx(7.09375, rel=1e-12) and sup > 32  # x1⁵ = 32 at x1 = 2


@pytest.mark.parametrize("x0", ["[50, -50]", "[1e300, 1e300]"])
def test_a_start_outside_x_fails(x0):
    exp = _ex1(("x = [1.5, 1.5]", f"x = {x0}"))
    inside, _ = A.initial_state_checks(exp)
    assert inside.level == "fail"


def test_an_observer_start_beyond_the_divergence_bound_fails():
    exp = _ex1(("xhat = [0, 0, 0]", "xhat = [1e308, 0, 0]"))
    _, xh = A.initial_state_checks(exp)
    assert xh.level == "fail" and "the run stops at t = 0" in xh.note
    exp = _ex1(("xhat = [0, 0, 0]", "xhat = [3, 0, 0]"))  # beyond M1 = 2: saturated from t = 0
    assert A.initial_state_checks(exp)[1].level == "warn"


def test_an_eps_the_solver_cannot_integrate_fails():
    """E of L = [3, 3, 1] has the triple eigenvalue -1 (ρ(E) = 1); Tsit5's stability interval
    is about [-3.5, 0]: ε = 1e-7 over 20 s needs 20/(3.5e-7) = 5.7e7 steps > 200 000, and
    ε = 1e-308 makes l3/ε³ overflow."""
    gains, steps = A.integrability_checks(_ex1(("eps = 0.02", "eps = 1e-7")))
    assert gains.level == "pass" and steps.level == "fail"
    assert f"{20 / (3.5 * 1e-7):.4g} steps" in steps.value
    gains, steps = A.integrability_checks(_ex1(("eps = 0.02", "eps = 1e-308")))
    assert gains.level == "fail" and steps.level == "fail"
    gains, steps = A.integrability_checks(esorl.load_experiment(EXAMPLES / "example1.toml"))
    assert gains.level == steps.level == "pass"
    assert f"{20 / (3.5 * 0.02):.4g} steps" in steps.value


def test_a_growing_disturbance_fails_a1():
    exp = _ex1(('disturbance = "0.5*sin(t)"', 'disturbance = "0.5*exp(0.3*t)"'))
    assert A.disturbance_check(exp).level == "fail"
    assert A.disturbance_check(esorl.load_experiment(EXAMPLES / "example1.toml")).level == "pass"


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("Mf = 6.5", "Mf = 1e308", "Mf"),
        ("Mf = 6.5", "Mf = 1e-308", "Mf"),
        ("Mg = 3.0", "Mg = 1e308", "Mg"),
        ("M = [2, 2, 2]", "M = [1e308, 1e308, 1e308]", "M"),
    ],
)
def test_bounds_that_would_change_the_numbers_are_refused_naming_their_key(old, new, key):
    """M s(v/M) with M = 1e308 flushes v/M to 0 (f0 = 0, the observer's outputs 0): refused,
    the message names the bound, not f0 or g0."""
    with pytest.raises(ConfigError) as err:
        _ex1((old, new))
    msg = str(err.value)
    assert f".{key}: got " in msg and "[1e-100, 1e+100]" in msg
    assert "f0(x)" not in msg and "g0(x)" not in msg


def test_example1_and_example2_pass_every_failing_assumption_line():
    for name in ("example1.toml", "example2.toml"):
        lines = A.assumption_checks(esorl.load_experiment(EXAMPLES / name))
        assert not [c for c in lines if c.level == "fail"], name


def test_the_run_of_unstable_zero_dynamics_is_not_ok():
    """ż = 0.3 z + 0.2 x1 (the A2 row of docs/assumptions.md): x leaves X (at 2.71 s in the
    20 s run), so a 4 s run fails with the set X named."""
    exp = _ex1((ZD, 'zero_dynamics = ["0.3*z1 + 0.2*x1"]'), ("t_final = 20", "t_final = 4"))
    s = esorl.run(exp).summary()
    assert s["status"].startswith("left X at t = ") and not s["converged"]
    assert "left_x" in [f["kind"] for f in s["failures"]]
