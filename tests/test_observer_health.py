"""The observer's health (issue 26, item 1): the innovation bound of the ESO theory and the runs
whose observer loses the total uncertainty.

References from outside the code: the impulse responses of σ/(σ+1)³ and σ³/(σ+1)³ in closed form
(partial fractions, integrated by SciPy's quad); the ESO error loop simulated by SciPy's
solve_ivp; the Routh-Hurwitz test of s³ + 3s² + 3s + k (paper-notes.md, December 21: Hurwitz
only for k < 9); the matrix exponential of SciPy for the start-up transient.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from conftest import EXAMPLES
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

import esorl
from esorl._core.observer_bounds import (
    innovation_bound,
    peaking_time,
    response_l1,
    sensitivity_l1,
)
from esorl._loops.observer_health import (
    HealthTrack,
    ObserverLimits,
    observer_health,
    track_innovation,
    tracked_failure,
)
from esorl._loops.verdicts import Kind

EX1 = esorl.load_experiment(EXAMPLES / "example1.toml").config


def test_the_gain_from_the_total_uncertainty_to_the_innovation_is_4_over_e2():
    """L = [3, 3, 1]: σ/(σ+1)³ has the impulse response (τ - τ²/2) e^{-τ}, of L1 norm 4 e^{-2};
    n = 1, L = [2, 1]: σ/(σ+1)², (1 - τ) e^{-τ}, 2/e."""
    f3 = quad(lambda t: abs((t - t * t / 2) * math.exp(-t)), 0, 80, points=[2.0], limit=200)[0]
    assert f3 == pytest.approx(4 * math.exp(-2), rel=1e-9)
    assert response_l1([3, 3, 1]) == pytest.approx(f3, rel=1e-6)
    f2 = quad(lambda t: abs((1 - t) * math.exp(-t)), 0, 80, points=[1.0], limit=200)[0]
    assert response_l1([2, 1]) == pytest.approx(f2, rel=1e-6)


def test_the_sensitivity_gain_is_one_plus_the_l1_norm_of_its_strictly_proper_part():
    """σ³/(σ+1)³ = 1 - (3σ² + 3σ + 1)/(σ+1)³, whose second part has the impulse response
    -(3 - 3τ + τ²/2) e^{-τ} (partial fractions), zero at τ = 3 ± √3."""
    roots = [3 - math.sqrt(3), 3 + math.sqrt(3)]
    rest = quad(lambda t: abs((3 - 3 * t + t * t / 2) * math.exp(-t)), 0, 80, points=roots,
                limit=200)[0]  # fmt: skip
    assert sensitivity_l1([3, 3, 1]) == pytest.approx(1 + rest, rel=1e-6)


@pytest.mark.parametrize("omega", [0.5, 5.0, 20.0])
def test_the_innovation_of_an_exact_model_stays_within_eps_n_l1_m(omega):
    """The ESO on ẋ1 = x2, ẋ2 = x3 (x3 = M sin ωt, the total uncertainty; f0 = g0 u = 0), solved
    by SciPy: past the transient |y - x̂1| <= ε² ‖f‖_1 M, the bound without its margin."""
    eps, M, L = 0.02, 2.0, np.array([3.0, 3.0, 1.0])

    def rhs(t, s):
        x, xh = s[:2], s[2:]
        x3 = M * math.sin(omega * t)
        e1 = x[0] - xh[0]
        inj = L / eps ** np.arange(1, 4) * e1
        return [x[1], x3, xh[1] + inj[0], xh[2] + inj[1], inj[2]]

    sol = solve_ivp(rhs, (0, 10), [0.5, 0.0, 0.0, 0.0, 0.0], method="LSODA", rtol=1e-10,
                    atol=1e-12, t_eval=np.linspace(2, 10, 4001))  # fmt: skip
    nu = np.abs(sol.y[0] - sol.y[2])
    bound = eps**2 * response_l1(L) * M
    assert nu.max() <= bound
    assert innovation_bound(L, eps, M) == pytest.approx(2 * bound)  # the margin of 2


def test_the_peaking_time_is_when_the_transient_envelope_falls_below_the_bound():
    """Σ_i |[e^{Eτ}]_{1i}| ε^{i-1} e0_i by SciPy's expm: above the bound just before the
    peaking time, below it from then on."""
    L, eps, e0 = np.array([3.0, 3.0, 1.0]), 0.02, np.array([2.0, 2.0, 2.0])
    b = 0.5 * innovation_bound(L, eps, 2.0)
    tp = peaking_time(L, eps, e0, b)
    E = np.diag(np.ones(2), 1)
    E[:, 0] = -L

    def env(t):
        return float(np.abs(expm(E * t / eps)[0]) @ (e0 * eps ** np.arange(3)))

    assert env(tp * 0.98) > b
    assert all(env(t) <= b * (1 + 1e-6) for t in np.linspace(tp, 40 * eps, 400))


def _limits(bound=1e-3, t_peak=0.1, M=2.0):
    return ObserverLimits(bound, t_peak, M, t_peak)


def test_a_startup_transient_is_not_judged_a_later_recovered_one_is_a_warning():
    t = np.linspace(0, 10, 1001)
    nu = np.where(t < 0.05, 1.0, 1e-4)  # the peaking: not judged
    h = observer_health(t, nu, np.zeros_like(t), _limits())
    assert h.failure is None and h.warning is None
    nu2 = np.where((t > 3) & (t < 4), 0.01, 1e-4)  # above the bound, then back
    h = observer_health(t, nu2, np.zeros_like(t), _limits())
    assert h.failure is None and h.warning.startswith("the observer's innovation |y - x̂1| exceed")


def test_an_innovation_above_the_bound_to_the_end_is_a_lost_observer_with_time_and_value():
    t = np.linspace(0, 10, 1001)
    nu = np.where(t > 4.0, 0.02 * np.sin(7 * t), 1e-4)
    h = observer_health(t, nu, np.zeros_like(t), _limits())
    f = h.failure
    assert f is not None and f.kind is Kind.OBSERVER_LOST
    assert f.t == pytest.approx(4.0, abs=0.05) and f.value == pytest.approx(0.02, rel=1e-3)
    assert f.text.startswith(f"observer lost track at t = {f.t:.4g} s: |y - x̂1| = 0.02")
    assert "against a bound of 0.001" in f.text


def test_an_estimate_of_the_total_uncertainty_beyond_2_m_is_a_lost_total_uncertainty():
    t = np.linspace(0, 10, 1001)
    xe = np.where(t > 5.0, 4.5, 1.0)  # beyond 2 M = 4 over the tail, the innovation within
    f = observer_health(t, np.full_like(t, 1e-4), xe, _limits()).failure
    assert f is not None and f.kind is Kind.OBSERVER_LOST
    assert f.text.startswith("observer lost the total uncertainty at t = 5.01 s: |x̂_{n+1}| up "
                             "to 4.5 over the last 10% of the run, beyond 2 M_{n+1} = 4")  # fmt: skip


def test_the_online_monitor_says_lost_only_for_a_sustained_violation():
    lim, eps = _limits(), 0.02
    tr = HealthTrack()
    for k in range(400):  # 4 s at 10 ms: violated from 1 s on
        t = 0.01 * k
        tr = track_innovation(tr, t, 0.05 if t > 1.0 else 1e-4, 0.0, lim, eps)
    f = tracked_failure(tr, 4.0, lim, eps)
    assert f is not None and f.t == pytest.approx(1.01) and f.value == pytest.approx(0.05)
    tr = HealthTrack()
    for k in range(400):  # a short violation only
        t = 0.01 * k
        tr = track_innovation(tr, t, 0.05 if 1.0 < t < 1.2 else 1e-4, 0.0, lim, eps)
    assert tracked_failure(tr, 4.0, lim, eps) is None


# --- the runs: true g = k·g0 on Example 1 ---------------------------------------------------------
def _gain_error(k: float, t_final: float = 5.0) -> dict:
    cfg = copy.deepcopy(EX1)
    cfg["plant"]["g"] = f"{k}*(cos(2*x1) + 2)"
    cfg["simulation"]["t_final"] = t_final
    return cfg


def _hurwitz(k: float) -> bool:
    """s³ + 3s² + 3s + k, the ESO error loop with g = k g0 (paper-notes.md): by its roots."""
    return bool(np.roots([1, 3, 3, k]).real.max() < 0)


@pytest.fixture(scope="module")
def gain_runs():
    return {k: esorl.run(esorl.load_experiment(_gain_error(k))) for k in (2.5, 10.0)}


def test_an_observer_that_loses_the_total_uncertainty_fails_the_run(gain_runs):
    """k = 10: the error loop is not Hurwitz; the weights still converge (the learning uses the
    nominal model only), but the run fails: observer lost track, not converged."""
    assert not _hurwitz(10.0) and _hurwitz(2.5)
    bad = gain_runs[10.0].summary()
    assert bad["status"].startswith("observer lost track at t = ")
    assert [f["kind"] for f in bad["failures"]] == ["observer_lost"]
    f = bad["failures"][0]
    assert f["value"] > f["bound"] == pytest.approx(innovation_bound([3, 3, 1], 0.02, 2.0))
    assert bad["weights_converged"] is True and bad["converged"] is False
    good = gain_runs[2.5].summary()
    assert good["status"] == "ok" and good["converged"] is True and good["failures"] == []
    assert good["innovation_max_tail"] < 0.05 * good["innovation_bound"]


def test_the_cli_exits_1_for_a_lost_observer(tmp_path):
    from typer.testing import CliRunner

    from esorl._cli.app import app

    text = (EXAMPLES / "example1.toml").read_text()
    text = text.replace('g = "cos(2*x1) + 2 + sin(x1)*w"', 'g = "10*(cos(2*x1) + 2)"')
    path = tmp_path / "g10.toml"
    path.write_text(text.replace("t_final = 20", "t_final = 3"))
    args = ["run", str(path), "--out", str(tmp_path / "out"), "--no-figures"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 1, res.output
    assert "observer lost track" in res.output


def test_the_sampled_loop_and_the_batches_judge_the_observer_alike():
    exp = esorl.load_experiment(_gain_error(10.0, 3.0))
    res = esorl.run_sampled(exp, sample_time=0.01)  # the discrete ESO (the sampled default)
    # it corrects x̂ with y_k, so |y - x̂1| stays small (0.008 < 0.05) while x̂3 runs off
    assert res.status.startswith("observer lost the total uncertainty"), res.status
    held = dataclasses.replace(exp, loop=dataclasses.replace(exp.loop, observer="held"))
    assert "observer lost track" in esorl.run_sampled(held, sample_time=0.01).status
    members = {"initial.x": [[1.5, 1.5], [1.0, -1.0]]}
    full = esorl.simulate_batch(exp, members)
    summ = esorl.simulate_summary(exp, members)
    for i in range(2):
        assert full.status[i] == full.result(i).status
        assert summ.status[i] == full.status[i]
        assert "observer lost track" in full.status[i]
    assert list(summ.table()["failure_kinds"]) == list(full.table()["failure_kinds"])


def test_the_controller_monitors_its_observer_one_sample_at_a_time():
    """At rest (y = 0 from x̂(0) = 0) the innovation is 0: healthy. A measured output swinging
    ±1 at 3 Hz needs a total uncertainty of about (6π)² = 355 > 2 M_3 = 4: lost, with its time."""
    ctrl = esorl.Controller.from_toml(EXAMPLES / "example1.toml")
    for _ in range(200):
        ctrl.step(0.0, 0.01)
    assert ctrl.observer_health is None
    ctrl.reset()
    for k in range(300):
        ctrl.step(math.sin(6 * math.pi * 0.01 * k), 0.01)
    f = ctrl.observer_health
    assert f is not None and f.kind is Kind.OBSERVER_LOST and f.t < 1.0
    assert f.text.startswith("observer lost track at t = ")
