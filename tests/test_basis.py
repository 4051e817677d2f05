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


# --- polynomial families (Basis.polynomial, [learning] basis = { kind = "polynomial", ... }) ---


def test_the_quadratic_family_of_two_states_is_example_1s_basis_in_its_order():
    b = Basis.polynomial(2)
    assert b.names == ("x_1^2", "x_1 x_2", "x_2^2")
    x = jnp.array([0.3, -0.7])
    np.testing.assert_allclose(np.asarray(b(x)), [0.3**2, 0.3 * -0.7, 0.7**2], rtol=1e-15)


def test_family_sizes_are_the_number_of_monomials_of_each_degree():
    """C(n + d - 1, d) monomials of degree d in n states: 21 + 126 for n = 6, degrees [2, 4]."""
    from math import comb

    assert Basis.polynomial(6, [2, 4]).size == comb(7, 2) + comb(9, 4) == 147
    assert Basis.polynomial(3, [2, 4, 6]).size == comb(4, 2) + comb(6, 4) + comb(8, 6)
    quartic = Basis.polynomial(2, [2, 4])
    assert quartic.names[3:] == ("x_1^4", "x_1^3 x_2", "x_1^2 x_2^2", "x_1 x_2^3", "x_2^4")


def test_a_family_restricted_to_states_or_even_exponents():
    assert Basis.polynomial(3, [2], states=[1, 3]).names == ("x_1^2", "x_1 x_3", "x_3^2")
    even = Basis.polynomial(2, [2, 4], even=True)
    assert even.names == ("x_1^2", "x_2^2", "x_1^4", "x_1^2 x_2^2", "x_2^4")
    x = jnp.array([1.5, -2.0])
    np.testing.assert_allclose(np.asarray(even(x)), [2.25, 4.0, 1.5**4, 9.0, 16.0], rtol=1e-15)
    # φ_x of x1^3 x2 by hand: [3 x1^2 x2, x1^3]
    J = np.asarray(Basis.polynomial(2, [4]).jacobian(x))
    np.testing.assert_allclose(J[1], [3 * 1.5**2 * -2.0, 1.5**3], rtol=1e-15)


def test_bad_families_are_named():
    with pytest.raises(ConfigError, match=r"basis.degrees: got 0; expected a whole number"):
        Basis.polynomial(2, [0])
    with pytest.raises(ConfigError, match=r"basis.degrees: got \[2, 2\]; expected distinct"):
        Basis.polynomial(2, [2, 2])
    with pytest.raises(ConfigError, match=r"basis.states: got 4; expected a whole number in"):
        Basis.polynomial(3, [2], states=[4])
    with pytest.raises(ConfigError, match=r"even = true needs even degrees"):
        Basis.polynomial(2, [3], even=True)
    with pytest.raises(ConfigError, match=r"basis \(its size l.*got 609; expected"):
        Basis.polynomial(6, [2, 4, 6])  # 21 + 126 + 462 > 500


def test_a_familys_written_out_jacobian_is_sympys_derivative_of_its_monomials():
    """The polynomial family's φ_x (esorl._core.basis.MonomialPhi, used by the TOML's
    ``basis = { kind = "polynomial", ... }``) against sympy's derivative of the same monomials
    as expressions (n = 4, degrees [1, 2, 4]: every exponent pattern up to x^4)."""
    import sympy as sp

    from esorl._core.basis import family

    n = 4
    exprs, _ = family({"kind": "polynomial", "degrees": [1, 2, 4]}, n)
    xs = sp.symbols(f"x1:{n + 1}")
    jac = sp.lambdify(xs, [[sp.diff(sp.sympify(e), s) for s in xs] for e in exprs])
    b = Basis.polynomial(n, [1, 2, 4])
    for x in np.random.default_rng(3).uniform(-2, 2, (5, n)):
        ref = np.asarray(jac(*x), dtype=float)
        assert np.asarray(b.jacobian(jnp.asarray(x))).shape == ref.shape
        np.testing.assert_allclose(np.asarray(b.jacobian(jnp.asarray(x))), ref, rtol=1e-14)
        vals = [float(sp.sympify(e).subs(dict(zip(xs, x, strict=True)))) for e in exprs]
        np.testing.assert_allclose(np.asarray(b(jnp.asarray(x))), vals, rtol=1e-14)
