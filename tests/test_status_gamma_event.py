"""The Γ-freeze event (eq. (16)) is located even where its function cannot get below the root
finder's atol, and a solve that stops says why (diffrax's ``sol.result``), not a guess.

The cause of issue 12's failure: ``optx.Bisection`` stops only when the bracket is narrow *and*
|ς1 - ‖Γ‖| < atol = 1e-12 at the midpoint. With ς1 = 2000 one float step of ‖Γ‖ is 2.3e-13 and
‖Γ‖ grows at about β ς1 = 2e5 /s, so between adjacent floats of t the function jumps by several
1e-13, plus the rounding of ``eigvalsh`` of a 10×10 Γ: on the 4th-order chain it stays at 1.1e-12.
The root find then spins to its 256 iterations, and diffrax ends the solve with
``nonlinear_max_steps_reached`` (so ``max_steps`` of the solve changes nothing).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import esorl
from esorl import SolverOptions, simulate_batch
from esorl._loops.simulate import EventBisection
from esorl._loops.status import solver_status
from esorl._loops.types import SOLVER_RESULTS

#: The 4th-order chain of issue 12 with ``precondition = true`` and λv2 = 1000, from an x(0) where
#: the plain bisection ran out of iterations at the freeze (t = 0.02996 s, 53 steps).
CHAIN = {
    "name": "chain4",
    "plant": {
        "n": 4,
        "f": "-(x1 + 3*x2 + 3*x3 + 2*x4) + 0.2*sin(x1) + w",
        "g": "2.4",
        "disturbance": "0.5*sin(t)",
    },
    "nominal": {"f0": "-(x1 + 3*x2 + 3*x3 + 2*x4)", "g0": "2", "Mf": 10, "Mg": 3},
    "cost": {"Q": np.eye(4).tolist(), "R": 1.0},
    "observer": {"L": [5, 10, 10, 5, 1], "eps": 0.01, "M": [1.5, 1.5, 1.5, 1.5, 3]},
    "learning": {
        "basis": [
            "x1**2",
            "x2**2",
            "x3**2",
            "x4**2",
            "x1*x2",
            "x1*x3",
            "x1*x4",
            "x2*x3",
            "x2*x4",
            "x3*x4",
        ],
        "grid": {"box": [[-1, 1]] * 4, "points": 3},
        "lambda_v1": 1,
        "lambda_v2": 1000,
        "lambda_c1": 100,
        "lambda_c2": 0.1,
        "gamma": 0.5,
        "beta": 100,
        "gamma_bound": 2000,
        "Gamma0": 100,
        "theta0": [0.5] * 10,
        "precondition": True,
        "law": "paper",  # the remedy of eq. (15)-(17)
    },  # fmt: skip
    "initial": {"x": [0.89, -0.75, 0.73, -0.88], "xhat": [0, 0, 0, 0, 0]},
    "simulation": {"t_final": 0.1},
}


def test_the_chain_solve_passes_the_gamma_freeze():
    res = esorl.run(esorl.load_experiment(CHAIN))
    assert res.t_end == 0.1
    assert "solver stopped" not in res.status
    # Γ(t) ≈ 100 e^{100 t} I reaches ς1 = 2000 at t = ln(20)/100 while the μμᵀ term is small
    assert res.gamma_freeze_t == pytest.approx(math.log(20.0) / 100.0, rel=1e-6)
    assert np.allclose(res.series["gamma_norm"][res.series["t"] > 0.05], 2000.0, rtol=1e-9)


def _jump(t, args):
    """A downward crossing at t = 0.3 with no small value: |f| >= 1e-3 everywhere."""
    return jnp.where(t < 0.3, 1e-3, -1e-3)


def test_the_event_root_find_ends_at_float_resolution_where_the_function_jumps():
    opts = {"lower": jnp.asarray(0.0), "upper": jnp.asarray(1.0)}
    plain = optx.root_find(
        _jump, optx.Bisection(rtol=1e-12, atol=1e-12, flip=True), jnp.asarray(1.0),
        options=opts, throw=False,
    )  # fmt: skip
    assert plain.result == optx.RESULTS.nonlinear_max_steps_reached  # the failure of issue 12
    ours = optx.root_find(
        _jump, EventBisection(rtol=1e-12, atol=1e-12, flip=True), jnp.asarray(1.0),
        options=opts, throw=False,
    )  # fmt: skip
    assert ours.result == optx.RESULTS.successful
    assert float(ours.value) == pytest.approx(0.3, abs=1e-15)
    assert int(ours.stats["num_steps"]) < 64


def test_a_converging_root_find_gives_the_same_time_as_the_plain_bisection():
    def smooth(t, args):
        return 2000.0 - 100.0 * jnp.exp(100.0 * t)

    opts = {"lower": jnp.asarray(0.0), "upper": jnp.asarray(0.05)}
    got = [
        optx.root_find(
            smooth,
            cls(rtol=1e-12, atol=1e-12, flip=True),
            jnp.asarray(0.05),
            options=opts,
            throw=False,
        )  # fmt: skip
        for cls in (optx.Bisection, EventBisection)
    ]
    assert all(g.result == optx.RESULTS.successful for g in got)
    assert float(got[0].value) == float(got[1].value)


def _scalar(t_final: float, **simulation) -> dict:
    return {
        "plant": {"n": 1, "f": "-x1", "g": "1"},
        "nominal": {"f0": "-x1", "g0": "1"},
        "cost": {"Q": [[1.0]], "R": 1.0},
        "observer": {"L": [2, 1], "eps": 0.05},
        "learning": {
            "basis": ["x1**2"],
            "grid": {"box": [[-1, 1]], "points": 5},
            "theta0": [0.4],
            "law": "paper",  # the Γ event of eq. (16) under eq. (15)-(17)
        },  # fmt: skip
        "initial": {"x": [0.5], "xhat": [0.5, 0.0]},
        "simulation": {"t_final": t_final, **simulation},
    }


def test_a_step_budget_stop_says_so():
    res = esorl.run(esorl.load_experiment(_scalar(5.0)), max_steps=20)
    assert res.status.startswith("solver stopped at t = ")
    assert "the step budget max_steps = 20 was used up" in res.status
    assert not res.ok and res.t_end < 5.0


def test_a_root_find_failure_names_the_event_not_the_step_budget():
    """The status of a solve whose Γ-freeze root find failed (diffrax's result code) says so."""
    exp = esorl.load_experiment(_scalar(0.01))
    b = simulate_batch(exp, {"initial.x": [[0.5]]})
    raw = jax.tree_util.tree_map(lambda a: np.asarray(a)[0], b.raw)
    raw = raw._replace(
        result_ok=np.asarray(False),
        result=np.asarray(SOLVER_RESULTS.index("nonlinear_max_steps_reached")),
        t_gamma=np.asarray(np.inf),
    )
    msg = solver_status(b.loop, raw, 0.005, 0.01, SolverOptions())
    assert msg.startswith("solver stopped at t = 0.005 s before t_final = 0.01 s: ")
    assert "root find locating the Γ-freeze event (‖Γ‖ = ς1, eq. (16)) did not converge" in msg
    assert "nonlinear_max_steps_reached" in msg and "max_steps =" not in msg
