"""Figures and tables a control engineer reads at a glance (issue 29 items 4 and 9).

The expected labels are written by hand; the figures are checked on what a reader needs (every
controller's u on an axis of its own size, a weight per panel, steps for a sampled u, the
observer's start in its own panel), and the check report on what an 80-column terminal shows.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rich.console import Console

from esorl._loops import figure_helper, plots
from esorl._loops.compare_plots import comparison_figures
from esorl._loops.drawing import MAX_DRAWN, thin
from esorl._loops.labels import math_label
from esorl._loops.plots import run_figures, states_figure, weights_figure


@pytest.mark.parametrize(
    ("name", "shown"),
    [
        ("x1**2", "x₁²"),
        ("x1*x2", "x₁x₂"),
        ("x1**2*x2**3", "x₁²x₂³"),
        ("2*x1*x3", "2x₁x₃"),
        ("sin(x1)*x2", "sin(x₁)x₂"),
        ("(x1 + x2)**2", "(x₁ + x₂)²"),
        ("x1 - 2*x2", "x₁ − 2x₂"),
        ("phi1", "φ₁"),
        ("x1**(1/2)", "$x_{1}^{(1/2)}$"),  # no Unicode for it: math text
        ("$x_1^2$", "$x_1^2$"),  # the user's own math text
        ("speed x1", "speed x1"),  # not an expression: as written
    ],
)
def test_basis_names_are_typeset(name, shown):
    assert math_label(name) == shown


def test_a_long_series_is_thinned_for_drawing_and_keeps_its_peaks():
    t = np.linspace(0.0, 100.0, 100_001)
    y = np.sin(t)
    y[31_415] = 375.0  # a one-sample peak (observer peaking)
    tt, yy = thin(t, y)
    assert (
        len(tt) <= MAX_DRAWN + 2 and yy.max() == 375.0 and yy.min() == pytest.approx(-1, abs=1e-3)
    )
    assert np.all(np.diff(tt) > 0) and tt[0] == 0.0 and tt[-1] == 100.0
    short = np.arange(10.0)
    assert thin(short, short)[0] is short  # short series drawn as they are


def test_the_run_figures_give_each_weight_its_panel_and_the_observer_start_its_own(example1_run):
    figs = run_figures(example1_run)
    assert set(figs) == {"states", "control", "weights", "a4", "learning"}
    st = states_figure(example1_run)
    assert len(st.axes) == 2 * 3  # x1, x2, x3 (total uncertainty), each with its first 0.2 s
    near = st.axes[1]
    assert near.get_xlim()[1] <= 0.25
    # weights that differ 1000x each keep their own axis
    s = dict(example1_run.series)
    s["theta_c"] = s["theta_c"] * np.array([1.0, 1e3, 1e-3])
    r = SimpleNamespace(series=s, name="scaled", basis_names=("x1**2", "x1*x2", "x2**2"),
                        theta_ref=np.array([1.5, 2e3, 1e-3]), gamma_bound=2000.0)  # fmt: skip
    w = weights_figure(r)
    visible = [ax for ax in w.axes if ax.get_visible()]
    assert len(visible) == 3
    for ax, ref in zip(visible, r.theta_ref, strict=True):
        lo, hi = ax.get_ylim()
        assert lo <= ref <= hi and hi - lo < 10 * abs(ref)  # the panel is scaled to its weight
    assert "x₁x₂" in visible[1].get_title(loc="left")


def test_the_figure_helper_writes_the_files_this_process_would(example1_run, tmp_path, monkeypatch):
    """``esorl run``'s helper process draws the run's figures in the frames it made before the
    data came (2 states, 3 weights; this process draws none: its ``run_figures`` raises here),
    byte for byte the files drawn in this process."""
    assert figure_helper.start(2, 3, only_if_idle=False) is not None

    def not_here(*args, **kwargs):
        raise AssertionError("drawn in this process, not by the helper")

    monkeypatch.setattr(plots, "run_figures", not_here)
    names = figure_helper.write_figures(example1_run, tmp_path / "helper")
    monkeypatch.undo()
    run_figures(example1_run, tmp_path / "here")
    assert names == ["states", "control", "weights", "a4", "learning"]
    for name in names:
        png = (tmp_path / "helper" / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        assert png == (tmp_path / "here" / f"{name}.png").read_bytes()


def test_the_esorl_command_starts_the_helper_before_it_imports_esorl(
    example1_run, tmp_path, monkeypatch
):
    """``esorl run`` (not with --no-figures, not --help) starts the helper from the file of its
    module before esorl is imported; the run takes that very process and it draws the files."""
    import esorl_cli

    monkeypatch.setenv(figure_helper.ENV, "1")
    for args in (["check", "x.toml"], ["run", "x.toml", "--no-figures"], ["run", "--help"]):
        esorl_cli.start_figure_helper(args)
        assert esorl_cli.figure_helper is None
    esorl_cli.start_figure_helper(["run", "x.toml"])
    early = esorl_cli.figure_helper
    assert early is not None and early.poll() is None
    assert figure_helper.start(2, 3) is early and esorl_cli.figure_helper is None
    names = figure_helper.write_figures(example1_run, tmp_path)
    assert early.returncode == 0 and not figure_helper._HELPERS
    assert all((tmp_path / f"{n}.png").stat().st_size > 5_000 for n in names)


def test_a_helper_that_died_leaves_the_figures_to_this_process(example1_run, tmp_path):
    proc = figure_helper.start(only_if_idle=False)
    assert proc is not None
    proc.kill()
    proc.wait()
    names = figure_helper.write_figures(example1_run, tmp_path)
    assert all((tmp_path / f"{n}.png").stat().st_size > 5_000 for n in names)
    assert not figure_helper._HELPERS  # the dead helper is gone: the next run starts its own


def _comparison(sampled: bool) -> SimpleNamespace:
    t = np.linspace(0.0, 5.0, 501)
    decay = np.exp(-t)
    runs = []
    for c, label, peak in (("oracle", "oracle (u0*)", 2.0), ("esorl", "esorl (ESO + RL)", 4.0),
                           ("adrc", "classic linear ADRC", 375.0)):  # fmt: skip
        u = -peak * decay * np.cos(3 * t)
        x = np.stack([decay, -decay], axis=1) * (1 + (c == "adrc"))
        J = np.cumsum(x[:, 0] ** 2 + u**2) * 0.01
        for v in ("disturbed", "nominal"):
            runs.append(SimpleNamespace(controller=c, variant=v, label=label,
                                        series={"t": t, "x": x, "u": u,
                                                "J": np.stack([J, J, J], axis=1)}))  # fmt: skip
    meta = {"band": 0.03, **({"mode": "sampled", "sample_time": 0.01} if sampled else {})}
    return SimpleNamespace(name="fake", runs=runs, meta=meta,
                           get=lambda c, v="disturbed": next(r for r in runs if
                                                            (r.controller, r.variant) == (c, v)))  # fmt: skip


def test_compare_u_gives_every_controller_an_axis_of_its_own_size():
    figs = comparison_figures(_comparison(sampled=True))
    assert set(figs) == {"compare_x", "compare_u", "compare_norm", "compare_cost"}
    axes = np.array(figs["compare_u"].axes).reshape(3, 3)  # rows: controllers; 2 variants + start
    for row, peak in zip(axes, (2.0, 4.0, 375.0), strict=True):
        lo, hi = row[0].get_ylim()
        assert peak <= hi <= 1.2 * peak  # the oracle's 2 is not flattened by ADRC's 375
        assert all(ln.get_drawstyle() == "steps-post" for ax in row for ln in ax.get_lines())
    assert axes[0, 2].get_xlim()[1] <= 0.6  # the start, where the samples show


def test_compare_cost_is_linear_with_the_gap_to_the_oracle_and_names_what_it_cuts():
    fig = comparison_figures(_comparison(sampled=False))["compare_cost"]
    J_ax, gap_ax = fig.axes[0], fig.axes[2]  # 2 rows x 2 variants
    assert J_ax.get_yscale() == "linear" and gap_ax.get_yscale() == "linear"
    assert "oracle" in gap_ax.get_ylabel()
    texts = " ".join(t.get_text() for t in J_ax.texts)
    assert "classic linear ADRC" in texts and "off the axis" in texts
    assert J_ax.get_ylim()[1] < 1e3  # cut below ADRC's J, which the text gives instead
    assert all(ln.get_drawstyle() == "default" for ln in fig.axes[0].get_lines())


def test_the_check_report_fits_an_80_column_terminal():
    """Narrow: one block per check, every note whole (not cut, no ellipsis), wrapped to the width
    (not folded to a few words a line); wide: the table of five columns."""
    from esorl._cli.tables import check_report
    from esorl._experiments.report import Check

    note = ("sufficient, not necessary (Theorem 1, eq. (46)-(47)): a violation does not predict a "
            "failure; χ1 = (λv1 sup_X‖G_t‖ + λv2 max_i‖G_i‖)/(8√(γς0)), sup‖G_t‖ = 144")  # fmt: skip
    report = [Check("eq. (47): β > ς1 χ1‖Θ‖ + ς1 λc1", "β = 100 vs 2.823e+05", "β > 2.823e+05",
                    False, note, "warn"),
              Check("ε", "0.02", "0 < ε < 1", True)]  # fmt: skip
    con = Console(width=80, record=True, color_system=None)
    con.print(check_report("ex: checks", report, con.width))
    text = con.export_text()
    lines = text.splitlines()
    assert max(len(ln.rstrip()) for ln in lines) <= 80 and "…" not in text
    assert " ".join(note.split()) in " ".join(text.split())
    note_lines = [ln for ln in lines if ln.startswith("     ") and ln.strip()]
    assert np.mean([len(ln.split()) for ln in note_lines]) > 6
    wide = Console(width=160, record=True, color_system=None)
    wide.print(check_report("ex: checks", report, wide.width))
    assert "requirement" in wide.export_text().splitlines()[2]


def test_the_helper_splits_the_figures_in_two_halves_of_about_equal_cost():
    from esorl._loops.drawing import new_figure

    def fig(n_axes):
        f = new_figure(2.0, 1.0)
        for i in range(n_axes):
            f.add_subplot(n_axes, 1, i + 1)
        return f

    figs = {
        "states": fig(6),
        "control": fig(1),
        "weights": fig(3),
        "a4": fig(1),
        "learning": fig(2),
    }
    first, second = figure_helper.halves(figs)
    assert sorted(first + second) == sorted(figs) and not set(first) & set(second)
    assert (first, second) == (["states", "control"], ["weights", "learning", "a4"])  # 11 vs 12
    assert figure_helper.halves({"a4": fig(1)}) == (["a4"], [])


#: The helper's side of :func:`figure_helper.save_on_two` in a process without JAX (as the
#: helper runs: a fork is safe there), its ``save_figures`` logging which process saved what;
#: argv: the esorl package folder, the output folder, then "works", "fail" (the forked copy
#: fails) or "hang" (the copy writes its pid to copy.pid and sleeps).
_TWO = """
import json, os, sys, types
pkg = types.ModuleType("esorl"); pkg.__path__ = [sys.argv[1]]; sys.modules["esorl"] = pkg
from esorl._loops import drawing, figure_helper
real, parent, log = drawing.save_figures, os.getpid(), sys.argv[2] + "/log"
def logged(figs, directory):
    with open(log, "a") as f:
        f.write(json.dumps([os.getpid() == parent, sorted(figs)]) + "\\n")
    if sys.argv[3] == "fail" and os.getpid() != parent:
        raise OSError("no space left in the copy")
    if sys.argv[3] == "hang" and os.getpid() != parent:
        open(sys.argv[2] + "/copy.pid", "w").write(str(os.getpid()))
        import time; time.sleep(60)
    real(figs, directory)
