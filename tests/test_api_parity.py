"""The Python API at parity with the TOML (issue 29 item 8): the same plant written both ways gives
the same experiment (defaults included), the same run and the same verdicts.

The TOML side is examples/example1.toml (the expressions parsed by esorl); the Python side writes
the same functions with jax.numpy by hand (the README's Python example), so the two share no code
for the plant.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import esorl
from esorl import ConfigError

EX1 = Path(__file__).resolve().parents[1] / "examples" / "example1.toml"
CFG = tomllib.loads(EX1.read_text())
#: A box smaller than the excursion of x1 (it peaks at about 1.95 from x1(0) = 1.5): the run
#: leaves X and comes back, so the verdict on X has something to say.
SMALL = [[-1.6, 1.6], [-1.6, 1.6]]


def _cfg(**learning) -> dict:
    cfg = copy.deepcopy(CFG)
    cfg["learning"]["grid"] = {"box": SMALL, "points": 5}
    cfg["learning"].update(learning)
    return cfg


def _python(**kw) -> esorl.Experiment:
    """Example 1 as the README's Python section writes it (the paper's law, as the file says), on
    the box SMALL."""
    plant = esorl.Plant(
        n=2,
        f=lambda x, z, w: -x[0] - 2.5 * x[1] + w + z[0] ** 2
        + 0.5 * (x[0] + x[1]) * (jnp.cos(2 * x[0]) + 2) ** 2,
        g=lambda x, z, w: jnp.cos(2 * x[0]) + 2 + jnp.sin(x[0]) * w,
        zero_dynamics=lambda x, z, w: -(x[1] ** 2 + w**2) * z,
        p=1,
        disturbance=lambda t: 0.5 * jnp.sin(t),
    )  # fmt: skip
    nominal = esorl.NominalModel(
        2,
        f0=lambda x: -x[0] - 1.5 * x[1] + 0.5 * (x[0] + x[1]) * (jnp.cos(2 * x[0]) + 2) ** 2,
        g0=lambda x: jnp.cos(2 * x[0]) + 2,
        Mf=6.5,
        Mg=3.0,
    )
    L = CFG["learning"]
    gains = esorl.LearningGains(**{k: L[k] for k in ("lambda_v1", "lambda_v2", "lambda_c1",
                                                     "lambda_c2", "gamma", "beta", "gamma_bound")})  # fmt: skip
    return esorl.experiment(
        plant, nominal, esorl.Cost([[2, 1], [1, 1]], R=1.0),
        esorl.ESO(poles=[-1, -1, -1], eps=0.02, M=[2, 2, 2]),
        esorl.Basis(lambda x: jnp.array([x[0] ** 2, x[0] * x[1], x[1] ** 2]), n=2,
                    names=["x1**2", "x1*x2", "x2**2"]),
        esorl.grid(SMALL, 5), gains=gains, x0=[1.5, 1.5], z0=[1.0], xhat0=[0, 0, 0],
        reference=[1.5, 2, 1], name="example1", law=kw.pop("law", "paper"), **kw,
    )  # fmt: skip


def _arrays(tree) -> list[np.ndarray]:
    return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))]


def _same_experiment(a: esorl.Experiment, b: esorl.Experiment, rtol: float = 0.0) -> None:
    for u, v in zip(_arrays(a.controller), _arrays(b.controller), strict=True):
        np.testing.assert_allclose(u, v, rtol=rtol, atol=0)
    for u, v in zip(a.state0, b.state0, strict=True):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=rtol, atol=1e-15)
    np.testing.assert_array_equal(a.set_box, b.set_box)
    np.testing.assert_allclose(a.theta_ref, b.theta_ref, rtol=rtol)
    assert (a.t_final, a.options, a.loop) == (b.t_final, b.options, b.loop)
    assert a.controller.learner.law_name == b.controller.learner.law_name
    assert float(a.controller.nominal.sat_eps) == float(b.controller.nominal.sat_eps)


@pytest.fixture(scope="module")
def both():
    return esorl.load_experiment(_cfg()), _python()


def test_the_same_plant_both_ways_is_the_same_experiment(both):
    """Every number of the law (gains, ε, L from the poles, M, the grid, Q̄, R, the nominal
    model's smoothing width: the ESO's ε by default in both), the initial state (Θ(0) = 0.5 I
    weights in the file, the default 0 in Python -> given here), X and Θ*."""
    toml, _ = both
    py = _python(theta0=0.5)
    _same_experiment(toml, py, rtol=1e-14)  # L from the poles: [3, 3, 1] to rounding
    assert float(py.controller.nominal.sat_eps) == 0.02  # the ESO's ε, as the TOML's default
    bare = _cfg()
    del bare["learning"]["theta0"], bare["learning"]["Gamma0"], bare["simulation"]["t_final"]
    _same_experiment(esorl.load_experiment(bare), _python(), rtol=1e-14)  # the same defaults


def test_the_same_plant_both_ways_runs_to_the_same_result_and_verdicts(both):
    """Both runs leave X = [-1.6, 1.6]² (x1 peaks at about 1.95) and come back: the same status,
    the same exit time, the same weights (the plant's functions are written independently, so to
    the solver's tolerance)."""
    toml = both[0]
    a = esorl.run(toml, t_final=4.0)
    b = esorl.run(_python(theta0=0.5), t_final=4.0)
    sa, sb = a.summary, b.summary
    assert sa["status"] == sb["status"]
    assert sa["x_left_set_at"] is not None and sb["x_left_set_at"] == pytest.approx(
        sa["x_left_set_at"], abs=0.011
    )
    for key in ("converged", "policy_stabilising", "v_positive_on_grid", "x_returned_to_set"):
        assert sa[key] == sb[key], key
    np.testing.assert_allclose(sb["theta_c"], sa["theta_c"], rtol=1e-6)


def test_simulate_without_a_set_judges_the_data_points_box():
    """esorl.simulate with no set_box: X is the box of the data points (what the TOML's grid
    gives), so a Python run keeps the "left X" verdict of the command line."""
    exp = _python(theta0=0.5)
    r = esorl.simulate(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0, 4.0,
                       theta_ref=exp.theta_ref)  # fmt: skip
    np.testing.assert_array_equal(r.set_box, SMALL)
    assert r.summary["x_left_set_at"] is not None


def test_theta0_lqr_and_precondition_from_python_are_the_tomls(both):
    """theta0 = "lqr" and precondition = true: the same weights, scale, λv2 and Θ* both ways."""
    for kw in ({"theta0": "lqr"}, {"theta0": 0.5, "precondition": True}):
        toml = esorl.load_experiment(_cfg(**kw))
        py = _python(**kw)
        _same_experiment(toml, py, rtol=1e-12)
        assert (toml.remedy is None) == (py.remedy is None)
        if toml.remedy is not None:
            np.testing.assert_allclose(py.remedy["scale"], toml.remedy["scale"], rtol=1e-12)
            np.testing.assert_allclose(py.remedy["lambda_v2"], toml.remedy["lambda_v2"],
                                       rtol=1e-12)  # fmt: skip
    lqr = esorl.load_experiment(_cfg(theta0="lqr"))
    assert lqr.theta0_lqr_fit is not None and lqr.theta0_lqr_fit < 1e-6


def test_a_preconditioned_experiment_keeps_its_file_and_rebuilds_the_same(both):
    """The record's config is the file as written (precondition included): rebuilding it (a
    checkpoint, a sweep) gives the same law."""
    exp = esorl.load_experiment(_cfg(precondition=True))
    assert exp.config["learning"]["precondition"] is True and exp.remedy is not None
    again = esorl.load_experiment(exp.config)
    _same_experiment(exp, again)


def test_the_sampled_controller_reports_weights_in_the_original_basis():
    """precondition on: Controller.state.theta_c is Θc in the original basis (the file's
    Θc(0) = 0.5 before any step), not the scaled Θ̃c = s Θc the law learns."""
    ctrl = esorl.Controller.from_toml(_cfg(precondition=True))
    np.testing.assert_allclose(ctrl.state.theta_c, [0.5, 0.5, 0.5], rtol=1e-12)
    np.testing.assert_allclose(ctrl.state.theta_v, [0.5, 0.5, 0.5], rtol=1e-12)
    assert not np.allclose(np.asarray(ctrl.state0.theta_c), 0.5)  # the law's own weights


def test_eso_takes_poles_or_gains_with_a_config_error():
    np.testing.assert_allclose(esorl.ESO(poles=[-1, -1, -1], eps=0.02).L, [3, 3, 1])
    np.testing.assert_allclose(esorl.ESO(poles=[-1, -2], eps=0.1).L, [3, 2])  # (s+1)(s+2)
    with pytest.raises(ConfigError, match="exactly one of L"):
        esorl.ESO(L=[3, 3, 1], poles=[-1, -1, -1], eps=0.02)
    with pytest.raises(ConfigError, match="exactly one of L"):
        esorl.ESO(eps=0.02)
    with pytest.raises(ConfigError, match="ESO.eps"):
        esorl.ESO(poles=[-1, -1, -1])
    with pytest.raises(ConfigError, match="Hurwitz"):
        esorl.ESO(poles=[1, -1, -1], eps=0.02)


def test_a_nominal_model_without_an_eso_asks_for_its_width():
    nominal = esorl.NominalModel(1, f0=lambda x: -x[0], g0=lambda x: 1.0 + 0 * x[0], Mf=5.0)
    assert nominal.sat_eps is None
    with pytest.raises(ConfigError, match="NominalModel.sat_eps"):
        nominal.f0(jnp.zeros(1))
    law = esorl.ControlLaw(nominal, esorl.Cost([[1.0]], 1.0), esorl.ESO(poles=[-1, -1], eps=0.05),
                           esorl.Basis(lambda x: x**2, 1), esorl.grid([[-1, 1]], 3))  # fmt: skip
    assert float(law.nominal.sat_eps) == 0.05


def test_the_summary_is_a_dict_that_stays_callable(example1_run):
    s = example1_run.summary
    assert isinstance(s, dict) and s["status"] == "ok"
    assert example1_run.summary() == s
