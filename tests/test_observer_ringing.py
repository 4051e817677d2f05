"""The loop that rings (issue 26, item 1, the second detector): x̂_{n+1} changing faster than a
total uncertainty within M_{n+1} can make it, and the Controller's monitor through save/load.

References from outside the code: the frequency response of l_3 s/p(εs) = s/(εs + 1)³ in closed
form (its peak max_x x/(1 + x²)^{3/2} = 2/3^{3/2} at x = 1/√2) and the L1 norm 4/e² of the impulse
response of σ/(σ + 1)³ (partial fractions); the mean rate 2Aω/π of A sin(ωt); the ESO driven by
held white noise simulated by RK4 sub-steps (not the matrix exponential of the code).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from conftest import EXAMPLES

import esorl
from esorl._core.observer_bounds import noise_rate, rate_bound
from esorl._loops.observer_health import (
    RING_WINDOW_EPS,
    ObserverLimits,
    RingTrack,
    observer_health,
    observer_quiet,
)
from esorl._loops.verdicts import Kind

EX1 = esorl.load_experiment(EXAMPLES / "example1.toml").config
EPS, M = 0.02, 2.0


def test_the_rate_bound_is_2_l_times_4_over_e2_times_m_over_eps():
    assert rate_bound([3, 3, 1], EPS, M) == pytest.approx(2 * 4 * math.exp(-2) * M / EPS, rel=1e-6)
    assert rate_bound([3, 3, 1], EPS, math.inf) == math.inf


@pytest.mark.parametrize("x", [0.01, 0.3, 1 / math.sqrt(2), 2.0, 30.0])
def test_no_sinusoidal_uncertainty_within_m_moves_the_estimate_faster(x):
    """σ = M sin(ωt), ω = x/ε: x̂_3 = σ/(εs + 1)³ in steady state, whose rate has the amplitude
    M ω/(1 + x²)^{3/2} = (M/ε) x/(1 + x²)^{3/2} <= (M/ε) 2/3^{3/2} = 0.385 M/ε, below
    l_3 ‖f‖_1 M/ε = 0.541 M/ε (and the rule's twice that): a disturbance the ESO tracks, however
    fast, never rings."""
    amp = (M / EPS) * x / (1 + x * x) ** 1.5
    assert amp <= (M / EPS) * 2 / 3**1.5 * (1 + 1e-12)
    assert amp < 0.5 * rate_bound([3, 3, 1], EPS, M)


def _limits(rate=108.0, t_peak_ext=0.3):
    return ObserverLimits(1e9, 0.1, M, t_peak_ext, rate)


def test_a_tracked_disturbance_is_ok_a_sustained_ringing_fails_with_time_and_rate():
    t = np.linspace(0.0, 10.0, 1001)  # saved every 10 ms
    nu = np.zeros_like(t)
    legit = 0.5 * M * np.sin(t)  # Example 1's ω = 0.5 sin t cancelled through x̂_3
    assert observer_health(t, nu, legit, _limits()).failure is None
    assert observer_health(t, nu, legit, _limits()).warning is None
    w = 2 * math.pi * 25  # 25 Hz (period 4 samples), amplitude 1.9 < 2 M: size rule quiet
    ring = legit + np.where(t > 4.0, 1.9 * np.sin(w * t), 0.0)
    h = observer_health(t, nu, ring, _limits())
    f = h.failure
    assert f is not None and f.kind is Kind.RINGING
    assert f.text.startswith("the loop rings from t = ")
    # sampled at 4 points a period (0, A, 0, -A): the variation over a period is 4 A
    assert f.value == pytest.approx(4 * 1.9 * 25, rel=0.05)
    assert 4.0 - 0.25 <= f.t <= 4.0  # dated by its first fast window (0.25 s: a quarter tail)
    assert not observer_quiet(t, nu[None], ring[None], [_limits()])[0]
    assert observer_quiet(t, nu[None], legit[None], [_limits()])[0]


def test_a_ringing_that_dies_out_is_a_warning_and_the_peaking_is_not_judged():
    t = np.linspace(0.0, 10.0, 1001)
    nu = np.zeros_like(t)
    w = 2 * math.pi * 25
    mid = np.where((t > 3.0) & (t < 5.0), 1.9 * np.sin(w * t), 0.0)
    h = observer_health(t, nu, mid, _limits())
    assert h.failure is None and h.warning.startswith("x̂_{n+1} changed faster than")
    start = np.where(t < 0.2, 1.9 * np.sin(w * t), 0.0)  # before x̂_3's peaking time 0.3 s
    h = observer_health(t, nu, start, _limits())
    assert h.failure is None and h.warning is None
    noisy = dataclasses.replace(_limits(), rate=math.inf)  # noisy y: x̂_3's rate not judged
    assert observer_health(t, nu, 1.9 * np.sin(w * t), noisy).failure is None


def test_the_online_track_rings_only_after_50_eps_of_fast_windows():
    lim, w = _limits(), 2 * math.pi * 25
    tr = RingTrack()
    for k in range(600):
        t = 0.01 * k
        tr.add(t, 1.9 * math.sin(w * t) if t > 2.0 else 0.0, lim, EPS)
        if 2.0 + 0.5 * RING_WINDOW_EPS * EPS < t < 2.0 + 1.5 * RING_WINDOW_EPS * EPS:
            assert tr.failure(t, lim, EPS) is None  # one window only: not yet
    f = tr.failure(6.0, lim, EPS)
    assert f is not None and f.kind is Kind.RINGING and 2.0 <= f.t <= 2.0 + 2 * 25 * EPS
    assert f.value == pytest.approx(4 * 1.9 * 25, rel=0.1)
    quiet = RingTrack()
    for k in range(600):
        quiet.add(0.01 * k, math.sin(0.01 * k), lim, EPS)
    assert quiet.failure(6.0, lim, EPS) is None


def test_the_noise_share_matches_a_simulated_eso_driven_by_held_white_noise():
    """The linear ESO x̂' = (A - L_ε C) x̂ + L_ε y with y white noise held over h, integrated by
    RK4 with 20 sub-steps: the mean |Δx̂_3| per sample is √(2/π) σ ‖c‖_2 (the code's, /2)."""
    L, eps, std, h = np.array([3.0, 3.0, 1.0]), 0.02, 0.001, 0.004
    Le = L / eps ** np.arange(1, 4)
    A = np.diag(np.ones(2), 1)
    A[:, 0] -= Le
    rng = np.random.default_rng(0)
    chains, samples, dh = 200, 400, h / 20
    x = np.zeros((3, chains))  # 200 independent runs at once
    steps = []
    for _ in range(samples):
        y = std * rng.standard_normal(chains)
        prev = x[2].copy()
        for _ in range(20):
            k1 = A @ x + Le[:, None] * y
            k2 = A @ (x + dh / 2 * k1) + Le[:, None] * y
            k3 = A @ (x + dh / 2 * k2) + Le[:, None] * y
            k4 = A @ (x + dh * k3) + Le[:, None] * y
            x = x + dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        steps.append(np.abs(x[2] - prev))
    mean_rate = float(np.mean(steps[100:])) / h  # stationary after 100 samples (0.4 s = 20 ε)
    assert noise_rate(L, eps, std, h) / 2 == pytest.approx(mean_rate, rel=0.03)


# --- the runs ---------------------------------------------------------------------------------
def _gain(k: float, t_final: float = 6.0) -> esorl.Experiment:
    cfg = copy.deepcopy(EX1)
    cfg["plant"]["g"] = f"{k}*(cos(2*x1) + 2)"
    cfg["simulation"]["t_final"] = t_final
    return esorl.load_experiment(cfg)


def test_a_sampled_loop_that_rings_within_every_other_bound_fails():
    """True g = 6 g0, the discrete ESO at h = 10 ms: the innovation stays within its bound and
    |x̂_3| within 2 M_3, but x̂_3 swings by about 6 at the sample rate and x2 by about 0.7 over
    the last 10 % (the plant's state: the loop is broken); with g = g0 (Example 1) x2 settles."""
    res = esorl.run_sampled(_gain(6.0), sample_time=0.01)
    s = res.summary()
    assert [f["kind"] for f in s["failures"]] == ["ringing"], res.status
    f = s["failures"][0]
    assert f["value"] > f["rate_bound"] == pytest.approx(rate_bound([3, 3, 1], EPS, M))
    t, x = res.series["t"], res.series["x"]
    tail = t >= 0.9 * t[-1]
    assert np.ptp(x[tail, 1]) > 0.3
    good = esorl.run_sampled(_gain(1.0), sample_time=0.01)
    assert good.status == "ok", good.status
    tg, xg = good.series["t"], good.series["x"]
    assert np.ptp(xg[tg >= 0.9 * tg[-1], 1]) < 0.05


@pytest.mark.parametrize("backend", ["auto", "jax"])
def test_a_loaded_controller_reports_the_verdict_of_the_saved_one(tmp_path, backend):
    """Lost track (a measured output swinging ±1 at 3 Hz needs |x_3| ~ (6π)² > 2 M_3), saved
    halfway: the loaded controller carries the track and says the same, then and later."""
    ctrl = esorl.Controller.from_toml(EXAMPLES / "example1.toml", backend=backend)
    for k in range(150):
        ctrl.step(math.sin(6 * math.pi * 0.01 * k), 0.01)
    before = ctrl.observer_health
    assert before is not None and before.kind is Kind.OBSERVER_LOST
    path = ctrl.save(tmp_path / "c.npz")
    back = esorl.Controller.load(path)
    assert back.observer_health == before  # (the loaded one's backend: the default)
    assert back._ring.as_array().tolist() == pytest.approx(ctrl._ring.as_array().tolist(),
                                                           nan_ok=True)  # fmt: skip
    for k in range(150, 300):
        y = math.sin(6 * math.pi * 0.01 * k)
        ctrl.step(y, 0.01)
        back.step(y, 0.01)
    assert back.observer_health == ctrl.observer_health is not None


def test_a_noisy_loop_that_rings_fails_and_example1_with_the_same_noise_does_not():
    """True g = 8 g0 (the ESO error loop s³ + 3s² + 3s + 8 is Hurwitz, lightly damped), y with
    white noise σ = 0.001 at h = 1 ms: x̂_3's mean rate is above the bound plus the noise's share
    (2 · 25.1 /s on the 10 ms saved grid) and x2 swings by about 1.2 over the last 10 %; Example 1
    with the same noise stays ok."""
    assert np.roots([1, 3, 3, 8]).real.max() < 0
    share = noise_rate([3, 3, 1], EPS, 0.001, 0.001, 10)
    bound = rate_bound([3, 3, 1], EPS, M) + share
    runs = {}
    for k in (8.0, 1.0):
        exp = _gain(k, 4.0)
        exp = dataclasses.replace(
            exp, loop=dataclasses.replace(exp.loop, noise=esorl.Noise(std=0.001, seed=0))
        )
        runs[k] = esorl.run_sampled(exp, sample_time=0.001)
    s = runs[8.0].summary()
    assert [f["kind"] for f in s["failures"]] == ["ringing"], runs[8.0].status
    assert s["failures"][0]["rate_bound"] == pytest.approx(bound)
    t, x = runs[8.0].series["t"], runs[8.0].series["x"]
    assert np.ptp(x[t >= 0.9 * t[-1], 1]) > 0.3
    assert runs[1.0].status == "ok", runs[1.0].status


def test_the_c_and_the_jax_step_keep_the_same_monitor():
    """The monitor runs in the Controller's Python shell on x̂(t_k) from either step: the same
    y gives the same tracks (to the steps' rounding) and the same verdict."""
    c = esorl.Controller.from_toml(EXAMPLES / "example1.toml")
    j = esorl.Controller.from_toml(EXAMPLES / "example1.toml", backend="jax")
    for k in range(300):
        y = math.sin(6 * math.pi * 0.01 * k)
        c.step(y, 0.01)
        j.step(y, 0.01)
    np.testing.assert_allclose(c._ring.as_array(), j._ring.as_array(), rtol=1e-9, equal_nan=True)
    assert (c.observer_health is None) == (j.observer_health is None)
    assert c.observer_health.kind is j.observer_health.kind


def test_the_controller_counts_the_noise_it_is_told_of():
    """y = white noise of σ = 0.002 at dt = 1 ms, the plant at rest: x̂_3 moves at a mean rate of
    √(2/π) σ ‖d‖_2 / h = 195/s (the noise share / 2), above the noise-free bound 108/s: a
    controller not told of the noise says the loop rings, one told of it (the bound becomes
    108 + 2 · 195) says nothing."""
    half = noise_rate([3, 3, 1], EPS, 0.002, 1e-3) / 2
    assert rate_bound([3, 3, 1], EPS, M) < 0.9 * half
    rng = np.random.default_rng(1)
    ys = (0.002 * rng.standard_normal(2000)).tolist()
    verdicts = {}
    for std in (0.0, 0.002):
        ctrl = esorl.Controller.from_toml(EXAMPLES / "example1.toml")
        ctrl.measurement_noise_std = std
        for y in ys:
            ctrl.step(y, 1e-3)
        verdicts[std] = (ctrl.observer_health, ctrl._ring.failure(ctrl.t, None, ctrl._eps))
    assert verdicts[0.002] == (None, None)
    lost, f = verdicts[0.0]  # (its innovation is above the noise-free bound too: lost first)
    assert lost is not None and f is not None and f.kind is Kind.RINGING
    assert f.value == pytest.approx(half, rel=0.15)