drawing.save_figures = logged
figs = {}
for name, k in (("states", 6), ("control", 1), ("weights", 3), ("a4", 1), ("learning", 2)):
    figs[name] = drawing.new_figure(2.0, 1.0)
    for i in range(k):
        figs[name].add_subplot(k, 1, i + 1).plot([0, 1], [i, -i])
figure_helper.save_on_two(figs, sys.argv[2])
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the helper forks on Linux")
@pytest.mark.parametrize("copy", ["works", "fail"])
def test_the_helper_saves_half_the_figures_in_a_forked_copy_and_redoes_a_failed_half(
    tmp_path, copy
):
    package = Path(figure_helper.__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, "-P", "-c", _TWO, str(package), str(tmp_path), copy],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    saves = [json.loads(line) for line in (tmp_path / "log").read_text().splitlines()]
    if len(os.sched_getaffinity(0)) < 2:  # one core: no copy, all saved here
        assert saves == [[True, ["a4", "control", "learning", "states", "weights"]]]
    else:
        second = ["a4", "learning", "weights"]
        assert [False, second] in saves and [True, ["control", "states"]] in saves
        assert ([True, second] in saves) == (copy == "fail")  # the parent redid the failed half
    for name in ("states", "control", "weights", "a4", "learning"):
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.tmp"))  # no half-written file of the failed copy


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the helper forks on Linux")
def test_the_forked_copy_dies_with_the_helper(tmp_path):
    """The run kills a helper that does not answer (or at its own exit): the copy then stops
    too, and writes nothing more into the run's folder."""
    import time

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the helper saves every figure itself")
    package = Path(figure_helper.__file__).resolve().parents[1]
    helper = subprocess.Popen(
        [sys.executable, "-P", "-c", _TWO, str(package), str(tmp_path), "hang"]
    )
    pid_file = tmp_path / "copy.pid"
    for _ in range(600):
        if pid_file.exists() and pid_file.read_text():
            break
        time.sleep(0.05)
    copy = int(pid_file.read_text())
    helper.kill()
    helper.wait()
    for _ in range(100):
        if not Path(f"/proc/{copy}").exists() or "Z" in _state(copy):
            break
        time.sleep(0.05)
    assert not Path(f"/proc/{copy}").exists() or "Z" in _state(copy)


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"
