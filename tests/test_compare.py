"""esorl against the oracle, classic ADRC, RL without the observer and LQR + ESO (issue 5).

References come from outside the code: SciPy's CARE, the analytic V* of Example 1
(V*(x) = 1.5 x1² + 2 x1 x2 + x2², so V*(1.5, 1.5) = 10.125 and Θ* = [1.5, 2, 1]) and the
characteristic polynomial (s + ω)^k of the bandwidth parametrisation.
"""

from __future__ import annotations

import copy
import csv

import numpy as np
import pytest
import scipy.linalg
from typer.testing import CliRunner

from esorl import compare, load_experiment
from esorl._loops.baselines import bandwidth_gains, make_adrc
from esorl._loops.plants import PlantVariant

V0_EXAMPLE1 = 1.5 * 1.5**2 + 2 * 1.5 * 1.5 + 1.5**2  # V*(x0) = 10.125, analytic

DOUBLE_INTEGRATOR = {
    "name": "double_integrator",
    # an uncertain plant around the nominal double integrator x1'' = u
    "plant": {
        "n": 2,
        "f": "-0.5*x2 + 0.3*sin(x1) + w",
        "g": "1 + 0.2*cos(x1)",
        "disturbance": "0.5*sin(t)",
    },
    "nominal": {"f0": "0", "g0": "1"},
    "cost": {"Q": [[1, 0], [0, 1]], "R": 1.0},
    "observer": {"L": [3, 3, 1], "eps": 0.05},
    "learning": {
        "basis": ["x1**2", "x1*x2", "x2**2"],
        "grid": {"box": [[-2, 2], [-2, 2]], "points": 3},
    },  # fmt: skip
    "initial": {"x": [1.0, -0.5]},
    "simulation": {"t_final": 30.0, "rtol": 1e-9, "atol": 1e-11},
}


@pytest.fixture(scope="module")
def linear_oracle():
    exp = load_experiment(DOUBLE_INTEGRATOR)
    return exp, compare(exp, controllers=("oracle",), alphas=())


@pytest.fixture(scope="module")
def cmp1(example1):
    """All five controllers on Example 1 (paper's settings), both variants, and the study rows."""
    return compare(example1, alphas=(0.0,))


def _by_label(cmp, label):
    return next(r for r in cmp.study if r.label == label)


# --- references ------------------------------------------------------------------------------


def test_oracle_cost_on_linear_plant_without_uncertainty_is_care_value(linear_oracle):
    """With Δf = Δg = 0 and ω = 0 the oracle is the LQR: J = x0ᵀ P x0 (SciPy's CARE); the
    horizon (30 s, closed-loop decay rate 0.87/s) makes the tail x(T)ᵀ P x(T) ~ 1e-22."""
    exp, cmp = linear_oracle
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    x0 = np.array([1.0, -0.5])
    run = cmp.get("oracle", "nominal")
    assert run.status == "ok"
    assert run.metrics["J"] == pytest.approx(x0 @ P @ x0, rel=1e-6)
    assert run.metrics["J_nom"] == pytest.approx(x0 @ P @ x0, rel=1e-6)
    assert cmp.meta["oracle_source"].startswith("CARE (linear nominal model")


def test_oracle_cancels_the_true_uncertainty_exactly(linear_oracle):
    """On the uncertain plant the oracle's trajectory is the nominal optimal one, so the nominal
    cost of its equivalent nominal control is again x0ᵀ P x0; the applied control costs more."""
    exp, cmp = linear_oracle
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    x0 = np.array([1.0, -0.5])
    dist, nom = cmp.get("oracle", "disturbed"), cmp.get("oracle", "nominal")
    assert dist.metrics["J_nom"] == pytest.approx(x0 @ P @ x0, rel=1e-6)
    np.testing.assert_allclose(dist.series["x"], nom.series["x"], atol=1e-6)
    assert dist.metrics["J"] > dist.metrics["J_nom"]


