"""What every learning law of Section III-A shares: the data points, the Bellman error.

:class:`LearningData` holds the nominal model, the cost, the basis, the data points x^i of eq. (49)
and the gains, and computes at any point the regressor μ, the Bellman error δ (eq. (7), (49)), the
normalisation ρ, the actor's û0 (eq. (26)), the Γ law of eq. (16) and the A4 monitor (eq. (30)). The
learning laws themselves (:mod:`esorl._core.law_paper`, :mod:`esorl._core.law_pi`) are built on
it; :class:`esorl.Learner` (:mod:`esorl._core.learning`) is this record with a law.
"""

from __future__ import annotations

from typing import NamedTuple, Self

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._base.options import GAIN_KEYS, check
from esorl._base.products import DOTS, SUMS, Products, is_products
from esorl._base.runtime import device_array, loops_compiled_whole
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
            setattr(self, key, device_array(check(f"learning.{key}", value)))


class PointTerms(NamedTuple):
    """Quantities of the learning laws at one point x (trajectory point x̄ or grid point x^i)."""

    mu: Array  # μ = φ_x(x) [A x + B (f0 + g0 û0)]
    delta: Array  # Bellman error δ (eq. (7))
    rho: Array  # ρ = 1 + γ μᵀ Γ μ
    g_theta: Array  # Gᵀ Θ_c with G = φ_x B g0 R⁻¹ g0 Bᵀ φ_xᵀ
    u0: Array  # û0(x, Θ_c) (eq. (26))


class PointData(NamedTuple):
    """The parts of eq. (7) and (15)-(17) that depend on the point x only (not on Θ, Γ).

    μ is affine in û0: μ = φ_x (A x + B f0) + φ_x B g0 û0 = ``a + b g0 û0``. On the fixed data grid
    these are constants, computed once per solve (:meth:`LearningData.with_grid_cache`).
    """

    a: Array  # φ_x(x) [A x + B f0(x)]
    b: Array  # φ_x(x) B (last column of φ_x)
    g0: Array  # g0(x)
    q: Array  # Q(x)


class FrozenGamma(NamedTuple):
    """μ_iᵀΓμ_i at the data points for a Γ that no longer moves (the second phase of eq. (16)).

    With μ_i = a_i + c_i b_i (:class:`PointData`, c_i = g0 û0 at x^i), μ_iᵀΓμ_i =
    a_iᵀΓa_i + 2 c_i a_iᵀΓb_i + c_i² b_iᵀΓb_i: three numbers per point, computed once from the
    frozen Γ (4 N l² flops), then ρ_i costs O(N) per right-hand side instead of 2 N l²
    (:meth:`LearningData.with_frozen_gamma`).
    """

    on: Array | bool  # whether Γ is frozen (the numbers below hold); else ρ_i from Γ itself
    aa: Array  # a_iᵀΓa_i, shape (N,)
    ab: Array  # (a_iᵀΓb_i + b_iᵀΓa_i) / 2
    bb: Array  # b_iᵀΓb_i


#: From this basis size l on, the grid's products are traced as XLA dots even for one trajectory
#: (see esorl._base.products), unless XLA compiles the solver's loops whole
#: (:func:`esorl._base.runtime.loops_compiled_whole`, esorl's default), where multiply-and-sum wins.
#: Without it, best of 15, one trajectory: Example 2 (l = 6, N = 125) 126 ms with
#: multiply-and-sum, 45 ms with dots; Example 1 (l = 3) 5x5 17-20 / 20-21 ms, 9x9 28 / 25 ms.
#: With it: Example 2 23 / 26-32 ms, Example 1 with 7 basis functions 8.6 / 26 µs per step.
GRID_DOTS_FROM_L = 5


@cached_jit  # filter_jit, its trace kept by the export cache (every load in a fresh process)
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
        for v in _on_points(nominal, cost, basis, np.asarray(pts, dtype=float))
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


