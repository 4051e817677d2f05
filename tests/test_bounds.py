"""Issue 13, "Values checked but not converted or bounded": every value is converted to its type
or rejected, and bounded so that no input can exhaust the machine (each example of the issue is a
test here, with its exact message)."""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from esorl import ConfigError, LearningGains, load_experiment
from esorl._base import options as O
from esorl._base.options import SolverOptions, SweepSpec, check

ROOT = Path(__file__).resolve().parents[1]
BASE = tomllib.loads((ROOT / "examples/example1.toml").read_text())


def cfg_with(**changes):
    """Example 1 with ``table__key=value`` changes (``None`` removes the key)."""
    cfg = copy.deepcopy(BASE)
    for path, value in changes.items():
        table, key = path.split("__")
        t = cfg.setdefault(table, {})
        if value is None:
            t.pop(key)
        else:
            t[key] = value
    return cfg


def rejected(message: str, **changes) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(message) + "$"):
        load_experiment(cfg_with(**changes))


# --- strings and bools are not numbers ----------------------------------------------------------
@pytest.mark.parametrize(
    ("path", "value"),
    [
        ("simulation__rtol", "1e-6"),
        ("simulation__save_dt", "0.01"),
        ("simulation__divergence_bound", "1e6"),
        ("loop__noise_bandwidth", "10"),
    ],
)
def test_a_number_given_as_a_string_is_rejected_when_the_file_is_built(path, value):
    """The issue: these passed ``check`` and crashed ``run`` with a TypeError inside diffrax."""
    table, key = path.split("__")
    rejected(
        f"[{table}] {key}: got '{value}'; expected a real number (not a string)", **{path: value}
    )


@pytest.mark.parametrize(
    ("path", "shown"),
    [("simulation__t_final", "t_final"), ("learning__lambda_c1", "lambda_c1"), ("plant__n", "n")],
)
def test_true_is_not_read_as_one(path, shown):
    table = path.split("__")[0]
    rejected(
        f"[{table}] {shown}: got True; expected a real number (not true/false)", **{path: True}
    )


def test_strings_and_bools_in_vectors_are_rejected():
    rejected("[initial] x: got ['1.5', 1.5]; expected a list of 2 numbers", initial__x=["1.5", 1.5])
    rejected("[initial] x: got [True, 1.5]; expected a list of 2 numbers", initial__x=[True, 1.5])


def test_the_python_constructors_apply_the_same_rules():
    with pytest.raises(ConfigError, match=re.escape("rtol: got '1e-6'; expected a real number")):
        SolverOptions(rtol="1e-6")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=re.escape("lambda_v2: got True; expected a real number")):
        LearningGains(lambda_v2=True)  # type: ignore[arg-type]


# --- overflow-safe bounds ------------------------------------------------------------------------
def test_max_steps_1e30_is_rejected_not_overflowed():
    rejected(
        "[simulation] max_steps: got 1e+30; expected a whole number in [1, 100000000]",
        simulation__max_steps=1e30,
    )


def test_dt_1e_300_is_rejected_by_the_step_count():
    rejected(
        "[simulation] dt: got 1e-300; expected a value with t_final / dt <= 1e+08 fixed steps "
        "(t_final = 20 gives 2e+301)",
        simulation__dt=1e-300,
    )


def test_save_dt_1e_300_is_rejected_by_the_saved_sample_count():
    rejected(
        "[simulation] save_dt: got 1e-300; expected a value with t_final / save_dt <= 1e+06 saved "
        "samples (t_final = 20 gives 2e+301)",
        simulation__save_dt=1e-300,
    )


def test_n_1e9_is_rejected_before_any_symbol_is_built():
    rejected("[plant] n: got 1000000000.0; expected a whole number in [1, 32]", plant__n=1e9)


def test_points_1e9_is_rejected_before_the_grid_is_allocated():
    rejected(
        "[learning] grid.points: got 1000000000.0; expected a whole number in [1, 1000]",
        learning__grid={"box": [[-2, 2], [-2, 2]], "points": 1e9},
    )


def test_the_total_grid_size_is_bounded():
    """1000 points per axis is allowed, but 1000² = 1e6 points in all is over MAX_POINTS = 1e5."""
    rejected(
        "[learning] grid.points (points in all, a^n): got 1000000; expected a whole number in "
        "[1, 100000]",
        learning__grid={"box": [[-2, 2], [-2, 2]], "points": 1000},
    )


def test_sample_time_is_bounded_by_the_sample_count():
    rejected(
        "[loop] sample_time: got 1e-12; expected a value with t_final / sample_time <= 1e+07 "
        "samples (t_final = 20 gives 2e+13)",
        loop__sample_time=1e-12,
    )


# --- theta0 --------------------------------------------------------------------------------------
def test_theta0_with_seed_minus_one_is_rejected():
    rejected(
        "[learning] theta0.seed: got -1; expected a whole number in [0, 4294967295]",
        learning__theta0={"uniform": [0, 2], "seed": -1},
    )


