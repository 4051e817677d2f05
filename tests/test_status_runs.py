"""A run that did not work never says "ok": the set X, the learned policy, the exit code, JSON.

The plants are scalar (n = 1) with a quadratic basis φ = [x1²], so everything has a closed form:
for x' = a x + u, Q = 1, R = 1, the Bellman equation on V = p x² is the scalar Riccati equation
2 a p - p² + 1 = 0, with the roots p = a ± √(a² + 1). Only p = a + √(a² + 1) gives a positive V and
a stabilising policy û0 = -p x (eq. (26) with g0 = 1): the other root p = a - √(a² + 1) < 0 is a
spurious solution on which the grid Bellman error vanishes too, and its nominal closed loop
x' = (a - p) x grows at the rate √(a² + 1).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import esorl
from esorl import simulate_batch
from esorl._cli.app import app
from esorl._loops.simulate import ClosedLoop
from esorl._loops.status import TAIL, assess, set_excursions


def scalar_plant(
    a: float, *, w: str = "0", theta0: float, x0: float, t_final: float, reference: bool = True
) -> dict:
    """x' = a x + w + u against the nominal x' = a x + u; X = [-1, 1]; Θ(0) = theta0."""
    cfg = {
        "name": "scalar",
        "plant": {"n": 1, "f": f"{a}*x1 + w", "g": "1", "disturbance": w},
        "nominal": {"f0": f"{a}*x1", "g0": "1"},
        "cost": {"Q": [[1.0]], "R": 1.0},
        "observer": {"L": [2, 1], "eps": 0.05},
        "learning": {
            "basis": ["x1**2"],
            "grid": {"box": [[-1, 1]], "points": 5},
            "lambda_v1": 1,
            "lambda_v2": 5,
            "lambda_c1": 100,
            "lambda_c2": 0.1,
            "gamma": 0.5,
            "beta": 100,
            "gamma_bound": 2000,
            "Gamma0": 100,
            "theta0": [theta0],
            "law": "paper",  # the verdicts below are of eq. (15)-(17)'s trajectories
        },  # fmt: skip
        "initial": {"x": [x0], "xhat": [x0, 0.0]},
        "simulation": {"t_final": t_final},
    }
    if reference:
        cfg["reference"] = {"care": True}
    return cfg


def _toml(cfg: dict) -> str:
    """The few TOML forms the plants above use (tables of numbers, strings, lists, one inline)."""

    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"name = {value(cfg['name'])}"]
    for table, body in cfg.items():
        if isinstance(body, dict):
            lines.append(f"[{table}]")
            lines += [f"{k} = {value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


#: x' = x + u from Θ(0) = -1: û0 = +x pushes x out of X, and the weights settle on the spurious
#: root p = 1 - √2 (indefinite V̂ = p x², closed loop x' = √2 x).
UNSTABLE = scalar_plant(1.0, theta0=-1.0, x0=0.5, t_final=3.0)
#: x' = -x + w + u from Θ(0) = Θ* = √2 - 1, hit by w = 10 e^{-5t}: the ESO needs a moment to see
#: the pulse, x is pushed out of X = [-1, 1] for about 0.2 s and comes back.
PULSE = scalar_plant(-1.0, w="10*exp(-5*t)", theta0=math.sqrt(2) - 1, x0=0.8, t_final=2.0)


@pytest.fixture(scope="module")
def unstable() -> esorl.SimulationResult:
    return esorl.run(esorl.load_experiment(UNSTABLE))


@pytest.fixture(scope="module")
def pulse() -> esorl.SimulationResult:
    return esorl.run(esorl.load_experiment(PULSE))


# --- the set X ----------------------------------------------------------------------------------
def test_a_run_that_leaves_X_and_stays_out_is_not_ok(unstable):
    s = unstable.summary()
    assert not unstable.ok
    assert s["status"].startswith("left X at t = "), s["status"]
    assert s["x_returned_to_set"] is False
    # the status names the first saved time of the final excursion and the component there
    t, x = unstable.series["t"], unstable.series["x"][:, 0]
    first_out = t[np.argmax(np.abs(x) > 1.0)]
    assert s["x_left_set_final_at"] == s["x_left_set_at"] == first_out
    assert f"left X at t = {first_out:.4g} s: x1 = {x[t == first_out][0]:.3g}" in s["status"]
    assert abs(x[-1]) > 1.0 and "still outside at t = 3 s" in s["status"]


def test_a_transient_excursion_is_a_warning_not_a_failure(pulse):
    s = pulse.summary()
    x = pulse.series["x"][:, 0]
    assert np.abs(x).max() > 1.05  # the pulse pushes x out of X = [-1, 1] ...
    t = pulse.series["t"]
    assert (np.abs(x[t >= (1 - TAIL) * t[-1]]) <= 1.0).all()  # ... and it is back for the tail
    assert s["status"] == "ok" and pulse.ok
    assert s["x_left_set_at"] is not None and s["x_returned_to_set"] is True
    assert s["x_left_set_final_at"] is None
    assert len(s["warnings"]) == 1 and s["warnings"][0].startswith("x left X and came back: t = ")


def test_coming_back_means_inside_X_over_the_last_tenth_and_at_the_end():
    t = np.linspace(0.0, 10.0, 101)
    box = np.array([[-1.0, 1.0]])
    x = np.zeros((101, 1))
    x[5:20] = 2.0  # out for t = 0.5-1.9 s, back long before the last 10 %
    assert set_excursions(t, x, box).back
    x[92] = 1.5  # out again at t = 9.2 s: inside X at the end, but not over the last 10 %
    ex = set_excursions(t, x, box)
    assert not ex.back and ex.final_exit_t == pytest.approx(9.2)
    assert ex.first_exit_t == pytest.approx(0.5)
    x[92], x[-1] = 0.0, -1.01  # outside at the very end only
    assert set_excursions(t, x, box).final_exit_t == pytest.approx(10.0)
    x[-1] = -1.0  # on the boundary is inside
    assert set_excursions(t, x, box).back


def test_the_cli_exits_1_for_a_failed_run_and_still_writes_everything(tmp_path):
    file = tmp_path / "unstable.toml"
    file.write_text(_toml(UNSTABLE))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", str(file), "--out", str(out)])
    assert res.exit_code == 1, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("left X at t = ")
    assert summary["converged"] is False and summary["policy_stabilising"] is False
    assert (out / "series.npz").exists() and (out / "states.png").stat().st_size > 5_000
    for shown in ("status", "converged", "policy_stabilising", "x_left_set_at", "warnings"):
        assert shown in res.output


def test_a_bad_file_still_exits_2(tmp_path):
    bad = dict(UNSTABLE, observer={"L": [2, 1], "eps": 1.5})
    file = tmp_path / "bad.toml"
    file.write_text(_toml(bad))
    res = CliRunner().invoke(app, ["run", str(file), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output


# --- the learned policy ---------------------------------------------------------------------------
def test_an_indefinite_value_function_is_not_converged_whatever_the_bellman_error(unstable):
    s = unstable.summary()
    p_spurious = 1.0 - math.sqrt(2.0)
    assert s["theta_c"][0] == pytest.approx(p_spurious, rel=0.01)  # the spurious Riccati root
    assert s["bellman_rms_rel_final"] < 1e-3  # the loss curve looks converged
    assert s["v_positive_on_grid"] is False and s["v_min_on_grid"] < 0
    assert s["converged"] is False
    # closed loop x' = (1 - p) x at the spurious root: max Re λ = √2, by hand
    assert s["policy_max_real_eig"] == pytest.approx(math.sqrt(2.0), rel=0.01)
    assert s["policy_stabilising"] is False
    assert "learned policy not stabilising: max Re λ = +1.41" in s["status"]
    assert any(w.startswith("V̂ = Θcᵀφ not positive") for w in s["warnings"])


def test_without_a_reference_an_indefinite_value_function_is_not_converged_either():
    exp = esorl.load_experiment(
        scalar_plant(1.0, theta0=-1.0, x0=0.5, t_final=3.0, reference=False)
    )
    res = esorl.run(exp)
    s = res.summary()
    assert s["theta_ref"] is None and s["bellman_rms_rel_final"] < 1e-3
    assert s["converged"] is False and not res.ok


def test_a_stabilising_positive_policy_near_the_care_weights_is_converged(pulse):
    s = pulse.summary()
    p = math.sqrt(2.0) - 1.0  # CARE of x' = -x + u
    assert s["theta_err_rel"] <= 0.01 and s["converged"] is True
    assert s["v_positive_on_grid"] is True and s["policy_stabilising"] is True
    assert s["policy_max_real_eig"] == pytest.approx(-1.0 - p, rel=0.01)  # x' = (-1 - p) x


def test_example1_is_ok_converged_and_its_policy_stabilises(example1_run):
    s = example1_run.summary()
    assert s["status"] == "ok" and s["warnings"] == [] and s["converged"] is True
    # V* = 1.5x1² + 2x1x2 + x2², u0* = -3x1 - 3x2, f0 linearised: 3.5x1 + 3x2 (by hand):
    # A_cl = [[0, 1], [-5.5, -6]], λ = -3 ± √3.5
    assert s["policy_max_real_eig"] == pytest.approx(-3.0 + math.sqrt(3.5), abs=0.01)
    assert s["v_positive_on_grid"] is True and s["x_returned_to_set"] is True
    assert s["x_left_set_at"] is None


# --- batch members ----------------------------------------------------------------------------
def test_batch_members_carry_x_left_set_at_and_the_single_run_status():
    exp = esorl.load_experiment(UNSTABLE)
    x0 = [[0.5], [-0.2], [0.0]]
    b = simulate_batch(exp, {"initial.x": x0, "initial.xhat": [[x[0], 0.0] for x in x0]})
    tab = b.table()
    for i in range(3):
        one = b.result(i).summary()
        assert one["status"] == b.status[i] == tab["status"][i]
        assert one["converged"] == tab["converged"][i]
        left = tab["x_left_set_at"][i]
        assert (one["x_left_set_at"] is None and np.isnan(left)) or one["x_left_set_at"] == left
    assert tab["x_left_set_at"][0] > 0 and tab["x_left_set_at"][1] > 0  # x grows out of X
    assert b.status[0].startswith("left X at t = ")
    assert np.isnan(tab["x_left_set_at"][2])  # x(0) = 0 stays at the equilibrium


def test_the_assessment_is_one_function_for_runs_and_members(unstable):
    """assess on the series of a run gives the run's own status and warnings."""
    exp = esorl.load_experiment(UNSTABLE)
    loop = ClosedLoop(exp.plant, exp.controller)
    s = unstable.series
    v = assess(
        loop, "ok", s["t"], s["x"], exp.set_box, s["theta_v"][-1], s["theta_c"][-1], z=s["z"],
        xhat=s["xhat"], u=s["u"], theta_ref=exp.theta_ref,
    )  # fmt: skip
    assert v.status == unstable.status and v.warnings == unstable.warnings
    assert [f.as_dict() for f in v.failures] == unstable.failures


