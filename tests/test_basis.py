"""φ_x by automatic differentiation equals the hand derivative; the data grid of Remark 8."""

import jax.numpy as jnp
import numpy as np
import pytest

from esorl import Basis, ConfigError, grid


def seven_term(x):
    x1, x2 = x
    return jnp.array([x1**2, x1**3, x2**2, x2**3, x1 * x2, x1 * x2**2, x1**2 * x2])


def seven_term_jacobian_by_hand(x1, x2):
    return np.array(
        [
            [2 * x1, 0],
            [3 * x1**2, 0],
            [0, 2 * x2],
            [0, 3 * x2**2],
            [x2, x1],
            [x2**2, 2 * x1 * x2],
            [2 * x1 * x2, x1**2],
        ]
    )


def test_autodiff_phi_x_equals_the_hand_derivative():
    basis = Basis(seven_term, 2)
    rng = np.random.default_rng(0)
    for x in rng.uniform(-2, 2, size=(20, 2)):
        auto = np.asarray(basis.jacobian(jnp.asarray(x)))
        assert np.allclose(auto, seven_term_jacobian_by_hand(*x), rtol=1e-13, atol=1e-13)


def test_grid_is_an_a_by_a_grid_over_the_box():
    pts = grid([[-2, 2], [-2, 2]], 5)
    assert pts.shape == (25, 2)
    assert set(np.unique(pts[:, 0])) == {-2.0, -1.0, 0.0, 1.0, 2.0}
    assert grid([[-1, 1], [-1, 1], [-5, 5]], 5).shape == (125, 3)
    assert grid([[-2, 2], [-2, 2]], 2).tolist() == [[-2, -2], [-2, 2], [2, -2], [2, 2]]


def test_bad_grid_and_basis_inputs_are_named():
    with pytest.raises(ConfigError, match=r"grid\.box: got .*expected finite intervals"):
        grid([[2, -2], [-2, 2]], 5)
    with pytest.raises(ConfigError, match=r"grid\.points: got 0; expected a whole number >= 1"):
        grid([[-2, 2], [-2, 2]], 0)
    with pytest.raises(
        ConfigError, match=r"Basis\.phi: got 'output of shape \(\)'; expected a vector"
    ):
        Basis(lambda x: x[0] ** 2, 2)
