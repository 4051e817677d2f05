"""Alternative controllers on the same plant, as pure JAX closed loops (for ``esorl compare``).

Every loop is an :class:`~esorl._loops.interface.AbstractContinuousLoop` with the state
:class:`~esorl._loops.types.LoopState` of the esorl closed loop (so the diffrax solve of
:func:`esorl._loops.simulate.solve`, with its Γ-freeze event, is reused unchanged) on a
:class:`~esorl._loops.plants.PlantVariant` of the plant (blend κ: the true plant or its nominal
model), and integrates three costs in ``J``: ``[∫ Q(x) + R u² dt, ∫ Q(x) + R u0_eq² dt, ∫ |x|²
dt]`` where u is the applied control and u0_eq the *equivalent nominal control*
(:func:`~esorl._loops.plants.equivalent_nominal_control`): the control that would make the
nominal system (eq. (2)) follow the same trajectory. For every controller ``∫_0^T r(x, u0_eq) dt >=
V*(x(0)) - V*(x(T))`` (V* of the nominal problem, eq. (5)), with equality for the oracle, so the
second integral has a provable floor. The monitored ``x_ext`` is the total uncertainty of eq. (8)
as everywhere in esorl (:func:`~esorl._loops.plants.total_uncertainty`: saturated f0, g0).

Controllers (each reuses the core's blocks; none re-implements a learning law):

* :class:`EsorlLoop` - the paper's method (ESO + actor-critic + eq. (27)): the control and
  controller of :class:`~esorl.ClosedLoop`.
* :class:`OracleLoop` - the exact optimal policy u0*(x) of the nominal system with the true state
  and the true total uncertainty cancelled exactly: ``u = (f0 + g0 u0* - f)/g`` (unsaturated f0,
  g0: the nominal system of eq. (2) then follows u0* exactly).
* :class:`NoObserverLoop` - the learning laws (15)-(17) and the actor (26) fed with the true
  state x, without compensation: ``u = û0(x, Θc)``.
* :class:`LqrEsoLoop` - the ESO and compensation of eq. (27) with ``u0 = -K x̄`` (K: CARE of the
  nominal model linearised at 0).
* :class:`AdrcLoop` - classic linear ADRC (Gao 2003): linear ESO on a chain of integrators with
  b0 = g0(0), ``u = (-k x̂_{1..n} - x̂_{n+1})/b0``, k placing all poles at -ω_c.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.plant import NominalModel
from esorl._core.reference import care, linearize
from esorl._loops.interface import AbstractContinuousLoop
from esorl._loops.plants import PlantVariant, equivalent_nominal_control, total_uncertainty
from esorl._loops.simulate import ClosedLoop
from esorl._loops.types import LoopState


def _zeros(tree: Any) -> Any:
    return jax.tree_util.tree_map(jnp.zeros_like, tree)


class BaselineLoop(AbstractContinuousLoop):
    """Plant variant + one controller, with the comparison's three costs (see the module notes).

    ``controller`` is the experiment's :class:`~esorl.ControlLaw`: it supplies the nominal model,
    the cost, the ESO, the learner and ς1 (used by the Γ-freeze event of ``solve``). Subclasses
    give the control and, if the controller has a state, its derivative, as functions of what the
    controller *measures* (:attr:`measures`, :meth:`measurement`): :meth:`law_control` and
    :meth:`law_derivative`. The continuous loop (:meth:`control`, :meth:`controller_derivative`)
    and the sampled controllers of :mod:`esorl._loops.sampled_baselines` both call them, so each
    baseline is defined once.
    """

    plant: PlantVariant
    controller: ControlLaw

    name: str = eqx.field(static=True, default="baseline", kw_only=True)
    learns: bool = eqx.field(static=True, default=False, kw_only=True)

    #: What the controller measures: ``"y"`` the output y = x_1, ``"x"`` the plant state x,
    #: ``"xz"`` the plant state x and the zero-dynamics state z (stacked, n + p numbers).
    measures: ClassVar[str] = "y"
    #: True when the controller state holds an ESO estimate x̂ driven by y (:meth:`observer_model`).
    has_observer: ClassVar[bool] = False

    def measurement(self, s: LoopState) -> Array:
        """What the controller measures in the loop state ``s`` (see :attr:`measures`)."""
        if self.measures == "y":
            return self.plant.output(s.x)
        if self.measures == "x":
            return s.x
        return jnp.concatenate([s.x, s.z])

    def law_control(self, t: Array, m: Array, c: ControllerState) -> Array:
        """The control from the measurement ``m`` and the controller state ``c`` at time ``t``."""
        raise NotImplementedError(f"{type(self).__name__} defines control() directly")

    def law_derivative(
        self, t: Array, m: Array, c: ControllerState, u: Array, gamma_active: Array | bool | None
    ) -> ControllerState:
        """Derivative of the controller state under ``m`` and the applied ``u`` (default: 0)."""
        return _zeros(c)

    def observer_model(self, xhat: Array) -> tuple[Array, Array]:
        """The model term (f0, g0) of the controller's ESO at x̂ (``dx̂_n`` adds f0 + g0 u)."""
        raise NotImplementedError(f"{type(self).__name__} has no observer")

    def control(self, t: Array, s: LoopState) -> Array:
        """:meth:`law_control` of the loop state's measurement."""
        return self.law_control(t, self.measurement(s), s.ctrl)

    def controller_derivative(
        self, t: Array, s: LoopState, u: Array, gamma_active: Array | bool | None
    ) -> ControllerState:
        """:meth:`law_derivative` of the loop state's measurement."""
        return self.law_derivative(t, self.measurement(s), s.ctrl, u, gamma_active)

    def monitors(self, t: Array, s: LoopState, u: Array | None = None) -> dict[str, Array]:
        """u, the equivalent nominal control u0_eq, x_{n+1} (eq. (8)) and the running costs."""
        u = self.control(t, s) if u is None else u
        nom = self.controller.nominal
        u0 = equivalent_nominal_control(self.plant, nom, t, s.x, s.z, u)
        cost = self.controller.learner.cost
        return {
            "u": u,
            "u0_eq": u0,
            "x_ext": total_uncertainty(self.plant, nom, t, s.x, s.z, u),
            "cost_rate": cost.Q(s.x) + cost.R * u * u,
            "cost_rate_nominal": cost.Q(s.x) + cost.R * u0 * u0,
        }

    def cost_rate(self, t: Array, s: LoopState, u: Array) -> Array:
        """``[Q(x) + R u², Q(x) + R u0_eq², |x|²]``."""
        m = self.monitors(t, s, u)
        return jnp.stack([m["cost_rate"], m["cost_rate_nominal"], s.x @ s.x])

    def cost_series(self, J: np.ndarray) -> dict[str, np.ndarray]:
        """The three costs kept together: ``J`` (T, 3) = [applied u, u0_eq, |x|²]."""
        return {"J": J}

    def observed_total(self, t: Array, s: LoopState, u: Array) -> Array:
        """What the observer's x̂_{n+1} estimates: x_{n+1} of eq. (8)."""
        return total_uncertainty(self.plant, self.controller.nominal, t, s.x, s.z, u)

    def exact_observer_init(self, s: LoopState) -> LoopState:
        """``s`` with x̂(0) = (x(0), x_{n+1}(0)): no initial observer error.

        x_{n+1}(0) depends on u(0), which depends on x̂_{n+1}(0); the fixed point is solved as an
        affine equation in x̂_{n+1} (exact while the output saturation (28) is inactive).
        """
        t = jnp.zeros(())

        def h(d: Array) -> Array:
            s1 = s._replace(ctrl=s.ctrl._replace(xhat=jnp.concatenate([s.x, d[None]])))
            return self.observed_total(t, s1, self.control(t, s1))

        h0 = h(jnp.zeros(()))
        d = h0 / (1.0 - (h(jnp.ones(())) - h0))
        return s._replace(ctrl=s.ctrl._replace(xhat=jnp.concatenate([s.x, d[None]])))