# --- strict JSON ------------------------------------------------------------------------------
def _strict(text: str):
    def refuse(token):
        raise ValueError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def test_summary_json_is_strict_json(unstable, tmp_path):
    unstable.meta["probe"] = [float("inf"), float("nan"), 1.0]
    try:
        unstable.save(tmp_path)
    finally:
        del unstable.meta["probe"]
    text = (tmp_path / "summary.json").read_text()
    summary = _strict(text)
    assert summary["probe"] == [None, None, 1.0]
    assert "Infinity" not in text and "NaN" not in text
    back = esorl.SimulationResult.load(tmp_path)
    assert back.status == unstable.status and back.warnings == unstable.warnings
    assert back.summary()["converged"] is False


def test_every_json_writer_is_strict():
    """The JSON of summary.json, comparison.json, sweep.json, the sweep's summary, zoo.json and
    report.json all go through dumps_strict: no bare json.dumps writes a file."""
    import jax.numpy as jnp

    from esorl._loops.result import dumps_strict

    value = {"a": math.inf, "b": [np.nan, np.float64(-np.inf), 1.5], "c": np.array([1.0, np.inf]),
             "d": jnp.asarray([np.nan, 2.0]), "e": np.int64(3), "f": np.bool_(True)}  # fmt: skip
    assert _strict(dumps_strict(value)) == {
        "a": None, "b": [None, None, 1.5], "c": [1.0, None], "d": [None, 2.0], "e": 3, "f": True
    }  # fmt: skip
    src = Path(__file__).resolve().parents[1] / "src" / "esorl"
    offenders = [
        f"{path.relative_to(src)}:{i + 1}"
        for path in src.rglob("*.py")
        for i, line in enumerate(path.read_text().splitlines())
        if "write_text(json.dumps(" in line
        or "print_json(json.dumps(" in line
        and "allow_nan=False" not in line
    ]
    assert offenders == []


