"""The peers of ``esorl compare`` (issue 14, 3a): nonlinear MPC on the nominal model (do-mpc).

References from outside the code: SciPy's CARE (the sampled MPC with the CARE value as terminal
cost on a linear plant is the LQR up to O(h): J(0, T) + V*(x(T)) = V*(x0)), the provable floor
J_nom >= V*(x0) - V*(x(T)) of the comparison (eq. (5)), and a trapezoid integral of the saved
series. Short horizons: the full-size numbers are in docs/comparison.md.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from typer.testing import CliRunner

import esorl
from esorl import compare, load_experiment

pytest.importorskip("do_mpc")

from esorl._studies.peers_mpc import MpcOptions, run_mpc  # noqa: E402

V0_EXAMPLE1 = 1.5 * 1.5**2 + 2 * 1.5 * 1.5 + 1.5**2  # V*(x0) = 10.125, analytic
DOUBLE_INTEGRATOR = {  # an uncertain plant around the nominal double integrator x1'' = u
    "name": "double_integrator",
    "plant": {"n": 2, "f": "-0.5*x2 + 0.3*sin(x1) + w", "g": "1 + 0.2*cos(x1)",
              "disturbance": "0.5*sin(t)"},
    "nominal": {"f0": "0", "g0": "1"},
    "cost": {"Q": [[1, 0], [0, 1]], "R": 1.0},
    "observer": {"L": [3, 3, 1], "eps": 0.05},
    "learning": {"basis": ["x1**2", "x1*x2", "x2**2"],
                 "grid": {"box": [[-2, 2], [-2, 2]], "points": 3}},
    "initial": {"x": [1.0, -0.5]},
}  # fmt: skip


def test_mpc_on_the_nominal_linear_plant_is_the_lqr():
    """x1'' = u, Q = I, R = 1: J(0, 3) + x(3)ᵀPx(3) = x0ᵀPx0 (CARE) to 1e-3 at h = 50 ms, and J is
    the integral of the saved series (u held: Σ R u_k² h; Q(x) by the trapezoid rule)."""
    exp = load_experiment(DOUBLE_INTEGRATOR)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    x0 = np.array([1.0, -0.5])
    r = run_mpc(exp, MpcOptions(sample_time=0.05, horizon=0.5), t_final=3.0, kappa=0.0)
    s = r.series
    assert r.status == "ok" and r.solver_failures == 0
    assert s["t"][-1] == pytest.approx(3.0)
    xT = s["x"][-1]
    J = s["J"][-1, 0]
    assert J + xT @ P @ xT == pytest.approx(x0 @ P @ x0, rel=1e-3)
    trap = np.trapezoid((s["x"] ** 2).sum(axis=1), s["t"]) + np.sum(s["u"][:-1] ** 2 * 0.05)
    assert J == pytest.approx(trap, rel=1e-3)
    # u is held over each sample: the applied u is piecewise constant on the 50 ms grid
    assert len(r.step_wall_s) == 60 and np.all(r.step_wall_s > 0)


def test_compare_has_the_mpc_rows(example1, tmp_path):
    """Example 1 (2 s): the NMPC rows next to the oracle's, on both variants, with the floor
    J_nom >= V*(x0) - V*(x(T)) (analytic V*) and the wall time per step in the meta and the
    Markdown."""
    cmp = compare(
        example1,
        t_final=2.0,
        controllers=("oracle",),
        alphas=(),
        peers=("mpc",),
        mpc_options=MpcOptions(horizon=0.5),
    )
    rows = [r for r in cmp.runs if r.controller == "nmpc"]
    assert [r.variant for r in rows] == ["disturbed", "nominal"]
    for r in rows:
        assert r.status == "ok"
        x1, x2 = r.series["x"][-1]
        v_end = 1.5 * x1**2 + 2 * x1 * x2 + x2**2
        assert r.metrics["J_nom"] >= V0_EXAMPLE1 - v_end - 1e-6
        assert r.metrics["J"] > 0 and np.isfinite(r.metrics["ultimate_bound"])
        assert r.label.startswith("NMPC (do-mpc")
    # the nominal variant is the MPC's own model: its u then minimises the cost it predicts, and
    # the equivalent nominal control is the applied one (J_nom = J)
    nom = cmp.get("nmpc", "nominal")
    assert nom.metrics["J_nom"] == pytest.approx(nom.metrics["J"], rel=1e-9)
    peer = cmp.meta["peers"]["mpc"]
    assert peer["steps"] == 10 and peer["ms_per_step_median"] > 0
    assert "wall time per MPC step" in cmp.to_markdown()
    d = cmp.save(tmp_path)  # the files and the figures with the NMPC rows drawn
    assert (d / "compare_x.png").exists() and (d / "compare_cost.png").exists()
    assert '"peers"' in (d / "comparison.json").read_text()


def test_bad_peer_and_options_are_config_errors(example1, tmp_path):
    with pytest.raises(esorl.ConfigError, match="peers"):
        compare(example1, controllers=("oracle",), alphas=(), peers=("sac",))
    with pytest.raises(esorl.ConfigError, match="horizon"):
        MpcOptions(sample_time=0.05, horizon=0.01)
    with pytest.raises(esorl.ConfigError, match="terminal"):
        MpcOptions(terminal="lqr")
    from esorl._cli.app import app

    res = CliRunner().invoke(
        app, ["compare", str(example1.source), "--out", str(tmp_path), "--peers", "sac"]
    )
    assert res.exit_code == 2 and "peers" in res.output


def test_an_mpc_that_could_not_be_built_or_would_not_end_is_refused_before_it_starts(
    example1, tmp_path
):
    # a horizon of 2e10 samples exhausted the memory inside do-mpc (exit 3); 2e7 NLP solves of
    # 1 µs samples never ended
    with pytest.raises(
        esorl.ConfigError, match=r"^mpc\.horizon: got 1000000000\.0; expected at most 1000 samples"
    ):
        MpcOptions(horizon=1e9)
    with pytest.raises(
        esorl.ConfigError, match=r"^mpc\.sample_time: got 1e-06; .*t_final = 20 gives 2e\+07"
    ):
        MpcOptions(sample_time=1e-6, horizon=1e-6).check_run(20.0)
    with pytest.raises(esorl.ConfigError, match=r"^mpc\.collocation_deg"):
        MpcOptions(collocation_deg=10**6)
    from esorl._cli.app import app

    for args in (["--peers", "mpc", "--mpc-horizon", "1e9"], ["--history-rule", "bogus"]):
        # every peer's options are checked, listed in --peers or not
        res = CliRunner().invoke(
            app, ["compare", str(example1.source), "--out", str(tmp_path), *args]
        )
        assert res.exit_code == 2, res.output
        assert ("mpc.horizon" if "mpc" in args else "history rule: got 'bogus'") in res.output
