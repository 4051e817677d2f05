"""The baselines as sampled controllers and the sampled mode of ``esorl compare`` (issue 14, 2).

References come from outside the code: the exact solution (SciPy's expm) of ADRC's linear ESO
with y and u held, the discrete current-estimator gain by Ackermann's formula in NumPy, the
analytic optimal control of Example 1 (V* = 1.5 x1² + 2 x1 x2 + x2², so u0* = -g0(x)(x1 + x2))
with its plant's f, g written out by hand, the LQR bandwidth from SciPy's CARE, and the first
order of the zero-order hold (halving h halves the error).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from typer.testing import CliRunner

from esorl import ConfigError, compare
from esorl._base.options import Actuator
from esorl._loops.sampled_baselines import sampled_baseline

EXAMPLE1 = Path(__file__).resolve().parents[1] / "examples" / "example1.toml"
OMEGA_O = 50.0  # Example 1: L = [3, 3, 1] (all poles of E at -1), eps = 0.02


def _adrc_gains_by_hand() -> tuple[float, np.ndarray]:
    """b0 = g0(0) = 3 and k = [ω_c², 2 ω_c] of (s + ω_c)², ω_c = sqrt|det(A - BK)| of the LQR of
    Example 1's nominal model linearised at 0 (∂f0/∂x = [3.5, 3], g0(0) = 3; SciPy's CARE)."""
    A = np.array([[0.0, 1.0], [3.5, 3.0]])
    B = np.array([[0.0], [3.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.array([[2.0, 1.0], [1.0, 1.0]]), np.eye(1))
    K = B.T @ P
    wc = math.sqrt(abs(np.linalg.det(A - B @ K)))
    return 3.0, np.array([wc * wc, 2 * wc])


def _eso_matrices(h: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear ESO matrix A - L_ε C and the gains L_ε of Example 1 (order 3)."""
    Le = np.array([3.0, 3.0, 1.0]) / 0.02 ** np.arange(1, 4)
    Ao = np.diag(np.ones(2), 1)
    Ao[:, 0] -= Le
    return Ao, Le


def test_bad_kind_measurement_and_mode_options_name_the_parameter(example1):
    with pytest.raises(ConfigError, match="kind"):
        sampled_baseline(example1, "pid")
    ctrl = sampled_baseline(example1, "no_observer")
    assert ctrl.measures == "x"
    with pytest.raises(ConfigError, match=r"y.*plant state x"):
        ctrl.step(1.0, 0.01)  # measures x: two numbers
    oracle = sampled_baseline(example1, "oracle")
    with pytest.raises(ConfigError, match=r"y.*x and z"):
        oracle.step([1.0, 2.0], 0.01)  # measures x and z: three numbers
    with pytest.raises(ConfigError, match="dt"):
        oracle.step([1.0, 2.0, 0.0], -0.01)
    with pytest.raises(ConfigError, match="observer"):
        sampled_baseline(example1, "adrc", observer="exact")
    with pytest.raises(ConfigError, match="sample_time"):
        compare(example1, sample_time=-0.01, alphas=())
    with pytest.raises(ConfigError, match="t_final"):
        compare(example1, t_final=1.0005, sample_time=0.001, alphas=())
    with pytest.raises(ConfigError, match="observer"):
        compare(example1, observer="discrete", alphas=())  # no sample time: continuous
    with pytest.raises(ConfigError, match="observer"):
        compare(example1, sample_time=0.01, observer="exact", alphas=())