class EsorlLoop(BaselineLoop):
    """The paper's controller: ESO (eq. (eso), (28)), learning (15)-(17), control (27).

    The control and the controller's derivative are those of :class:`~esorl.ClosedLoop` on the
    same plant variant; only the costs are the comparison's.
    """

    has_observer: ClassVar[bool] = True

    def _paper(self) -> ClosedLoop:
        return ClosedLoop(self.plant, self.controller)

    def control(self, t: Array, s: LoopState) -> Array:
        return self._paper().control(t, s)

    def controller_derivative(
        self, t: Array, s: LoopState, u: Array, gamma_active: Array | bool | None
    ) -> ControllerState:
        return self._paper().controller_derivative(t, s, u, gamma_active)


def esorl_loop(plant: PlantVariant, controller: ControlLaw) -> EsorlLoop:
    """The paper's closed loop in the comparison's form."""
    return EsorlLoop(plant, controller, name="esorl", learns=True)


def no_observer_loop(plant: PlantVariant, controller: ControlLaw) -> NoObserverLoop:
    """RL without the observer."""
    return NoObserverLoop(plant, controller, name="rl_no_eso", learns=True)


class NoObserverLoop(BaselineLoop):
    """RL without the observer: ``u = û0(x, Θc)`` (eq. (26)) and laws (15)-(17) at the true x
    (it measures the plant state x)."""

    measures: ClassVar[str] = "x"

    def law_control(self, t: Array, m: Array, c: ControllerState) -> Array:
        return self.controller.learner.policy(m, c.theta_c)

    def law_derivative(self, t, m, c, u, active):
        lr = self.controller.learner
        dv, dG, dc = lr.derivative(m, c.theta_v, c.theta_c, c.Gamma, active, c.alpha)
        da = lr.extra_derivative(c.theta_c, c.Gamma, c.alpha)
        return ControllerState(jnp.zeros_like(c.xhat), dv, dc, dG, da)