@pytest.mark.parametrize(("path", "omega_o"), [("example1.toml", 50.0), ("example2.toml", 100.0)])
def test_adrc_observer_poles_are_at_minus_the_observer_bandwidth(path, omega_o):
    """Binomial L (all eigenvalues of E at -1) with ε gives ω_o = 1/ε: the linear ESO matrix has
    characteristic polynomial (s + ω_o)^{n+1} and all eigenvalues at -ω_o."""
    from pathlib import Path

    exp = load_experiment(Path(__file__).resolve().parents[1] / "examples" / path)
    ctrl = exp.controller
    adrc = make_adrc(PlantVariant.blended(exp.plant, ctrl.nominal, 1.0), ctrl)
    Ao = adrc.observer_matrix()
    m = ctrl.n + 1
    np.testing.assert_allclose(np.poly(Ao), np.poly(np.full(m, -omega_o)), rtol=1e-9)
    # a pole of multiplicity m is resolved only to ~ (machine eps)^(1/m)
    np.testing.assert_allclose(np.linalg.eigvals(Ao), -omega_o, rtol=1e-3)
    # the controller bandwidth: s^n + k_n s^{n-1} + ... + k_1 = (s + ω_c)^n
    wc = float(adrc.omega_c)
    chain = np.diag(np.ones(ctrl.n - 1), 1)
    chain[-1, :] -= np.asarray(adrc.k)
    np.testing.assert_allclose(np.poly(chain), np.poly(np.full(ctrl.n, -wc)), rtol=1e-9)
    assert float(adrc.b0) == pytest.approx(float(ctrl.nominal.g0_raw(np.zeros(ctrl.n))))


def test_bandwidth_gains_by_hand():
    """(s + 2)² = s² + 4 s + 4 -> k = [4, 4]; (s + 1)³ -> k = [1, 3, 3]."""
    np.testing.assert_allclose(bandwidth_gains(2.0, 2), [4.0, 4.0])
    np.testing.assert_allclose(bandwidth_gains(1.0, 3), [1.0, 3.0, 3.0])


# --- Example 1: the paper's claims -----------------------------------------------------------


def test_example1_oracle_cost_is_the_analytic_value_and_the_lowest(cmp1):
    """The oracle follows the nominal optimal trajectory: J_nom = V*(x0) = 10.125, and no
    controller has a lower cost (J or J_nom), with or without the disturbance."""
    for variant in ("disturbed", "nominal"):
        o = cmp1.get("oracle", variant)
        assert o.status == "ok"
        assert o.metrics["J_nom"] == pytest.approx(V0_EXAMPLE1, rel=1e-4)
        for r in cmp1.runs:
            if r.variant == variant and r.controller != "oracle":
                assert r.metrics["J"] > o.metrics["J"], r.controller
                assert r.metrics["J_nom"] > o.metrics["J_nom"], r.controller


def test_example1_esorl_cost_approaches_the_oracle_as_the_weights_converge(cmp1):
    """With the paper's Θ(0) = 0.5 and x̂(0) = 0, esorl costs J = 15.4 against the oracle's 12.3.
    The weights converge (Θc(20) within 0.005 of Θ*); starting them at Θ* removes only part of the
    gap: the rest is the ESO's initial error (x̂(0) = 0 while x(0) = (1.5, 1.5)). With Θ(0) = Θ*
    and x̂(0) exact, esorl's cost is the oracle's to within 1 %."""
    es, o = cmp1.get("esorl", "disturbed"), cmp1.get("oracle", "disturbed")
    assert es.status == "ok"
    assert es.metrics["weight_err"] < 0.005
    j_paper = es.metrics["J"]
    j_theta = _by_label(cmp1, "0").metrics["J"]
    j_both = _by_label(cmp1, "0, x̂(0) exact").metrics["J"]
    assert j_paper > j_theta > j_both >= o.metrics["J"] * (1 - 1e-6)
    assert j_both == pytest.approx(o.metrics["J"], rel=0.01)
    assert _by_label(cmp1, "0, x̂(0) exact").metrics["J_nom"] == pytest.approx(V0_EXAMPLE1, rel=0.01)


