"""The law ``"pi"``: least-squares policy iteration in continuous time (docs/learning.md).

The critic is the policy evaluation of the current actor, solved (not descended) from the
regressors of eq. (15) at the data points x^i of eq. (49) and at x̄; the actor follows it; a
discount α, one more controller state, makes the evaluation of a start that does not stabilise
the nominal model finite and falls, gated by a discounted Lyapunov test, to the paper's
undiscounted eq. (24).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._base.options import check
from esorl._core.bellman import LearningData, PointTerms
from esorl._core.law import AbstractLaw, LawReport

#: The discounts α the law ``"pi"`` chooses from (:meth:`PiLaw.discount`).
PI_DISCOUNTS = (0.0, 0.25, 1.0, 4.0, 16.0, 64.0)
#: ℓ0, the margin of the discounted Lyapunov test of the law ``"pi"`` (:meth:`PiLaw.gate`).
PI_LYAPUNOV_MARGIN = 0.5
#: η, the relative margin of the positivity tests of the law ``"pi"``: V̂(x^i) > η V̄ ‖x^i‖² with
#: V̄ = mean |V̂(x^j)| / mean ‖x^j‖² over the data points x^j ≠ 0 (:func:`positivity_floor`).
#: Relative to V̂ itself, so that scaling Q and R by c (which scales V* and Θ by c) changes no
#: test; 1e-3 is below min_i V*(x^i)/‖x^i‖² / V̄ of every plant measured (0.0026 for the 8th-order
#: integrator chain with Q = I, R = 1 on a 3^8 grid; 0.023 for the pendulum arm of issue 25).
PI_POSITIVITY_MARGIN = 1e-3


def positivity_floor(V: Array, r2: Array) -> Array:
    """η V̄ ‖x^i‖², the floor V̂(x^i) must exceed at the data points (η =
    :data:`PI_POSITIVITY_MARGIN`, V̄ = mean |V̂| / mean ‖x‖² over the points with ‖x^i‖² > 0; 0 at
    the others). ``V``: shape (N,) or (k, N), one floor per row. Homogeneous of degree 1 in V̂:
    scaling the cost by c scales V̂ and the floor alike."""
    nz = r2 > 0
    v_bar = jnp.sum(jnp.where(nz, jnp.abs(V), 0.0), axis=-1, keepdims=True)
    r2_bar = jnp.maximum(jnp.sum(jnp.where(nz, r2, 0.0)), 1e-300)
    return PI_POSITIVITY_MARGIN * jnp.maximum(v_bar, 1e-300) / r2_bar * r2


class PiParts(NamedTuple):
    """The terms of eq. (15) at the actor for the law ``"pi"`` (trajectory point x̄, data points)."""

    t: PointTerms
    gi: PointTerms
    phi_t: Array  # φ(x̄)
    phi_i: Array  # φ(x^i), shape (N, l)


class PiLaw(AbstractLaw):
    """Policy iteration in continuous time (``[learning] law = "pi"``).

    Parameters
    ----------
    rate : float
        k of the actor law dΘ_c/dt = -k (Θ_c - Θ_v*) (the TOML's ``pi_rate``).
    discount_rate : float
        κ of the discount law dα/dt = -κ s α (:meth:`extra_derivative`), < k so that the actor
        tracks the discounted problem while α falls.
    """

    name: ClassVar[str] = "pi"
    extra_size: ClassVar[int] = 1
    #: Θv tracks the critic target Θv* at the rate λ_c1 for the monitors; the actor, Γ and α
    #: read Θv* itself (:meth:`derivative`), so Θv's error sets no step.
    theta_v_monitor_only: ClassVar[bool] = True
    expand_frozen_rho: ClassVar[bool] = True
    rate: Array
    discount_rate: Array

    def __init__(self, rate: float = 5.0, discount_rate: float = 2.5):
        self.rate = jnp.asarray(check("learning.pi_rate", rate))
        self.discount_rate = jnp.asarray(V.positive("pi_discount_rate", discount_rate))

    def initial_extra(self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array) -> Array:
        """α(0) = :meth:`alpha0` at x̄(0) and Θ_c(0)."""
        return _alpha0(self, lr, xbar, theta_c, Gamma)

    def extra_without_data(self) -> float:
        """An empty history stack certifies nothing: α(0) is the largest discount (the gate
        lowers it as the stored states allow, :mod:`esorl._loops.segmented`)."""
        return PI_DISCOUNTS[-1]

    def parts(self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array) -> PiParts:
        """The terms of eq. (15) at the actor Θ_c (trajectory point and data points) and φ."""
        zero = jnp.zeros(lr.size)
        return PiParts(
            lr.terms(xbar, zero, theta_c, Gamma),
            lr.grid_terms(zero, theta_c, Gamma),
            lr.basis.phi(xbar),
            jax.vmap(lr.basis.phi)(lr.points),
        )

    def solve(self, lr: LearningData, p: PiParts, theta_c: Array, alpha: Array) -> Array:
        k = lr.gains
        l, N = lr.size, lr.points.shape[0]
        t, gi = p.t, p.gi
        m_t = t.mu - alpha * p.phi_t
        m_i = gi.mu - alpha * p.phi_i
        w_i = (
            (k.lambda_v2 / N) / gi.rho
            if lr.weights is None
            else k.lambda_v2 * lr.point_weights() / gi.rho
        )
        H = (k.lambda_v1 / t.rho) * jnp.outer(m_t, m_t) + (m_i * w_i[:, None]).T @ m_i
        h = (k.lambda_v1 / t.rho) * t.delta * m_t + (m_i * (w_i * gi.delta)[:, None]).sum(0)
        ridge = 1e-10 * jnp.trace(H) / l
        if lr.weights is not None:  # a stack with no informative state yet (H = 0 at x̄ = 0
            ridge = jnp.maximum(ridge, 1e-30)  # and stored states at 0): Θ_v* = Θ_c, no change
        return jnp.linalg.solve(H + ridge * jnp.eye(l), ridge * theta_c - h)

    def critic(
        self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array, alpha: Array
    ) -> Array:
        """Θ_v*: the policy evaluation of the actor Θ_c by least squares (law ``"pi"``).

        With the regressors of eq. (15) at the actor, μ_i = μ(x^i, Θ_c), and the running costs
        r_i = Q(x^i) + R û0(x^i, Θ_c)² (δ_i of eq. (49) at Θ_v = 0), discounted by α:
        m_i = μ_i - α φ(x^i), Θ_v* minimises the functional whose Γ-gradient eq. (15) follows,
        λ_v1 (Θ_vᵀm_t + r_t)²/ρ + (λ_v2/N) Σ (Θ_vᵀm_i + r_i)²/ρ_i + ε ‖Θ_v - Θ_c‖², i.e.
        Θ_v* = (H + εI)⁻¹ (εΘ_c - h), H = λ_v1 m_t m_tᵀ/ρ + (λ_v2/N) Σ m_i m_iᵀ/ρ_i,
        h = λ_v1 m_t r_t/ρ + (λ_v2/N) Σ m_i r_i/ρ_i, ε = 1e-10 tr(H)/l (a ridge towards the actor
        for directions the data do not excite). One symmetric solve of size l.
        """
        return self.solve(lr, self.parts(lr, xbar, theta_c, Gamma), theta_c, alpha)

    def discount(
        self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array
    ) -> tuple[Array, Array]:
        """The smallest discount α whose critic is positive on the data points, and that critic.

        Positive means Θ_v*ᵀφ(x^i) > η V̄ ‖x^i‖² at every x^i ≠ 0 (:func:`positivity_floor`:
        relative to the critic's own size, so the test does not depend on the scale of the
        cost); its margin m(α) is the smallest Θ_v*ᵀφ(x^i) - η V̄ ‖x^i‖². m is evaluated at the
        discounts of :data:`PI_DISCOUNTS`; between the last negative and the first positive
        one, α is where the straight line through the two margins crosses zero. If no listed α
        gives a positive critic, the largest is used. A positive critic is necessary for a
        meaningful evaluation, not sufficient (the least-squares evaluation of a policy that does
        not stabilise the nominal model can be positive on the data points): :meth:`alpha0` also
        asks the actor's own V̂ to be a discounted Lyapunov function.
        """
        alphas = jnp.asarray(PI_DISCOUNTS)
        crit = jax.vmap(lambda a: self.critic(lr, xbar, theta_c, Gamma, a))(alphas)
        phi = jax.vmap(lr.basis.phi)(lr.points)
        r2 = lr.point_r2()
        V = crit @ phi.T
        margin = jnp.min(jnp.where(r2 > 0, V - positivity_floor(V, r2), jnp.inf), axis=1)
        ok = margin > 0
        k = jnp.argmax(ok)  # the first positive one
        lo, hi = jnp.maximum(k - 1, 0), k
        frac = -margin[lo] / (margin[hi] - margin[lo])
        alpha = jnp.where(
            ~jnp.any(ok),
            alphas[-1],
            jnp.where(k == 0, 0.0, alphas[lo] + frac * (alphas[hi] - alphas[lo])),
        )
        return alpha, self.critic(lr, xbar, theta_c, Gamma, alpha)

    def margins(
        self, lr: LearningData, theta_c: Array, Gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        """V̂_c(x^i), dV̂_c/dt(x^i) along the nominal closed loop under û0(·, Θ_c), r_i and
        ‖x^i‖² (0 at the origin) at the data points."""
        gi = lr.grid_terms(jnp.zeros(lr.size), theta_c, Gamma)
        V = jax.vmap(lr.basis.phi)(lr.points) @ theta_c
        return V, gi.mu @ theta_c, jnp.maximum(gi.delta, 1e-300), lr.point_r2()

    def lyapunov(
        self, lr: LearningData, theta_c: Array, Gamma: Array, alpha: Array
    ) -> tuple[Array, Array]:
        """How far the actor's own V̂_c = Θ_cᵀφ is an α-discounted Lyapunov function of its policy.

        Returns ``(ell, pos)``: ℓ = min_i (α V̂_c(x^i) - dV̂_c/dt(x^i)) / r_i over the data points
        x^i ≠ 0, with dV̂_c/dt = Θ_cᵀμ_i along the nominal closed loop under û0(·, Θ_c) and
        r_i = Q(x^i) + R û0(x^i, Θ_c)², and pos = min_i V̂_c(x^i) / (η V̄_c ‖x^i‖²)
        (:func:`positivity_floor`). Both are invariant to the scale of the cost. Where pos > 1
        and ℓ > 0, dV̂_c/dt <= α V̂_c - ℓ r at the data points, so (where that holds along the
        trajectories) the discounted cost of the actor is at most V̂_c/ℓ: its evaluation at α is
        finite and of the size of V̂_c. At an exact fixed point of the discounted policy
        iteration, dV̂/dt = αV̂ - r, so ℓ = 1.
        """
        V, Vdot, r, r2 = self.margins(lr, theta_c, Gamma)
        nz = r2 > 0
        ell = jnp.min(jnp.where(nz, (alpha * V - Vdot) / r, jnp.inf))
        floor = jnp.where(nz, positivity_floor(V, r2), 1.0)
        pos = jnp.min(jnp.where(nz, V / floor, jnp.inf))
        return ell, pos

    def gate(self, lr: LearningData, theta_c: Array, Gamma: Array, alpha: Array) -> Array:
        """The gate s in [0, 1] of the discount law: s = clip(min(ℓ/ℓ0, pos - 1), 0, 1) with
        ℓ, pos of :meth:`lyapunov` and ℓ0 = :data:`PI_LYAPUNOV_MARGIN`. Fully open (1) once
        V̂_c is a discounted Lyapunov function with margin ℓ0 and V̂_c >= 2 η V̄_c ‖x‖² at the
        data points; shut (0) when either fails."""
        ell, pos = self.lyapunov(lr, theta_c, Gamma, alpha)
        return jnp.clip(jnp.minimum(ell / PI_LYAPUNOV_MARGIN, pos - 1.0), 0.0, 1.0)

    def alpha0(self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array) -> Array:
        """The discount α(0) the law ``"pi"`` starts from at the actor Θ_c(0).

        The larger of the critic-positivity discount of :meth:`discount` and, where V̂_c(0) is
        positive on the data points (pos > 1 in :meth:`lyapunov`), the smallest α at which
        V̂_c(0) is an α-discounted Lyapunov function with margin ℓ0: α_L = max_i (Θ_cᵀμ_i + ℓ0 r_i)
        / V̂_c(x^i) (ℓ(α_L) = ℓ0). At most the largest of :data:`PI_DISCOUNTS`; 0 for an actor
        whose V̂_c decreases along its own nominal closed loop with margin ℓ0 (and whose critic is
        positive).
        """
        a_pos, _ = self.discount(lr, xbar, theta_c, Gamma)
        V, Vdot, r, r2 = self.margins(lr, theta_c, Gamma)
        _, pos = self.lyapunov(lr, theta_c, Gamma, jnp.zeros(()))
        nz = r2 > 0
        safe_v = jnp.where(nz & (V > 0), V, 1.0)
        a_l = jnp.max(jnp.where(nz, (Vdot + PI_LYAPUNOV_MARGIN * r) / safe_v, -jnp.inf))
        a_l = jnp.where(pos > 1.0, jnp.maximum(a_l, 0.0), 0.0)
        return jnp.minimum(jnp.maximum(a_pos, a_l), PI_DISCOUNTS[-1])

    def extra_derivative(
        self, lr: LearningData, theta_c: Array, Gamma: Array, extra: Array
    ) -> Array:
        """dα/dt = -κ s α of the law ``"pi"`` (κ = :attr:`discount_rate`, s = :meth:`gate`):
        the discount only decreases, and only while the actor's V̂_c is a discounted Lyapunov
        function of its policy at the current α (a homotopy from the discounted problem to the
        paper's undiscounted one, eq. (24))."""
        a = jnp.reshape(extra, ())
        d = -self.discount_rate * self.gate(lr, theta_c, Gamma, a) * a
        return jnp.reshape(d, jnp.shape(extra))

    def derivative(
        self,
        lr: LearningData,
        xbar: Array,
        theta_v: Array,
        theta_c: Array,
        Gamma: Array,
        gamma_active: Array | bool | None = None,
        extra: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """``(dΘ_v/dt, dΓ/dt, dΘ_c/dt)`` of the law ``"pi"``: policy iteration in continuous time.

        The critic is the policy evaluation Θ_v* of the current actor (:meth:`critic`) at the
        discount α, the controller state whose law is :meth:`extra_derivative` (``None``:
        :meth:`alpha0` at the current actor, a stateless choice for callers that carry no α);
        the actor follows it, dΘ_c/dt = -k (Θ_c - Θ_v*), and the stored Θ_v tracks it at the
        rate λ_c1 (it is what the monitors show). Γ follows eq. (16) (it only weighs the data
        through ρ). With a linear nominal model and a quadratic basis, Θ_v* - Θ_c is the Newton
        (Kleinman) step of the Riccati equation: from an admissible actor the residual decays as
        e^{-kt} and the actor stays stabilising, so the weights cannot settle on an indefinite
        Riccati solution, where eq. (15)-(17) may (docs/learning.md).
        """
        k = lr.gains
        if extra is None:
            a = self.alpha0(lr, xbar, theta_c, Gamma)
        else:
            a = jnp.reshape(extra, ())
        target = self.critic(lr, xbar, theta_c, Gamma, a)
        d_theta_c = -self.rate * (theta_c - target)
        d_theta_v = -k.lambda_c1 * (theta_v - target)
        t = lr.terms(xbar, theta_v, theta_c, Gamma)
        d_gamma = lr.gamma_law(t, Gamma, gamma_active)
        return d_theta_v, d_gamma, d_theta_c

    def start_report(
        self, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array, extra: Array
    ) -> LawReport:
        """The start: the discount α(0) of the controller state (:meth:`alpha0`: the critic
        positive on the data points and the actor's own V̂_c(0) an α-discounted Lyapunov function
        with margin ℓ0), the critic's positivity margin there and whether the gate of the discount
        law is open (α = 0: the initial actor is admissible, plain policy iteration).

        Linearised, this law has the rate k (``pi_rate``) at every equilibrium, so rates tell
        nothing about it (docs/learning.md); what matters is whether the start can be certified.
        """
        a = float(np.reshape(np.asarray(extra), -1)[0])
        crit, phi, r2, ell_, pos_, gate_ = (
            np.asarray(v) for v in _start_numbers(self, lr, xbar, theta_c, Gamma, np.asarray(a))
        )
        V = phi @ crit
        floor = np.asarray(_positivity_floor(V, r2))
        margin = float(np.min(np.where(r2 > 0, V - floor, np.inf)))
        nz = r2 > 0
        v_bar = float(np.abs(V[nz]).mean() / max(r2[nz].mean(), 1e-300)) if nz.any() else 0.0
        ell, pos, gate = float(ell_), float(pos_), float(gate_)
        ok = margin > 0
        if a == 0.0:
            meaning = "α(0) = 0: the initial actor's evaluation is positive on the grid, plain "
            meaning += "policy iteration"
        else:
            meaning = (
                f"the initial actor needs the discount α = {a:.3g}; α only falls (dα/dt = -κ s "
                "α), while the actor's V̂c is an α-discounted Lyapunov function of its policy on "
                f"the data points (gate s = {gate:.2g} at the start"
                + (
                    ""
                    if gate > 0
                    else "; it opens once policy iteration at α(0) has improved the actor"
                )
                + "). Linearised rates are k = pi_rate at every equilibrium of this law and say "
                "nothing about convergence (docs/learning.md)."
            )
        return LawReport(
            "law pi: discount at the start (critic positive, actor Lyapunov on the data points)",
            f"α(0) = {a:.3g}, min over x^i of Θv*ᵀφ - η V̄|x|² = {margin:.3g} "
            f"(η = {PI_POSITIVITY_MARGIN:g}, V̄ = mean|V̂|/mean|x|² = {v_bar:.3g}), "
            f"Lyapunov margin ℓ = {ell:.3g} (pos = {pos:.3g})",
            "a positive critic for some α (α = 0: Θc(0) admissible)",
            ok,
            meaning,
            "pass" if ok and a == 0.0 else ("warn" if ok else "fail"),
        )


@cached_jit  # filter_jit, its trace kept by the export cache (every load of a "pi" experiment)
def _alpha0(law: PiLaw, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array) -> Array:
    return law.alpha0(lr, xbar, theta_c, Gamma)


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _start_numbers(
    law: PiLaw, lr: LearningData, xbar: Array, theta_c: Array, Gamma: Array, alpha: Array
) -> tuple[Array, ...]:
    """What :meth:`PiLaw.start_report` is made of: the critic Θ_v* at α, φ and ‖x‖² at the
    data points, ℓ and pos of :meth:`PiLaw.lyapunov` and the gate (one compiled program)."""
    crit = law.critic(lr, xbar, theta_c, Gamma, alpha)
    ell, pos = law.lyapunov(lr, theta_c, Gamma, alpha)
    phi = jax.vmap(lr.basis.phi)(lr.points)
    return crit, phi, lr.point_r2(), ell, pos, law.gate(lr, theta_c, Gamma, alpha)


_positivity_floor = cached_jit(positivity_floor)  # filter_jit, its trace kept by the export cache
