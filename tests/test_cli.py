"""The command line: ``esorl run`` writes figures, NPZ and summary.json; ``esorl check`` reports."""

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from esorl._cli.app import app

EX1 = Path(__file__).resolve().parents[1] / "examples" / "example1.toml"
runner = CliRunner()


def test_run_writes_the_figures_the_series_and_the_summary(tmp_path):
    res = runner.invoke(app, ["run", str(EX1), "--out", str(tmp_path), "--t-final", "2"])
    assert res.exit_code == 0, res.output
    for name in ("states", "control", "weights", "a4", "learning"):
        assert (tmp_path / f"{name}.png").stat().st_size > 5_000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["t_final"] == 2.0
    assert summary["theta_ref"] == [1.5, 2.0, 1.0]
    with np.load(tmp_path / "series.npz") as data:
        assert data["theta_c"].shape == (201, 3)
    assert (tmp_path / "experiment.toml").read_text() == EX1.read_text()


def test_check_reports_A3_and_A4_without_simulating():
    res = runner.invoke(app, ["check", str(EX1), "--json"])
    assert res.exit_code == 0, res.output
    report = {c["name"]: c for c in json.loads(res.output)}
    # k_g = max |sin(x1) ω| / min |g0| = 1 · 0.5 / 1 on X = [-2, 2]² (by hand)
    kg = float(report["A3: k_g (eq. (29))"]["value"])
    assert abs(kg - 0.5) < 1e-6 and report["A3: k_g (eq. (29))"]["ok"]
    assert report["A4 at Θc(0), Γ(0) (eq. (30))"]["ok"]


def test_a_bad_file_exits_with_a_clear_message(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(EX1.read_text().replace("eps = 0.02", "eps = 1.5"))
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 2
    assert "[observer] eps: got 1.5; expected a number in (0, 1)" in res.output


def test_run_with_a_sample_time_runs_the_sampled_loop_and_checkpoints(tmp_path):
    res = runner.invoke(
        app,
        ["run", str(EX1), "--out", str(tmp_path), "--t-final", "0.5", "--sample-time", "0.002",
         "--checkpoint-every", "0.25", "--no-figures"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["t_end"] == 0.5
    assert (tmp_path / "checkpoint.npz").exists()


def test_checkpoints_without_a_sampled_loop_are_refused(tmp_path):
    res = runner.invoke(app, ["run", str(EX1), "--out", str(tmp_path), "--checkpoint-every", "1"])
    assert res.exit_code == 2
    assert "checkpoints are for the sampled loop" in " ".join(res.output.split())
