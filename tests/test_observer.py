"""The ESO of eq. (eso): E Hurwitz iff the gains say so, pole placement, tracking of a known signal."""

import diffrax as dfx
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import esorl
from esorl import ESO, ConfigError, gains_from_poles, is_hurwitz, observer_matrix

gain = st.floats(min_value=-5, max_value=20, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(gain, gain, gain)
def test_E_is_hurwitz_iff_routh_hurwitz_says_so(l1, l2, l3):
    """det(sI - E) = s³ + l1 s² + l2 s + l3; Routh-Hurwitz: l1 > 0, l3 > 0, l1 l2 > l3."""
    routh = l1 > 0 and l3 > 0 and l1 * l2 > l3
    margin = min(abs(l1), abs(l3), abs(l1 * l2 - l3))
    if margin < 1e-6:
        return  # on the boundary: eigenvalues on the imaginary axis, numerically ambiguous
    assert is_hurwitz([l1, l2, l3]) == routh


def test_characteristic_polynomial_of_E_has_the_gains_as_coefficients():
    L = [4.0, 6.0, 4.0, 1.0]
    assert np.allclose(np.poly(observer_matrix(L)), [1.0, *L])


def test_all_poles_at_minus_one_give_the_papers_binomial_gains():
    assert np.allclose(gains_from_poles([-1, -1, -1]), [3, 3, 1])
    assert np.allclose(gains_from_poles([-1, -1, -1, -1]), [4, 6, 4, 1])
    eso = ESO.from_poles([-2, -3, -4], eps=0.1)
    assert np.allclose(np.sort(np.linalg.eigvals(observer_matrix(eso.L)).real), [-4, -3, -2])


def test_non_hurwitz_gains_are_rejected_with_the_eigenvalues():
    with pytest.raises(
        ConfigError, match=r"ESO\.L: got \[1\.0, -1\.0, 1\.0\]; expected gains that"
    ):
        ESO([1, -1, 1], 0.02)


@pytest.mark.parametrize("eps", [0.0, 1.0, -0.1, 2.0])
def test_eps_outside_zero_one_is_rejected(eps):
    with pytest.raises(ConfigError, match=r"ESO\.eps: got .*; expected a number in \(0, 1\)"):
        ESO([3, 3, 1], eps)


def test_wrong_number_of_saturation_bounds_is_rejected():
    with pytest.raises(ConfigError, match=r"ESO\.M: got \[2, 2\]; expected a vector of length 3"):
        ESO([3, 3, 1], 0.02, M=[2, 2])


def test_the_eso_alone_tracks_a_known_signal_and_its_derivatives():
    """y = sin t, f0 = 0, g0 = 1, u = 0: x̂ -> (sin t, cos t, -sin t) after the peaking, error O(ε)."""
    eps = 0.01
    eso = ESO([3, 3, 1], eps)

    def rhs(t, xh, args):
        return eso.derivative(xh, jnp.sin(t), 0.0, 1.0, 0.0)

    ts = jnp.linspace(0.0, 5.0, 501)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs),
        dfx.Tsit5(),
        0.0,
        5.0,
        None,
        jnp.zeros(3),
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-10),
        max_steps=100000,
    )
    t = np.asarray(ts)
    xh = np.asarray(sol.ys)
    after = t >= 0.5
    truth = np.stack([np.sin(t), np.cos(t), -np.sin(t)], axis=1)
    err = np.abs(xh - truth)[after].max(axis=0)
    # linear error analysis: steady error of x̂_i is O(ε^{n+2-i}) times |d³y/dt³| = O(1)
    assert err[0] < 1e-5 and err[1] < 1e-3 and err[2] < 0.05
    assert np.abs(xh[:, 2]).max() > 10  # and there was a peaking transient first


def test_eso_output_saturation_follows_eq_28():
    eso = ESO([3, 3, 1], 0.02, M=[2, 2, 2])
    out = np.asarray(eso.output(jnp.asarray([0.5, -10.0, 2.01])))
    assert out[0] == 0.5
    assert np.isclose(out[1], -2 * (1 + 0.02 / 2))
    nu = 2.01 / 2
    assert np.isclose(out[2], 2 * (nu + (nu - 1) / 0.02 - (nu**2 - 1) / 0.04))
    assert esorl.ESO([3, 3, 1], 0.5).order == 3
