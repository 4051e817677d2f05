"""A plain NumPy transcription of one sample of the esorl controller (the baseline of
``bench_step.py``): the same discretisation as ``esorl.Controller.step`` (esorl/_loops/sampled.py),
written from the equations with NumPy arrays and the experiment's expressions lambdified by sympy
for NumPy, without JAX and without esorl's code paths.

One sample: u = eq. (27) from the state through the actuator model (none here), then ``k`` RK4
sub-steps of the ESO (held scheme; the discrete scheme corrects x̂ first and holds it) and the
learning laws (eq. (15)-(17), or the law "pi": least-squares policy evaluation, dΘc/dt = -k(Θc -
Θv*), the discount law of α), with the eq. (16) switch located by 60 bisections.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
import sympy as sp

import esorl
from esorl._loops.ccode import expressions

PI_DISCOUNTS_MARGIN = 0.5
PI_POSITIVITY_MARGIN = 1e-3  # η of law "pi"'s positivity floor (esorl._core.law_pi)


def _sat(v, M, eps):
    v = np.asarray(v, dtype=float)
    M = np.broadcast_to(np.asarray(M, dtype=float), v.shape)
    fin = np.isfinite(M)
    m = np.where(fin, M, 1.0)
    nu = v / m
    a = np.abs(nu)
    mid = a + (a - 1.0) / eps - (a * a - 1.0) / (2.0 * eps)
    out = np.where(a <= 1.0, a, np.where(a <= 1.0 + eps, mid, 1.0 + 0.5 * eps))
    return np.where(fin, m * np.sign(nu) * out, v)


class NumpyController:
    """One controller of an experiment (``law``: "paper" or "pi"; ``observer``)."""

    def __init__(self, exp: esorl.Experiment, observer: str = "discrete"):
        law = exp.controller
        lr = law.learner
        self.law_name, self.observer = lr.law_name, observer
        n, l = law.n, lr.size
        self.n, self.l, self.m = n, l, n + 1
        ex = expressions(exp.config, n)
        xs = sp.symbols(" ".join(f"x{i + 1}" for i in range(n)), real=True)
        xs = xs if isinstance(xs, tuple) else (xs,)
        self._f0 = sp.lambdify(xs, ex["f0"], "numpy")
        self._g0 = sp.lambdify(xs, ex["g0"], "numpy")
        Qm = None if ex["Q"] is not None else np.asarray(lr.cost.Q_matrix)
        self._Q = (
            (lambda *x: np.einsum("i...,ij,j...->...", np.array(x), Qm, np.array(x)))
            if (Qm is not None)
            else sp.lambdify(xs, ex["Q"], "numpy")
        )
        self._phi = sp.lambdify(xs, ex["basis"], "numpy")
        J = [[sp.diff(e, s) for s in xs] for e in ex["basis"]]
        self._jac = sp.lambdify(xs, J, "numpy")
        eso, k = law.eso, lr.gains
        self.L, self.eps = np.asarray(eso.L, float), float(eso.eps)
        self.Leps = self.L / self.eps ** np.arange(1, self.m + 1)
        self.M, self.sat_eps = np.asarray(eso.M, float), float(eso.sat_eps)
        nom = lr.nominal
        self.Mf, self.Mg, self.nsat = float(nom.Mf), float(nom.Mg), float(nom.sat_eps)
        self.R = float(lr.cost.R)
        self.k = {key: float(getattr(k, key)) for key in
                  ("lambda_v1", "lambda_v2", "lambda_c1", "lambda_c2", "gamma", "beta",
                   "gamma_bound")}  # fmt: skip
        pi = lr.law if lr.law_name == "pi" else None
        self.pi_rate = float(pi.rate) if pi is not None else 0.0
        self.kappa = float(pi.discount_rate) if pi is not None else 0.0
        P = np.asarray(lr.points, float)
        self.P, self.N = P, P.shape[0]
        self.r2 = np.sum(P**2, axis=1)
        # the grid's constants of eq. (15)-(17)
        Jp = self._jacs(P)  # (N, l, n)
        drift = np.concatenate([P[:, 1:], self.f0(P.T)[:, None]], axis=1)
        self.ga = np.einsum("nij,nj->ni", Jp, drift)
        self.gb = Jp[:, :, -1]
        self.gg0 = self.g0(P.T)
        self.gq = np.broadcast_to(self._Q(*P.T), (self.N,))
        self.gphi = np.stack([np.broadcast_to(v, (self.N,)) for v in self._phi(*P.T)], axis=1)
        s0 = exp.state0
        self.s = np.concatenate([np.asarray(s0.xhat, float), np.asarray(s0.theta_v, float),
                                 np.asarray(s0.theta_c, float),
                                 np.asarray(s0.Gamma, float).ravel(),
                                 np.asarray(s0.alpha, float).ravel()[:1] if lr.law_name == "pi"
                                 else np.zeros(1)])  # fmt: skip
        self.active = self.gnorm(self.s[self._G]) < self.k["gamma_bound"]
        self.u, self.t, self.h_prev = 0.0, 0.0, 0.0
        m = self.m
        phi = np.array([[1.0 / math.factorial(j - i) if j >= i else 0.0 for j in range(m)]
                        for i in range(m)])  # fmt: skip
        rows, p = [], phi.copy()
        for _ in range(m):
            rows.append(p[0].copy())
            p = p @ phi
        self.ack_v = np.linalg.solve(np.array(rows), np.eye(m)[:, -1])
        self.ack_D = phi - np.eye(m)
        self._ld_h, self._ld = None, None

    # slices of the state vector
    @property
    def _G(self):
        m, l = self.m, self.l
        return slice(m + 2 * l, m + 2 * l + l * l)

    def f0(self, x):
        return _sat(np.broadcast_to(self._f0(*x[: self.n]), np.shape(x[0])), self.Mf, self.nsat)

    def g0(self, x):
        return _sat(np.broadcast_to(self._g0(*x[: self.n]), np.shape(x[0])), self.Mg, self.nsat)

    def _jacs(self, P):
        J = self._jac(*P.T)
        return np.stack([np.stack([np.broadcast_to(np.asarray(J[i][j], float), (len(P),))
                                   for j in range(self.n)], -1)
                         for i in range(self.l)], 1)  # fmt: skip

    @staticmethod
    def gnorm(Gflat):
        l = int(round(math.sqrt(Gflat.size)))
        G = Gflat.reshape(l, l)
        return float(np.linalg.eigvalsh(0.5 * (G + G.T))[-1])

    # --- the learning laws ----------------------------------------------------------------
    def _terms(self, a, b, g0, q, tv, tc, G):
        s = b @ tc
        u0 = -0.5 / self.R * g0 * s
        mu = a + (g0 * u0)[..., None] * b
        delta = mu @ tv + q + self.R * u0 * u0
        rho = 1.0 + self.k["gamma"] * np.einsum("...i,ij,...j->...", mu, G, mu)
        g_theta = ((g0 * g0 / self.R) * s)[..., None] * b
        return mu, delta, rho, g_theta

    def _point(self, x):
        J = np.asarray(self._jac(*x), dtype=float)
        drift = np.concatenate([x[1:], [float(self.f0(x))]])
        return J @ drift, J[:, -1], float(self.g0(x)), float(self._Q(*x))

    def learning(self, xb, s, active):
        m, l, k = self.m, self.l, self.k
        tv, tc = s[m : m + l], s[m + l : m + 2 * l]
        G = s[self._G].reshape(l, l)
        a, b, g0, q = self._point(xb)
        ds = np.zeros_like(s)
        if self.law_name == "pi":
            zero = np.zeros(l)
            mu_t, d_t, rho_t, _ = self._terms(a, b, g0, q, zero, tc, G)
            mu_i, d_i, rho_i, _ = self._terms(self.ga, self.gb, self.gg0, self.gq, zero, tc, G)
            alpha = s[-1]
            phit = np.asarray(self._phi(*xb), dtype=float)
            mt = mu_t - alpha * phit
            mi = mu_i - alpha * self.gphi
            wi = (k["lambda_v2"] / self.N) / rho_i
            H = (k["lambda_v1"] / rho_t) * np.outer(mt, mt) + (mi * wi[:, None]).T @ mi
            h = (k["lambda_v1"] / rho_t) * d_t * mt + (mi * (wi * d_i)[:, None]).sum(0)
            ridge = 1e-10 * np.trace(H) / l
            target = np.linalg.solve(H + ridge * np.eye(l), ridge * tc - h)
            ds[m + l : m + 2 * l] = -self.pi_rate * (tc - target)
            ds[m : m + l] = -k["lambda_c1"] * (tv - target)
            mu, _, rho, _ = self._terms(a, b, g0, q, tv, tc, G)
            V, Vdot, r = self.gphi @ tc, mu_i @ tc, np.maximum(d_i, 1e-300)
            nz = self.r2 > 0
            ell = np.min(np.where(nz, (alpha * V - Vdot) / r, np.inf))
            # the floor eta Vbar |x|^2 of law pi's positivity test (relative to V_c)
            per_r2 = (
                PI_POSITIVITY_MARGIN
                * max(np.sum(np.abs(V[nz])), 1e-300)
                / max(np.sum(self.r2[nz]), 1e-300)
            )
            pos = np.min(np.where(nz, V / (per_r2 * np.where(nz, self.r2, 1.0)), np.inf))
            gate = np.clip(min(ell / PI_DISCOUNTS_MARGIN, pos - 1.0), 0.0, 1.0)
            ds[-1] = -self.kappa * gate * alpha
        else:
            mu, delta, rho, g_th = self._terms(a, b, g0, q, tv, tc, G)
            mu_i, d_i, rho_i, g_i = self._terms(self.ga, self.gb, self.gg0, self.gq, tv, tc, G)
            grid_sum = (mu_i * (d_i / rho_i)[:, None]).sum(0)
            ds[m : m + l] = G @ (-k["lambda_v1"] * mu * (delta / rho)
                                 - (k["lambda_v2"] / self.N) * grid_sum)  # fmt: skip
            actor_grid = (g_i * ((mu_i @ tv) / rho_i)[:, None]).sum(0)
            ds[m + l : m + 2 * l] = (
                -k["lambda_c1"] * (tc - tv) - k["lambda_c2"] * tc
                + k["lambda_v1"] / (4.0 * rho) * g_th * (mu @ tv)
                + k["lambda_v2"] / (4.0 * self.N) * actor_grid
            )  # fmt: skip
        Gm = G @ mu
        dG = k["beta"] * G - k["lambda_v1"] * np.outer(Gm, Gm) / rho**2
        ds[self._G] = dG.ravel() if active else 0.0
        return ds

    def derivative(self, s, y, u, active, hold):
        m = self.m
        xh = s[:m]
        if hold:
            ds = self.learning(_sat(xh, self.M, self.sat_eps)[:-1], s, active)
            ds[:m] = 0.0
            return ds
        ds = self.learning(_sat(xh, self.M, self.sat_eps)[:-1], s, active)
        chain = np.concatenate([xh[1:], [0.0]])
        d = chain + self.Leps * (y - xh[0])
        d[m - 2] += float(self.f0(xh)) + float(self.g0(xh)) * u
        ds[:m] = d
        return ds

    def rk4(self, s, y, u, active, hold, h):
        k1 = self.derivative(s, y, u, active, hold)
        k2 = self.derivative(s + h / 2 * k1, y, u, active, hold)
        k3 = self.derivative(s + h / 2 * k2, y, u, active, hold)
        k4 = self.derivative(s + h * k3, y, u, active, hold)
        return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def substep(self, y, u, h, t, hold):
        gb = self.k["gamma_bound"]
        cand = self.rk4(self.s, y, u, self.active, hold, h)
        if self.active and self.gnorm(cand[self._G]) > gb:
            lo, hi, base = 0.0, 1.0, self.s.copy()
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                x = self.rk4(self.s, y, u, True, hold, mid * h)
                if self.gnorm(x[self._G]) > gb:
                    hi = mid
                else:
                    lo, base = mid, x
            base = base.copy()
            base[self._G] *= gb / self.gnorm(base[self._G])
            cand = self.rk4(base, y, u, False, hold, (1.0 - lo) * h)
            self.active = False
        self.s = cand

    # --- the discrete ESO -------------------------------------------------------------------
    def gain(self, h):
        if self._ld_h != h:
            m = self.m
            E = np.diag(np.ones(m - 1), 1)
            E[:, 0] = -self.L
            W = sla.expm(E * (h / self.eps)) - np.eye(m)
            c = [0.0] * (m + 1)
            c[m], Mk = 1.0, np.zeros((m, m))
            for kk in range(1, m + 1):
                Mk = W @ Mk + c[m - kk + 1] * np.eye(m)
                c[m - kk] = -np.trace(W @ Mk) / kk
            acc, Dv = np.zeros(m), self.ack_v.copy()
            for j in range(m + 1):
                acc, Dv = acc + c[j] * Dv, self.ack_D @ Dv
            self._ld_h, self._ld = h, acc / h ** np.arange(m)
        return self._ld

    def step(self, y: float, dt: float) -> float:
        m = self.m
        if not math.isfinite(y) or not dt > 0:
            raise ValueError("bad y or dt")
        hold = self.observer == "discrete"
        if hold:
            x, h = self.s[:m], self.h_prev
            i = np.arange(m)
            d = i[None, :] - i[:, None]
            fact = np.vectorize(lambda k: math.factorial(max(k, 0)))(d)
            Phi = np.where(d >= 0, h ** np.maximum(d, 0) / fact, 0.0)
            kk = (m - 1) - i
            Gam = np.where(i <= m - 2, h**kk / np.vectorize(math.factorial)(kk), 0.0)
            xp = Phi @ x + Gam * (float(self.f0(x)) + float(self.g0(x)) * self.u)
            self.s[:m] = xp + self.gain(h if h > 0 else dt) * (y - xp[0])
        xb = _sat(self.s[:m], self.M, self.sat_eps)
        J = np.asarray(self._jac(*xb[:-1]), dtype=float)
        g0 = float(self.g0(xb[:-1]))
        tc = self.s[m + self.l : m + 2 * self.l]
        u = -0.5 / self.R * g0 * (J[:, -1] @ tc) - xb[-1] / g0
        nsub = max(4, math.ceil(5.0 * dt / self.eps))
        h = dt / nsub
        for i in range(nsub):
            self.substep(y, u, h, self.t + i * h, hold)
        if hold:
            self.h_prev = dt
        self.u, self.t = u, self.t + dt
        return float(u)