class LqrEsoLoop(BaselineLoop):
    """LQR + ESO: ``u = -K x̄_{1..n} - x̄_{n+1}/g0(x̄)`` with the paper's nonlinear ESO (eq. (28))."""

    K: Array

    has_observer: ClassVar[bool] = True

    def law_control(self, t: Array, m: Array, c: ControllerState) -> Array:
        law = self.controller
        xb = law.xbar(c)
        return -self.K @ xb[:-1] - xb[-1] / law.nominal.g0(xb[:-1])

    def observer_model(self, xhat: Array) -> tuple[Array, Array]:
        """The paper's ESO model term: the saturated f0(x̂), g0(x̂) (eq. (eso))."""
        nom = self.controller.nominal
        return nom.f0(xhat[:-1]), nom.g0(xhat[:-1])

    def law_derivative(self, t, m, c, u, active):
        xh = c.xhat
        d = self.controller.eso.derivative(xh, m, *self.observer_model(xh), u)
        return ControllerState(d, *_zeros(tuple(c)[1:]))


class OracleLoop(BaselineLoop):
    """Oracle: u0*(x) of the nominal problem, true state, exact cancellation of x_{n+1}.

    ``mode`` is ``"linear"`` (``u0* = -K x``, CARE), ``"theta"`` (eq. (26) with Θ* and the
    unsaturated g0) or ``"callable"`` (``fn(x)``). It measures x and z (:attr:`measures` ``"xz"``)
    and knows the plant's f, g and the disturbance ω(t).
    """

    measures: ClassVar[str] = "xz"

    mode: str = eqx.field(static=True, kw_only=True)
    K: Array | None = eqx.field(default=None, kw_only=True)
    theta: Array | None = eqx.field(default=None, kw_only=True)
    fn: Callable[[Array], Array] | None = eqx.field(static=True, default=None, kw_only=True)

    def u0_star(self, x: Array) -> Array:
        """The nominal optimal policy u0*(x) (eq. (6))."""
        if self.mode == "linear":
            assert self.K is not None
            return -self.K @ x
        if self.mode == "theta":
            assert self.theta is not None
            lr = self.controller.learner
            b = lr.basis.jacobian(x)[:, -1]
            return -0.5 / lr.cost.R * lr.nominal.g0_raw(x) * (b @ self.theta)
        assert self.fn is not None
        return jnp.asarray(self.fn(x), dtype=jnp.float64).reshape(())

    def law_control(self, t: Array, m: Array, c: ControllerState) -> Array:
        p, nom = self.plant, self.controller.nominal
        x, z = m[: p.n], m[p.n :]
        w = p.disturbance(t)
        target = nom.f0_raw(x) + nom.g0_raw(x) * self.u0_star(x)
        return (target - p.f(x, z, w, t)) / p.g(x, z, w, t)