def test_example1_rl_without_observer_has_a_larger_ultimate_bound_under_the_disturbance(cmp1):
    """Without compensation ω = 0.5 sin t (and Δf, Δg) stay in the loop: the ultimate bound is
    more than 5x esorl's and never enters the 2 % band; without disturbance both go to 0."""
    rl, es = cmp1.get("rl_no_eso", "disturbed"), cmp1.get("esorl", "disturbed")
    assert rl.metrics["ultimate_bound"] > 5 * es.metrics["ultimate_bound"]
    assert rl.metrics["t_settle"] == float("inf")
    assert es.metrics["ultimate_bound"] < cmp1.meta["band"]
    for c in ("rl_no_eso", "esorl"):
        assert cmp1.get(c, "nominal").metrics["ultimate_bound"] < 1e-5


def test_example1_rl_without_observer_is_cheaper_than_esorl_from_the_papers_observer_start(cmp1):
    """Found, against the paper's claim that ESO + RL beats both halves alone: in cost J over
    20 s, RL without the observer (13.7) beats esorl (15.4) when the ESO starts at x̂(0) = 0, as
    in the paper: the observer's initial transient costs more than leaving the bounded
    uncertainty in the loop. esorl wins on the ultimate bound (previous test), and in cost once
    the observer starts at the true extended state (12.7)."""
    rl, es = cmp1.get("rl_no_eso", "disturbed"), cmp1.get("esorl", "disturbed")
    es_exact = next(r for r in cmp1.observer if r.controller == "esorl")
    assert rl.metrics["J"] < es.metrics["J"]
    assert es_exact.metrics["J"] < rl.metrics["J"]


def test_example1_classic_adrc_regulates_but_costs_more(cmp1):
    """Classic ADRC (f0 lumped into the total disturbance, b0 = g0(0) = 3, ω_c = 2.35 = the LQR's
    geometric-mean pole, ω_o = 50) regulates into the band, but costs more than esorl: much more
    from x̂(0) = 0 (linear-ESO peaking, no output saturation), still more from x̂(0) exact."""
    ad, es = cmp1.get("adrc", "disturbed"), cmp1.get("esorl", "disturbed")
    assert ad.status == "ok"
    assert ad.metrics["ultimate_bound"] < cmp1.meta["band"]
    assert ad.metrics["J"] > 10 * es.metrics["J"]
    ad_exact = next(r for r in cmp1.observer if r.controller == "adrc")
    es_exact = next(r for r in cmp1.observer if r.controller == "esorl")
    assert ad_exact.metrics["J"] > 1.5 * es_exact.metrics["J"]


def test_comparison_files(cmp1, tmp_path):
    """The Markdown and CSV tables hold one row per controller and variant."""
    cmp1.save(tmp_path, figures=False)
    rows = list(csv.DictReader(open(tmp_path / "comparison.csv")))
    assert len(rows) == 10
    assert {r["variant"] for r in rows} == {"disturbed", "nominal"}
    md = (tmp_path / "comparison.md").read_text()
    assert "oracle" in md and "classic linear ADRC" in md and "x̂(0) exact" in md


def test_cli_compare_reports_a_bad_file(tmp_path):
    from esorl._cli.app import app

    res = CliRunner().invoke(app, ["compare", str(tmp_path / "missing.toml"), "--out", "x"])
    assert res.exit_code == 2
    assert "configuration error" in res.output


def test_the_remedy_rows_learn_example2_where_the_papers_law_does_not():
    """Θ* from SciPy's CARE; with [learning] precondition = true esorl's weights get within 1 % of
    max|Θ*| in 15 s on Example 2, while the paper's law is still far off (issue 3's finding)."""
    import copy
    from pathlib import Path

    from esorl import compare, load_experiment

    exp = load_experiment(Path(__file__).resolve().parents[1] / "examples" / "example2.toml")
    cfg = copy.deepcopy(exp.config)
    cfg["learning"]["precondition"] = True
    cmp = compare(exp, t_final=15.0, controllers=("esorl",), alphas=(), remedy=load_experiment(cfg))
    scale = float(np.abs(exp.theta_ref).max())
    paper = cmp.get("esorl", "disturbed").metrics["weight_err"]
    fixed = cmp.get("esorl_remedy", "disturbed").metrics["weight_err"]
    assert fixed < 0.01 * scale < 0.5 * scale < paper


