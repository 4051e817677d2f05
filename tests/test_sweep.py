"""``esorl sweep``: sweep specs, grouping by array shape, CSV output, and the Ray backend.

Reference: Example 1's ideal weights Θ* = [1.5, 2, 1] (Section IV-A); the data grid of a×a
points over [-2, 2]² has a² points (Remark 8), so grid sizes cannot share one vmapped batch.
"""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from esorl import ConfigError, SweepSpec, load_experiment, run_sweep
from esorl._base.options import Dist, parse_values
from esorl._cli.app import app
from esorl._studies.sweep import plan

THETA_STAR = np.array([1.5, 2.0, 1.0])
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SPEC_ARGS = ["--vary", "learning.lambda_v2=5,10", "--t-final", "4", "--save-dt", "0.1"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1,5,10", [1, 5, 10]),
        ("[1.5, 1.5];[-1, 2]", [[1.5, 1.5], [-1, 2]]),
        ("linspace(1, 3, 3)", [1.0, 2.0, 3.0]),
        ("range(0, 3)", [0, 1, 2]),
        ("uniform(-2, 2)", Dist("uniform", -2.0, 2.0)),
        ("normal(0, 0.1)", Dist("normal", 0.0, 0.1)),
        ([3, 5], [3, 5]),
    ],
)
def test_values_of_a_vary_option(text, expected):
    assert parse_values("k", text) == expected


@pytest.mark.parametrize("text", ["", "uniform(2, -2)", "normal(0, -1)", "1,,2", "range(1.5)", []])
def test_bad_values_are_config_errors(text):
    with pytest.raises(ConfigError):
        parse_values("k", text)


def test_grid_sizes_form_groups_and_members_are_drawn_in_the_set(example1):
    spec = SweepSpec(
        vary={
            "learning.grid.points": [3, 5],
            "learning.lambda_v2": [1.0, 5.0],
            "initial.x": Dist("uniform", -2.0, 2.0),
        },
        samples=3,
    ).checked()
    groups = plan(example1.config, spec)
    assert [g.values for g in groups] == [{"learning.grid.points": 3}, {"learning.grid.points": 5}]
    for g in groups:
        x = g.members["initial.x"]
        assert x.shape == (6, 2) and (np.abs(x) <= 2.0).all()
        assert sorted(g.members["learning.lambda_v2"]) == [1.0] * 3 + [5.0] * 3
        assert load_experiment(g.config).controller.learner.points.shape[0] == (
            g.values["learning.grid.points"] ** 2
        )


def test_sweep_table_in_the_toml(example1):
    cfg = copy.deepcopy(example1.config)
    cfg["sweep"] = {"vary": {"initial.x": "uniform(-2, 2)"}, "samples": 4}
    exp = load_experiment(cfg)  # the loader accepts [sweep]
    spec = exp.sweep
    assert spec.samples == 4 and isinstance(spec.vary["initial.x"], Dist)
    cfg["sweep"]["sample"] = 4
    with pytest.raises(ConfigError):
        load_experiment(cfg)


def test_a_distribution_over_a_shape_key_is_rejected(example1):
    spec = SweepSpec(vary={"learning.grid.points": Dist("uniform", 2, 5)}).checked()
    with pytest.raises(ConfigError):
        plan(example1.config, spec)


@pytest.fixture(scope="module")
def cli_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    res = CliRunner().invoke(
        app, ["sweep", str(EXAMPLES / "example1.toml"), *SPEC_ARGS, "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    return out


def test_cli_writes_one_row_per_member(cli_sweep):
    tab = pd.read_csv(cli_sweep / "sweep.csv")
    assert len(tab) == 2
    for col in ("learning.lambda_v2", "status", "theta_err_rel", "t_converged_1pct", "J",
                "u_absmax"):  # fmt: skip
        assert col in tab.columns
    assert list(tab["status"]) == ["ok", "ok"]
    # after 4 s the weights are near Θ* already (convergence within about 3-4 s)
    assert (tab["theta_err_rel"] < 0.05).all()
    assert (cli_sweep / "sweep_learning.lambda_v2.png").is_file()
    if importlib.util.find_spec("pyarrow") is not None:
        assert pd.read_parquet(cli_sweep / "sweep.parquet").shape == tab.shape


def test_cli_bad_vary_is_a_config_error(tmp_path):
    res = CliRunner().invoke(
        app,
        ["sweep", str(EXAMPLES / "example1.toml"), "--vary", "learning.lambda_v2",
         "--out", str(tmp_path / "s")],  # not the working directory's sweep_out
    )  # fmt: skip
    assert res.exit_code == 2
    assert "KEY=VALUES" in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        # 2e13 saved samples: the save grid used to be allocated (exit 3, out of memory)
        (["--save-dt", "1e-12"], "save_dt: got 1e-12; expected a value with t_final / save_dt"),
        (["--chunk", "0"], "--chunk: got 0; expected a whole number >= 1"),  # not "block"
        (["--address", "1.2.3.4:1"], "--address: got '1.2.3.4:1'; expected --backend ray too"),
    ],
)
def test_cli_bad_options_are_named_before_any_member_runs(tmp_path, args, message):
    res = CliRunner().invoke(
        app,
        ["sweep", str(EXAMPLES / "example1.toml"), "--vary", "initial.x=uniform(-2,2)",
         "--samples", "2", "--out", str(tmp_path / "s"), "--no-plots", *args],
    )  # fmt: skip
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split())
    assert not (tmp_path / "s" / "sweep.csv").exists()


def test_a_batch_whose_saved_series_would_not_fit_is_refused(example1):
    from esorl._studies.batch import simulate_batch, simulate_summary

    for solve in (simulate_batch, simulate_summary):
        with pytest.raises(ConfigError, match=r"^save_dt: got 1e-12; .*t_final = 20 gives 2e\+13"):
            solve(example1, {"initial.x": [[0.1, 0.2]]}, save_dt=1e-12)


def test_ray_backend_gives_the_local_result(example1, cli_sweep):
    ray = pytest.importorskip("ray")
    spec = SweepSpec(
        vary={"learning.lambda_v2": [5.0, 10.0]}, t_final=4.0, save_dt=0.1, backend="ray"
    ).checked()
    # a new local cluster of its own, whatever else runs on the machine
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        tab = run_sweep(example1.config, spec, out=None)
    finally:
        ray.shutdown()
    local = pd.read_csv(cli_sweep / "sweep.csv")
    theta = ["theta_c[0]", "theta_c[1]", "theta_c[2]"]
    assert np.allclose(tab[theta].to_numpy(), local[theta].to_numpy(), rtol=1e-12, atol=0)
    assert (tab["n_steps"].to_numpy() == local["n_steps"].to_numpy()).all()
    # a Ray chunk here holds one member, the local block two: the study's specialised program,
    # compiled for each, rounds differently (README, "10⁴-member studies"), and J, which goes
    # through the ESO's peaking, differs at about 1e-9-1e-5 relative
    assert np.allclose(tab["J"].to_numpy(), local["J"].to_numpy(), rtol=1e-5, atol=0)