class AdrcLoop(BaselineLoop):
    """Classic linear ADRC (Gao 2003) with the same L and ε as the paper's ESO.

    ``dx̂_i = x̂_{i+1} + (l_i/ε^i)(y - x̂_1)``, ``dx̂_n`` adds ``b0 u``; no f0 in the observer, no
    output saturation. ``u = (-k·x̂_{1..n} - x̂_{n+1})/b0`` with ``s^n + k_n s^{n-1} + ... + k_1 =
    (s + ω_c)^n``. With binomial L (all eigenvalues of E at -1, as in both examples of the paper)
    the observer bandwidth is ω_o = 1/ε.
    """

    b0: Array
    k: Array
    omega_c: Array

    has_observer: ClassVar[bool] = True

    def gains(self) -> Array:
        """Observer gains l_i/ε^i."""
        eso = self.controller.eso
        return eso.L / eso.eps ** jnp.arange(1, eso.order + 1)

    def observer_matrix(self) -> np.ndarray:
        """The linear ESO matrix A - L_ε C (n+1 x n+1); its eigenvalues are eig(E)/ε."""
        Le = np.asarray(self.gains())
        m = Le.shape[0]
        A = np.diag(np.ones(m - 1), 1)
        A[:, 0] -= Le
        return A

    def law_control(self, t: Array, m: Array, c: ControllerState) -> Array:
        xh = c.xhat
        return (-self.k @ xh[:-1] - xh[-1]) / self.b0

    def observer_model(self, xhat: Array) -> tuple[Array, Array]:
        """The linear ESO's model term: f0 = 0, g0 = b0 (a chain of integrators)."""
        return jnp.zeros(()), self.b0

    def observed_total(self, t: Array, s: LoopState, u: Array) -> Array:
        """The ADRC total disturbance ``f + (g - b0) u`` (f0 included: no model in the ESO)."""
        p = self.plant
        w = p.disturbance(t)
        return p.f(s.x, s.z, w, t) + (p.g(s.x, s.z, w, t) - self.b0) * u

    def law_derivative(self, t, m, c, u, active):
        xh = c.xhat
        d = self.controller.eso.derivative(xh, m, *self.observer_model(xh), u)
        return ControllerState(d, *_zeros(tuple(c)[1:]))


# --- construction ------------------------------------------------------------------------------


def bandwidth_gains(omega_c: float, n: int) -> np.ndarray:
    """k with ``s^n + k_n s^{n-1} + ... + k_1 = (s + ω_c)^n`` (all closed-loop poles at -ω_c)."""
    w = V.positive("omega_c", omega_c)
    return np.poly(np.full(n, -w))[1:][::-1].copy()