def test_adrc_steps_are_the_exact_held_observer_and_the_discrete_current_estimator(example1):
    """Held: one step is the exact solution of dx̂ = (A - L_ε C) x̂ + L_ε y + e_2 b0 u with y, u
    held (4 RK4 sub-steps: error ~ (ω_o h/4)^5 = 3e-10 times the Jordan block's growth,
    3e-9 measured). Discrete: the first step corrects x̂(0) = 0 with the gain
    that puts the eigenvalues of (I - L_d C)Φ at e^{-ω_o h} (Ackermann, NumPy), and u_k comes from
    the corrected estimate."""
    b0, k = _adrc_gains_by_hand()
    h, y0, y1 = 1e-3, 1.5, 1.4
    held = sampled_baseline(example1, "adrc", observer="held")
    assert held.measures == "y" and held.observer == "held"
    u0 = held.step(y0, h)
    assert u0 == 0.0  # x̂(0) = 0
    Ao, Le = _eso_matrices(h)
    M = np.zeros((4, 4))
    M[:3, :3] = Ao
    M[:3, 3] = Le * y0  # + e_2 b0 u0 = 0
    x1 = (scipy.linalg.expm(M * h) @ np.array([0, 0, 0, 1.0]))[:3]
    assert held.state.xhat == pytest.approx(x1, rel=2e-8)
    u1 = held.step(y1, h)
    assert u1 == pytest.approx((-k @ x1[:2] - x1[2]) / b0, rel=2e-8)

    disc = sampled_baseline(example1, "adrc", observer="discrete")
    Phi = np.array([[1, h, h * h / 2], [0, 1, h], [0, 0, 1.0]])
    C = np.array([1.0, 0, 0])
    O = np.array([C @ Phi, C @ Phi @ Phi, C @ Phi @ Phi @ Phi])
    zp = math.exp(-OMEGA_O * h)
    p = np.linalg.matrix_power(Phi - zp * np.eye(3), 3)
    Ld = p @ np.linalg.solve(O, np.array([0, 0, 1.0]))
    eig = np.linalg.eigvals((np.eye(3) - np.outer(Ld, C)) @ Phi)
    assert np.allclose(eig, zp, atol=1e-4)  # the reference gain does what it should
    xc = Ld * y0
    u0d = disc.step(y0, h)
    assert disc.state.xhat == pytest.approx(xc, rel=1e-8)
    assert u0d == pytest.approx((-k @ xc[:2] - xc[2]) / b0, rel=1e-8)


def _f_true(x1, x2, z1, w):
    return -x1 - 2.5 * x2 + w + z1**2 + 0.5 * (x1 + x2) * (math.cos(2 * x1) + 2) ** 2


def _f0(x1, x2):
    return -x1 - 1.5 * x2 + 0.5 * (x1 + x2) * (math.cos(2 * x1) + 2) ** 2


def test_oracle_cancels_the_true_plant_at_the_sample_with_the_analytic_policy(example1):
    """u_k = (f0 + g0 u0* - f)/g at (x_k, z_k, t_k), u0* = -g0(x)(x1 + x2) (Example 1's V*), then
    the actuator's magnitude limit."""
    oracle = sampled_baseline(example1, "oracle")
    assert oracle.measures == "xz"
    oracle.step([1.5, 1.5, 1.0], 0.01)
    x1, x2, z1 = 0.7, -0.3, 0.4
    u = oracle.step([x1, x2, z1], 0.01)
    w = 0.5 * math.sin(0.01)  # the controller's clock is at t = 0.01
    g0 = math.cos(2 * x1) + 2
    u0 = -g0 * (x1 + x2)
    g = g0 + math.sin(x1) * w
    assert u == pytest.approx((_f0(x1, x2) + g0 * u0 - _f_true(x1, x2, z1, w)) / g, rel=1e-12)
    lim = sampled_baseline(example1, "oracle", actuator=Actuator(u_max=0.1))
    lim.step([1.5, 1.5, 1.0], 0.01)
    assert lim.step([x1, x2, z1], 0.01) == pytest.approx(math.copysign(0.1, u))
    oracle.reset()
    assert oracle.t == 0.0 and oracle.state.u_prev == 0.0


@pytest.fixture(scope="module")
def converge(example1):
    """ADRC and the oracle: continuous, and sampled (held ESO) at h and h/2 (T = 1 s)."""
    kw = {"t_final": 1.0, "alphas": (), "controllers": ("adrc", "oracle")}
    cont = compare(example1, **kw)
    samp = {h: compare(example1, sample_time=h, observer="held", **kw) for h in (5e-4, 2.5e-4)}
    return cont, samp


def test_sampled_rows_converge_to_the_continuous_rows_at_first_order(converge):
    """The zero-order hold (and the held ESO's one-sample lag) is first order in h: halving h
    halves |J_h - J_cont| (ratio 2 ± 0.4), for ADRC and the oracle on both plant variants, and the
    error is small against ω_o h (the observer's sample ratio)."""
    cont, samp = converge
    (h, a), (_, b) = sorted(samp.items(), reverse=True)
    assert a.meta["mode"] == "sampled" and cont.meta["mode"] == "continuous"
    for c in ("adrc", "oracle"):
        for v in ("disturbed", "nominal"):
            Jc = cont.get(c, v).metrics["J"]
            ea = abs(a.get(c, v).metrics["J"] - Jc)
            eb = abs(b.get(c, v).metrics["J"] - Jc)
            assert a.get(c, v).status == "ok"
            assert 1.6 < ea / eb < 2.4, (c, v, ea, eb)
            assert ea < OMEGA_O * h * abs(Jc)


