"""Ecosystem adapters: the Gymnasium environment (esorl.gym.PlantEnv) and python-control systems."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import esorl
from esorl import Controller, simulate_sampled
from esorl.gym import PlantEnv

H = 1e-3


#: physical actions, float64 spaces, termination only beyond |x| = 1e3: the sampled loop itself
EXACT = {"normalize_actions": False, "dtype": np.float64, "u_max": 100.0, "bound": 1e3}


@pytest.fixture(scope="module")
def env(example1):
    return PlantEnv.from_toml(example1.source, dt=H, max_steps=500, **EXACT)


def _f0_g0(x1, x2):
    """Example 1's nominal model (eq. (55)), written here again in NumPy."""
    c = np.cos(2 * x1) + 2
    return -x1 - 1.5 * x2 + 0.5 * (x1 + x2) * c**2, c


def test_env_passes_gymnasium_checker_without_warnings(example1):
    """Defaults (normalised float32 actions, float32 observations in X): no remark at all."""
    from gymnasium.utils.env_checker import check_env

    for observe in ("y", "x", "x,z,t"):
        e = PlantEnv.from_toml(example1.source, dt=0.01, observe=observe, x0_box=[[-1, 1], [-1, 1]])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(e, skip_render_check=True)
        assert not caught, [str(w.message) for w in caught]


def test_defaults_come_from_the_set_X(example1):
    """box = X = [-2, 2]², u_max = 2 max_X |(-f0(x) - Kx)/g0(x)| with K of SciPy's CARE of the
    linearisation by hand (∂f0/∂x = [-1 + 4.5, -1.5 + 4.5] at 0, g0(0) = 3), float32 spaces,
    actions in [-1, 1], max_steps = t_final/dt."""
    import scipy.linalg

    e = PlantEnv.from_toml(example1.source, dt=0.05)
    A = np.array([[0.0, 1.0], [3.5, 3.0]])
    B = np.array([[0.0], [3.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.array([[2.0, 1.0], [1.0, 1.0]]), np.eye(1))
    K = (B.T @ P).ravel()
    g = np.linspace(-2, 2, 9)
    x1, x2 = np.meshgrid(g, g, indexing="ij")
    f0, g0 = _f0_g0(x1, x2)
    u_ref = 2 * np.abs((-f0 - K[0] * x1 - K[1] * x2) / g0).max()
    assert e.u_max == pytest.approx(u_ref, rel=1e-9)
    np.testing.assert_array_equal(e.box, [[-2, 2], [-2, 2]])
    assert e.action_space.dtype == np.float32 and e.observation_space.dtype == np.float32
    assert e.action_space.low[0] == -1 and e.action_space.high[0] == 1
    assert e.observation_space.low[0] == -2 and e.observation_space.high[0] == 2
    assert e.max_steps == 400
    obs, _ = e.reset()
    assert obs.dtype == np.float32
    _, _, _, _, info = e.step(np.array([0.5], dtype=np.float32))
    assert info["u"] == pytest.approx(0.5 * u_ref)


def test_leaving_X_costs_the_rest_of_the_episode(example1):
    """u = +u_max from x(0) = (1.5, 1.5) drives x2 out of X = [-2, 2]² in the first 50 ms step;
    the penalty is (max_steps - 1) dt max_X Q, max_X Q = Q(2, 2) = 8 + 8 + 4 = 20 (hand)."""
    e = PlantEnv.from_toml(example1.source, dt=0.05)
    e.reset()
    _, r, term, trunc, info = e.step(np.array([1.0], dtype=np.float32))
    assert term and not trunc and info["x"][1] > 2
    e0 = PlantEnv.from_toml(example1.source, dt=0.05, termination_penalty=0.0)
    e0.reset()
    _, r0, term0, _, _ = e0.step(np.array([1.0], dtype=np.float32))
    assert term0 and r0 < 0
    assert r - r0 == pytest.approx(-(400 - 1) * 0.05 * 20.0, rel=1e-12)
    # staying in X all episode long costs at most 20 per second: never better to leave
    assert r < -(400 - 1) * 0.05 * 20.0
    with pytest.raises(esorl.ConfigError, match="termination_penalty"):
        PlantEnv.from_toml(example1.source, termination_penalty="huge")


def test_observe_z_and_t(example1):
    e = PlantEnv.from_toml(example1.source, dt=0.01, observe=("t", "z", "x"))
    assert e.observe == "x,z,t"
    obs, info = e.reset()
    np.testing.assert_allclose(obs, [1.5, 1.5, 1.0, 0.0], rtol=1e-7)
    obs, _, _, _, info = e.step(np.zeros(1, dtype=np.float32))
    np.testing.assert_allclose(obs, [*info["x"], *info["z"], 0.01], rtol=1e-6)
    assert e.observation_space.high[-1] == pytest.approx(20.0)  # t <= max_steps dt
    with pytest.raises(esorl.ConfigError, match="observe"):
        PlantEnv.from_toml(example1.source, observe="x,x")


def test_gymnasium_make_builds_the_experiment_env(example1):
    import gymnasium as gym

    import esorl.gym as eg

    e = gym.make(eg.ENV_ID, experiment=example1.source, dt=0.05)
    assert isinstance(e.unwrapped, PlantEnv) and e.unwrapped.dt == 0.05
    obs, _ = e.reset(seed=3)
    assert e.observation_space.contains(obs)
    e2 = gym.make("esorl.gym:esorl/Plant-v0", experiment=example1.source, observe="x")
    assert e2.unwrapped.observe == "x"


def test_seeded_reset_and_observation(example1):
    e = PlantEnv.from_toml(example1.source, x0_box=[[-1, 1], [-1, 1]], observe="x")
    a, _ = e.reset(seed=11)
    b, _ = e.reset(seed=11)
    c, _ = e.reset(seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.abs(a) <= 1) and a.shape == (2,)
    with pytest.raises(esorl.ConfigError, match="observe"):
        PlantEnv.from_toml(example1.source, observe="w")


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
