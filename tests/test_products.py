"""The products of esorl._base.products: ρ_i = 1 + γ μ_iᵀΓμ_i without an N×l×l array at l = 36.

References are NumPy einsums and a hand-written φ_x of the quadratic monomials, computed here.
"""

import jax
import jax.numpy as jnp
import numpy as np

from esorl import Basis, Cost, Learner, LearningGains, NominalModel
from esorl._base.products import DOTS, QUAD_DOT_FROM_L, SUMS

N8 = 8
PAIRS = [(i, i) for i in range(N8)] + [(i, j) for i in range(N8) for j in range(i + 1, N8)]
L36 = len(PAIRS)  # 36 = n(n+1)/2
COEF = np.array([1.0, 8, 28, 56, 70, 56, 28, 8])  # (s + 1)^8 without s^8: the chain's f0
G0 = 2.0


def old_quad(x, A):
    """The multiply-and-sum form used below QUAD_DOT_FROM_L (and before it existed, for all l)."""
    return jnp.sum(x[..., :, None] * A * x[..., None, :], axis=(-2, -1))


def spd(rng, l):
    M = rng.normal(size=(l, l))
    return M @ M.T / l + np.eye(l)


def test_the_quadratic_form_at_l_36_equals_numpy_batched_and_under_vmap():
    assert QUAD_DOT_FROM_L <= L36
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, L36))
    A = spd(rng, L36)
    ref = np.einsum("ni,ij,nj->n", X, A, X)
    for form in (SUMS, DOTS):
        under_vmap = jax.vmap(form.quad, in_axes=(0, None))(jnp.asarray(X), jnp.asarray(A))
        np.testing.assert_allclose(np.asarray(under_vmap), ref, rtol=1e-13)
    np.testing.assert_allclose(
        np.asarray(SUMS.quad(jnp.asarray(X), jnp.asarray(A))), ref, rtol=1e-13
    )
    # the old multiply-and-sum agrees to rounding (a different summation order, same arithmetic)
    old = np.asarray(old_quad(jnp.asarray(X), jnp.asarray(A)))
    np.testing.assert_allclose(old, ref, rtol=1e-13)
    # a non-symmetric A and a batch of matrices (one per row): xᵀAx, not xᵀAᵀx or a broadcast
    B = rng.normal(size=(200, L36, L36))
    got = np.asarray(SUMS.quad(jnp.asarray(X), jnp.asarray(B)))
    np.testing.assert_allclose(got, np.einsum("ni,nij,nj->n", X, B, X), rtol=1e-11, atol=1e-10)


def test_below_the_threshold_the_quadratic_form_keeps_its_bits():
    """Examples 1 and 2 (l = 3, 6) and every zoo plant (l <= 10) trace the same operations."""
    assert QUAD_DOT_FROM_L > 10
    rng = np.random.default_rng(1)
    for l in (3, 6, 10):
        X, A = jnp.asarray(rng.normal(size=(50, l))), jnp.asarray(spd(rng, l))
        new = jax.vmap(SUMS.quad, in_axes=(0, None))(X, A)
        old = jax.vmap(old_quad, in_axes=(0, None))(X, A)
        assert np.array_equal(np.asarray(new), np.asarray(old))


def chain8_learner(points):
    f0 = lambda x: -jnp.dot(jnp.asarray(COEF), x)  # noqa: E731
    nominal = NominalModel(N8, f0, lambda x: G0 + 0 * x[0], Mf=300.0, Mg=3.0, sat_eps=0.02)
    basis = Basis(lambda x: jnp.stack([x[i] * x[j] for i, j in PAIRS]), N8)
    return Learner(nominal, Cost(np.eye(N8), 1.0), basis, points, LearningGains())


def numpy_mu(X, theta_c):
    """μ_i = φ_x(x^i) [A x^i + B (f0 + g0 û0)] of the chain, φ_x of x_i x_j by hand."""
    mus = []
    for x in X:
        J = np.zeros((L36, N8))
        for k, (i, j) in enumerate(PAIRS):
            J[k, i] += x[j]
            J[k, j] += x[i]
        u0 = -0.5 * G0 * J[:, -1] @ theta_c  # R = 1
        xdot = np.append(x[1:], -COEF @ x + G0 * u0)
        mus.append(J @ xdot)
    return np.asarray(mus)


def test_the_grid_rho_at_l_36_equals_numpy_and_has_no_N_l_l_array():
    rng = np.random.default_rng(2)
    N = 64
    X = rng.uniform(-1, 1, size=(N, N8))
    lr = chain8_learner(X)
    theta_v, theta_c = rng.normal(size=L36), rng.normal(size=L36)
    Gamma = spd(rng, L36)
    gi = lr.grid_terms(jnp.asarray(theta_v), jnp.asarray(theta_c), jnp.asarray(Gamma))
    mu = numpy_mu(X, theta_c)
    np.testing.assert_allclose(np.asarray(gi.mu), mu, rtol=1e-12, atol=1e-12)
    rho = 1.0 + 0.5 * np.einsum("ni,ij,nj->n", mu, Gamma, mu)  # γ = 0.5 (LearningGains default)
    np.testing.assert_allclose(np.asarray(gi.rho), rho, rtol=1e-12)
    # the compiled ρ_i holds no N×l×l product (the multiply-and-sum wrote one out at l = 36)
    lr = lr.with_grid_cache()
    rho_fn = jax.jit(lambda g: lr.grid_terms(jnp.asarray(theta_v), jnp.asarray(theta_c), g).rho)
    hlo = rho_fn.lower(jnp.asarray(Gamma)).compile().as_text()
    assert f"f64[{N},{L36},{L36}]" not in hlo
    old_hlo = (
        jax.jit(jax.vmap(old_quad, in_axes=(0, None)))
        .lower(jnp.asarray(mu), jnp.asarray(Gamma))
        .as_text()
    )
    assert f"{N}x{L36}x{L36}" in old_hlo  # the check can fail: the old form has that shape