class LearningData(eqx.Module):
    """The data of the learning laws: nominal model, cost, basis, data points x^i and gains, with
    the quantities of eq. (7), (15)-(17), (26), (30) and (49) at any point.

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
    frozen: FrozenGamma | None

    def __init__(
        self,
        nominal: NominalModel,
        cost: Cost,
        basis: Basis,
        points: Array | np.ndarray,
        gains: LearningGains,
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
        self.points = device_array(pts)
        self.gains = gains
        self.grid_cache = None
        self.products = SUMS
        self.weights = None
        self.frozen = None

    @property
    def size(self) -> int:
        """Number of basis functions l."""
        return self.basis.size

    # --- eq. (26) and the pieces of eq. (7) --------------------------------------------------
    def policy(self, x: Array, theta_c: Array) -> Array:
        """Actor û0(x, Θ_c) = -½ R⁻¹ g0(x) Bᵀ φ_xᵀ(x) Θ_c (eq. (26))."""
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

    def terms_at(
        self, d: PointData, theta_v: Array, theta_c: Array, Gamma: Array | None
    ) -> PointTerms:
        """μ, δ, ρ, Gᵀ Θ_c and û0 from a point's :class:`PointData` (eq. (7), (15)-(17), (26));
        ``Gamma=None``: ρ left at 1, for a caller that has it otherwise (:meth:`grid_terms`)."""
        s = self.products.dot(d.b, theta_c)
        u0 = -0.5 / self.cost.R * d.g0 * s
        mu = d.a + (d.g0 * u0) * d.b
        delta = self.products.dot(theta_v, mu) + d.q + self.cost.R * u0 * u0
        rho = (
            jnp.ones_like(delta)
            if Gamma is None
            else 1.0 + self.gains.gamma * self.products.quad(mu, Gamma)
        )
        g_theta = (d.g0 * d.g0 / self.cost.R) * s * d.b
        return PointTerms(mu, delta, rho, g_theta, u0)

    def terms(self, x: Array, theta_v: Array, theta_c: Array, Gamma: Array) -> PointTerms:
        """μ, δ, ρ, Gᵀ Θ_c and û0 at one point (eq. (7), (15)-(17))."""
        return self.terms_at(self.point_data(x), theta_v, theta_c, Gamma)

    def grid_data(self) -> PointData:
        """:class:`PointData` at every data point x^i (the cache if set, else computed)."""
        if self.grid_cache is not None:
            return self.grid_cache
        return jax.vmap(self.point_data)(self.points)

    def with_grid_cache(self) -> Self:
        """This learner with the grid's :class:`PointData` computed once and stored.

        The data points do not move, so inside a solve the grid terms of eq. (15)-(17) reduce to a
        few products with these constants instead of a Jacobian of φ per point and evaluation.
        """
        return eqx.tree_at(
            lambda m: m.grid_cache, self, self.grid_data(), is_leaf=lambda v: v is None
        )

    def with_frozen_gamma(self, Gamma: Array, on: Array | bool = True) -> Self:
        """This learner with μ_iᵀΓμ_i at the data points kept as three numbers per point for Γ
        (:class:`FrozenGamma`), used by :meth:`grid_terms` where ``on`` (a traced flag: then
        ``jax.lax.cond`` picks the form at run time) and Γ is the ``Gamma`` given here; the
        same ρ_i up to rounding. For a solve's frozen phase of eq. (16), where Γ is constant."""
        d = self.grid_data()
        Ga, Gb = d.a @ Gamma, d.b @ Gamma
        frozen = FrozenGamma(
            on,
            jnp.sum(Ga * d.a, axis=-1),
            0.5 * (jnp.sum(Ga * d.b, axis=-1) + jnp.sum(Gb * d.a, axis=-1)),
            jnp.sum(Gb * d.b, axis=-1),
        )
        return eqx.tree_at(lambda m: m.frozen, self, frozen, is_leaf=lambda v: v is None)

    def with_dots(self, on: bool = True) -> Self:
        """This learner (and its cost) with the small products traced as XLA dots (``on``) or as
        multiply-and-sum (see :attr:`products` and :mod:`esorl._base.products`)."""
        if self.products.dots == on and self.cost.products.dots == on:
            return self
        form = DOTS if on else SUMS
        return eqx.tree_at(
            lambda m: (m.products, m.cost.products), self, (form, form), is_leaf=is_products
        )

    def with_weights(self, weights: Array | np.ndarray | None) -> Self:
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

    def point_r2(self) -> Array:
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
        fz = self.frozen

        def direct() -> PointTerms:
            return jax.vmap(lr.terms_at, in_axes=(0, None, None, None))(
                lr.grid_data(), theta_v, theta_c, Gamma
            )

        if fz is None or fz.on is False:
            return direct()

        def expanded() -> PointTerms:  # ρ_i from the three numbers of FrozenGamma: O(N)
            t = jax.vmap(lr.terms_at, in_axes=(0, None, None, None))(
                lr.grid_data(), theta_v, theta_c, None
            )
            c = lr.grid_data().g0 * t.u0
            q = fz.aa + c * (2.0 * fz.ab + c * fz.bb)
            return t._replace(rho=1.0 + self.gains.gamma * q)

        if fz.on is True:
            return expanded()
        return jax.lax.cond(fz.on, expanded, direct)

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
