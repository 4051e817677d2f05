"""The discrete-time ESO of the sampled loop: exact zero-order-hold discretisation, current form.

The ESO of :mod:`esorl._core.observer` (eq. (eso)) is ``dx̂/dt = A x̂ + b (f0 + g0 u) + L_ε (y -
x̂_1)`` with A the chain of integrators (ones on the superdiagonal), b = e_n and L_ε,i = l_i/ε^i;
its error dynamics have the eigenvalues λ_i/ε of E/ε (E = :func:`~esorl._core.observer.
observer_matrix`). Sampled at h with y_k = y(t_k) and u held over each sample, the discrete observer
used here is, at step k,

* prediction (exact ZOH of the linear part, the nominal term held at its value at x̂_{k-1}):
  ``x̂_k^- = Φ(h) x̂_{k-1} + Γ(h) (f0(x̂_{k-1}) + g0(x̂_{k-1}) u_{k-1})``, Φ(h) = exp(A h) (entries
  h^{j-i}/(j-i)!), Γ(h) = ∫_0^h exp(A s) b ds;
* correction with the current measurement (current-estimator form: y_k enters at step k):
  ``x̂_k = x̂_k^- + L_d(h) (y_k - x̂_{k,1}^-)``.

The error of the linear part then obeys ``e_k = (I - L_d C) Φ e_{k-1}``; L_d is placed (Ackermann's
formula for the pair (Φ, CΦ)) so that its eigenvalues are ``exp(λ_i h / ε)``, the continuous
observer's poles mapped exactly by z = e^{sh}. With E's poles all at -1 (the binomial gains of the
paper) and ω_o = 1/ε this is the discrete ESO of Herbst's pyadrc (common-location poles
z = e^{-ω_o h}); as h -> 0, L_d / h -> L_ε, the continuous gains.

Numerics: the gain is computed in the scaled coordinates x̃_i = h^{i-1} x_i, in which Φ = exp(N)
(N the unit chain) does not depend on h, so Ackermann's observability matrix is a constant;
the desired characteristic polynomial is written in powers of (z - 1), with the coefficients of the
characteristic polynomial of W = exp(E h/ε) - I (Faddeev-LeVerrier), so nothing cancels as
h/ε -> 0. Everything is traced in h: one compiled step serves every sample time.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jax import Array

from esorl._core.observer import ESO, observer_matrix

#: The largest ω_o·h (h/ε for E's poles at -1) at which the sampled loop's ultimate bound stayed
#: within 2x of the continuous one, by observer scheme and observer order n+1 — measured by
#: benchmarks/bench_sample_time.py (t_final = 10 s): Example 1 (n+1 = 3) and Example 2 (n+1 = 4).
#: Other orders use the smallest value of the scheme. ``esorl check`` and sampled runs warn above.
SAMPLE_LIMITS: dict[str, dict[int, float]] = {
    "held": {3: 0.8, 4: 0.025},
    "discrete": {3: 4.0, 4: 4.0},
}


def _scaled_constants(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Φ̃ = exp(N) and v = Õ^{-1} e_m, Õ = [CΦ̃; CΦ̃²; ...; CΦ̃^m], in the scaled coordinates."""
    phi = np.zeros((m, m))
    for i in range(m):
        for j in range(i, m):
            phi[i, j] = 1.0 / math.factorial(j - i)
    rows, p = [], phi.copy()
    for _ in range(m):
        rows.append(p[0].copy())
        p = p @ phi
    v = np.linalg.solve(np.array(rows), np.eye(m)[:, -1])
    return phi, v


def _charpoly(W: Array) -> list[Array]:
    """Coefficients c_0..c_m (c_m = 1) of det(sI - W) by Faddeev-LeVerrier."""
    m = W.shape[0]
    eye = jnp.eye(m, dtype=W.dtype)
    c = [jnp.zeros((), W.dtype)] * (m + 1)
    c[m] = jnp.ones((), W.dtype)
    Mk = jnp.zeros_like(W)
    for k in range(1, m + 1):
        Mk = W @ Mk + c[m - k + 1] * eye
        c[m - k] = -jnp.trace(W @ Mk) / k
    return c


