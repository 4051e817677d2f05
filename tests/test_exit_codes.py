"""Exit codes that mean one thing each, and options checked before any work (issue 13, items 3-4).

0 ok; 1 the run failed (or ``esorl check`` found a check that FAILs); 2 bad input; 3 an internal
error with a one-line message and a log file holding the traceback. Every bad option below must
exit 2 with the schema's message naming the option, before the command does any work (nothing is
written to OUT, no solve is compiled).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from esorl._cli.app import EXIT_CODES, app

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "examples" / "example1.toml"
runner = CliRunner()


def _flat(text: str) -> str:
    return " ".join(text.split())


def _invoke(args: list[str]):
    res = runner.invoke(app, args)
    return res, _flat(res.output)


# --- 2: bad input, before any work ----------------------------------------------------------
def test_out_naming_an_existing_file_fails_at_once(tmp_path):
    taken = tmp_path / "taken.txt"
    taken.write_text("mine")
    for cmd in (["run", str(EX1)], ["loop", str(EX1), "--sample-time", "0.01"],
                ["compare", str(EX1)], ["reproduce"], ["zoo", str(EX1)],
                ["sweep", str(EX1), "--vary", "learning.lambda_v2=1,5"]):  # fmt: skip
        res, out = _invoke([*cmd, "--out", str(taken)])
        assert res.exit_code == 2, out
        assert f"--out: got '{taken}'; expected a directory (it names an existing file)" in out
    assert taken.read_text() == "mine"


def test_out_in_a_place_that_cannot_be_created_fails_at_once(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    res, out = _invoke(["run", str(EX1), "--out", str(blocker / "sub")])
    assert res.exit_code == 2, out
    assert f"--out: got '{blocker / 'sub'}'; expected a directory esorl can create and write" in out


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_out_in_a_read_only_directory_fails_at_once(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        res, out = _invoke(["run", str(EX1), "--out", str(ro)])
    finally:
        ro.chmod(0o700)
    assert res.exit_code == 2 and "expected a directory esorl can create and write" in out


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--t-final", "1e308", "--t-final: got 1e+308; expected a number in (0, 1e+06]"),
        ("--t-final", "nan", "--t-final: got nan; expected a finite real number"),
        ("--t-final", "-1", "--t-final: got -1.0; expected a number in (0, 1e+06]"),
        ("--sample-time", "nan", "--sample-time: got nan; expected a finite real number"),
        ("--checkpoint-every", "nan", "--checkpoint-every: got nan; expected a finite real number"),
        ("--checkpoint-every", "-1", "--checkpoint-every: got -1.0; expected a number in (0, 1e+06]"),
    ],
)  # fmt: skip
def test_numeric_options_obey_the_schema_rules(tmp_path, option, value, message):
    out = tmp_path / "out"
    for cmd in ("run", "loop"):
        args = [cmd, str(EX1), "--out", str(out), option, value]
        if option == "--checkpoint-every":
            args += ["--sample-time", "0.01"]
        res, text = _invoke(args)
        assert res.exit_code == 2, text
        assert message in text, text
    assert not out.exists()  # refused before the output directory was made


def test_a_sample_time_that_makes_an_unbounded_loop_is_refused(tmp_path):
    """t_final = 20 s at h = 1e-12 s would be 2e13 samples; the bound is 1e7 (MAX_SAMPLES)."""
    res, out = _invoke(["loop", str(EX1), "--out", str(tmp_path / "o"), "--sample-time", "1e-12"])
    assert res.exit_code == 2, out
    assert "--sample-time: got 1e-12; expected a value with t_final / --sample-time <= 1e+07" in out
    assert "(t_final = 20 gives 2e+13)" in out


def test_a_checkpoint_that_is_a_directory_is_refused(tmp_path):
    ck = tmp_path / "ckdir"
    ck.mkdir()
    res, out = _invoke(["loop", str(EX1), "--out", str(tmp_path / "o"), "--sample-time", "0.01",
                        "--checkpoint-every", "0.1", "--checkpoint", str(ck)])  # fmt: skip
    assert res.exit_code == 2, out
    assert f"--checkpoint: got '{ck}'; expected a file path (it names a directory)" in out


def test_a_missing_resume_file_is_refused(tmp_path):
    gone = tmp_path / "gone.npz"
    res, out = _invoke(["loop", str(EX1), "--out", str(tmp_path / "o"), "--sample-time", "0.01",
                        "--resume", str(gone)])  # fmt: skip
    assert res.exit_code == 2, out
    assert f"--resume: got '{gone}'; expected an existing file (there is none)" in out


def test_compare_checks_its_numbers_before_the_runs(tmp_path):
    for option, value, message in (
        ("--t-final", "inf", "--t-final: got inf; expected a finite real number"),
        ("--omega-c", "-2", "--omega-c: got -2.0; expected a number > 0"),
        ("--band", "nan", "--band: got nan; expected a finite real number"),
    ):
        res, out = _invoke(["compare", str(EX1), "--out", str(tmp_path / "c"), option, value])
        assert res.exit_code == 2, out
        assert message in out, out
    assert not (tmp_path / "c").exists()


def test_usage_errors_and_a_missing_file_exit_2(tmp_path):
    res, _ = _invoke(["run", str(EX1), "--t-final", "abc"])
    assert res.exit_code == 2
    res, out = _invoke(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "none.toml" in out


# --- 3: internal errors ----------------------------------------------------------------------
def test_an_internal_error_exits_3_with_one_line_and_a_log_file(tmp_path, monkeypatch):
    import esorl._experiments.checks as checks

    def broken(exp):
        raise RuntimeError("boom in the checks")

    monkeypatch.setattr(checks, "check_experiment", broken)
    monkeypatch.setenv("ESORL_LOG_DIR", str(tmp_path / "logs"))
    res, out = _invoke(["check", str(EX1)])
    assert res.exit_code == 3, out
    assert "Traceback" not in res.output
    assert "internal error (RuntimeError: boom in the checks); this is a bug in esorl" in out
    logs = list((tmp_path / "logs").glob("esorl-*.log"))
    assert len(logs) == 1 and "".join(str(logs[0]).split()) in "".join(res.output.split())
    text = logs[0].read_text()
    assert (
        "Traceback (most recent call last)" in text and "RuntimeError: boom in the checks" in text
    )


def test_the_exit_codes_are_in_the_help_and_the_readme():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    help_text = _flat(res.output)
    for code, word in ((0, "ok"), (1, "the run failed"), (2, "bad input"), (3, "internal error")):
        assert f"{code} {word}" in help_text or f"{code} an {word}" in help_text, help_text
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Command line") :]
    section = section[: section.index("\n## ", 4)]
    for code in EXIT_CODES:
        assert re.search(rf"\|\s*{code}\s*\|", section), f"exit code {code} not in the README"
    assert "--strict" not in section or "default" in section


# --- 1: esorl check with a check that FAILs ----------------------------------------------------
def test_check_exits_1_when_A3_fails(tmp_path, monkeypatch):
    """g = g0 + 2998 sin(x1) w with w = 0.5 sin t: k_g = max|2998 sin(x1) w| / min|g0| = 2998 ·
    1 · 0.5 / 1 = 1499 (x1 = π/2 in X = [-2, 2], t = π/2; min g0 = cos(2x1) + 2 = 1), by hand."""
    cfg = tomllib.loads(EX1.read_text())
    text = EX1.read_text().replace(
        'g = "cos(2*x1) + 2 + sin(x1)*w"', 'g = "cos(2*x1) + 2 + 2998*sin(x1)*w"'
    )
    assert cfg["plant"]["g"] == "cos(2*x1) + 2 + sin(x1)*w" and text != EX1.read_text()
    bad = tmp_path / "a3.toml"
    bad.write_text(text)
    import esorl._cli.app as cli

    monkeypatch.setattr(cli.console, "width", 400)  # one table row per line
    res = runner.invoke(app, ["check", str(bad)])
    out = _flat(res.output)
    assert res.exit_code == 1, out
    assert "is valid" not in out
    assert f"{bad} loads, but 1 check FAIL: A3: k_g (eq. (29))" in out
    row = re.search(r"A3: k_g \(eq\. \(29\)\) │ ([0-9.e+]+) │ < 1 │ FAIL", out)
    assert row is not None, out
    assert math.isclose(float(row.group(1)), 1499, rel_tol=1e-3)