def test_a_zero_reference_gives_null_not_nan(tmp_path):
    """max|Θ*| = 0 makes the relative error 0/0: summary.json says null."""
    cfg = scalar_plant(-1.0, theta0=0.4, x0=0.5, t_final=0.2, reference=False)
    cfg["reference"] = {"theta": [0.0]}
    res = esorl.run(esorl.load_experiment(cfg))
    with np.errstate(divide="ignore", invalid="ignore"):
        res.save(tmp_path)
    summary = _strict(Path(tmp_path / "summary.json").read_text())
    assert summary["theta_err_rel"] is None


def test_a_sweep_summary_counts_kinds_of_status_not_each_string():
    import pandas as pd

    from esorl._studies.sweep import summary

    tab = pd.DataFrame(
        {
            "status": [
                "ok",
                "left X at t = 7.76 s: x4 = 1.02 (still outside at t = 60 s: x4 = 14)",
                "left X at t = 2.9 s: x3 = -1.01 (still outside at t = 60 s: x3 = -18); "
                "learned policy not stabilising: max Re λ = +0.838 (nominal closed loop at x = 0)",
                "left X at t = 3.1 s: x1 = 1.2 (outside X during the last 10% of the run)",
            ],
            "converged": [True, False, False, False],
        }
    )
    s = summary(tab)
    assert s["status"] == {"left X": 2, "ok": 1, "left X; learned policy not stabilising": 1}
    assert s["converged"] == 1


