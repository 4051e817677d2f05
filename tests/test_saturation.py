"""s(ν) has the properties stated in Section III-A (checked with Hypothesis)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from esorl import s, saturate

nus = st.floats(min_value=-50, max_value=50, allow_nan=False)
epss = st.floats(min_value=1e-3, max_value=0.99)


@settings(max_examples=300, deadline=None)
@given(nus, epss)
def test_s_is_odd_and_close_to_sat(nu, eps):
    v = float(s(nu, eps))
    assert v == -float(s(-nu, eps))
    assert abs(v - np.clip(nu, -1, 1)) <= eps / 2 + 1e-12


@settings(max_examples=300, deadline=None)
@given(nus, nus, epss)
def test_s_is_nondecreasing(a, b, eps):
    lo, hi = min(a, b), max(a, b)
    assert float(s(lo, eps)) <= float(s(hi, eps)) + 1e-15


@settings(max_examples=300, deadline=None)
@given(nus, epss)
def test_s_derivative_between_zero_and_one(nu, eps):
    d = float(jax.grad(lambda v: s(v, eps))(jnp.asarray(nu)))
    assert -1e-12 <= d <= 1 + 1e-12


def test_s_is_continuously_differentiable_at_the_joins():
    eps = 0.1
    ds = jax.vmap(jax.grad(lambda v: s(v, eps)))
    for join in (1.0, 1.0 + eps):
        left, right = ds(jnp.asarray([join - 1e-9, join + 1e-9]))
        assert abs(float(left) - float(right)) < 1e-6
    # the three pieces of the paper's definition, evaluated by hand
    assert float(s(0.5, eps)) == 0.5
    nu = 1.05
    assert np.isclose(float(s(nu, eps)), nu + (nu - 1) / eps - (nu**2 - 1) / (2 * eps))
    assert np.isclose(float(s(3.0, eps)), 1 + eps / 2)


def test_saturate_is_identity_inside_the_bound_and_bounded_outside():
    M = jnp.asarray([2.0, 2.0, jnp.inf])
    v = jnp.asarray([1.9, 300.0, 1e9])
    out = np.asarray(saturate(v, M, 0.02))
    assert out[0] == 1.9
    assert np.isclose(out[1], 2.0 * (1 + 0.01))
    assert out[2] == 1e9  # an infinite bound passes the value through
