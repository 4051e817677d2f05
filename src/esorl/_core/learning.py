"""Simulation-of-experience actor-critic learning (Section III-A).

Bellman errors δ_t (eq. 7) and δ_i (eq. 49), the least-squares critic law with gain Γ (eq. 15-16),
the actor law (eq. 17) and the A4 monitor (eq. 30).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.options import GAIN_KEYS, check
from esorl._base.products import DOTS, SUMS, Products, is_products
from esorl._base.runtime import loops_compiled_whole
from esorl._core.basis import Basis
from esorl._core.plant import Cost, NominalModel


class LearningGains(eqx.Module):
    """Adaptation gains of eq. (15)-(17).

    Parameters
    ----------
    lambda_v1, lambda_v2 : float
        Critic gains λ_v1 (trajectory term) and λ_v2 (data-grid term), > 0.
    lambda_c1, lambda_c2 : float
        Actor gains λ_c1 (pull towards Θ_v) and λ_c2 (leakage), > 0.
    gamma : float
        Normalisation gain γ of ρ = 1 + γ μᵀΓμ, > 0.
    beta : float
        Forgetting factor β of eq. (16), > 0.
    gamma_bound : float
        ς1, the bound on ‖Γ‖ in the indicator of eq. (16), > 0.
    """

    lambda_v1: Array
    lambda_v2: Array
    lambda_c1: Array
    lambda_c2: Array
    gamma: Array
    beta: Array
    gamma_bound: Array

    def __init__(
        self,
        lambda_v1: float = 1.0,
        lambda_v2: float = 5.0,
        lambda_c1: float = 100.0,
        lambda_c2: float = 0.1,
        gamma: float = 0.5,
        beta: float = 100.0,
        gamma_bound: float = 2000.0,
    ):
        given = (lambda_v1, lambda_v2, lambda_c1, lambda_c2, gamma, beta, gamma_bound)
        for key, value in zip(GAIN_KEYS, given, strict=True):  # the rules of esorl._base.options
            setattr(self, key, jnp.asarray(check(f"learning.{key}", value)))


class PointTerms(NamedTuple):
    """Quantities of the learning laws at one point x (trajectory point x̄ or grid point x^i)."""

    mu: Array  # μ = φ_x(x) [A x + B (f0 + g0 û0)]
    delta: Array  # Bellman error δ (eq. 7)
    rho: Array  # ρ = 1 + γ μᵀ Γ μ
    g_theta: Array  # Gᵀ Θ_c with G = φ_x B g0 R⁻¹ g0 Bᵀ φ_xᵀ
    u0: Array  # û0(x, Θ_c) (eq. 26)


class PiParts(NamedTuple):
    """The terms of eq. (15) at the actor for the law ``"pi"`` (trajectory point x̄, data points)."""

    t: PointTerms
    gi: PointTerms
    phi_t: Array  # φ(x̄)
    phi_i: Array  # φ(x^i), shape (N, l)


class PointData(NamedTuple):
    """The parts of eq. (7) and (15)-(17) that depend on the point x only (not on Θ, Γ).

    μ is affine in û0: μ = φ_x (A x + B f0) + φ_x B g0 û0 = ``a + b g0 û0``. On the fixed data grid
    these are constants, computed once per solve (:meth:`Learner.with_grid_cache`).
    """

    a: Array  # φ_x(x) [A x + B f0(x)]
    b: Array  # φ_x(x) B (last column of φ_x)
    g0: Array  # g0(x)
    q: Array  # Q(x)


#: From this basis size l on, the grid's products are traced as XLA dots even for one trajectory
#: (see esorl._base.products), unless XLA compiles the solver's loops whole
#: (:func:`esorl._base.runtime.loops_compiled_whole`, esorl's default), where multiply-and-sum wins.
#: Without it, best of 15, one trajectory: Example 2 (l = 6, N = 125) 126 ms with
#: multiply-and-sum, 45 ms with dots; Example 1 (l = 3) 5x5 17-20 / 20-21 ms, 9x9 28 / 25 ms.
#: With it: Example 2 23 / 26-32 ms, Example 1 with 7 basis functions 8.6 / 26 µs per step.
GRID_DOTS_FROM_L = 5

#: The learning laws: the paper's eq. (15)-(17), or policy iteration (Learner.pi_derivative).
LAWS = ("paper", "pi")
#: The discounts α the law ``"pi"`` chooses from (:meth:`Learner.pi_discount`).
PI_DISCOUNTS = (0.0, 0.25, 1.0, 4.0, 16.0, 64.0)
#: ℓ0, the margin of the discounted Lyapunov test of the law ``"pi"`` (:meth:`Learner.pi_gate`).
PI_LYAPUNOV_MARGIN = 0.5


@eqx.filter_jit
def _on_points(
    nominal: NominalModel, cost: Cost, basis: Basis, pts: Array
) -> tuple[Array, Array, Array, Array, Array]:
    """φ, φ_x, f0, g0 and Q at every point, compiled as one program (eagerly it is tens of small
    compiles): what the Bellman error of eq. (7) reads at the data points x^i."""

    def one(x: Array) -> tuple[Array, Array, Array, Array, Array]:
        return basis.phi(x), basis.jacobian(x), nominal.f0(x), nominal.g0(x), cost.Q(x)

    return jax.vmap(one)(pts)


def check_point_values(
    nominal: NominalModel, cost: Cost, basis: Basis, pts: np.ndarray
) -> np.ndarray:
    """Raise a ConfigError where φ, φ_x, f0 or g0 (saturated, Remark 1) or Q is not finite at a
    data point; return g0 at the points.

    A non-finite value at one point makes the Bellman error δ there, and with it every update of
    eq. (15)-(17), NaN from the first step on: the run could only fail, later and less clearly.
    """
    phi, phix, f0, g0, q = (
        np.asarray(v).reshape(len(pts), -1)
        for v in _on_points(nominal, cost, basis, jnp.asarray(pts))
    )
    n = nominal.n
    parts = (
        ("learning.basis", phi, lambda j: f"φ_{j + 1}(x)"),
        ("learning.basis", phix, lambda j: f"∂φ_{j // n + 1}/∂x_{j % n + 1}"),
        ("nominal.f0", f0, lambda j: "f0(x)"),
        ("nominal.g0", g0, lambda j: "g0(x)"),
        ("cost.Q", q, lambda j: "Q(x)"),
    )
    for key, vals, label in parts:
        bad = ~np.isfinite(vals)
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            j = int(np.argmax(bad[i]))
            with V.context(f"[{key.split('.')[0]}]"):  # the table that holds the key
                raise V.fail(
                    key,
                    f"{label(j)} = {vals[i, j]} at the data point x = {pts[i].tolist()}",
                    "finite values at every data point x^i of eq. (49), where the Bellman error "
                    "is extrapolated (a smaller learning.grid box, or an expression defined there)",
                )
    return g0[:, 0]


def gamma_norm(Gamma: Array) -> Array:
    """‖Γ‖, the spectral norm (largest eigenvalue of the symmetric gain Γ)."""
    return jnp.linalg.eigvalsh(0.5 * (Gamma + Gamma.T))[-1]


class Learner(eqx.Module):
    """The actor-critic of eq. (25)-(26) with the update laws (15)-(17) on a data grid.

    Parameters
    ----------
    nominal : NominalModel
        Known f0, g0 used to extrapolate the Bellman error (simulation of experience).
    cost : Cost
        Q(x) and R.
    basis : Basis
        φ(x), l functions.
    points : array, shape (N, n)
        The data points x^i of eq. (49).
    gains : LearningGains
        λ_v1, λ_v2, λ_c1, λ_c2, γ, β, ς1.
    law : str
        ``"paper"``: the critic and actor laws (15)-(17); ``"pi"``: least-squares policy iteration
        in continuous time (:meth:`pi_derivative`).
    pi_rate : float
        k of the ``"pi"`` actor law dΘ_c/dt = -k (Θ_c - Θ_v*).
    pi_discount_rate : float
        κ of the ``"pi"`` discount law dα/dt = -κ s α (:meth:`discount_derivative`), < k so that
        the actor tracks the discounted problem while α falls.

    Attributes
    ----------
    products : Products
        How the small products are traced: ``SUMS`` (default) multiply-and-sum, fastest for one
        trajectory; ``DOTS`` XLA dots, fastest under ``vmap`` (:meth:`with_dots`, which a
        batched solve uses; see :mod:`esorl._base.products`). Same arithmetic up to rounding.
    weights : array, shape (N,), or None
        Weights w_i >= 0 of the data points in the sums of eq. (15)-(17), (30) and (49):
        ``None`` (the paper) weighs each point 1/N; given weights (a history stack that is not
        yet full: 1 for a stored point, 0 for an empty slot; :mod:`esorl._loops.segmented`)
        replace 1/N by w_i / Σ w (:meth:`with_weights`; the same law when all w_i are equal).
    """

    nominal: NominalModel
    cost: Cost
    basis: Basis
    points: Array
    gains: LearningGains
    grid_cache: PointData | None
    products: Products
    weights: Array | None
    law: str = eqx.field(static=True)
    pi_rate: Array
    pi_discount_rate: Array

    def __init__(
        self,
        nominal: NominalModel,
        cost: Cost,
        basis: Basis,
        points: Array | np.ndarray,
        gains: LearningGains,
        law: str = "paper",
        pi_rate: float = 5.0,
        pi_discount_rate: float = 2.5,
    ):
        if basis.n != nominal.n:
            raise V.fail("Basis.n", basis.n, f"the nominal model's n = {nominal.n}")
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != nominal.n or pts.shape[0] < 1:
            raise V.fail("points", pts.shape, f"an (N, {nominal.n}) array of data points")
        g0 = check_point_values(nominal, cost, basis, pts)
        scale = max(float(np.abs(g0).max()), 1e-300)
        small = np.abs(g0) <= 1e-9 * scale
        if small.any() or (g0.min() < 0 < g0.max()):
            i = int(np.argmin(np.abs(g0)))
            raise V.fail(
                "nominal.g0",
                f"g0(x) = {g0[i]:.3g} at the data point x = {pts[i].tolist()}",
                "g0(x) != 0 with one sign over the data grid (Section II: g0 != 0)",
            )
        self.nominal = nominal
        self.cost = cost
        self.basis = basis
        self.points = jnp.asarray(pts)
        self.gains = gains
        self.grid_cache = None
        self.products = SUMS
        self.weights = None
        if law not in LAWS:
            raise V.fail("law", law, " or ".join(repr(k) for k in LAWS))
        self.law = law
        self.pi_rate = jnp.asarray(check("learning.pi_rate", pi_rate))
        self.pi_discount_rate = jnp.asarray(V.positive("pi_discount_rate", pi_discount_rate))

    @property
    def size(self) -> int:
        """Number of basis functions l."""
        return self.basis.size

    # --- eq. (26) and the pieces of eq. (7) --------------------------------------------------
    def policy(self, x: Array, theta_c: Array) -> Array:
        """Actor û0(x, Θ_c) = -½ R⁻¹ g0(x) Bᵀ φ_xᵀ(x) Θ_c (eq. 26)."""
        b = self.basis.jacobian(x)[:, -1]
        return -0.5 / self.cost.R * self.nominal.g0(x) * self.products.dot(b, theta_c)

    def point_data(self, x: Array) -> PointData:
        """φ_x(x) [A x + B f0(x)], φ_x(x) B, g0(x) and Q(x) at one point."""
        phix = self.basis.jacobian(x)
        return PointData(
            self.products.matvec(phix, self.nominal.drift(x, jnp.zeros(()))),
            phix[:, -1],
            self.nominal.g0(x),
            self.cost.Q(x),
        )

    def terms_at(self, d: PointData, theta_v: Array, theta_c: Array, Gamma: Array) -> PointTerms:
        """μ, δ, ρ, Gᵀ Θ_c and û0 from a point's :class:`PointData` (eq. 7, 15-17, 26)."""
        s = self.products.dot(d.b, theta_c)
        u0 = -0.5 / self.cost.R * d.g0 * s
        mu = d.a + (d.g0 * u0) * d.b
        delta = self.products.dot(theta_v, mu) + d.q + self.cost.R * u0 * u0
        rho = 1.0 + self.gains.gamma * self.products.quad(mu, Gamma)
        g_theta = (d.g0 * d.g0 / self.cost.R) * s * d.b
        return PointTerms(mu, delta, rho, g_theta, u0)

    def terms(self, x: Array, theta_v: Array, theta_c: Array, Gamma: Array) -> PointTerms:
        """μ, δ, ρ, Gᵀ Θ_c and û0 at one point (eq. 7, 15-17)."""
        return self.terms_at(self.point_data(x), theta_v, theta_c, Gamma)

    def grid_data(self) -> PointData:
        """:class:`PointData` at every data point x^i (the cache if set, else computed)."""
        if self.grid_cache is not None:
            return self.grid_cache
        return jax.vmap(self.point_data)(self.points)

    def with_grid_cache(self) -> Learner:
        """This learner with the grid's :class:`PointData` computed once and stored.

        The data points do not move, so inside a solve the grid terms of eq. (15)-(17) reduce to a
        few products with these constants instead of a Jacobian of φ per point and evaluation.
        """
        return eqx.tree_at(
            lambda m: m.grid_cache, self, self.grid_data(), is_leaf=lambda v: v is None
        )

    def with_dots(self, on: bool = True) -> Learner:
        """This learner (and its cost) with the small products traced as XLA dots (``on``) or as
        multiply-and-sum (see :attr:`products` and :mod:`esorl._base.products`)."""
        if self.products.dots == on and self.cost.products.dots == on:
            return self
        form = DOTS if on else SUMS
        return eqx.tree_at(
            lambda m: (m.products, m.cost.products), self, (form, form), is_leaf=is_products
        )

    def with_weights(self, weights: Array | np.ndarray | None) -> Learner:
        """This learner with the data points weighted by ``weights`` (shape (N,), >= 0, not all
        zero) in the sums of eq. (15)-(17), A4 and the grid Bellman RMS (see :attr:`weights`);
        ``None``: the paper's 1/N."""
        w = None if weights is None else jnp.asarray(weights, dtype=float)
        if w is not None and w.shape != (self.points.shape[0],):
            N = self.points.shape[0]
            raise V.fail("weights", w.shape, f"one weight per data point, shape ({N},)")
        return eqx.tree_at(lambda m: m.weights, self, w, is_leaf=lambda v: v is None)

    def point_weights(self) -> Array:
        """ω_i, the weight of each data point in the sums of eq. (15)-(17): 1/N (the paper) or
        w_i / Σ w (:attr:`weights`). Sums to 1."""
        N = self.points.shape[0]
        if self.weights is None:
            return jnp.full((N,), 1.0 / N)
        return self.weights / jnp.maximum(jnp.sum(self.weights), 1e-300)

    def _point_r2(self) -> Array:
        """‖x^i‖² at the data points, 0 at the zero-weight ones (which the discount law of the
        law ``"pi"`` then skips, as it skips the origin)."""
        r2 = jnp.sum(self.points**2, axis=1)
        return r2 if self.weights is None else jnp.where(self.weights > 0, r2, 0.0)

    def bellman_error(self, x: Array, theta_v: Array, theta_c: Array) -> Array:
        """δ(x, Θ_v, Θ_c) of eq. (7)."""
        return self.terms(x, theta_v, theta_c, jnp.zeros((self.size, self.size))).delta

    def grid_terms(self, theta_v: Array, theta_c: Array, Gamma: Array) -> PointTerms:
        """:meth:`terms` at every data point x^i (batched with ``jax.vmap``)."""
        grid_dots = self.size >= GRID_DOTS_FROM_L and not loops_compiled_whole()
        lr = self.with_dots() if grid_dots else self
        return jax.vmap(lr.terms_at, in_axes=(0, None, None, None))(
            lr.grid_data(), theta_v, theta_c, Gamma
        )

    # --- update laws ---------------------------------------------------------------------------
    def gamma_law(self, t: PointTerms, Gamma: Array, gamma_active: Array | bool | None) -> Array:
        """dΓ/dt of eq. (16) at the trajectory point's terms ``t``: forgetting β Γ minus the
        normalised rank-one update, switched off by the indicator 1{‖Γ‖ <= ς1} (``None``:
        evaluated from Γ literally)."""
        k = self.gains
        Gm = self.products.matvec(Gamma, t.mu)
        d_gamma = k.beta * Gamma - k.lambda_v1 * jnp.outer(Gm, Gm) / t.rho**2
        if gamma_active is None:
            gamma_active = gamma_norm(Gamma) <= k.gamma_bound
        return jnp.where(gamma_active, d_gamma, 0.0)

    def derivative(
        self,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None = None,
        alpha: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` of eq. (15), (16) and (17) at the ESO output x̄.

        Parameters
        ----------
        gamma_active : bool or array, optional
            The indicator 1{‖Γ‖ <= ς1} of eq. (16). ``None`` evaluates it from Γ literally; the
            closed-loop simulation passes it explicitly to treat the switch as an event.
        alpha : array, optional
            The discount state of the law ``"pi"`` (:meth:`pi_derivative`); unused by eq. 15-17.
        """
        if self.law == "pi":
            return self.pi_derivative(xbar, theta_v, theta_c, Gamma, gamma_active, alpha)
        k = self.gains
        N = self.points.shape[0]
        t = self.terms(xbar, theta_v, theta_c, Gamma)
        gi = self.grid_terms(theta_v, theta_c, Gamma)
        # w: N ω_i (a weighted point set, :attr:`weights`); the paper's 1/N without weights
        w = None if self.weights is None else N * self.point_weights()
        ratio = gi.delta / gi.rho if w is None else w * gi.delta / gi.rho
        grid_sum = jnp.sum(gi.mu * ratio[:, None], axis=0)
        d_theta_v = self.products.matvec(
            Gamma, -k.lambda_v1 * t.mu * (t.delta / t.rho) - (k.lambda_v2 / N) * grid_sum
        )
        d_gamma = self.gamma_law(t, Gamma, gamma_active)
        grid_v = self.products.dot(gi.mu, theta_v)
        ratio_v = grid_v / gi.rho if w is None else w * grid_v / gi.rho
        actor_grid = jnp.sum(gi.g_theta * ratio_v[:, None], axis=0)
        d_theta_c = (
            -k.lambda_c1 * (theta_c - theta_v)
            - k.lambda_c2 * theta_c
            + k.lambda_v1 / (4.0 * t.rho) * t.g_theta * self.products.dot(t.mu, theta_v)
            + k.lambda_v2 / (4.0 * N) * actor_grid
        )
        return d_theta_v, d_gamma, d_theta_c

    # --- law "pi": policy iteration in continuous time -----------------------------------
    def _pi_parts(self, xbar: Array, theta_c: Array, Gamma: Array) -> PiParts:
        """The terms of eq. (15) at the actor Θ_c (trajectory point and data points) and φ."""
        zero = jnp.zeros(self.size)
        return PiParts(
            self.terms(xbar, zero, theta_c, Gamma),
            self.grid_terms(zero, theta_c, Gamma),
            self.basis.phi(xbar),
            jax.vmap(self.basis.phi)(self.points),
        )

    def _pi_solve(self, p: PiParts, theta_c: Array, alpha: Array) -> Array:
        k = self.gains
        l, N = self.size, self.points.shape[0]
        t, gi = p.t, p.gi
        m_t = t.mu - alpha * p.phi_t
        m_i = gi.mu - alpha * p.phi_i
        w_i = (
            (k.lambda_v2 / N) / gi.rho
            if self.weights is None
            else k.lambda_v2 * self.point_weights() / gi.rho
        )
        H = (k.lambda_v1 / t.rho) * jnp.outer(m_t, m_t) + (m_i * w_i[:, None]).T @ m_i
        h = (k.lambda_v1 / t.rho) * t.delta * m_t + (m_i * (w_i * gi.delta)[:, None]).sum(0)
        ridge = 1e-10 * jnp.trace(H) / l
        if self.weights is not None:  # a stack with no informative state yet (H = 0 at x̄ = 0
            ridge = jnp.maximum(ridge, 1e-30)  # and stored states at 0): Θ_v* = Θ_c, no change
        return jnp.linalg.solve(H + ridge * jnp.eye(l), ridge * theta_c - h)

    def pi_critic(self, xbar: Array, theta_c: Array, Gamma: Array, alpha: Array) -> Array:
        """Θ_v*: the policy evaluation of the actor Θ_c by least squares (law ``"pi"``).

        With the regressors of eq. (15) at the actor, μ_i = μ(x^i, Θ_c), and the running costs
        r_i = Q(x^i) + R û0(x^i, Θ_c)² (δ_i of eq. 49 at Θ_v = 0), discounted by α:
        m_i = μ_i - α φ(x^i), Θ_v* minimises the functional whose Γ-gradient eq. (15) follows,
        λ_v1 (Θ_vᵀm_t + r_t)²/ρ + (λ_v2/N) Σ (Θ_vᵀm_i + r_i)²/ρ_i + ε ‖Θ_v - Θ_c‖², i.e.
        Θ_v* = (H + εI)⁻¹ (εΘ_c - h), H = λ_v1 m_t m_tᵀ/ρ + (λ_v2/N) Σ m_i m_iᵀ/ρ_i,
        h = λ_v1 m_t r_t/ρ + (λ_v2/N) Σ m_i r_i/ρ_i, ε = 1e-10 tr(H)/l (a ridge towards the actor
        for directions the data do not excite). One symmetric solve of size l.
        """
        return self._pi_solve(self._pi_parts(xbar, theta_c, Gamma), theta_c, alpha)

    def pi_discount(self, xbar: Array, theta_c: Array, Gamma: Array) -> tuple[Array, Array]:
        """The smallest discount α whose critic is positive on the data points, and that critic.

        Positive means Θ_v*ᵀφ(x^i) > 0.01 ‖x^i‖² at every x^i ≠ 0; its margin m(α) is the smallest
        Θ_v*ᵀφ(x^i) - 0.01 ‖x^i‖². m is evaluated at the discounts of :data:`PI_DISCOUNTS`;
        between the last negative and the first positive one, α is where the straight line
        through the two margins crosses zero. If no listed α gives a positive critic, the largest
        is used. A positive critic is necessary for a meaningful evaluation, not sufficient (the
        least-squares evaluation of a policy that does not stabilise the nominal model can be
        positive on the data points): :meth:`pi_alpha0` also asks the actor's own V̂ to be a
        discounted Lyapunov function.
        """
        alphas = jnp.asarray(PI_DISCOUNTS)
        crit = jax.vmap(lambda a: self.pi_critic(xbar, theta_c, Gamma, a))(alphas)
        phi = jax.vmap(self.basis.phi)(self.points)
        r2 = self._point_r2()
        margin = jnp.min(jnp.where(r2 > 0, crit @ phi.T - 0.01 * r2, jnp.inf), axis=1)
        ok = margin > 0
        k = jnp.argmax(ok)  # the first positive one
        lo, hi = jnp.maximum(k - 1, 0), k
        frac = -margin[lo] / (margin[hi] - margin[lo])
        alpha = jnp.where(
            ~jnp.any(ok),
            alphas[-1],
            jnp.where(k == 0, 0.0, alphas[lo] + frac * (alphas[hi] - alphas[lo])),
        )
        return alpha, self.pi_critic(xbar, theta_c, Gamma, alpha)

    def _pi_margins(self, theta_c: Array, Gamma: Array) -> tuple[Array, Array, Array, Array]:
        """V̂_c(x^i), dV̂_c/dt(x^i) along the nominal closed loop under û0(·, Θ_c), r_i and
        ‖x^i‖² (0 at the origin) at the data points."""
        gi = self.grid_terms(jnp.zeros(self.size), theta_c, Gamma)
        V = jax.vmap(self.basis.phi)(self.points) @ theta_c
        return V, gi.mu @ theta_c, jnp.maximum(gi.delta, 1e-300), self._point_r2()

    def pi_lyapunov(self, theta_c: Array, Gamma: Array, alpha: Array) -> tuple[Array, Array]:
        """How far the actor's own V̂_c = Θ_cᵀφ is an α-discounted Lyapunov function of its policy.

        Returns ``(ell, pos)``: ℓ = min_i (α V̂_c(x^i) - dV̂_c/dt(x^i)) / r_i over the data points
        x^i ≠ 0, with dV̂_c/dt = Θ_cᵀμ_i along the nominal closed loop under û0(·, Θ_c) and
        r_i = Q(x^i) + R û0(x^i, Θ_c)², and pos = min_i V̂_c(x^i) / (0.01 ‖x^i‖²). Where pos > 1
        and ℓ > 0, dV̂_c/dt <= α V̂_c - ℓ r at the data points, so (where that holds along the
        trajectories) the discounted cost of the actor is at most V̂_c/ℓ: its evaluation at α is
        finite and of the size of V̂_c. At an exact fixed point of the discounted policy
        iteration, dV̂/dt = αV̂ - r, so ℓ = 1.
        """
        V, Vdot, r, r2 = self._pi_margins(theta_c, Gamma)
        nz = r2 > 0
        ell = jnp.min(jnp.where(nz, (alpha * V - Vdot) / r, jnp.inf))
        pos = jnp.min(jnp.where(nz, V / (0.01 * jnp.where(nz, r2, 1.0)), jnp.inf))
        return ell, pos

    def pi_gate(self, theta_c: Array, Gamma: Array, alpha: Array) -> Array:
        """The gate s in [0, 1] of the discount law: s = clip(min(ℓ/ℓ0, pos - 1), 0, 1) with
        ℓ, pos of :meth:`pi_lyapunov` and ℓ0 = :data:`PI_LYAPUNOV_MARGIN`. Fully open (1) once
        V̂_c is a discounted Lyapunov function with margin ℓ0 and V̂_c >= 0.02 ‖x‖² at the data
        points; shut (0) when either fails."""
        ell, pos = self.pi_lyapunov(theta_c, Gamma, alpha)
        return jnp.clip(jnp.minimum(ell / PI_LYAPUNOV_MARGIN, pos - 1.0), 0.0, 1.0)

    def pi_alpha0(self, xbar: Array, theta_c: Array, Gamma: Array) -> Array:
        """The discount α(0) the law ``"pi"`` starts from at the actor Θ_c(0).

        The larger of the critic-positivity discount of :meth:`pi_discount` and, where V̂_c(0) is
        positive on the data points (pos > 1 in :meth:`pi_lyapunov`), the smallest α at which
        V̂_c(0) is an α-discounted Lyapunov function with margin ℓ0: α_L = max_i (Θ_cᵀμ_i + ℓ0 r_i)
        / V̂_c(x^i) (ℓ(α_L) = ℓ0). At most the largest of :data:`PI_DISCOUNTS`; 0 for an actor
        whose V̂_c decreases along its own nominal closed loop with margin ℓ0 (and whose critic is
        positive).
        """
        a_pos, _ = self.pi_discount(xbar, theta_c, Gamma)
        V, Vdot, r, r2 = self._pi_margins(theta_c, Gamma)
        _, pos = self.pi_lyapunov(theta_c, Gamma, jnp.zeros(()))
        nz = r2 > 0
        safe_v = jnp.where(nz & (V > 0), V, 1.0)
        a_l = jnp.max(jnp.where(nz, (Vdot + PI_LYAPUNOV_MARGIN * r) / safe_v, -jnp.inf))
        a_l = jnp.where(pos > 1.0, jnp.maximum(a_l, 0.0), 0.0)
        return jnp.minimum(jnp.maximum(a_pos, a_l), PI_DISCOUNTS[-1])

    def discount_derivative(self, theta_c: Array, Gamma: Array, alpha: Array) -> Array:
        """dα/dt = -κ s α of the law ``"pi"`` (κ = :attr:`pi_discount_rate`, s = :meth:`pi_gate`):
        the discount only decreases, and only while the actor's V̂_c is a discounted Lyapunov
        function of its policy at the current α (a homotopy from the discounted problem to the
        paper's undiscounted one, eq. 24)."""
        a = jnp.reshape(alpha, ())
        d = -self.pi_discount_rate * self.pi_gate(theta_c, Gamma, a) * a
        return jnp.reshape(d, jnp.shape(alpha))

    def pi_derivative(
        self,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None = None,
        alpha: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` of the law ``"pi"``: policy iteration in continuous time.

        The critic is the policy evaluation Θ_v* of the current actor (:meth:`pi_critic`) at the
        discount α, the controller state whose law is :meth:`discount_derivative` (``None``:
        :meth:`pi_alpha0` at the current actor, a stateless choice for callers that carry no α);
        the actor follows it, dΘ_c/dt = -k (Θ_c - Θ_v*), and the stored Θ_v tracks it at the
        rate λ_c1 (it is what the monitors show). Γ follows eq. (16) (it only weighs the data
        through ρ). With a linear nominal model and a quadratic basis, Θ_v* - Θ_c is the Newton
        (Kleinman) step of the Riccati equation: from an admissible actor the residual decays as
        e^{-kt} and the actor stays stabilising, so the weights cannot settle on an indefinite
        Riccati solution, where eq. (15)-(17) may (docs/learning.md).
        """
        k = self.gains
        if alpha is None:
            a = self.pi_alpha0(xbar, theta_c, Gamma)
        else:
            a = jnp.reshape(alpha, ())
        target = self.pi_critic(xbar, theta_c, Gamma, a)
        d_theta_c = -self.pi_rate * (theta_c - target)
        d_theta_v = -k.lambda_c1 * (theta_v - target)
        t = self.terms(xbar, theta_v, theta_c, Gamma)
        d_gamma = self.gamma_law(t, Gamma, gamma_active)
        return d_theta_v, d_gamma, d_theta_c

    # --- monitors ------------------------------------------------------------------------------
    def a4(self, theta_c: Array, Gamma: Array) -> Array:
        """The A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ / ρ_i) of eq. (30) at the current Θ_c, Γ."""
        l = self.size
        gi = self.grid_terms(jnp.zeros(l), theta_c, Gamma)
        if self.weights is not None:  # Σ ω_i μ_i μ_iᵀ/ρ_i (ω_i = 1/N: the paper's)
            S = jnp.einsum("ni,nj->ij", gi.mu * (self.point_weights() / gi.rho)[:, None], gi.mu)
            return jnp.linalg.eigvalsh(0.5 * (S + S.T))[0]
        S = jnp.einsum("ni,nj->ij", gi.mu / gi.rho[:, None], gi.mu)
        return jnp.linalg.eigvalsh(0.5 * (S + S.T))[0] / self.points.shape[0]

    def grid_bellman_rms(self, theta_v: Array, theta_c: Array) -> Array:
        """RMS of δ_i over the data grid: the learning's loss curve."""
        l = self.size
        gi = self.grid_terms(theta_v, theta_c, jnp.zeros((l, l)))
        if self.weights is not None:
            return jnp.sqrt(jnp.sum(self.point_weights() * gi.delta**2))
        return jnp.sqrt(jnp.mean(gi.delta**2))