# --- issue 13: statuses that say what happened ----------------------------------------------------
EX1_CFG = esorl.load_experiment(
    Path(__file__).resolve().parents[1] / "examples" / "example1.toml"
).config


def _example1(t_final: float, **tables) -> dict:
    """Example 1 with some keys of some tables replaced (None: the key removed)."""
    import copy

    cfg = copy.deepcopy(EX1_CFG)
    for table, keys in tables.items():
        for k, v in keys.items():
            if v is None:
                cfg[table].pop(k, None)
            else:
                cfg[table][k] = v
    cfg["simulation"]["t_final"] = t_final
    return cfg


def test_a_plant_without_control_authority_is_not_ok():
    """g = 0: u does not reach the plant. g0(x(0)) = cos(3) + 2 = 1.0100 at x(0) = (1.5, 1.5)."""
    res = esorl.run(esorl.load_experiment(_example1(0.5, plant={"g": "0"})))
    assert not res.ok
    assert (
        "no control authority: the plant's g = 0 (zero) while g0 = 1.01 at t = 0 s, x = [1.5, 1.5] "
        "(x in X): u acts not at all: |g - g0| >= |g0| there, so A3 (eq. (29), k_g < 1) fails"
    ) in res.status


def test_a_nan_disturbance_is_named_with_its_time():
    """ω = sqrt(0.3 - t) is NaN from t = 0.3 s on: the solve cannot pass it."""
    cfg = _example1(0.5, plant={"disturbance": "sqrt(0.3 - t)"}, simulation={"max_steps": 3000})
    res = esorl.run(esorl.load_experiment(cfg))
    assert res.status == (
        "solver stopped at t = 0.3 s before t_final = 0.5 s: the disturbance ω(t) is not finite "
        "from t = 0.3 s (ω = nan), so the step budget max_steps = 3000 was used up "
        f"({res.n_steps} steps)"
    )


def test_a_nan_in_the_plant_is_named_with_its_time_and_state():
    cfg = scalar_plant(-1.0, theta0=math.sqrt(2) - 1, x0=0.5, t_final=0.5)
    cfg["plant"]["f"] = "-x1 + sqrt(0.3 - t)"
    cfg["simulation"] = {"t_final": 0.5, "max_steps": 3000}
    res = esorl.run(esorl.load_experiment(cfg))
    assert res.status.startswith("solver stopped at t = 0.3 s before t_final = 0.5 s: ")
    x = res.series["x"][-1, 0]
    assert f"the plant's f is not finite from t = 0.3 s at x = [{x:.3g}] (f = nan)" in res.status


def test_example1_without_M_warns_of_the_peaking_with_its_numbers():
    """The issue's numbers: without the observer's output bound M, x peaks to |x| = 19 and u to
    |u| = 829 (at t < 0.12 s, then x is back in X): "ok" with the peaking as a warning."""
    res = esorl.run(esorl.load_experiment(_example1(0.5, observer={"M": None})))
    s = res.summary()
    assert s["status"] == "ok"
    assert len(s["warnings"]) == 3 and s["warnings"][0].startswith("x left X and came back")
    # a 0.5 s run has not learned yet: with [reference] the miss is a warning (issue 26, item 4)
    assert s["warnings"][2].startswith("the learned weights miss the reference: ")
    assert s["theta_err_rel"] > 0.01 and not s["converged"] and not s["weights_converged"]
    peak = s["warnings"][1]
    assert peak.startswith("the ESO's peaking reaches the plant: max|x_2 - x̂_2| = ")
    assert "max|x| = 19 at t = " in peak and "max|u| = 829 at t = " in peak
    assert peak.endswith("the observer output is not saturated (observer M not given for x_2; "
                         "eq. (28) bounds x̄ by M)")  # fmt: skip
    assert np.abs(res.series["x"]).max() == pytest.approx(19, abs=0.5)
    assert np.abs(res.series["u"]).max() == pytest.approx(829, abs=0.5)


