"""The deep-RL peer of ``esorl compare`` (issue 14, 3b): the gymnax environment of the plant and
rejax's agent trained on it, with a small budget (the full-size numbers: docs/comparison.md)."""

from __future__ import annotations

import math

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("gymnax")
pytest.importorskip("rejax")

import esorl  # noqa: E402
from esorl import ConfigError  # noqa: E402
from esorl._studies import peers_rl  # noqa: E402
from esorl._studies.compare import compare  # noqa: E402
from esorl._studies.gymnax_env import EnvState, PlantGymnaxEnv  # noqa: E402

EXAMPLE1 = "examples/example1.toml"
QBAR = np.array([[2.0, 1.0], [1.0, 1.0]])  # Example 1's Q(x) = x' Q x, R = 1 (the paper's)


@pytest.fixture(scope="module")
def exp():
    return esorl.load_experiment(EXAMPLE1)


def _state(x, z, t=0.0, k=0):
    return EnvState(time=k, x=jnp.asarray(x, float), z=jnp.asarray(z, float), t=jnp.asarray(t))


def test_one_step_reward_is_minus_the_running_cost_times_dt(exp):
    dt = 1e-4
    env = PlantGymnaxEnv.from_experiment(exp, dt=dt)
    p = env.default_params
    x, a = np.array([0.3, -0.2]), 0.25
    u = a * float(p.u_max)
    _, s1, r, done, _ = env.step(jax.random.PRNGKey(0), _state(x, [0.5]), jnp.array([a]), p)
    hand = -(x @ QBAR @ x + 1.0 * u * u) * dt  # -(Q(x) + R u²) dt, eq. (24)
    assert float(r) == pytest.approx(hand, rel=1e-3)
    assert not bool(done)


def test_leaving_x_terminates_with_the_remaining_cost_of_the_worst_point(exp):
    env = PlantGymnaxEnv.from_experiment(exp, dt=0.02)
    p = env.default_params
    # X = [-2, 2]^2: max_X x' Q x = 20 at (2, 2) (2·4 + 2·4 + 4); T / dt = 20 / 0.02 = 1000 steps
    assert float(p.q_max) == pytest.approx(20.0)
    assert int(p.max_steps_in_episode) == 1000
    s = _state([1.99, 1.9], [0.0])
    _, s1, r, done, info = env.step_env(jax.random.PRNGKey(0), s, jnp.array([1.0]), p)
    assert bool(done) and bool(info["terminated"])
    penalty = (1000 - 1) * 0.02 * 20.0
    x0, u = np.array([1.99, 1.9]), float(p.u_max)
    step = 0.02 * (x0 @ QBAR @ x0 + u * u)  # the step's own cost, ≈ dt (Q(x) + R u²)
    assert -float(r) - penalty == pytest.approx(step, rel=2e-2)


def test_defaults_agree_with_the_gymnasium_environment(exp):
    gym_env = pytest.importorskip("esorl.gym").PlantEnv.from_toml(EXAMPLE1, dt=0.02)
    env = PlantGymnaxEnv.from_experiment(exp, dt=0.02)
    p = env.default_params
    assert float(p.u_max) == pytest.approx(gym_env.u_max)
    assert int(p.max_steps_in_episode) == gym_env.max_steps
    np.testing.assert_allclose(np.stack([p.box_low, p.box_high], 1), gym_env.box)
    np.testing.assert_allclose(p.x0_low, gym_env.x0)
    assert float(p.z_bound) == pytest.approx(gym_env.z_bound)


def test_rollout_agrees_with_the_plant_integrated_by_diffrax(exp):
    dt = 0.02
    env = PlantGymnaxEnv.from_experiment(exp, dt=dt, observe="x,z,t", dtype=np.float64)
    p = env.default_params
    actions = [0.3, -0.5, 0.1, 0.8, -0.2, 0.0, 0.4, -0.9, 0.6, -0.1]
    s = _state(exp.x0, exp.z0)
    rewards = []
    for i, a in enumerate(actions):
        _, s, r, _, _ = env.step(jax.random.PRNGKey(i), s, jnp.array([a]), p)
        rewards.append(float(r))
    # the same held inputs on esorl's own plant derivative (eq. (1)), diffrax Tsit5 at 1e-12
    plant, u_max = exp.plant, float(p.u_max)

    def rhs(t, y, args):
        x, z, _ = y
        u = u_max * jnp.asarray(actions)[jnp.minimum((t / dt).astype(int), len(actions) - 1)]
        dx, dz = plant.derivative(t, x, z, u)
        return dx, dz, x @ jnp.asarray(QBAR) @ x + u * u

    ts = [dt * k for k in range(len(actions) + 1)]
    y = (jnp.asarray(exp.x0, float), jnp.asarray(exp.z0, float), jnp.zeros(()))
    for k in range(len(actions)):
        sol = dfx.diffeqsolve(
            dfx.ODETerm(rhs), dfx.Tsit5(), ts[k], ts[k + 1], 1e-4, y,
            stepsize_controller=dfx.PIDController(rtol=1e-12, atol=1e-12), max_steps=100000,
        )  # fmt: skip
        y = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
    np.testing.assert_allclose(s.x, y[0], atol=1e-7)
    np.testing.assert_allclose(s.z, y[1], atol=1e-7)
    assert -sum(rewards) == pytest.approx(float(y[2]), rel=1e-7)
    assert float(s.t) == pytest.approx(ts[-1])