def lqr_bandwidth(controller: ControlLaw) -> float:
    """(∏|λ_i(A - BK)|)^{1/n}: the geometric-mean pole magnitude of the LQR of the linearised
    nominal model (the default ω_c of :class:`AdrcLoop`: as fast as the optimal design)."""
    A, B = linearize(controller.nominal)
    _, K = care(controller.nominal, controller.learner.cost)
    lam = np.linalg.eigvals(A - B @ K)
    return float(np.exp(np.mean(np.log(np.abs(lam)))))


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _raw_values(nominal: NominalModel, X: Array) -> tuple[Array, Array]:
    return jax.vmap(nominal.f0_raw)(X), jax.vmap(nominal.g0_raw)(X)


def is_linear_nominal(nominal: NominalModel, box: np.ndarray, samples: int = 64) -> bool:
    """True when f0 is linear and g0 constant on random points of the box (raw, unsaturated)."""
    A, B = linearize(nominal)
    rng = np.random.default_rng(0)
    X = rng.uniform(box[:, 0], box[:, 1], size=(samples, nominal.n))
    f0, g0 = (np.asarray(a) for a in _raw_values(nominal, X))
    scale = 1.0 + np.abs(f0).max()
    return bool(
        np.abs(f0 - X @ A[-1]).max() <= 1e-10 * scale
        and np.abs(g0 - B[-1, 0]).max() <= 1e-12 * (1 + abs(B[-1, 0]))
    )


def make_oracle(
    plant: PlantVariant,
    controller: ControlLaw,
    *,
    theta_ref: Any = None,
    box: np.ndarray | None = None,
    u0_star: Callable[[Array], Array] | None = None,
) -> tuple[OracleLoop, str]:
    """The oracle and a note saying where u0* comes from.

    Order: a given ``u0_star(x)``; CARE when the nominal model is linear (exact); eq. (26) with the
    reference weights Θ* (the experiment's V*); else CARE of the linearisation (approximate).
    """
    nom, cost = controller.nominal, controller.learner.cost
    if u0_star is not None:
        V.callable_("u0_star", u0_star)
        return OracleLoop(plant, controller, mode="callable", fn=u0_star, name="oracle"), "given"
    P, K = care(nom, cost)
    linear = box is not None and is_linear_nominal(nom, np.asarray(box))
    if linear:
        loop = OracleLoop(plant, controller, mode="linear", K=jnp.asarray(K[0]), name="oracle")
        return loop, "CARE (linear nominal model: exact)"
    if theta_ref is not None:
        th = V.vector("theta_ref", theta_ref, controller.learner.size)
        loop = OracleLoop(plant, controller, mode="theta", theta=jnp.asarray(th), name="oracle")
        return loop, "eq. (26) with the reference weights Θ* ([reference] theta)"
    loop = OracleLoop(plant, controller, mode="linear", K=jnp.asarray(K[0]), name="oracle")
    return loop, "CARE of the linearised nominal model (APPROXIMATE: nonlinear f0/g0, no Θ*)"


def make_adrc(
    plant: PlantVariant, controller: ControlLaw, omega_c: float | None = None
) -> AdrcLoop:
    """Classic ADRC with b0 = g0(0) and ω_c (default :func:`lqr_bandwidth`)."""
    n = controller.n
    b0 = float(controller.nominal.g0_raw(jnp.zeros(n)))
    if b0 == 0.0:
        raise V.fail("nominal.g0", "g0(0) = 0", "g0(0) != 0 (ADRC uses b0 = g0(0))")
    wc = lqr_bandwidth(controller) if omega_c is None else V.positive("omega_c", omega_c)
    k = bandwidth_gains(wc, n)
    return AdrcLoop(
        plant, controller, jnp.asarray(b0), jnp.asarray(k), jnp.asarray(wc), name="adrc"
    )


def make_lqr_eso(plant: PlantVariant, controller: ControlLaw) -> LqrEsoLoop:
    """LQR + ESO with K from the CARE of the nominal model linearised at 0."""
    _, K = care(controller.nominal, controller.learner.cost)
    return LqrEsoLoop(plant, controller, jnp.asarray(K[0]), name="lqr_eso")
