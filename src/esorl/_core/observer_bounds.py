"""What the ESO theory allows the innovation y - x̂_1 to be, for given ε, L and M_{n+1}.

The derivation is in ``docs/observer-health.md``. In short: with e = x - x̂ (x_{n+1} the total
uncertainty of eq. (8)) the ESO error is linear,

    ė_i = e_{i+1} - (l_i/ε^i) e_1  (i <= n),   ė_{n+1} = ẋ_{n+1} - (l_{n+1}/ε^{n+1}) e_1,

so, from x_{n+1} to the innovation e_1 = y - x̂_1, e_1 = ε^{n+1} s / p(εs) · x_{n+1} with
p(σ) = σ^{n+1} + l_1 σ^n + ... + l_{n+1} (the characteristic polynomial of E). The impulse
response of s/p(εs) is (1/ε²) f(t/ε), f that of σ/p(σ), so for every t past the start-up
transient

    |y(t) - x̂_1(t)| <= ε^n ‖f‖_1 sup_t |x_{n+1}| <= ε^n ‖f‖_1 M_{n+1},

M_{n+1} the bound of the total uncertainty (eq. (28), checked against sup_X |Δf + Δg u| by
``esorl check``). A measurement error w (noise, or the sampled loop's held y) reaches the
innovation through the sensitivity σ^{n+1}/p(σ): at most ‖s‖_1 sup|w| more. For L = [3, 3, 1]
(all poles at -1) f(τ) = (τ - τ²/2) e^{-τ} and ‖f‖_1 = 4 e^{-2} = 0.541 (:func:`response_l1`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

#: The factor on the theoretical bound ε^n ‖f‖_1 M_{n+1} above which the innovation counts as
#: too large: the bound is on the total uncertainty the observer sees, x_{n+1} plus the model
#: terms f0(x) - f0(x̂) + (g0(x) - g0(x̂)) u of its n-th line, which are small only once it tracks.
INNOVATION_MARGIN = 2.0

#: Standard deviations of the measurement noise allowed on top (white noise: 5σ is exceeded once
#: in about 1.7 million samples).
NOISE_SIGMAS = 5.0


def _companion(L: np.ndarray) -> np.ndarray:
    """A of the controllable canonical form of 1/p(σ), p(σ) = σ^m + l_1 σ^{m-1} + ... + l_m."""
    m = L.size
    A = np.diag(np.ones(m - 1), 1)
    A[-1, :] = -L[::-1]
    return A


def _propagate(A: np.ndarray, v0: np.ndarray) -> tuple[np.ndarray, float]:
    """Samples of e^{Aτ} v0, columns at τ = k h, h = 0.002/ρ(A) (RK4's transition matrix,
    doubled: [V, Φ^k V]), long enough for the slowest eigenvalue of the Hurwitz A to decay to
    about e^{-40}; and h."""
    lam = np.linalg.eigvals(A)
    slow = float(-lam.real.max())
    if not slow > 0:
        raise ValueError(f"{A.tolist()} is not Hurwitz")
    m = A.shape[0]
    h = 0.002 / float(np.abs(lam).max())
    steps = int(min(2**22, 2 ** math.ceil(math.log2((40.0 + 4 * m) / slow / h))))
    hA = h * A
    P = np.eye(m) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24  # RK4
    V = np.asarray(v0, dtype=float).reshape(m, 1)
    while V.shape[1] < steps:
        V = np.concatenate([V, P @ V], axis=1)
        P = P @ P
    return V, h


def _impulse(L: ArrayLike, C: np.ndarray) -> tuple[np.ndarray, float]:
    """Samples of C e^{Aτ} B (B = e_m), the impulse response of (C·[1, σ, ..., σ^{m-1}]) / p(σ),
    and their step."""
    Lv = np.asarray(L, dtype=float).reshape(-1)
    B = np.zeros(Lv.size)
    B[-1] = 1.0
    V, h = _propagate(_companion(Lv), B)
    return C @ V, h


def _l1(samples: np.ndarray, h: float) -> float:
    a = np.abs(samples)
    return float(h * (a.sum() - 0.5 * (a[0] + a[-1])))


def response_l1(L: ArrayLike) -> float:
    """‖f‖_1, f the impulse response of σ/p(σ): the gain from the total uncertainty to the
    innovation in units of ε^n (module notes)."""
    m = np.asarray(L).size
    C = np.zeros(m)
    C[1] = 1.0
    return _l1(*_impulse(L, C))


def sensitivity_l1(L: ArrayLike) -> float:
    """‖s‖_1 of the ESO's sensitivity σ^m/p(σ) = 1 - (l_1 σ^{m-1} + ... + l_m)/p(σ): the gain
    from a measurement error to the innovation (1 for the direct term, plus the rest)."""
    Lv = np.asarray(L, dtype=float).reshape(-1)
    C = -Lv[::-1]
    return 1.0 + _l1(*_impulse(Lv, C))


def innovation_bound(L: ArrayLike, eps: float, M_ext: float, *, measurement: float = 0.0) -> float:
    """The largest |y - x̂_1| a tracking observer shows past the start-up transient:
    :data:`INNOVATION_MARGIN` · ε^n ‖f‖_1 M_{n+1} + ‖s‖_1 · ``measurement`` (a bound on the
    measurement error: noise, the sampled loop's held y). ``inf`` when M_{n+1} is not given."""
    Lv = np.asarray(L, dtype=float).reshape(-1)
    n = Lv.size - 1
    if not math.isfinite(M_ext):
        return math.inf
    out = INNOVATION_MARGIN * float(eps) ** n * response_l1(Lv) * float(M_ext)
    if measurement > 0:
        out += sensitivity_l1(Lv) * float(measurement)
    return out


def rate_bound(L: ArrayLike, eps: float, M_ext: float) -> float:
    """The fastest mean rate of change of x̂_{n+1} a tracking observer shows past the start-up
    transient, over any window: :data:`INNOVATION_MARGIN` · l_{n+1} ‖f‖_1 M_{n+1} / ε.

    The last line of the ESO has no model term, so x̂_{n+1} = l_{n+1}/p(εs) · σ (σ the total
    uncertainty the observer sees) and dx̂_{n+1}/dt = (l_{n+1}/ε) · (εs)/p(εs) · σ: the impulse
    response of (εs)/p(εs) is (1/ε) f(t/ε), of L1 norm ‖f‖_1, so
    |dx̂_{n+1}/dt| <= l_{n+1} ‖f‖_1 sup|σ| / ε <= l_{n+1} ‖f‖_1 M_{n+1} / ε at every t, whatever
    the frequency of σ, and so is the mean over a window (the total variation over its length).
    A disturbance the ESO tracks (|σ| <= M_{n+1}) cannot exceed it; a loop that rings through
    the cancellation u = û0 - x̄_{n+1}/g0 (eq. (27)) does (``docs/observer-health.md``).
    ``inf`` when M_{n+1} is not given."""
    Lv = np.asarray(L, dtype=float).reshape(-1)
    if not math.isfinite(M_ext):
        return math.inf
    return INNOVATION_MARGIN * float(Lv[-1]) * response_l1(Lv) * float(M_ext) / float(eps)


def noise_rate(L: ArrayLike, eps: float, std: float, h: float, every: int = 1) -> float:
    """The mean rate of change white measurement noise of standard deviation ``std``, one value
    per sample of length ``h``, gives x̂_{n+1} seen every ``every`` samples (the saved grid),
    times :data:`INNOVATION_MARGIN`.

    The ESO is linear in y: with y held over each sample (zero-order hold) its linear part
    x̂' = (A - L_ε C) x̂ + L_ε y (A the integrator chain, L_ε = [l_i/ε^i], C = e_1ᵀ) steps by
    Φ = e^{(A - L_ε C) h}, Γ = ∫_0^h e^{(A - L_ε C) s} ds L_ε; a noise sample moves x̂_{n+1} by
    g_j = e_{n+1}ᵀ Φ^j Γ j samples later, so its change over m = ``every`` samples is
    Σ_j d_j w_{k-j}, d_j = g_j - g_{j-m}: Gaussian with standard deviation std ‖d‖_2, of mean
    absolute value √(2/π) std ‖d‖_2, over the time m h. The model terms (f0, g0 u: slow) are
    left out; band-limited noise of the same σ moves x̂_{n+1} less."""
    from scipy.linalg import expm

    Lv = np.asarray(L, dtype=float).reshape(-1)
    n1 = Lv.size
    if not (std > 0 and h > 0):
        return 0.0
    m = max(1, int(every))
    Le = Lv / float(eps) ** np.arange(1, n1 + 1)
    Acl = np.diag(np.ones(n1 - 1), 1)
    Acl[:, 0] -= Le
    big = expm(np.block([[Acl * h, (Le * h)[:, None]], [np.zeros((1, n1 + 1))]]))
    Phi, v = big[:n1, :n1], big[:n1, n1]
    slow = float(-np.linalg.eigvals(Acl).real.max())
    K = int(min(2**20, max(16, math.ceil((40.0 + 4 * n1) / slow / h)))) + m
    g = np.empty(K)
    for j in range(K):
        g[j] = v[-1]
        v = Phi @ v
    d = g - np.concatenate([np.zeros(m), g[:-m]])
    rate = math.sqrt(2.0 / math.pi) * float(std) * float(np.linalg.norm(d)) / (m * h)
    return INNOVATION_MARGIN * rate


def peaking_time(L: ArrayLike, eps: float, e0: ArrayLike, bound: float, row: int = 0) -> float:
    """The time after which the start-up transient of the observer error e_r = x_r - x̂_r
    (``row`` r - 1; default the innovation e_1), from initial errors at most ``e0``
    (|x_i(0) - x̂_i(0)|, i = 1..n+1), stays below ``bound``: the first t with
    Σ_i |[e^{Eτ}]_{ri}| ε^{i-r} e0_i <= bound for all later τ = t/ε (the scaled error
    η_i = e_i/ε^{n+1-i} obeys ε η̇ = E η + ...)."""
    Lv = np.asarray(L, dtype=float).reshape(-1)
    m = Lv.size
    e = np.asarray(e0, dtype=float).reshape(-1) * float(eps) ** (np.arange(m) - row)
    E = np.diag(np.ones(m - 1), 1)
    E[:, 0] = -Lv
    start = np.zeros(m)
    start[row] = 1.0
    V, h = _propagate(E.T, start)  # a row of e^{Eτ} evolves with Eᵀ
    env = np.abs(V).T @ e  # Σ_i |[e^{Eτ}]_{ri}| ε^{i-r} e0_i at τ = k h
    above = np.nonzero(~(env <= bound))[0]
    return 0.0 if above.size == 0 else float((above[-1] + 1) * h * eps)