def test_theta0_with_reversed_bounds_is_rejected():
    rejected(
        "[learning] theta0.uniform: got [2.0, 0.0]; expected [lo, hi] with lo < hi",
        learning__theta0={"uniform": [2, 0], "seed": 1},
    )


def test_a_ragged_theta0_is_rejected():
    rejected(
        "[learning] theta0: got [[1, 2], [3]]; expected a list of 3 numbers",
        learning__theta0=[[1, 2], [3]],
    )


# --- gains and weights that made `esorl check` crash with LinAlgError ---------------------------
def test_lambda_v2_1e308_is_rejected():
    rejected(
        "[learning] lambda_v2: got 1e+308; expected a number in [1e-06, 1e+06]",
        learning__lambda_v2=1e308,
    )


def test_R_1e_minus_308_is_rejected():
    rejected("[cost] Cost.R: got 1e-308; expected a number in [1e-06, 1e+06]", cost__R=1e-308)


@pytest.mark.parametrize("path", ["examples/example1.toml", "examples/example2.toml"])
def test_the_papers_values_are_inside_the_bounds(path):
    """Every number of the paper's experiments obeys its rule (the other files load in
    tests/test_zoo.py)."""
    exp = load_experiment(ROOT / path)
    lr = exp.controller.learner
    for key in O.GAIN_KEYS:
        value = float(getattr(lr.gains, key))
        assert check(f"learning.{key}", value) == value
    assert check("cost.R", float(lr.cost.R)) == float(lr.cost.R)


# --- the sampled loop ----------------------------------------------------------------------------
def test_zero_substeps_is_rejected():
    rejected("[loop] substeps: got 0; expected a whole number in [1, 100000]", loop__substeps=0)


def test_a_negative_sample_time_is_rejected():
    rejected(
        "[loop] sample_time: got -0.01; expected a number in (0, 1e+06]", loop__sample_time=-0.01
    )


# --- memory estimated before anything is allocated -----------------------------------------------
def test_the_memory_estimate_is_the_hand_count():
    """n = 2, p = 1, l = 3: a state row is 2 + 1 + 3 + 2·3 + 3² + 1 = 22 numbers; 3 buffers of
    2001 rows, and 25 points × 3 × (2 + 4) grid constants, 8 bytes each."""
    assert O.memory_estimate(2, 1, 3, 25, 2001) == 8 * (3 * 2001 * 22 + 25 * 3 * 6)


def test_a_run_over_the_memory_limit_is_rejected_at_load():
    """20 basis functions and 500001 saved samples: a state row is 2 + 1 + 3 + 40 + 400 + 1 = 447,
    8 · (3 · 500001 · 447 + 25 · 20 · 6) B = 4.996 GiB > 2 GiB."""
    monomials = [f"x1**{i}*x2**{j}" for i in range(6) for j in range(6) if 1 <= i + j <= 5]
    assert len(monomials) == 20
    assert 8 * (3 * 500001 * 447 + 25 * 20 * 6) / 1024**3 == pytest.approx(4.9956, abs=1e-4)
    message = (
        "memory: got '5 GiB'; expected at most 2 GiB (n = 2, p = 1, l = 20 basis functions, 25 "
        "data points, 500001 saved samples: raise save_dt, or use fewer points or basis functions)"
    )
    with pytest.raises(ConfigError, match="^" + re.escape(message) + "$"):
        load_experiment(
            cfg_with(
                learning__basis=monomials,
                learning__theta0=0.0,
                reference__theta=None,
                simulation__t_final=5000.0,
                simulation__save_dt=0.01,
            )
        )


# --- sweeps --------------------------------------------------------------------------------------
def test_sweep_sizes_are_bounded():
    with pytest.raises(
        ConfigError,
        match=re.escape("samples: got 1000000000; expected a whole number in [1, 1000000]"),
    ):
        SweepSpec({"initial.x": [[1, 1]]}, samples=1_000_000_000).checked()
    with pytest.raises(
        ConfigError, match=re.escape("members (samples x the sizes of the value lists)")
    ):
        SweepSpec({"learning.lambda_v2": list(range(1000))}, samples=10_000).checked()
    with pytest.raises(
        ConfigError,
        match=re.escape("expected linspace(start, stop, count) with 1 <= count <= 1000000"),
    ):
        O.parse_values("learning.lambda_v2", "linspace(1, 10, 1e12)")
    with pytest.raises(ConfigError, match=re.escape("expected a range of at most 1000000 values")):
        O.parse_values("learning.seed", "range(0, 1e12)")


# --- the rule checks the CLI uses ---------------------------------------------------------------
def test_check_names_the_cli_option():
    with pytest.raises(
        ConfigError, match="^" + re.escape("--t-final: got 1e+308; expected a number in (0, 1e+06]")
    ):
        check("simulation.t_final", 1e308, "--t-final")
    with pytest.raises(ConfigError, match=re.escape("--sample-time: got nan; expected a finite")):
        check("loop.sample_time", float("nan"), "--sample-time")
    with pytest.raises(
        ConfigError, match=re.escape("--checkpoint-every: got -1; expected a number")
    ):
        check("loop.checkpoint_every", -1, "--checkpoint-every")
    assert check("simulation.t_final", 20) == 20.0