def transition(m: int, h: Array) -> tuple[Array, Array]:
    """Φ(h) = exp(A h) and Γ(h) = ∫_0^h exp(A s) e_n ds of the chain of m = n+1 integrators."""
    i = np.arange(m)
    d = i[None, :] - i[:, None]
    fact = np.array([math.factorial(int(k)) if k >= 0 else 1 for k in d.ravel()]).reshape(m, m)
    hp = jnp.power(h, jnp.asarray(np.maximum(d, 0), dtype=float))
    Phi = jnp.where(jnp.asarray(d >= 0), hp / jnp.asarray(fact, dtype=float), 0.0)
    k = (m - 1) - i  # Γ_i = h^{m-1-i}/(m-1-i)! for i <= m-2, 0 for the extended state
    Gam = jnp.where(
        jnp.asarray(i <= m - 2),
        jnp.power(h, jnp.asarray(k, dtype=float))
        / jnp.asarray([math.factorial(int(a)) for a in k]),
        0.0,
    )
    return Phi, Gam


def discrete_gain(eso: ESO, h: Array) -> Array:
    """The current-estimator gain L_d(h) (see the module notes); 0 at h = 0."""
    m = eso.order
    phi, v = _scaled_constants(m)
    E = jnp.diag(jnp.ones(m - 1), 1).at[:, 0].set(-eso.L)
    W = jsl.expm(E * (h / eso.eps)) - jnp.eye(m)
    d = _charpoly(W)  # p(z) = det(zI - exp(E h/ε)) = q(z - 1), q(s) = det(sI - W)
    D = jnp.asarray(phi - np.eye(m))
    acc = jnp.zeros(m)
    Dv = jnp.asarray(v)
    for j in range(m + 1):  # q(Φ̃) v = Σ_j d_j D^j v
        acc = acc + d[j] * Dv
        Dv = D @ Dv
    scale = jnp.power(jnp.where(h > 0, h, 1.0), jnp.arange(m, dtype=float))
    return jnp.where(h > 0, acc / scale, 0.0)


def predict(eso: ESO, xhat: Array, f0: Array, g0: Array, u: Array, h: Array) -> Array:
    """x̂^- = Φ(h) x̂ + Γ(h) (f0 + g0 u): the model over one sample, u and f0, g0 held."""
    Phi, Gam = transition(eso.order, h)
    return Phi @ xhat + Gam * (f0 + g0 * u)


def correct(eso: ESO, xpred: Array, y: Array, h: Array) -> Array:
    """x̂ = x̂^- + L_d(h) (y - x̂^-_1): the measurement y_k folded in at step k."""
    return xpred + discrete_gain(eso, h) * (y - xpred[0])


def sample_limit(observer: str, order: int) -> float:
    """The largest ω_o·h (see :func:`sample_ratio`) measured safe for the scheme and order n+1."""
    lims = SAMPLE_LIMITS["discrete" if observer == "discrete" else "held"]
    return lims.get(order, min(lims.values()))


def sample_time_warning(eso: ESO, h: float, observer: str) -> str | None:
    """A warning when the sample time ``h`` is too large for the observer scheme, else None."""
    q = sample_ratio(eso, h)
    lim = sample_limit(observer, eso.order)
    if q <= lim:
        return None
    h_lim = h * lim / q
    tip = (
        ' (the discrete ESO, [loop] observer = "discrete", allows more)'
        if observer == "held"
        else ""
    )
    return (
        f"sample time h = {h:g} s is too large for the {observer} observer: ω_o·h = {q:.3g} > "
        f"{lim:g}, i.e. h > {h_lim:.3g} s, beyond which the sampled loop's ultimate bound "
        f"grew past 2x the continuous one (order n+1 = {eso.order}; Examples 1 and 2, "
        "benchmarks/bench_sample_time.py)" + tip
    )


def sample_ratio(eso: ESO, h: float) -> float:
    """ω_o·h: h times the fastest observer pole magnitude max|λ_i(E)|/ε."""
    lam = np.abs(np.linalg.eigvals(observer_matrix(np.asarray(eso.L)))).max()
    return float(h * lam / float(eso.eps))
