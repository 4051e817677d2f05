"""Bad TOML input gets a clear, typed error naming the table, the key and the value."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from esorl import ConfigError, ExpressionError, load_experiment

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

BASE = tomllib.loads((EXAMPLES / "example1.toml").read_text())


def load(**changes):
    cfg = copy.deepcopy(BASE)
    for path, value in changes.items():
        table, key = path.split("__")
        if value is None:
            cfg[table].pop(key)
        else:
            cfg[table][key] = value
    return load_experiment(cfg)


def test_the_shipped_example_is_valid(example1):
    assert example1.controller.learner.points.shape == (25, 2)
    assert example1.theta_ref.tolist() == [1.5, 2.0, 1.0]


def test_non_hurwitz_L_is_rejected():
    with pytest.raises(
        ConfigError,
        match=r"\[observer\] ESO\.L: got \[3\.0, -3\.0, 1\.0\]; "
        r"expected gains that make E Hurwitz",
    ):
        load(observer__L=[3, -3, 1])


@pytest.mark.parametrize("eps", [0, 1, 1.5, -0.02])
def test_eps_outside_the_unit_interval_is_rejected(eps):
    with pytest.raises(
        ConfigError, match=rf"\[observer\] eps: got {eps}; expected a number in \(0, 1\)"
    ):
        load(observer__eps=eps)


def test_wrong_length_vectors_are_rejected():
    with pytest.raises(
        ConfigError, match=r"\[observer\] L: got \[3, 3\]; expected a vector of length 3"
    ):
        load(observer__L=[3, 3])
    with pytest.raises(
        ConfigError, match=r"\[initial\] x: got \[1\.5\]; expected a vector of length 2"
    ):
        load(initial__x=[1.5])
    with pytest.raises(
        ConfigError, match=r"\[learning\] theta0: got \[0\.5, 0\.5\]; expected a vector of length 3"
    ):
        load(learning__theta0=[0.5, 0.5])
    with pytest.raises(
        ConfigError, match=r"\[initial\] xhat: got \[0, 0\]; expected a vector of length 3"
    ):
        load(initial__xhat=[0, 0])


def test_unknown_keys_and_tables_are_rejected_with_a_suggestion():
    with pytest.raises(
        ConfigError, match=r"\[learning\]: unknown key 'lambda_v3' \(did you mean 'lambda_v2'\?\)"
    ):
        load(learning__lambda_v3=1)
    cfg = copy.deepcopy(BASE)
    cfg["observr"] = {}
    with pytest.raises(ConfigError, match=r"unknown key 'observr' \(did you mean 'observer'\?\)"):
        load_experiment(cfg)


def test_expressions_with_unknown_symbols_or_python_are_rejected():
    with pytest.raises(
        ExpressionError, match=r"\[plant\] f: got 'x1 \+ y'; the symbol 'y' is not allowed"
    ):
        load(plant__f="x1 + y")
    with pytest.raises(
        ExpressionError, match=r"\[nominal\] g0: got .*'__import__.* is not allowed"
    ):
        load(nominal__g0="__import__('os').getcwd()")
    with pytest.raises(ExpressionError, match=r"\[nominal\] f0: .*the symbol 'z1' is not allowed"):
        load(nominal__f0="x1 + z1")  # the nominal model knows x only


def test_g0_that_vanishes_on_the_grid_is_rejected():
    with pytest.raises(
        ConfigError,
        match=r"^\[nominal\] g0: got 'g0\(x\) = 0 at the data point x = \[0\.0, ",
    ):
        load(nominal__g0="x1")


def test_a_grid_box_that_overflows_the_basis_is_refused_at_its_data_point():
    # x1² is inf at x1 = -1e300: the Bellman error there, and every update of eq. (15)-(17) with
    # it, would be NaN from the first step (the run used to spend its whole step budget at t = 0)
    with pytest.raises(
        ConfigError,
        match=r"^\[learning\] basis: got 'φ_1\(x\) = inf at the data point x = \[-1e\+300, -2\.0\]'; "
        r"expected finite values at every data point",
    ):
        load(learning__grid={"box": [[-1e300, 2], [-2, 2]], "points": 5})


def test_a_state_cost_undefined_at_a_data_point_is_refused():
    with pytest.raises(
        ConfigError, match=r"^\[cost\] Q: got 'Q\(x\) = inf at the data point x = \[-2\.0, 0\.0\]'"
    ):
        load(cost__Q="x1**2 + x2**2 + 1/x2")


def test_a_reference_fit_on_points_where_the_basis_overflows_is_refused(example1):
    import numpy as np

    from esorl._core.reference import weights_in_basis

    pts = np.array([[1e200, 0.0], [1.0, 1.0], [2.0, -1.0]])
    with pytest.raises(ConfigError, match=r"^reference: got 'φ\(x\) = \[inf, 0\.0, 0\.0\], "):
        weights_in_basis(np.eye(2), example1.controller.learner.basis, pts)


def test_missing_required_keys_and_tables_are_named():
    with pytest.raises(ConfigError, match=r"^\[plant\]: missing required key 'f'$"):
        load(plant__f=None)
    cfg = copy.deepcopy(BASE)
    del cfg["observer"]
    with pytest.raises(ConfigError, match=r"missing table \[observer\]"):
        load_experiment(cfg)


def test_Q_must_be_positive_definite():
    with pytest.raises(
        ConfigError, match=r"\[cost\] Cost\.Q: .*expected a positive-definite matrix"
    ):
        load(cost__Q=[[1, 2], [2, 1]])


def test_a_missing_or_invalid_file_is_reported(tmp_path):
    with pytest.raises(
        ConfigError, match=r"experiment file: got '.*nothere\.toml'; expected an existing"
    ):
        load_experiment(tmp_path / "nothere.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nn = 2")
    with pytest.raises(ConfigError, match=r"not valid TOML"):
        load_experiment(bad)


def test_solver_options_are_validated():
    with pytest.raises(
        ConfigError, match=r"\[simulation\] solver: got 'rk45'; expected one of tsit5"
    ):
        load(simulation__solver="rk45")
    with pytest.raises(
        ConfigError, match=r"\[simulation\] .*unexpected keyword argument 'toll'|unknown key 'toll'"
    ):
        load(simulation__toll=1)


def test_a_nested_table_names_the_key_once():
    """The innermost table labels the key (x̂(0) is checked inside [learning], but it is a key of
    [initial]); neither a table nor a name already holding it is repeated."""
    with pytest.raises(
        ConfigError, match=r"^\[initial\] xhat: got \[1, 2\]; expected a vector of length 3 "
    ):
        load(initial__xhat=[1, 2])
    with pytest.raises(ConfigError, match=r"^\[nominal\]: missing required key 'f0'$"):
        load(nominal__f0=None)
    with pytest.raises(ConfigError, match=r"^\[learning\]: missing required key 'grid'$"):
        load(learning__grid=None)


def test_context_labels():
    from esorl._base import validate as V

    with pytest.raises(ConfigError, match=r"^\[initial\] xhat: bad$"):
        with V.context("[learning]"), V.context("[initial]"):
            raise ConfigError("xhat: bad")
    with pytest.raises(ConfigError, match=r"^\[nominal\] g0: bad$"):
        with V.context("[nominal]"):
            raise ConfigError("nominal.g0: bad")
    with pytest.raises(ConfigError, match=r"^\[nominal\] nominals\.g0: bad$"):
        with V.context("[nominal]"):  # only the table's own name followed by a dot
            raise ConfigError("nominals.g0: bad")


def test_a_basis_family_in_the_file_is_the_explicit_list_with_math_names():
    """``basis = { kind = "polynomial", degrees = [2] }`` is Example 1's explicit basis: the same
    φ at any x, the same run start, names as math text; unknown keys and kinds are named."""
    import copy
    import tomllib

    from esorl._config.experiment import build

    cfg = tomllib.loads((EXAMPLES / "example1.toml").read_text())
    listed = build(copy.deepcopy(cfg))
    cfg["learning"]["basis"] = {"kind": "polynomial", "degrees": [2]}
    fam = build(copy.deepcopy(cfg))
    assert fam.controller.learner.basis.names == ("x_1^2", "x_1 x_2", "x_2^2")
    x = np.array([0.3, -0.7])
    np.testing.assert_array_equal(
        np.asarray(fam.controller.learner.basis.phi(x)),
        np.asarray(listed.controller.learner.basis.phi(x)),
    )
    cfg["learning"]["basis"] = {"kind": "polynomial", "degree": [2]}
    with pytest.raises(ConfigError, match=r"\[learning\] basis: unknown key 'degree'"):
        build(copy.deepcopy(cfg))
    cfg["learning"]["basis"] = {"kind": "chebyshev", "degrees": [2]}
    with pytest.raises(ConfigError, match=r'\[learning\] basis: got .*kind = "polynomial"'):
        build(copy.deepcopy(cfg))