def test_the_remedy_rows_report_every_weight_series_in_the_original_basis(example1):
    """The remedy learns in the normalised basis φ̃_j = φ_j / s_j (s_j ≠ 1 on Example 1's grid);
    both weight series of its rows are mapped back, Θ_j = Θ̃_j / s_j: they start at the TOML's
    Θ(0) = 0.5 (not s_j Θ_j(0)) and end near the analytic Θ* = [1.5, 2, 1] of V*."""
    import copy

    cfg = copy.deepcopy(example1.config)
    cfg["learning"]["precondition"] = True
    remedy = load_experiment(cfg)
    scale = np.asarray(remedy.remedy["scale"])
    assert np.abs(scale - 1.0).min() > 0.1  # the basis is really rescaled
    cmp = compare(example1, controllers=("esorl",), alphas=(), remedy=remedy)
    theta_star = np.array([1.5, 2.0, 1.0])
    for variant in ("disturbed", "nominal"):
        run = cmp.get("esorl_remedy", variant)
        assert run.status == "ok"
        for key in ("theta_v", "theta_c"):
            np.testing.assert_allclose(run.series[key][0], [0.5, 0.5, 0.5], rtol=1e-12)
            np.testing.assert_allclose(run.series[key][-1], theta_star, atol=0.02)


# --- one cost (issue 14, item 4) -------------------------------------------------------------


def _q(x):
    """Q(x) = xᵀ[[2, 1], [1, 1]]x of Example 1, per row."""
    return 2 * x[:, 0] ** 2 + 2 * x[:, 0] * x[:, 1] + x[:, 1] ** 2


def test_summary_J_is_the_cost_of_the_applied_u(example1_run, cmp1):
    """summary J = ∫ Q(x) + R u² dt of the applied u: an independent trapezoid integral of the
    saved x and u (10 ms grid) to 1e-3, and the J of `esorl compare`'s esorl row; J_u0 is the
    nominal part ∫ Q(x) + R û0² dt (trapezoid to 1e-2: û0 moves fast in the observer transient)."""
    s = example1_run.series
    summ = example1_run.summary()
    trap = np.trapezoid(_q(s["x"]) + s["u"] ** 2, s["t"])
    assert summ["J"] == pytest.approx(trap, rel=1e-3)
    assert summ["J"] == pytest.approx(s["J"][-1]) and summ["J_u0"] == pytest.approx(s["J_u0"][-1])
    assert summ["J_u0"] == pytest.approx(np.trapezoid(_q(s["x"]) + s["u0"] ** 2, s["t"]), rel=1e-2)
    assert summ["J"] == pytest.approx(cmp1.get("esorl").metrics["J"], rel=1e-4)
    np.testing.assert_allclose(s["cost_rate"], _q(s["x"]) + s["u"] ** 2, rtol=1e-12, atol=1e-12)


def test_weight_err_is_the_runs_theta_err_max(example1_run, cmp1, tmp_path):
    """weight_err of the esorl row is the quantity esorl run calls theta_err_max: by hand from
    the row's final Θc and [reference] theta, and equal to the run's to the solver's tolerance
    (the two solve separately); comparison.md defines every column."""
    row = cmp1.get("esorl")
    by_hand = np.abs(row.series["theta_c"][-1] - np.array([1.5, 2.0, 1.0])).max()
    assert row.metrics["weight_err"] == by_hand
    assert row.metrics["weight_err"] == pytest.approx(
        example1_run.summary()["theta_err_max"], rel=1e-3
    )
    cmp1.save(tmp_path, figures=False)
    md = (tmp_path / "comparison.md").read_text()
    assert "`weight_err` = max_j |Θc_j(T) - Θ*_j|" in md and "`theta_err_max`" in md
    assert "the rows are the same run" not in md  # Example 1 starts at 0.5, far from Θ*