def test_a_single_data_point_is_not_ok():
    """grid points = 1: the one data point is x = 0, where ∇φ = 0 for φ = [x1², x1x2, x2²], so
    μ = 0 and Σ μ μᵀ = 0: A4 (eq. (30)) is zero, by hand."""
    exp = esorl.load_experiment(
        _example1(0.3, learning={"grid": {"box": [[-2, 2], [-2, 2]], "points": 1}})
    )
    assert np.asarray(exp.controller.learner.points).tolist() == [[0.0, 0.0]]
    res = esorl.run(exp)
    assert not res.ok
    assert (
        "A4 fails (eq. (30)): λmin(Σ μ_i μ_iᵀ) = 0 <= 1e-12 · λmax = 0 at the final weights (N = 1 "
        "data point for l = 3 weights, rank <= N < l): some direction of Θ is not excited and not "
        "learned"
    ) in res.status.split("; "), res.status


def _assess_at(cfg: dict, x: list[float], t: list[float]):
    """assess on a made-up trajectory resting at x (no solve): the model checks only."""
    exp = esorl.load_experiment(cfg)
    loop = ClosedLoop(exp.plant, exp.controller)
    xs = np.tile(np.asarray(x, dtype=float), (len(t), 1))
    zs = np.zeros((len(t), exp.plant.p))
    th = np.asarray(exp.theta_ref if exp.theta_ref is not None else exp.state0.theta_c)
    return assess(loop, "ok", np.asarray(t), xs, exp.set_box, th, th, z=zs)


def test_f0_beyond_M_f_inside_X_is_a_warning():
    """M_f = 1 < |f0(1.5, 1.5)| = |-1.5 - 2.25 + 1.5 (cos 3 + 2)²| = 2.2198, by hand."""
    v = _assess_at(_example1(1.0, nominal={"Mf": 1.0}), [1.5, 1.5], [0.0, 0.1, 0.2])
    assert v.status == "ok"
    assert v.warnings == [
        "f0 beyond its bound inside X: |f0| = 2.22 at t = 0 s, x = [1.5, 1.5] > M_f = 1 (3 of 3 "
        "saved states in X): the model used there is the saturated M_f s(f0/M_f) (Remark 1); "
        "Remark 8 asks M_f >= sup_X |f0|"
    ]


def test_f0_exp_1e6_is_refused_not_saturated_silently():
    with pytest.raises(esorl.ConfigError, match=r"^\[nominal\] f0: got 'exp\(1e6\)'"):
        esorl.load_experiment(_example1(1.0, nominal={"f0": "exp(1e6)"}))


def test_g0_zero_on_the_trajectory_is_no_control_authority():
    """g0 = (x1 - 0.5)² is positive on the data grid (x1 = -2, -1, 0, 1, 2) and 0 at x1 = 0.5."""
    cfg = _example1(1.0, nominal={"g0": "(x1 - 0.5)**2", "Mg": None}, plant={"g": "(x1 - 0.5)**2"})
    v = _assess_at(cfg, [0.5, 0.5], [0.0, 0.1])
    assert v.status.startswith(
        "no control authority: the nominal g0 = 0 at t = 0 s, x = [0.5, 0.5] (x in X; "
        "u = û0 - x̄_{n+1}/g0 of eq. (27) divides by it)"
    ), v.status


def test_a_plant_gain_of_the_other_sign_is_no_control_authority():
    """g = -(cos 2x1 + 2) = -g0: at x = (0, 0), g = -3 and g0 = 3."""
    cfg = _example1(1.0, plant={"g": "-(cos(2*x1) + 2)"})
    v = _assess_at(cfg, [0.0, 0.0], [0.0, 0.1])
    assert (
        "no control authority: the plant's g = -3 (of the other sign) while g0 = 3 at t = 0 s, "
        "x = [0, 0] (x in X): u acts the wrong way"
    ) in v.status