def test_check_horizon_is_overflow_safe():
    opts = SimpleNamespace(save_dt=0.01, dt=None)
    O.check_horizon(20.0, opts)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=re.escape("sample_time: got 1e-300; expected a value")):
        O.check_horizon(20.0, opts, 1e-300)  # type: ignore[arg-type]


# --- names drawn in figures ----------------------------------------------------------------------
def test_math_text_names_that_matplotlib_cannot_draw_are_rejected():
    with pytest.raises(
        ConfigError, match=re.escape(r"name: got '$\\frac{$'; expected text matplotlib can draw")
    ):
        load_experiment({**cfg_with(), "name": r"$\frac{$"})
    rejected(
        r"[learning] basis_names[0]: got 'x1$'; expected text matplotlib can draw, not an "
        r"unbalanced '$' (write \$ for a dollar sign)",
        learning__basis_names=["x1$", "x1 x2", "x2^2"],
    )
    exp = load_experiment(cfg_with(learning__basis_names=["$x_1^2$", "$x_1 x_2$", "a \\$ b"]))
    assert exp.controller.learner.basis.names[0] == "$x_1^2$"


def test_figures_of_a_run_with_a_bad_name_are_still_written(example1_run, tmp_path):
    """A result made through the Python API (no TOML check): the figures escape the text."""
    from esorl._loops.plots import run_figures

    r = example1_run
    bad = SimpleNamespace(
        series=r.series,
        name=r"$\frac{$ run",
        basis_names=(r"$\frac{$", "x1$", "$x_2^2$"),
        theta_ref=r.theta_ref,
        gamma_bound=r.gamma_bound,
    )
    run_figures(bad, tmp_path)  # type: ignore[arg-type]
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs and all((tmp_path / p).stat().st_size > 0 for p in pngs)
    assert np.isfinite(r.series["t"]).all()


# --- point sets ----------------------------------------------------------------------------------
def test_the_smolyak_size_is_counted_before_the_grid_is_built():
    """Hand counts: L = 2 gives 2n² + 2n + 1 points (the docstring of esorl._core.points.smolyak);
    1-D level L has 2^L + 1 nodes. A level whose grid is over 1e5 points is rejected unbuilt."""
    from esorl._config.experiment import smolyak_size

    assert [smolyak_size(n, 2) for n in (1, 2, 3, 4)] == [
        2 * n * n + 2 * n + 1 for n in (1, 2, 3, 4)
    ]
    assert [smolyak_size(1, L) for L in (1, 3, 10)] == [3, 9, 2**10 + 1]

    def new_nodes(e):  # nodes a 1-D level e + 1 adds to level e: 1, 2, 2, 4, 8, ...
        return 1 if e == 0 else 2 if e == 1 else 2 ** (e - 1)

    n2_l14 = sum(new_nodes(a) * new_nodes(b) for a in range(15) for b in range(15) if a + b <= 14)
    assert n2_l14 == 147457 and smolyak_size(2, 14) == n2_l14
    with pytest.raises(
        ConfigError,
        match="^"
        + re.escape(
            "[learning] grid.level (points in all): got 147457; expected a whole number in [1, 100000]"
        ),
    ):
        load_experiment(
            cfg_with(learning__grid={"kind": "smolyak", "box": [[-2, 2], [-2, 2]], "level": 14})
        )
    rejected(
        "[learning] grid.level: got 1000000000; expected a whole number in [0, 30]",
        learning__grid={"kind": "smolyak", "box": [[-2, 2], [-2, 2]], "level": 1_000_000_000},
    )


def test_check_does_not_crash_at_the_corners_of_the_gain_ranges():
    """λv1 = 1e6 (the upper bound) made ς0 underflow to 0 and eq. (47)'s λv2 bound divide by zero."""
    from esorl import check_experiment

    rows = check_experiment(load_experiment(cfg_with(learning__lambda_v1=1e6)))
    assert rows


def test_batch_rows_are_numbers_only():
    """The batch path (one value per member) applies the same rule: no string, no bool."""
    rule = O.RULES["learning.lambda_v2"]
    assert rule.check_rows("learning.lambda_v2", [1.0, 5.0]).tolist() == [1.0, 5.0]
    for bad in (["1", "5"], [True, 5.0]):
        with pytest.raises(ConfigError, match=re.escape("expected a number in [1e-06, 1e+06]")):
            rule.check_rows("learning.lambda_v2", bad)


def test_a_named_constant_over_1e300_is_rejected():
    cfg = cfg_with()
    cfg["constants"] = {"k": 1e305}
    with pytest.raises(
        ConfigError,
        match="^" + re.escape("[constants] k: got 1e+305; expected a number in [-1e+300, 1e+300]"),
    ):
        load_experiment(cfg)
