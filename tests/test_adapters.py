"""Ecosystem adapters: the Gymnasium environment (esorl.gym.PlantEnv) and python-control systems."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import esorl
from esorl import Controller, simulate_sampled
from esorl.gym import PlantEnv

H = 1e-3


@pytest.fixture(scope="module")
def env(example1):
    return PlantEnv.from_toml(example1.source, dt=H, max_steps=500)


def test_env_passes_gymnasium_checker(example1):
    from gymnasium.utils.env_checker import check_env

    for observe in ("y", "x"):
        e = PlantEnv.from_toml(
            example1.source, dt=0.01, observe=observe, x0_box=[[-1, 1], [-1, 1]], u_max=5.0
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(e, skip_render_check=True)
            # the only remark: actions are in physical units (u in [-5, 5]), not in [-1, 1]
        assert all("normalized space" in str(w.message) for w in caught), [
            str(w.message) for w in caught
        ]


def test_seeded_reset_and_observation(example1):
    e = PlantEnv.from_toml(example1.source, x0_box=[[-1, 1], [-1, 1]], observe="x")
    a, _ = e.reset(seed=11)
    b, _ = e.reset(seed=11)
    c, _ = e.reset(seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.abs(a) <= 1) and a.shape == (2,)
    with pytest.raises(esorl.ConfigError, match="observe"):
        PlantEnv.from_toml(example1.source, observe="z")


def test_reward_is_minus_running_cost_times_dt(env, example1):
    """For a short step, reward = -(xᵀQx + R u²) dt + O(dt²) (Q = [[2, 1], [1, 1]], R = 1)."""
    obs, info = env.reset(seed=0)
    x = info["x"]
    u = 0.7
    _, r, term, trunc, info2 = env.step(np.array([u]))
    Q = np.array([[2.0, 1.0], [1.0, 1.0]])
    expected = -(x @ Q @ x + u * u) * H
    assert r == pytest.approx(expected, rel=5e-3)
    assert not term and not trunc and obs.shape == (1,) and obs[0] == x[0]


def test_controller_against_env_is_the_sampled_loop(env, example1):
    """esorl's Controller stepping the Gymnasium env reproduces simulate_sampled (same h)."""
    ctrl = Controller(example1.controller, example1.state0)
    obs, info = env.reset(seed=0)
    xs = [info["x"]]
    for _ in range(500):
        obs, _, term, trunc, info = env.step(np.array([ctrl.step(float(obs[0]), H)]))
        xs.append(info["x"])
    assert trunc and not term
    ref = simulate_sampled(
        example1.plant,
        example1.controller,
        example1.x0,
        example1.z0,
        H,
        0.5,
        state0=example1.state0,
    )
    xs = np.asarray(xs)[::10]
    assert np.allclose(xs, ref.series["x"], atol=1e-7)
    assert np.allclose(ctrl.state.theta_c, ref.series["theta_c"][-1], atol=1e-7)


def test_python_control_interconnection_agrees_with_esorl(example1):
    """ct.interconnect(plant, controller) simulated by python-control = esorl.simulate (0.5 s)."""
    import control as ct

    from esorl.control_adapter import closed_loop, controller_system, initial_state, plant_system

    P = plant_system(example1.plant)
    C = controller_system(example1.controller)
    loop = closed_loop(P, C)
    T = np.linspace(0.0, 0.5, 51)
    resp = ct.input_output_response(
        loop,
        T,
        0,
        X0=initial_state(example1.x0, example1.z0, example1.state0),
        solve_ivp_method="RK45",
        solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-11},
    )
    ref = esorl.run(example1, t_final=0.5, gamma_switch="indicator", rtol=1e-10, atol=1e-12)
    assert np.allclose(ref.series["t"], T)
    assert np.allclose(resp.states[:2].T, ref.series["x"], atol=1e-5)
    assert np.allclose(resp.outputs[1], ref.series["u"], atol=1e-4)
    assert np.allclose(resp.states[9:12, -1], ref.series["theta_c"][-1], atol=1e-5)


def test_the_python_control_example_of_the_docstring_runs(example1):
    """The usage shown in esorl.control_adapter's docstring, line by line (a short horizon)."""
    from esorl._adapters import control as adapter

    lines = [ln[4:] for ln in (adapter.__doc__ or "").splitlines() if ln.startswith(">>> ")]
    assert any("initial_state(exp.x0, exp.z0, exp.state0)" in ln for ln in lines)
    scope = {"exp": example1, "T": np.linspace(0.0, 0.01, 3)}
    exec("\n".join(lines), scope)
    assert scope["X0"].shape == (scope["loop"].nstates,)
    assert scope["resp"].states.shape == (scope["loop"].nstates, 3)


def test_controller_system_takes_no_unused_state(example1):
    from esorl.control_adapter import controller_system

    with pytest.raises(TypeError):
        controller_system(example1.controller, example1.state0)  # type: ignore[misc]
    assert controller_system(example1.controller, name="C").name == "C"