def test_cli_sampled_compare_writes_its_table_and_the_oracle_is_best_on_the_nominal_plant(
    tmp_path, example1
):
    """``esorl compare --sample-time 0.01 --observer discrete``: the five rows on both variants,
    the files say the mode; on the nominal plant no controller's J is below the oracle's (the
    sampled optimal policy); the recorded u of the ADRC row is what the public sampled ADRC
    returns from the recorded measurements."""
    from esorl._cli.app import app

    out = tmp_path / "cmp"
    res = CliRunner().invoke(app, [
        "compare", str(EXAMPLE1), "--out", str(out), "--t-final", "10", "--sample-time", "0.01",
        "--observer", "discrete", "--no-study", "--no-remedy", "--no-figures",
    ])  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    assert len(rows) == 10 and {r["variant"] for r in rows} == {"disturbed", "nominal"}
    meta = json.loads((out / "comparison.json").read_text())["meta"]
    assert meta["mode"] == "sampled" and meta["sample_time"] == 0.01
    assert meta["observer"] == "discrete"
    assert "sampled at h = 10 ms, discrete ESO" in (out / "comparison.md").read_text()
    nominal = {r["controller"]: float(r["J"]) for r in rows if r["variant"] == "nominal"}
    oracle = next(v for c, v in nominal.items() if c.startswith("oracle"))
    assert all(v >= oracle for v in nominal.values()), nominal
    assert all(r["status"] == "ok" for r in rows), rows
    series = np.load(out / "series.npz")
    ys, us = series["adrc/disturbed/y_meas"], series["adrc/disturbed/u"]
    adrc = sampled_baseline(example1, "adrc", observer="discrete")
    mine = [adrc.step(float(y), 0.01) for y in ys[:200]]
    assert np.allclose(mine, us[:200], rtol=1e-9, atol=1e-9)


def _feed(ctrl, k: int) -> float:
    """One step with a made-up measurement of what the baseline measures (k-th sample)."""
    y = 1.5 - 0.01 * k
    m = {"y": y, "x": [y, 0.2], "xz": [y, 0.2, 0.1]}[ctrl.measures]
    return ctrl.step(m, 0.01 * (1 + k % 2))


@pytest.mark.parametrize("kind", ["adrc", "no_observer"])
def test_a_saved_baseline_continues_bit_for_bit_where_it_stopped(example1, tmp_path, kind):
    """Save after 12 samples, load in a new object (rebuilt from the stored TOML), run 8 more: the
    same u's and the same state as the run that never stopped (ADRC's x̂; the learner's Θ, Γ)."""
    from esorl import BaselineController

    whole = sampled_baseline(example1, kind, observer="discrete")
    ref = [_feed(whole, k) for k in range(20)]
    first = sampled_baseline(example1, kind, observer="discrete")
    got = [_feed(first, k) for k in range(12)]
    path = first.save(tmp_path / "b.npz")
    again = BaselineController.load(path)
    assert (again.kind, again.observer, again.t) == (kind, "discrete", first.t)
    got += [_feed(again, k) for k in range(12, 20)]
    assert got == ref
    a, b = again.state, whole.state
    for name in ("xhat", "theta_c", "Gamma"):
        if getattr(b, name) is not None:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_a_baseline_checkpoint_of_another_baseline_or_a_custom_oracle_is_refused(
    example1, tmp_path
):
    from esorl import BaselineController, CheckpointError
    from esorl._loops.sampled_baselines import make_baseline

    adrc = sampled_baseline(example1, "adrc", omega_c=4.0)
    _feed(adrc, 0)
    path = adrc.save(tmp_path / "a.npz")
    assert BaselineController.load(path).omega_c == 4.0
    other, _ = make_baseline(example1, "adrc")
    with pytest.raises(CheckpointError, match="different adrc baseline"):
        BaselineController.load(path, loop=other)  # ω_c of the LQR, not 4
    custom = sampled_baseline(example1, "oracle", u0_star=lambda x: -3.0 * (x[0] + x[1]))
    _feed(custom, 0)
    p2 = custom.save(tmp_path / "o.npz")
    with pytest.raises(CheckpointError, match="pass loop="):
        BaselineController.load(p2)
    with pytest.raises(CheckpointError, match="expected a 'baseline_controller' checkpoint"):
        from esorl import Controller

        Controller.from_toml(EXAMPLE1).save(tmp_path / "c.npz")
        BaselineController.load(tmp_path / "c.npz")
