"""Simulation-of-experience learning (eq. (7), (15)-(17), (30), (49)) against references outside the code."""

import jax.numpy as jnp
import numpy as np
import pytest

from esorl import Basis, ConfigError, Cost, Learner, LearningGains, NominalModel, grid

THETA_STAR = np.array([1.5, 2.0, 1.0])  # V* = 1.5 x1² + 2 x1 x2 + x2² (Section IV-A)


def f0(x):
    return -x[0] - 1.5 * x[1] + 0.5 * (x[0] + x[1]) * (jnp.cos(2 * x[0]) + 2) ** 2


def g0(x):
    return jnp.cos(2 * x[0]) + 2


NOMINAL = NominalModel(2, f0, g0, Mf=6.5, Mg=3.0, sat_eps=0.02)
COST = Cost([[2, 1], [1, 1]], 1.0)
BASIS = Basis(lambda x: jnp.array([x[0] ** 2, x[0] * x[1], x[1] ** 2]), 2)


def learner(points):
    return Learner(NOMINAL, COST, BASIS, points, LearningGains(), law="paper")  # eq. (15)-(17)


def test_the_bellman_error_of_the_analytic_V_star_is_zero_on_the_grid():
    lr = learner(grid([[-2, 2], [-2, 2]], 5))
    th = jnp.asarray(THETA_STAR)
    terms = lr.grid_terms(th, th, 100 * jnp.eye(3))
    assert np.abs(np.asarray(terms.delta)).max() < 1e-12
    assert float(lr.grid_bellman_rms(th, th)) < 1e-12
    rng = np.random.default_rng(1)
    for x in rng.uniform(-2, 2, size=(50, 2)):
        assert abs(float(lr.bellman_error(jnp.asarray(x), th, th))) < 1e-12


def test_the_actor_at_the_ideal_weights_is_the_analytic_optimal_policy():
    lr = learner(grid([[-2, 2], [-2, 2]], 3))
    for x in np.random.default_rng(2).uniform(-2, 2, size=(20, 2)):
        u_star = -(np.cos(2 * x[0]) + 2) * (x[0] + x[1])  # u0* of Section IV-A
        assert np.isclose(float(lr.policy(jnp.asarray(x), jnp.asarray(THETA_STAR))), u_star)


def numpy_laws(xbar, tv, tc, G, pts, k):
    """Eq. (15)-(17) transcribed by hand from the paper for this Example-1 learner."""

    def pieces(x):
        x1, x2 = x
        phix = np.array([[2 * x1, 0], [x2, x1], [0, 2 * x2]])
        g = np.cos(2 * x1) + 2
        fnom = -x1 - 1.5 * x2 + 0.5 * (x1 + x2) * g**2
        u0 = -0.5 * g * phix[:, 1] @ tc
        F = np.array([x2, fnom + g * u0])
        mu = phix @ F
        delta = tv @ mu + x @ np.array([[2, 1], [1, 1]]) @ x + u0**2
        rho = 1 + k["gamma"] * mu @ G @ mu
        Gm = g**2 * np.outer(phix[:, 1], phix[:, 1])
        return mu, delta, rho, Gm

    mu, d, rho, Gt = pieces(xbar)
    N = len(pts)
    grid_terms = [pieces(p) for p in pts]
    dv = -k["lambda_v1"] * G @ mu / rho * d - k["lambda_v2"] / N * G @ sum(
        m / r * di for m, di, r, _ in grid_terms
    )
    dG = k["beta"] * G - k["lambda_v1"] * G @ np.outer(mu, mu) @ G / rho**2
    dc = (
        -k["lambda_c1"] * (tc - tv)
        - k["lambda_c2"] * tc
        + k["lambda_v1"] * Gt.T @ tc * (mu @ tv) / (4 * rho)
        + sum(k["lambda_v2"] * Gi.T @ tc * (m @ tv) / (4 * N * r) for m, _, r, Gi in grid_terms)
    )
    return dv, dG, dc


@pytest.mark.parametrize("dots", [False, True], ids=["multiply-sum", "dots"])
@pytest.mark.parametrize("grid_cache", [False, True], ids=["grid-computed", "grid-cached"])
def test_the_update_laws_match_a_hand_transcription_of_eq_15_to_17(grid_cache, dots):
    pts = grid([[-2, 2], [-2, 2]], 3)
    lr = learner(pts)
    if grid_cache:  # what a solve uses: the data points' φ_x, f0, g0, Q computed once
        lr = lr.with_grid_cache()
        assert lr.grid_cache is not None and lr.grid_cache.a.shape == (9, 3)
    k = {
        n: float(getattr(lr.gains, n))
        for n in ("lambda_v1", "lambda_v2", "lambda_c1", "lambda_c2", "gamma", "beta")
    }
    rng = np.random.default_rng(3)
    xbar, tv, tc = rng.uniform(-1.5, 1.5, 2), rng.uniform(0, 2, 3), rng.uniform(0, 2, 3)
    A = rng.normal(size=(3, 3))
    G = 50 * np.eye(3) + A @ A.T
    lr = lr.with_dots(dots)  # the two forms of the small products (one trajectory / batches)
    assert lr.products.dots is dots and lr.cost.products.dots is dots
    got = lr.derivative(jnp.asarray(xbar), jnp.asarray(tv), jnp.asarray(tc), jnp.asarray(G), True)
    want = numpy_laws(xbar, tv, tc, G, pts, k)
    for a, b in zip(got, want, strict=True):
        assert np.allclose(np.asarray(a), b, rtol=1e-12, atol=1e-10)


