"""The controller one sample at a time (esorl.Controller) and the mixed-rate simulate_sampled.

Claims tested: the stated discretisation (RK4 of the controller ODE with y and u held over the
sample); the eq. (16) switch inside a sample (Γ freezes at exactly ‖Γ‖ = ς1, at the analytic time);
actuator limits with the saturated u fed to the ESO; seeded white and band-limited noise; and the
sampled loop converging to the continuous-time closed loop as h -> 0.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import esorl
from esorl import Actuator, Controller, LoopOptions, Noise, simulate_sampled
from esorl._loops.sampled import _step_jit as step
from esorl._loops.sampled import initial_step_state

T_SHORT = 2.0


@pytest.fixture(scope="module")
def ctrl(example1):
    return Controller(example1.controller, example1.state0)


@pytest.fixture(scope="module")
def continuous(example1):
    return esorl.run(example1, t_final=T_SHORT, rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def sampled(example1):
    def run(h, noise=Noise(), actuator=Actuator(), observer="discrete"):
        return simulate_sampled(
            example1.plant,
            example1.controller,
            example1.x0,
            example1.z0,
            h,
            T_SHORT,
            state0=example1.state0,
            loop=LoopOptions(noise=noise, actuator=actuator, observer=observer),
        )

    return run


def _flat(c):
    return np.concatenate([np.ravel(np.asarray(a)) for a in c])


def test_one_step_is_rk4_of_the_controller_ode_with_y_and_u_held(example1):
    """A step (Γ active, below ς1) matches a tight SciPy solve of the held-input controller ODE,
    with the local error of classical RK4: O(dt^5), so halving dt divides it by about 32."""
    law = example1.controller
    c0 = law.init_state([1.0, 0.5, -0.3], [1.4, 2.1, 0.9], [1.6, 1.9, 1.1], 100.0)
    s0 = initial_step_state(c0, float(law.learner.gains.gamma_bound))
    y = 1.001
    m, l = law.n + 1, law.learner.size
    u = law.control(s0.ctrl)

    @jax.jit
    def rhs_j(v):
        c = esorl.ControllerState(
            jnp.asarray(v[:m]),
            jnp.asarray(v[m : m + l]),
            jnp.asarray(v[m + l : m + 2 * l]),
            jnp.asarray(v[m + 2 * l :].reshape(l, l)),
        )
        return jnp.concatenate([jnp.ravel(a) for a in law.derivative(c, jnp.asarray(y), u, True)])

    def rhs(t, v):
        return np.asarray(rhs_j(jnp.asarray(v)))

    errs = []
    for dt in (2e-3, 1e-3):
        s1, u1, _ = step(law, s0, jnp.asarray(y), jnp.asarray(0.0), jnp.asarray(dt), Actuator(), 4)
        assert float(u1) == float(u)  # u is computed at t_k and held
        ref = solve_ivp(rhs, (0, dt), _flat(s0.ctrl), method="DOP853", rtol=1e-13, atol=1e-13)
        r_ = ref.y[:, -1]
        errs.append((np.abs(_flat(s1.ctrl) - r_) / np.maximum(1.0, np.abs(r_))).max())
        assert not np.allclose(_flat(s1.ctrl), _flat(s0.ctrl))
    assert errs[0] < 1e-6
    assert 16 < errs[0] / errs[1] < 64


def test_gamma_freezes_exactly_at_the_bound_inside_a_sample(ctrl):
    """With y = 0 and x̂(0) = 0, μ = 0 on the trajectory: Γ = Γ0 e^{βt}, so eq. (16) switches off at
    t* = ln(ς1/Γ0)/β = ln(20)/100 = 0.02996 s, inside the 3rd sample of 10 ms; Γ then stays at
    ‖Γ‖ = ς1 (RK4 with 2.5 ms sub-steps: t* to about 1e-6 s)."""
    c = Controller(ctrl.law, ctrl.law.init_state(None, 0.5, None, 100.0))
    for _ in range(2):
        c.step(0.0, 0.01)
    assert c.state.gamma_active and c.state.gamma_norm < 2000.0
    c.step(0.0, 0.01)
    st = c.state
    assert not st.gamma_active
    assert st.t_gamma == pytest.approx(math.log(20.0) / 100.0, abs=1e-5)
    assert st.gamma_norm == pytest.approx(2000.0, rel=1e-12)
    for _ in range(5):
        c.step(0.0, 0.01)
    assert c.state.gamma_norm == pytest.approx(2000.0, rel=1e-12)


def test_reset_state_and_time(ctrl):
    ctrl.reset()
    x0 = ctrl.state.xhat.copy()
    ctrl.step(1.5, 1e-3)
    assert ctrl.t == pytest.approx(1e-3)
    assert not np.array_equal(ctrl.state.xhat, x0)
    st = ctrl.state
    assert st.xbar.shape == (3,) and np.isfinite(st.a4) and st.bellman_rms > 0
    ctrl.reset()
    assert ctrl.t == 0.0 and np.array_equal(ctrl.state.xhat, x0)


def test_bad_inputs_are_config_errors(ctrl, example1):
    with pytest.raises(esorl.ConfigError, match="dt"):
        ctrl.step(0.0, -1.0)
    with pytest.raises(esorl.ConfigError, match="y"):
        ctrl.step(float("nan"), 1e-3)
    with pytest.raises(esorl.ConfigError, match="u_max"):
        Actuator(u_max=-1.0)
    cfg = dict(example1.config, loop={"sample_tim": 0.001})
    with pytest.raises(
        esorl.ConfigError, match=r"\[loop\]: unknown key 'sample_tim' \(did you mean 'sample_time'"
    ):
        esorl.load_experiment(cfg)
    with pytest.raises(
        esorl.ConfigError,
        match=r"\[loop\] substeps: got 0; expected a whole number in \[1, 100000\]",
    ):
        esorl.load_experiment(dict(example1.config, loop={"substeps": 0}))


def test_actuator_limits_and_the_eso_sees_the_saturated_u(example1):
    """Rate limit then magnitude limit; the ESO is driven by the applied (limited) u: compared with
    the unlimited step, x̂_n moves by g0(x̂)(u_lim - u_free) dt to first order (eq. (eso))."""
    law = example1.controller
    s0 = initial_step_state(law.init_state([1.5, 1.5, -3.0], 0.5), 2000.0)
    u_free = float(law.control(s0.ctrl))
    dt = jnp.asarray(1e-4)
    y, t0 = jnp.asarray(1.5), jnp.asarray(0.0)
    s_lim, u, _ = step(law, s0, y, t0, dt, Actuator(u_max=0.5, du_max=1000.0), 4)
    s_free, u2, _ = step(law, s0, y, t0, dt, Actuator(), 4)
    assert float(u2) == u_free and abs(u_free) > 0.1
    assert float(u) == pytest.approx(np.sign(u_free) * 0.1, abs=1e-15)  # |Δu| <= du_max dt
    g0 = float(law.nominal.g0(s0.ctrl.xhat[:-1]))
    dxn = float(s_lim.ctrl.xhat[1] - s_free.ctrl.xhat[1])
    assert dxn == pytest.approx(g0 * (float(u) - u_free) * 1e-4, rel=2e-2)
    assert float(s_lim.u) == float(u)  # remembered for the next rate limit


def test_sampled_loop_converges_to_the_continuous_loop(sampled, continuous):
    """max_t |x_h - x_cont| shrinks as h -> 0 (h = 5, 2.5, 1.25 ms; ε = 0.02: poles at -50): at
    first order with the held ESO (measured 0.095, 0.023, 0.0061), and with the discrete ESO
    (the default) it is smaller at every h (0.011, 0.0066, 0.0048)."""
    diffs = {}
    for observer in ("held", "discrete"):
        d = diffs[observer] = []
        for h in (5e-3, 2.5e-3, 1.25e-3):
            r = sampled(h, observer=observer)
            assert r.ok
            assert np.allclose(r.series["t"], continuous.series["t"])
            d.append(float(np.abs(r.series["x"] - continuous.series["x"]).max()))
        assert d[0] > d[1] > d[2]
        assert d[2] < 1e-2
    held, disc = diffs["held"], diffs["discrete"]
    assert held[0] / held[1] > 1.8 and held[1] / held[2] > 1.8  # at least first order
    assert all(a < b for a, b in zip(disc, held, strict=True))


def test_noise_is_seeded_white_or_band_limited(sampled):
    h = 1e-3
    a = sampled(h, noise=Noise(0.01, 7))
    b = sampled(h, noise=Noise(0.01, 7))
    c = sampled(h, noise=Noise(0.01, 8))
    n_a = a.series["y_meas"] - a.series["x"][:, 0]
    assert np.array_equal(a.series["x"], b.series["x"])
    assert not np.array_equal(a.series["x"], c.series["x"])
    assert np.std(n_a) == pytest.approx(0.01, rel=0.1)
    bw = sampled(h, noise=Noise(0.01, 7, bandwidth=20.0))
    assert bw.ok
    n_b = bw.series["y_meas"] - bw.series["x"][:, 0]  # saved every 10 samples: lag 10 h
    rho = np.corrcoef(n_b[:-1], n_b[1:])[0, 1]
    assert rho == pytest.approx(math.exp(-20.0 * 10 * h), abs=0.1)
    assert abs(np.corrcoef(n_a[:-1], n_a[1:])[0, 1]) < 0.2


def test_magnitude_limit_in_the_loop(sampled):
    r = sampled(1e-3, actuator=Actuator(u_max=2.0, du_max=20.0))
    assert r.ok
    assert np.abs(r.series["u"]).max() <= 2.0 + 1e-12
    assert np.abs(np.diff(r.series["u"])).max() <= 20.0 * 0.01 + 1e-12  # saved every 10 ms
    assert np.abs(r.series["u_cmd"]).max() > 2.0


def test_from_toml_reads_the_loop_table(tmp_path, example1):
    import tomllib

    text = (example1.source).read_text() + (
        "\n[loop]\nsample_time = 0.002\nu_max = 3.0\ndu_max = 50.0\nnoise_std = 0.001\n"
    )
    p = tmp_path / "e.toml"
    p.write_text(text)
    c = Controller.from_toml(p)
    assert c.actuator == Actuator(3.0, 50.0)
    assert c.config == tomllib.loads(text)
    lo = esorl.load_experiment(c.config).loop
    assert lo.sample_time == 0.002 and lo.noise == Noise(0.001, 0, None)


def test_discrete_eso_keeps_example1_in_X_at_50_ms(example1):
    """Issue 14: at h = 50 ms (ω_o·h = 2.5) the held scheme leaves X at 0.45 s; the discrete ESO
    (current-estimator form, y_k used at step k) keeps x in X = [-2, 2]², and the run warns with the number only when h is above the discrete limit."""
    r = simulate_sampled(
        example1.plant, example1.controller, example1.x0, example1.z0, 0.05, 2.0,
        state0=example1.state0, loop=LoopOptions(observer="discrete"),
    )  # fmt: skip
    assert r.ok, r.status
    x = np.asarray(r.series["x"])
    assert np.abs(x).max() < 2.0
    assert r.meta["observer"] == "discrete"
    from esorl._core.discrete_observer import sample_limit

    assert (2.5 > sample_limit("discrete", 3)) == any("ω_o·h = 2.5" in w for w in r.warnings)


@pytest.mark.parametrize("h", [0.01, 0.05])
def test_a_sample_time_alone_gives_the_discrete_eso_and_the_continuous_cost(
    example1, example1_run, h
):
    """Issue 27: `esorl run FILE --sample-time H` with nothing else set (run_sampled with the
    experiment's defaults) uses the discrete ESO; on Example 1 over 20 s it ends "ok" with J
    within 2 % of the continuous loop's at h = 10 and 50 ms (measured 0.987 and 1.011 of 15.451,
    benchmarks/bench_sampled_default.py), where the held ESO ran away at 50 ms (issue 27)."""
    assert example1.loop.observer == "discrete"
    r = esorl.run_sampled(example1, sample_time=h)
    assert r.meta["observer"] == "discrete"
    J, Jc = float(r.summary()["J"]), float(example1_run.summary()["J"])
    assert r.status == "ok"
    assert abs(J / Jc - 1.0) <= 0.02


def test_stiff_stable_plant_names_the_per_sample_step_budget(example1):
    """Issue 13: a stiff but stable plant (zero dynamics z' = -1e5 z: Tsit5 needs more than 256 steps per
    10 ms sample) used up the old hard-coded 256-step budget and read 'diverged at t = 0 s'. The
    status now names the budget, and [loop] plant_max_steps (default 4096) lets it run."""
    cfg = dict(example1.config)
    cfg["plant"] = dict(cfg["plant"], zero_dynamics=["-1e5*z1"])
    cfg["simulation"] = dict(cfg.get("simulation", {}), t_final=0.02)
    exp = esorl.load_experiment(cfg)

    def run(budget):
        return simulate_sampled(
            exp.plant, exp.controller, exp.x0, exp.z0, 0.01, 0.02, state0=exp.state0,
            loop=LoopOptions(plant_max_steps=budget),
        )  # fmt: skip

    r = run(256)
    assert not r.ok
    assert r.status.startswith("plant solver stopped at t = 0 s")
    assert "step budget of 256 steps per sample" in r.status and "plant_max_steps" in r.status
    r2 = run(4096)  # runs to the end (its status may still flag the young learned policy)
    assert r2.t_end == pytest.approx(0.02) and "step budget" not in r2.status
    assert "diverged" not in r2.status and "solver" not in r2.status
    with pytest.raises(esorl.ConfigError, match="plant_max_steps"):
        LoopOptions(plant_max_steps=0)
