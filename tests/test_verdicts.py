"""Verdicts as data (issue 26, item 0): each rule one function on NumPy or jax.numpy arrays, the
outcome a tuple of failures of an enumerated kind, the status text made from them.

References: hand-made states at known distances from X, eigenvalues with a known ratio, and the
status texts of today (``tests/test_status_runs.py`` keeps their exact words)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from esorl._loops.status import status_kind
from esorl._loops.verdicts import (
    A4_REL_TOL,
    Failure,
    Kind,
    a4_zero,
    failure_kinds,
    innovation_exceeds,
    model_violations,
    outside_set,
    set_violation,
    status_text,
)

BOX = np.array([[-2.0, 2.0], [-1.0, 1.0]])


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax.numpy"])
def test_the_set_rule_is_one_function_for_both_array_libraries(xp):
    x = np.array([[0.0, 0.0], [2.0, 1.0], [2.5, 0.0], [0.0, -1.5], [np.nan, 0.0], [np.inf, 0.0]])
    out = np.asarray(outside_set(xp.asarray(x), xp.asarray(BOX), xp))
    assert out.tolist() == [False, False, True, True, True, True]  # the boundary is inside
    viol = np.asarray(set_violation(xp.asarray(x[:4]), xp.asarray(BOX), xp))
    assert viol[2, 0] == pytest.approx(0.5 / 4) and viol[3, 1] == pytest.approx(0.5 / 2)
    b = out.reshape(2, 3)  # any leading axes: (members, samples)
    got = np.asarray(outside_set(xp.asarray(x).reshape(2, 3, 2), xp.asarray(BOX), xp))
    assert (got == b).all()


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax.numpy"])
def test_the_model_a4_and_innovation_rules_agree_on_both_array_libraries(xp):
    g = xp.asarray([1.0, -1.0, 0.0, 2.0])
    g0 = xp.asarray([1.0, 1.0, 1.0, 0.0])
    f0 = xp.asarray([0.5, 7.0, np.nan, 0.0])
    zero, wrong, over_f0, over_g0 = (np.asarray(m) for m in model_violations(g, f0, g0, 6.5, 3.0,
                                                                             xp))  # fmt: skip
    assert zero.tolist() == [False, False, False, True]
    assert wrong.tolist() == [False, True, True, False]
    assert over_f0.tolist() == [False, True, True, False] and not over_g0.any()
    eig = xp.asarray([[1.0, 2.0], [0.5 * A4_REL_TOL, 1.0], [0.0, 0.0], [np.nan, 1.0]])
    assert np.asarray(a4_zero(eig, xp)).tolist() == [False, True, True, False]
    nu = xp.asarray([1e-4, -2e-3, np.nan])
    assert np.asarray(innovation_exceeds(nu, 1e-3, xp)).tolist() == [False, True, True]


def test_the_status_is_the_words_of_the_failures_and_their_kinds_are_data():
    a = Failure(Kind.LEFT_X, "left X at t = 2 s: x1 = 2.1 (still outside ...)", 2.0, 2.1)
    b = Failure(Kind.POLICY_NOT_STABILISING, "learned policy not stabilising: max Re λ = +0.5",
                None, 0.5)  # fmt: skip
    assert status_text([]) == "ok" and failure_kinds([]) == "ok"
    text = status_text([a, b])
    assert text == f"{a.text}; {b.text}"
    assert failure_kinds([a, b]) == "left X; learned policy not stabilising" == status_kind(text)
    assert a.as_dict() == {"kind": "left_x", "t": 2.0, "value": 2.1}
    stop = Failure(Kind.SOLVER_STOPPED, "solver stopped at t = 1 s: budget", 1.0, None, {},
                   ("solver stopped at t = 1 s", "budget"))  # fmt: skip
    named = stop.with_cause("the plant's f is not finite")
    assert named.text == "solver stopped at t = 1 s: the plant's f is not finite, so budget"
    assert named.kind is Kind.SOLVER_STOPPED and named.data["cause"].startswith("the plant's f")


def test_a_sampled_run_that_runs_away_is_named_before_its_plant_solver_stops():
    """Issue 26, item 5: x from [1, 1] to [400, 400] in 1 s, then the plant solver's budget."""
    from conftest import EXAMPLES

    import esorl
    from esorl._loops.simulate import ClosedLoop
    from esorl._loops.status import assess

    exp = esorl.load_experiment(EXAMPLES / "example1.toml")
    loop = ClosedLoop(exp.plant, exp.controller)
    t = np.linspace(0.0, 1.0, 11)
    x = np.linspace([1.0, 1.0], [400.0, 400.0], 11)
    stop = Failure(Kind.PLANT_SOLVER_STOPPED, "plant solver stopped at t = 1 s (sampled loop): "
                   "the step budget ...", 1.0)  # fmt: skip
    th = np.asarray(exp.theta_ref)
    v = assess(loop, stop, t, x, exp.set_box, th, th)
    assert [f.kind for f in v.failures][:2] == [Kind.LEFT_X, Kind.PLANT_SOLVER_STOPPED]
    assert v.status.startswith(
        "left X at t = 0.1 s: x1 = 40.9 (still outside at t = 1 s: x1 = 400)"
    )
    v = assess(loop, stop, t, x, None, th, th)  # no X: the growth is named
    assert [f.kind for f in v.failures][:2] == [Kind.GREW, Kind.PLANT_SOLVER_STOPPED]
    assert v.status.startswith("x grew without bound: ‖x‖ = 566 at t = 1 s (1.41 at t = 0 s)")
