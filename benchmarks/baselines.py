"""Two baselines of the closed loop, written from the paper and independent of esorl's code.

* :func:`simulate_numpy_rk4`: a straightforward NumPy implementation of plant (eq. (1)), ESO
  (eq. (eso)) with saturated output (eq. (28)), learning laws (eq. (15)-(17)) and control (eq.
  (27)), integrated with fixed-step classical RK4 (dt = 1e-3). The switch of eq. (16) is located
  inside the step where ‖Γ‖ crosses ς1 (bisection on the sub-step), then Γ stays frozen.
* :func:`simulate_python_control`: the same right-hand side as a python-control ``nlsys``,
  simulated with ``input_output_response`` (SciPy RK45, rtol 1e-6, atol 1e-8); there the indicator
  of eq. (16) is evaluated literally in the right-hand side.

Problems (:func:`example1`, :func:`example2`) are plain dicts of NumPy functions and numbers,
typed in from Section IV of the paper (Example 2 with the M_i of ``examples/example2.toml``).
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import numpy as np


def s(nu: np.ndarray, eps: float) -> np.ndarray:
    """The smooth saturation s(ν) of Section III-A (odd, C¹)."""
    a = np.abs(nu)
    mid = a + (a - 1.0) / eps - (a * a - 1.0) / (2.0 * eps)
    return np.sign(nu) * np.where(a <= 1.0, a, np.where(a <= 1.0 + eps, mid, 1.0 + 0.5 * eps))


def sat(v, M, eps):
    """M s(v/M) (eq. (28))."""
    return M * s(np.asarray(v) / M, eps)


def quadratic_basis(n: int, pairs: list[tuple[int, int]]):
    """φ(x) = [x_i x_j for (i, j) in pairs] and φ_x, for x of shape (..., n)."""

    def phi_x(x: np.ndarray) -> np.ndarray:  # (..., l, n)
        out = np.zeros(x.shape[:-1] + (len(pairs), n))
        for k, (i, j) in enumerate(pairs):
            out[..., k, i] += x[..., j]
            out[..., k, j] += x[..., i]
        return out

    return phi_x


def grid(box: list[list[float]], a: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, a) for lo, hi in box]
    return np.array(list(itertools.product(*axes)), dtype=float)


def example1(points: int = 5) -> dict[str, Any]:
    """Example 1 (Section IV-A), known basis [x1², x1x2, x2²], a×a grid over [-2, 2]²."""

    def f0(x):
        return (
            -x[..., 0]
            - 1.5 * x[..., 1]
            + 0.5 * (x[..., 0] + x[..., 1]) * (np.cos(2 * x[..., 0]) + 2) ** 2
        )

    def g0(x):
        return np.cos(2 * x[..., 0]) + 2

    def f(x, z, w):
        return (
            -x[0] - 2.5 * x[1] + w + z[0] ** 2 + 0.5 * (x[0] + x[1]) * (np.cos(2 * x[0]) + 2) ** 2
        )

    def g(x, z, w):
        return np.cos(2 * x[0]) + 2 + np.sin(x[0]) * w

    def fz(x, z, w):
        return np.array([-(x[1] ** 2 + w**2) * z[0]])

    return dict(
        n=2, p=1, f=f, g=g, fz=fz, w=lambda t: 0.5 * math.sin(t), f0=f0, g0=g0, Mf=6.5, Mg=3.0,
        Q=np.array([[2.0, 1.0], [1.0, 1.0]]), R=1.0, L=np.array([3.0, 3.0, 1.0]), eps=0.02,
        M=np.array([2.0, 2.0, 2.0]), phi_x=quadratic_basis(2, [(0, 0), (0, 1), (1, 1)]),
        points=grid([[-2, 2], [-2, 2]], points), lv1=1.0, lv2=5.0, lc1=100.0, lc2=0.1,
        gamma=0.5, beta=100.0, sigma1=2000.0, Gamma0=100.0, theta0=np.full(3, 0.5),
        x0=np.array([1.5, 1.5]), z0=np.array([1.0]), xhat0=np.zeros(3),
    )  # fmt: skip


def example2(points: int = 5) -> dict[str, Any]:
    """Example 2 (Section IV-B): m = 1, b = 1, τ = 0.1, ω = 0.2 sin t, a×a×a grid."""

    def f0(x):
        return -10.0 * x[..., 1] - 11.0 * x[..., 2]

    def g0(x):
        return np.full(np.shape(x)[:-1], 10.0)

    pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    return dict(
        n=3, p=0, f=lambda x, z, w: -10.0 * x[1] - 11.0 * x[2] + 10.0 * w,
        g=lambda x, z, w: 10.0, fz=lambda x, z, w: np.zeros(0), w=lambda t: 0.2 * math.sin(t),
        f0=f0, g0=g0, Mf=70.0, Mg=11.0, Q=np.eye(3), R=1.0, L=np.array([4.0, 6.0, 4.0, 1.0]),
        eps=0.01, M=np.array([1.5, 1.5, 7.5, 3.0]), phi_x=quadratic_basis(3, pairs),
        points=grid([[-1, 1], [-1, 1], [-5, 5]], points), lv1=1.0, lv2=5.0, lc1=100.0,
        lc2=0.1, gamma=0.5, beta=100.0, sigma1=2000.0, Gamma0=100.0,
        theta0=np.random.default_rng(0).uniform(0.0, 2.0, size=6),
        x0=np.array([0.5, 0.5, 4.0]), z0=np.zeros(0), xhat0=np.zeros(4),
    )  # fmt: skip


class ClosedLoopNumpy:
    """The closed-loop right-hand side on a flat state [x, z, x̂, Θv, Θc, vec Γ, J]."""

    def __init__(self, pb: dict[str, Any]):
        self.pb = pb
        n, p = pb["n"], pb["p"]
        self.l = pb["theta0"].size
        l = self.l
        self.sl = {}
        k = 0
        for name, size in (("x", n), ("z", p), ("xh", n + 1), ("tv", l), ("tc", l), ("G", l * l),
                           ("J", 1)):  # fmt: skip
            self.sl[name] = slice(k, k + size)
            k += size
        self.size = k
        self.grid = self._point(pb["points"])  # constant: the data points do not move

    def y0(self) -> np.ndarray:
        pb = self.pb
        y = np.zeros(self.size)
        y[self.sl["x"]] = pb["x0"]
        y[self.sl["z"]] = pb["z0"]
        y[self.sl["xh"]] = pb["xhat0"]
        y[self.sl["tv"]] = pb["theta0"]
        y[self.sl["tc"]] = pb["theta0"]
        y[self.sl["G"]] = (pb["Gamma0"] * np.eye(self.l)).ravel()
        return y

    def gamma(self, y: np.ndarray) -> np.ndarray:
        return y[self.sl["G"]].reshape(self.l, self.l)

    def gamma_norm(self, y: np.ndarray) -> float:
        G = self.gamma(y)
        return float(np.linalg.eigvalsh(0.5 * (G + G.T))[-1])

    def _f0(self, x):
        pb = self.pb
        return sat(pb["f0"](x), pb["Mf"], pb["eps"])

    def _g0(self, x):
        pb = self.pb
        return sat(pb["g0"](x), pb["Mg"], pb["eps"])

    def _point(self, x):
        """The parts of eq. (15)-(17) that depend on the point only: φ_x, φ_x B, g0, f0, Q(x)."""
        pb = self.pb
        phix = pb["phi_x"](x)  # (..., l, n)
        q = np.einsum("...i,ij,...j->...", x, pb["Q"], x)
        return phix, phix[..., -1], self._g0(x), self._f0(x), q, x[..., 1:]

    def _terms(self, pt, tv, tc, G):
        """μ, δ, ρ, G Θc, û0 at points (precomputed by :meth:`_point`)."""
        pb = self.pb
        phix, b, g0, f0, q, chain = pt
        u0 = -0.5 / pb["R"] * g0 * (b @ tc)  # eq. (26)
        # μ = φ_x [A x + B (f0 + g0 û0)]
        mu = phix[..., :-1] @ chain[..., None] if chain.shape[-1] else 0.0
        mu = (mu[..., 0] if chain.shape[-1] else 0.0) + b * (f0 + g0 * u0)[..., None]
        delta = mu @ tv + q + pb["R"] * u0**2
        rho = 1.0 + pb["gamma"] * ((mu @ G) * mu).sum(-1)
        g_tc = (g0 * g0 / pb["R"] * (b @ tc))[..., None] * b
        return mu, delta, rho, g_tc, u0

    def rhs(self, t: float, y: np.ndarray, active: bool | None) -> np.ndarray:
        pb, sl = self.pb, self.sl
        n = pb["n"]
        x, z, xh = y[sl["x"]], y[sl["z"]], y[sl["xh"]]
        tv, tc, G = y[sl["tv"]], y[sl["tc"]], self.gamma(y)
        w = pb["w"](t)
        xb = sat(xh, pb["M"], pb["eps"])
        mu, delta, rho, g_tc, u0 = self._terms(self._point(xb[:n]), tv, tc, G)
        u = u0 - xb[n] / self._g0(xb[:n])  # eq. (27)
        dy = np.empty_like(y)
        dx = np.empty(n)
        dx[:-1] = x[1:]
        dx[-1] = pb["f"](x, z, w) + pb["g"](x, z, w) * u
        dy[sl["x"]] = dx
        dy[sl["z"]] = pb["fz"](x, z, w)
        # ESO: x̂_i' = x̂_{i+1} + l_i/ε^i (y - x̂_1), the n-th line with f0(x̂) + g0(x̂) u
        inj = pb["L"] / pb["eps"] ** np.arange(1, n + 2) * (x[0] - xh[0])
        dxh = np.append(xh[1:], 0.0) + inj
        dxh[n - 1] += self._f0(xh[:n]) + self._g0(xh[:n]) * u
        dy[sl["xh"]] = dxh
        # learning, eq. (15)-(17)
        N = pb["points"].shape[0]
        mi, di, ri, gi, _ = self._terms(self.grid, tv, tc, G)
        dtv = -pb["lv1"] * G @ (mu * delta / rho) - pb["lv2"] / N * G @ (
            mi * (di / ri)[:, None]
        ).sum(0)
        Gm = G @ mu
        dG = pb["beta"] * G - pb["lv1"] * np.outer(Gm, Gm) / rho**2
        if active is None:
            active = self.gamma_norm(y) <= pb["sigma1"]
        if not active:
            dG = np.zeros_like(dG)
        dtc = (
            -pb["lc1"] * (tc - tv) - pb["lc2"] * tc + pb["lv1"] / (4 * rho) * g_tc * (mu @ tv)
            + pb["lv2"] / (4 * N) * (gi * ((mi @ tv) / ri)[:, None]).sum(0)
        )  # fmt: skip
        dy[sl["tv"]] = dtv
        dy[sl["tc"]] = dtc
        dy[sl["G"]] = dG.ravel()
        dy[sl["J"]] = x @ pb["Q"] @ x + pb["R"] * u0**2
        return dy


def _rk4(sys: ClosedLoopNumpy, t: float, y: np.ndarray, h: float, active: bool) -> np.ndarray:
    k1 = sys.rhs(t, y, active)
    k2 = sys.rhs(t + h / 2, y + h / 2 * k1, active)
    k3 = sys.rhs(t + h / 2, y + h / 2 * k2, active)
    k4 = sys.rhs(t + h, y + h * k3, active)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate_numpy_rk4(pb: dict[str, Any], t_final: float = 20.0, dt: float = 1e-3,
                       save_every: int = 10) -> dict[str, Any]:  # fmt: skip
    """Fixed-step RK4; returns t, y (saved every ``save_every`` steps), freeze time, wall time."""
    sys = ClosedLoopNumpy(pb)
    y = sys.y0()
    steps = int(round(t_final / dt))
    ts, ys = [0.0], [y.copy()]
    active, t_freeze = True, math.inf
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        if active:
            y_new = _rk4(sys, t, y, dt, True)
            if sys.gamma_norm(y_new) > pb["sigma1"]:  # locate the switch inside the step
                lo, hi = 0.0, 1.0
                for _ in range(45):
                    mid = 0.5 * (lo + hi)
                    if sys.gamma_norm(_rk4(sys, t, y, mid * dt, True)) > pb["sigma1"]:
                        hi = mid
                    else:
                        lo = mid
                y_mid = _rk4(sys, t, y, lo * dt, True)
                t_freeze = t + lo * dt
                y_new = _rk4(sys, t_freeze, y_mid, (1 - lo) * dt, False)
                active = False
        else:
            y_new = _rk4(sys, t, y, dt, False)
        y = y_new
        if (k + 1) % save_every == 0:
            ts.append((k + 1) * dt)
            ys.append(y.copy())
    wall = time.perf_counter() - t0
    return dict(t=np.array(ts), y=np.array(ys), sys=sys, t_freeze=t_freeze, wall_s=wall,
                n_rhs=4 * steps)  # fmt: skip


def simulate_python_control(pb: dict[str, Any], t_final: float = 20.0, save_dt: float = 0.01,
                            rtol: float = 1e-6, atol: float = 1e-8) -> dict[str, Any]:  # fmt: skip
    """python-control ``nlsys`` + ``input_output_response`` (RK45; literal indicator)."""
    import control as ct

    sys = ClosedLoopNumpy(pb)
    calls = [0]

    def upd(t, x, u, params):
        calls[0] += 1
        return sys.rhs(t, x, None)

    nl = ct.nlsys(upd, None, inputs=0, states=sys.size, outputs=sys.size, name="esorl_loop")
    T = np.linspace(0.0, t_final, int(round(t_final / save_dt)) + 1)
    t0 = time.perf_counter()
    resp = ct.input_output_response(
        nl, T, 0.0, sys.y0(), solve_ivp_method="RK45",
        solve_ivp_kwargs=dict(rtol=rtol, atol=atol), return_states=True,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    return dict(t=np.asarray(resp.time), y=np.asarray(resp.states).T, sys=sys, wall_s=wall,
                n_rhs=calls[0])  # fmt: skip