def test_a_study_that_starts_at_the_ideal_weights_says_its_rows_coincide():
    """Θ(0) = Θ* (theta0 = "lqr" on a linear nominal model, quadratic basis, [reference] care):
    Θ* + α (Θ0 - Θ*) is Θ* for every α, and comparison.md says so under the study table."""
    from esorl._studies.compare import start_gap
    from esorl._studies.compare_report import to_markdown

    cfg = copy.deepcopy(DOUBLE_INTEGRATOR)
    cfg["learning"]["theta0"] = "lqr"
    cfg["reference"] = {"care": True}
    exp = load_experiment(cfg)
    gap = start_gap(exp.state0, exp.theta_ref)
    assert gap < 1e-9
    meta = {"t_final": 1.0, "x0": [1.0, 0.0], "oracle_source": "CARE", "adrc_b0": 1.0,
            "omega_c": 1.0, "omega_c_source": "given", "omega_o": 50.0, "K": [1.0, 1.0],
            "band": 0.02, "V0": None, "study_start_gap": gap}  # fmt: skip
    row = {"controller": "esorl", "variant": "disturbed", "status": "ok"}
    md = to_markdown("di", meta, [row], [], [{"alpha": "1", "J": 1.0}, {"alpha": "0", "J": 1.0}])
    assert "the rows are the same run" in md
    assert "the rows are the same run" not in to_markdown("di", {**meta, "study_start_gap": 0.3},
                                                           [row], [], [{"alpha": "1"}])  # fmt: skip


def test_sampled_run_J_is_the_cost_of_the_held_u(example1):
    """Sampled loop (h = 1 ms, saved every sample): J = ∫ Q(x) dt + Σ R u_k² h with the applied
    (held) u_k, J_u0 the same with û0_k; Q by the trapezoid rule over the samples."""
    from esorl import SolverOptions, simulate_sampled

    h = 1e-3
    r = simulate_sampled(
        example1.plant, example1.controller, example1.x0, example1.z0, h, 0.2,
        state0=example1.state0, options=SolverOptions(rtol=1e-8, atol=1e-10, save_dt=h),
    )  # fmt: skip
    s = r.series
    q = np.trapezoid(_q(s["x"]), s["t"])
    assert s["J"][-1] == pytest.approx(q + np.sum(s["u"][:-1] ** 2) * h, rel=1e-4)
    assert s["J_u0"][-1] == pytest.approx(q + np.sum(s["u0"][:-1] ** 2) * h, rel=1e-4)
    assert r.summary()["J"] == pytest.approx(s["J"][-1])


def test_a_row_whose_state_left_x_and_stayed_out_does_not_say_ok():
    """A compare row is "ok" only if x stayed in X or came back (as ``esorl run`` judges it): a
    state that leaves X = [-2, 2]² at t = 4.1 s and is still out at the end gets the time and the
    value; one that came back, and a row that already stopped, keep their status."""
    from esorl._studies.compare import judged_on_set

    box = np.array([[-2.0, 2.0], [-2.0, 2.0]])
    t = np.linspace(0.0, 10.0, 101)
    x = np.zeros((101, 2))
    x[41:, 0] = -3.0  # out from t = 4.1 s on
    x[-1, 0] = -2.2e4
    status = judged_on_set("ok", {"t": t, "x": x}, box)
    assert status.startswith("left X at t = 4.1 s: x1 = -3")
    assert "still outside at t = 10 s: x1 = -2.2e+04" in status
    back = x.copy()
    back[60:, 0] = 0.5  # back in X at 6 s, before the last 10 % of the run
    assert judged_on_set("ok", {"t": t, "x": back}, box) == "ok"
    assert judged_on_set("diverged at t = 3 s", {"t": t, "x": x}, box) == "diverged at t = 3 s"
    assert judged_on_set("ok", {"t": t, "x": x}, None) == "ok"