def test_the_gain_law_switches_off_above_the_bound_eq_16():
    lr = learner(grid([[-2, 2], [-2, 2]], 3))
    th = jnp.full(3, 0.5)
    _, dG, _ = lr.derivative(jnp.ones(2), th, th, 2500.0 * jnp.eye(3))  # ‖Γ‖ > ς1 = 2000
    assert np.all(np.asarray(dG) == 0)
    _, dG, _ = lr.derivative(jnp.ones(2), th, th, 100.0 * jnp.eye(3))
    assert np.abs(np.asarray(dG)).max() > 0


def test_the_2x2_grid_violates_A4_and_the_3x3_grid_satisfies_it():
    """On the 2x2 corner grid μ(-x) = μ(x) (f0, u0 odd, g0 even, φ quadratic): 4 points give only
    2 distinct μ_i, so Σ μ_i μ_iᵀ/ρ_i has rank 2 < l = 3 and λmin = 0 (Fig. 8, lower panel)."""
    th = jnp.full(3, 0.5)
    Gamma = 100 * jnp.eye(3)
    a4_2 = float(learner(grid([[-2, 2], [-2, 2]], 2)).a4(th, Gamma))
    a4_3 = float(learner(grid([[-2, 2], [-2, 2]], 3)).a4(th, Gamma))
    assert abs(a4_2) < 1e-12
    assert a4_3 > 1e-5


def test_g0_that_vanishes_on_the_grid_is_rejected():
    nominal = NominalModel(2, f0, lambda x: jnp.cos(x[0]), sat_eps=0.02)
    with pytest.raises(ConfigError, match=r"nominal\.g0: got 'g0\(x\) = .* at the data point"):
        Learner(nominal, COST, BASIS, grid([[-2, 2], [-2, 2]], 5), LearningGains())


def test_negative_gains_are_rejected_by_name():
    # the admissible range comes from esorl._base.options (GAIN_KEYS' rules)
    with pytest.raises(ConfigError, match=r"lambda_v2: got -1; expected a number (> 0|in \[)"):
        LearningGains(lambda_v2=-1)


def test_the_product_form_is_a_field_of_the_traced_modules(example1):
    """No global switch: the batched solve traces its loop with the learner's and the cost's
    products as XLA dots, the single solve with multiply-and-sum (a static choice: plain jax.jit
    takes the loop as an argument)."""
    import jax

    from esorl._loops import simulate as S

    lr = example1.controller.learner
    assert lr.products.dots is False and lr.cost.products.dots is False
    on = lr.with_dots()
    assert on.products.dots and on.cost.products.dots and not lr.products.dots
    assert on.with_dots(True) is on and not on.with_dots(False).cost.products.dots
    loop = S.ClosedLoop(example1.plant, example1.controller)
    y0 = S.initial_loop_state(
        example1.plant, example1.controller, example1.x0, example1.z0, example1.state0
    )
    ts = jnp.linspace(0.0, 0.1, 3)
    opts = example1.options

    def dots_in_trace(batched: bool) -> int:
        lowered = jax.jit(S.solve, static_argnums=(4, 5, 6)).lower(
            loop, y0, ts, jnp.asarray(0.1), opts, 100, batched
        )
        return lowered.as_text().count("dot_general")

    assert dots_in_trace(True) > dots_in_trace(False) + 10


@pytest.mark.parametrize("on", ["static", "traced"])
def test_rho_from_the_frozen_gammas_three_numbers_per_point_is_1_plus_gamma_mu_gamma_mu(on):
    """Once Γ is frozen (eq. (16)), ρ_i = 1 + γ μ_iᵀΓμ_i at the data points comes from
    a_iᵀΓa_i, a_iᵀΓb_i, b_iᵀΓb_i kept for that Γ (μ_i = a_i + c_i b_i); the value is the
    quadratic form computed here with NumPy from the learner's own μ_i, whether the flag is a
    constant or traced (then ``jax.lax.cond`` picks the form; off: the direct one)."""
    import jax

    lr = learner(grid([[-2, 2], [-2, 2]], 5)).with_grid_cache()
    rng = np.random.default_rng(5)
    tc = jnp.asarray(rng.uniform(0, 2, 3))
    A = rng.normal(size=(3, 3))
    G = jnp.asarray(50 * np.eye(3) + 20 * A @ A.T)
    zero = jnp.zeros(3)
    direct = lr.grid_terms(zero, tc, G)
    mu = np.asarray(direct.mu)
    want = 1 + float(lr.gains.gamma) * np.einsum("ni,ij,nj->n", mu, np.asarray(G), mu)
    if on == "static":
        got = lr.with_frozen_gamma(G).grid_terms(zero, tc, G)
        np.testing.assert_allclose(np.asarray(got.rho), want, rtol=1e-13)
        np.testing.assert_array_equal(np.asarray(got.mu), mu)  # only ρ takes the other road
        return
    rho = jax.jit(lambda f: lr.with_frozen_gamma(G, f).grid_terms(zero, tc, G).rho)
    np.testing.assert_allclose(np.asarray(rho(jnp.asarray(True))), want, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(rho(jnp.asarray(False))), want, rtol=1e-13)
