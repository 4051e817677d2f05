"""Example 1 of the paper (Section IV-A), known basis, 5x5 grid, the paper's settings.

Expected values come from the paper's analytic solution V* = 1.5x1² + 2x1x2 + x2² (Θ* = [1.5, 2, 1])
and from the total uncertainty written by hand, eq. (56).
"""

import numpy as np

import esorl

THETA_STAR = np.array([1.5, 2.0, 1.0])


def test_the_run_finishes(example1_run):
    assert example1_run.status == "ok"
    assert example1_run.t_end == 20.0


def test_the_actor_weights_reach_the_ideal_weights_within_half_a_percent(example1_run):
    theta_c = example1_run.series["theta_c"][-1]
    assert np.all(np.abs(theta_c - THETA_STAR) <= 0.005 * THETA_STAR)
    # and the critic too
    assert np.all(np.abs(example1_run.series["theta_v"][-1] - THETA_STAR) <= 0.005 * THETA_STAR)


def test_the_state_is_regulated_to_a_small_neighbourhood_of_the_origin(example1_run):
    t, x = example1_run.series["t"], example1_run.series["x"]
    assert np.abs(x[t >= 8.0]).max() < 0.01  # the ultimate bound under ω = 0.5 sin t
    assert np.abs(x).max() < 2.0  # and x stays inside X = [-2, 2]² the whole time


def test_the_eso_tracks_the_total_uncertainty_x3_after_the_peaking(example1_run):
    s = example1_run.series
    t, x, z, u = s["t"], s["x"], s["z"][:, 0], s["u"]
    w = 0.5 * np.sin(t)
    x3 = -x[:, 1] + w + z**2 + np.sin(x[:, 0]) * w * u  # eq. (56), by hand
    after = t >= 1.0
    assert np.abs(s["xbar"][after, 2] - x3[after]).max() < 0.1
    assert np.abs(s["xbar"][after, :2] - x[after]).max() < 5e-3
    # the peaking: x̂3 is far off (and saturated) at the start
    assert np.abs(s["xhat"][:, 2]).max() > 10 and np.abs(s["xbar"][:, 2]).max() <= 2 * 1.01


def test_gamma_freezes_at_the_bound_within_the_first_tenth_of_a_second(example1_run):
    """Γ(t) = 100 e^{100 t} I while the μμᵀ term is small: ‖Γ‖ = ς1 = 2000 at t ≈ ln(20)/100."""
    assert abs(example1_run.gamma_freeze_t - np.log(20) / 100) < 0.005
    assert np.isclose(example1_run.series["gamma_norm"][-1], 2000.0, rtol=1e-9)


def test_the_grid_bellman_error_decreases_to_near_zero(example1_run):
    rms = example1_run.series["bellman_rms"]
    assert rms[-1] < 1e-3 * rms[0]


def test_the_same_inputs_give_the_same_numbers(example1, example1_run):
    again = esorl.run(example1)
    for key in ("x", "theta_c", "theta_v", "xhat"):
        assert np.array_equal(again.series[key], example1_run.series[key])


def test_the_summary_has_the_documented_keys(example1_run):
    s = example1_run.summary()
    for key in (
        "theta_c",
        "theta_v",
        "theta_ref",
        "theta_err_max",
        "x_final",
        "x_absmax_last_10pct",
        "a4_min",
        "status",
        "wall_s",
    ):
        assert key in s
    assert s["theta_err_max"] == np.abs(np.array(s["theta_c"]) - THETA_STAR).max()
    assert s["a4_min"] > 0  # A4 holds along the run on the 5x5 grid


def test_the_result_saves_and_loads(example1_run, tmp_path):
    example1_run.save(tmp_path)
    from esorl import SimulationResult

    back = SimulationResult.load(tmp_path)
    assert np.array_equal(back.series["theta_c"], example1_run.series["theta_c"])
    assert back.summary()["theta_c"] == example1_run.summary()["theta_c"]
    figs = back.plot(tmp_path / "figs")
    assert {"states", "control", "weights", "a4", "learning"} <= set(figs)
    assert (tmp_path / "figs" / "weights.png").stat().st_size > 10_000