def test_bad_settings_raise_config_errors_naming_the_parameter(exp):
    with pytest.raises(ConfigError, match="rl.algorithm"):
        peers_rl.RlOptions(algorithm="dqn")
    with pytest.raises(ConfigError, match="rl.samples"):
        peers_rl.RlOptions(samples=0)
    with pytest.raises(ConfigError, match="rl.x0"):
        peers_rl.RlOptions(x0="corner")
    with pytest.raises(
        ConfigError,
        match=r"^rl\.samples: got 1000000000000; expected a whole number in \[1, 100000000\]",
    ):
        peers_rl.RlOptions(samples=10**12)
    with pytest.raises(ConfigError, match=r"^rl\.seed: got -1"):
        peers_rl.RlOptions(seed=-1)
    with pytest.raises(
        ConfigError,
        match=r"^rl\.sample_time: got 1e-12; expected a value with t_final / rl\.sample_time "
        r"<= 1e\+06 samples in a training episode \(t_final = 20 gives 2e\+13\)",
    ):
        peers_rl.RlOptions(sample_time=1e-12).check_run(20.0)
    with pytest.raises(
        ConfigError, match=r"^rl\.sample_time: .*episode_time = 10000 gives 1e\+07"
    ):  # the episode's own length, when it is set
        peers_rl.RlOptions(sample_time=1e-3, episode_time=1e4).check_run(20.0)
    with pytest.raises(ConfigError, match=r"^rl\.sample_time: .* in the run \(t_final = 2000"):
        peers_rl.RlOptions(sample_time=1e-3, episode_time=1.0).check_run(2000.0)
    with pytest.raises(ConfigError, match="observe"):
        PlantGymnaxEnv.from_experiment(exp, observe="w")
    with pytest.raises(ConfigError, match="termination_penalty"):
        PlantGymnaxEnv.from_experiment(exp, termination_penalty="huge")
    with pytest.raises(ConfigError, match="peers"):
        compare(exp, controllers=(), alphas=(), peers=("sb3",))


def test_the_rl_row_appears_in_compare_with_J_samples_and_wall_time(exp):
    o = peers_rl.RlOptions(samples=512, episode_time=1.0, hyper={"buffer_size": 512})
    cmp = compare(exp, t_final=1.0, controllers=(), alphas=(), peers=("rl",), rl_options=o)
    rows = [r for r in cmp.runs if r.controller == "rl"]
    assert [r.variant for r in rows] == ["disturbed", "nominal"]
    for r in rows:
        assert r.status == "ok" or r.status.startswith("diverged")
        assert math.isfinite(r.metrics["J"]) and r.metrics["J"] > 0
        assert math.isfinite(r.metrics["ultimate_bound"])
        assert r.series["t"][0] == 0.0 and r.series["t"][-1] == pytest.approx(1.0)
    meta = cmp.meta["peers"]["rl"]
    assert meta["samples"] == 512 and meta["algorithm"] == "td3"
    assert meta["train_s"] > 0 and meta["compile_s"] > 0
    # the row's J is ∫ Q + R u² of the applied u: recomputed from its series by the trapezoid rule
    r = rows[0]
    x, u, t = r.series["x"], r.series["u"], r.series["t"]
    # u is held over each sample: the left value on [t_k, t_k+1)
    q = np.einsum("ki,ij,kj->k", x, QBAR, x)
    J_hand = np.trapezoid(q, t) + np.sum(u[:-1] ** 2 * np.diff(t))
    assert r.metrics["J"] == pytest.approx(J_hand, rel=2e-2)
    # the report names the peer's budget (it used to fail on the MPC peer's keys)
    assert "trained on 512 plant samples" in cmp.to_markdown()


def test_the_training_reports_its_progress_without_changing_what_it_learns(exp):
    """The progress bar of ``esorl compare --peers rl`` (issue 28): the compiled training reports
    the transitions done about 50 times, ending at the budget, and the policy is bit for bit the
    one trained without the reports (the same iterations, split into chunks that divide them)."""
    o = peers_rl.RlOptions(samples=320, episode_time=0.5, hyper={"buffer_size": 320})
    seen: list[tuple[int, int]] = []
    quiet = peers_rl.train(exp, o)
    told = peers_rl.train(exp, o, progress=lambda done, total: seen.append((done, total)))
    assert quiet.samples == told.samples == 320
    assert seen and {t for _, t in seen} == {320}
    assert max(d for d, _ in seen) == 320 and len(seen) == 20  # 20 iterations of 8 envs x 2
    obs = jnp.asarray([[0.3, -0.2], [1.5, 1.0], [-2.0, 0.7]])
    key = jax.random.PRNGKey(0)
    for x in obs:
        assert np.array_equal(np.asarray(quiet.act(x, key)), np.asarray(told.act(x, key)))


def test_progress_chunks_divide_the_iterations():
    for n in (1, 7, 20, 97, 100, 625, 1000):
        m = peers_rl.progress_chunk(n)
        assert n % m == 0 and (n // m <= 50 or m == 1)
    assert peers_rl.progress_chunk(1000) == 20  # 50 chunks of 20 iterations
    assert peers_rl.progress_chunk(97) == 1  # a prime: every iteration reports
