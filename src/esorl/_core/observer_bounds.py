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
