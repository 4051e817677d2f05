"""Build the plant zoo (examples/zoo/*.toml) with ground truth computed outside esorl.

Run ``python examples/zoo/make_zoo.py`` (NumPy, SciPy, sympy; esorl is not imported). It writes one
TOML file per plant next to this script and prints the checks behind each reference:

* linear nominal models: Θ* = SciPy's ``solve_continuous_are`` (P of V* = xᵀPx) written in the
  basis (P_ii for x_i², 2 P_ij for x_i x_j, 0 for the other terms); the CARE residual is printed;
* the locally known pendulum: the same for the nominal model linearised at the origin (V* is only
  approximately quadratic on the small box); a plain least-squares policy iteration on the grid
  (the Galerkin fixed point with the quadratic basis, unweighted) shows how far the grid's own
  optimum lies from that local reference;
* nonlinear nominal models: the converse-HJB construction. With B = e_n (ẋ_i = x_{i+1}, ẋ_n =
  f0 + g0 u) choose V* = Θ*ᵀφ, g0, R and a drift ψ(x) along which V* decreases; set
  Q(x) = -V*_x (A x + B ψ). The HJB 0 = V*_x(Ax + B f0) + Q - ¼ R⁻¹ g0² (∂V*/∂x_n)² then solves
  for f0 = (-Q - V*_x A x + ¼ R⁻¹ g0² (∂V*/∂x_n)²)/(∂V*/∂x_n) = ψ + ¼ R⁻¹ g0² ∂V*/∂x_n, an exact
  division (the numerator factors as ∂V*/∂x_n (ψ + ¼ R⁻¹ g0² ∂V*/∂x_n)); sympy checks the
  division, and the HJB residual is evaluated on 1000 random points of the box. u0* = -½ R⁻¹ g0
  ∂V*/∂x_n and V̇* = -Q - ¼ R⁻¹ g0² (∂V*/∂x_n)² < 0, so V* is the value function on the box.
  Q > 0 is checked on 20000 random points and by the Hessian at the origin.

Every file also gets the saturation bounds Mf, Mg (20 % above sup_X |f0|, |g0|, so the saturation
of Remark 1 is inactive on X), the observer bounds M (eq. (52)-(53): 1.5 sup_X |x_i| and twice a
sampled bound of the total uncertainty x_{n+1} = (g0 Δf + Δg û0)/g under Θ* and Θ(0)), and the
admissibility of Θ(0) (max Re λ of the nominal closed loop linearised at 0 under û0(·, Θ(0))).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg
import sympy as sp

HERE = Path(__file__).resolve().parent
RNG_SEED = 12


@dataclass
class Spec:
    """One plant of the zoo (expressions in esorl's syntax; f and g may use f0, g0)."""

    name: str
    title: str
    n: int
    box: list[list[float]]
    points: int
    basis: list[str]
    f: str  # the real plant: f(x, z, w, t) (may use f0)
    g: str  # g(x, z, w, t) (may use g0)
    disturbance: str
    R: float
    x0: list[float]
    theta0: float | list[float] | str
    t_final: float
    eps: float
    kind: str  # "care", "local", "converse"
    comment: str  # what the plant is and what is uncertain
    zero_dynamics: list[str] = field(default_factory=list)
    z0: list[float] = field(default_factory=list)
    constants: dict[str, float] = field(default_factory=dict)
    # linear ("care", "local"): the nominal model as written, and Q as a matrix
    f0: str = ""
    g0: str = ""
    Q: list[list[float]] | None = None
    # converse HJB: V*, ψ and g0 (f0 and Q are derived)
    V: str = ""
    psi: str = ""


def xs(n: int) -> list[sp.Symbol]:
    return list(sp.symbols(f"x1:{n + 1}", real=True))


def sym(expr: str, spec: Spec, extra: dict[str, sp.Expr] | None = None) -> sp.Expr:
    names: dict[str, object] = {str(s): s for s in xs(spec.n)}
    names.update({f"z{i + 1}": sp.Symbol(f"z{i + 1}", real=True) for i in range(5)})
    names.update({"w": sp.Symbol("w", real=True), "t": sp.Symbol("t", real=True)})
    names.update({k: sp.Float(v) for k, v in spec.constants.items()})
    names.update(extra or {})
    return sp.sympify(expr, locals=names)


def exact(e: sp.Expr) -> sp.Expr:
    """The expression with its decimals as exact rationals (the construction is exact)."""
    return sp.nsimplify(e, rational=True)


def poly_str(e: sp.Expr, x: list[sp.Symbol]) -> str:
    """A polynomial in x in esorl's syntax, coefficients as decimals (exact for these inputs)."""
    poly = sp.Poly(sp.expand(e), *x)
    terms = []
    for mono, c in poly.terms():
        factors = [f"x{i + 1}" + (f"**{k}" if k > 1 else "") for i, k in enumerate(mono) if k]
        terms.append("*".join([repr(float(c)), *factors]))
    return " + ".join(terms).replace("+ -", "- ")


def drift(x: list[sp.Symbol]) -> list[sp.Expr]:
    """A x of the chain of integrators: (x2, ..., xn, 0)."""
    return [*x[1:], sp.Integer(0)]


def in_basis(V: sp.Expr, basis: list[sp.Expr], x: list[sp.Symbol]) -> list[float]:
    """Θ with Θᵀφ = V exactly (the basis functions are monomials)."""
    poly = sp.Poly(sp.expand(V), *x)
    theta = [float(poly.coeff_monomial(b)) for b in basis]
    rest = sp.expand(V - sum(sp.Float(c) * b for c, b in zip(theta, basis, strict=True)))
    assert all(abs(float(c)) < 1e-12 for c in sp.Poly(rest, *x).coeffs()), (V, basis)
    return theta


def quadratic_part(theta: np.ndarray, basis: list[sp.Expr], x: list[sp.Symbol]) -> np.ndarray:
    """P with Θᵀφ(x) = xᵀPx + higher-order terms."""
    V = sum(sp.Float(float(c)) * b for c, b in zip(theta, basis, strict=True))
    H = sp.hessian(V, x).subs({s: 0 for s in x})
    return 0.5 * np.array(H.tolist(), dtype=float)


def theta_vector(spec: Spec, l: int) -> np.ndarray:
    t0 = spec.theta0
    if isinstance(t0, str):
        raise ValueError(t0)
    return np.full(l, float(t0)) if np.isscalar(t0) else np.asarray(t0, dtype=float)


def samples(box: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(box[:, 0], box[:, 1], size=(k, box.shape[0]))


def fmt(v: float) -> str:
    return repr(float(v))


def num(v: float, digits: int = 4) -> float:
    """Round a bound to a few significant digits (bounds are inequalities, not data)."""
    return float(f"{v:.{digits}g}")


def build(spec: Spec) -> dict:
    """The nominal model, cost and reference of one plant, with the checks printed."""
    n = spec.n
    x = xs(n)
    box = np.asarray(spec.box, dtype=float)
    rng = np.random.default_rng(RNG_SEED)
    basis = [sym(b, spec) for b in spec.basis]
    R = spec.R
    info: list[str] = []
    out: dict = {}
    if spec.kind == "converse":
        V, psi, g0 = (exact(sym(e, spec)) for e in (spec.V, spec.psi, spec.g0))
        R = exact(sp.Float(spec.R))
        Vx = [sp.diff(V, s) for s in x]
        Vn = Vx[-1]
        Q = sp.expand(-(sum(a * b for a, b in zip(Vx[:-1], x[1:], strict=True)) + Vn * psi))
        # f0 by the HJB division, checked against ψ + ¼ R⁻¹ g0² ∂V/∂x_n
        num_ = -Q - sum(a * b for a, b in zip(Vx, drift(x), strict=True)) + g0**2 * Vn**2 / (4 * R)
        G = sp.Symbol("G")  # g0 as a parameter: the division is polynomial in x
        f0_div, rem = sp.div(sp.expand(num_.subs(g0, G)), sp.expand(Vn), *x)  # exact rationals
        f0_div, rem = f0_div.subs(G, g0), rem.subs(G, g0)
        f0 = psi + g0**2 * Vn / (4 * R)
        f0_str = f"{spec.psi} + ({spec.g0})**2*({poly_str(Vn / (4 * R), x)})"
        check = sp.lambdify([x], [rem, f0_div - f0, sym(f0_str, spec) - f0], "numpy")
        for p in samples(box, 200, rng):
            assert max(abs(float(v)) for v in check(p)) < 1e-10, spec.name  # exact division
        theta = in_basis(V, basis, x)
        # HJB residual on 1000 random points of the box (NumPy)
        fn = sp.lambdify([x], [sp.Matrix(Vx), f0, g0, Q], "numpy")
        pts = samples(box, 1000, rng)
        res = []
        for p in pts:
            vx, f0v, g0v, qv = fn(p)
            vx = np.asarray(vx, dtype=float).ravel()
            ax = np.append(p[1:], float(f0v))
            res.append(vx @ ax + float(qv) - float(g0v) ** 2 * vx[-1] ** 2 / (4 * R))
        hjb = float(np.abs(res).max())
        # Q > 0 on the box (20000 points) and Q ~ xᵀQ̄x with Q̄ > 0 at the origin
        q_fn = sp.lambdify([x], Q, "numpy")
        big = samples(box, 20000, rng)
        qv = np.array([float(q_fn(p)) for p in big])
        ratio = float((qv / (big**2).sum(axis=1)).min())
        Qbar = 0.5 * np.array(sp.hessian(Q, x).subs({s: 0 for s in x}).tolist(), dtype=float)
        qmin = float(np.linalg.eigvalsh(Qbar).min())
        assert hjb < 1e-9 and ratio > 0 and qmin > 0, (spec.name, hjb, ratio, qmin)
        info.append(f"HJB residual on 1000 random points of X: max {hjb:.2e}")
        info.append(
            f"Q(x)/|x|² >= {ratio:.3g} on 20000 random points of X; λmin(½ ∇²Q(0)) = {qmin:.3g}"
        )
        out.update(
            f0=f0_str, g0=spec.g0, Q=poly_str(Q, x), f0_sym=f0, g0_sym=g0, theta=theta, V=V, Q_sym=Q
        )
        lin = [float(sp.diff(f0, s).subs({v: 0 for v in x})) for s in x]
    else:
        f0 = sym(spec.f0, spec)
        g0 = sym(spec.g0, spec)
        assert spec.Q is not None
        lin = [float(sp.diff(f0, s).subs({v: 0 for v in x})) for s in x]
        A = np.diag(np.ones(n - 1), 1)
        A[-1] = lin
        B = np.zeros((n, 1))
        B[-1, 0] = float(g0.subs({v: 0 for v in x}))
        Qm = np.asarray(spec.Q, dtype=float)
        P = scipy.linalg.solve_continuous_are(A, B, Qm, np.array([[R]]))
        ric = A.T @ P + P @ A + Qm - P @ B @ B.T @ P / R
        V = sum(sp.Float(P[i, j]) * x[i] * x[j] for i in range(n) for j in range(n))
        theta = in_basis(V, basis, x)
        eig = np.linalg.eigvals(A - B @ B.T @ P / R).real.max()
        info.append(
            f"CARE residual max|AᵀP + PA + Q - PBR⁻¹BᵀP| = {np.abs(ric).max():.2e}; "
            f"P > 0 (λmin {np.linalg.eigvalsh(P).min():.3g}); LQR closed loop max Re λ = {eig:.3g}"
        )
        if spec.kind == "local":
            info.append(galerkin_gap(spec, f0, g0, Qm, basis, np.asarray(theta)))
        out.update(f0=spec.f0, g0=spec.g0, Q=None, f0_sym=f0, g0_sym=g0, theta=theta, V=V)
    # admissibility of Θ(0): the nominal closed loop linearised at 0 under û0(·, Θ(0))
    A = np.diag(np.ones(n - 1), 1)
    A[-1] = lin
    g00 = float(out["g0_sym"].subs({v: 0 for v in x}))
    if not isinstance(spec.theta0, str):
        P0 = quadratic_part(theta_vector(spec, len(basis)), basis, x)
        Acl = A.copy()
        Acl[-1] -= g00**2 / spec.R * P0[-1]
        out["theta0_maxre"] = float(np.linalg.eigvals(Acl).real.max())
        out["theta0_grid"] = grid_admissibility(spec, out["f0_sym"], out["g0_sym"], basis)
    bounds(spec, out, box, basis, rng)
    out["info"] = info
    return out


def grid_admissibility(spec: Spec, f0: sp.Expr, g0: sp.Expr, basis: list[sp.Expr]) -> str:
    """The nominal closed loop ẋ = Ax + B(f0 + g0 û0(x, Θ(0))) from every nonzero grid point
    (SciPy's RK45, t_final, no ESO, no learning): how many reach the origin, where the others go."""
    from scipy.integrate import solve_ivp

    n = spec.n
    x = xs(n)
    th = theta_vector(spec, len(basis))
    dn = sum(float(c) * sp.diff(b, x[-1]) for c, b in zip(th, basis, strict=True))
    u0 = -sp.Rational(1, 2) / spec.R * g0 * dn
    rhs = sp.lambdify([x], [*x[1:], f0 + g0 * u0], "numpy")
    box = np.asarray(spec.box, dtype=float)
    axes = [np.linspace(lo, hi, spec.points) for lo, hi in box]
    pts = [np.array(p) for p in itertools.product(*axes) if np.any(p)]

    def escape(_t, y):
        return 1e3 - np.abs(y).max()

    escape.terminal = True  # type: ignore[attr-defined]
    ends = []
    for p in pts:
        sol = solve_ivp(
            lambda _t, y: np.array(rhs(y), dtype=float), (0, spec.t_final), p,
            rtol=1e-8, atol=1e-10, events=escape,
        )  # fmt: skip
        ends.append(sol.y[:, -1])
    ok = [np.abs(e).max() < 1e-2 * np.abs(p).max() for e, p in zip(ends, pts, strict=True)]
    txt = f"{sum(ok)} of {len(pts)} nonzero grid points reach 0 within t_final"
    bad = [e for e, k in zip(ends, ok, strict=True) if not k]
    if bad:
        far = sum(np.abs(e).max() >= 1e3 for e in bad)
        rest = [e for e in bad if np.abs(np.array(rhs(e), dtype=float)).max() < 1e-3]
        where = sorted({str([round(float(v), 2) for v in e]) for e in rest})
        txt += (
            f"; {far} escape, {len(rest)} stall at rest"
            + (f" at {', '.join(where[:3])}" if where else "")
            + f", {len(bad) - far - len(rest)} still moving at t_final"
        )
    return txt


def galerkin_gap(
    spec: Spec, f0: sp.Expr, g0: sp.Expr, Qm: np.ndarray, basis: list[sp.Expr], theta: np.ndarray
) -> str:
    """Unweighted least-squares policy iteration on the grid (the nonlinear nominal model, the
    quadratic basis) from the local CARE weights: how far the grid's optimum is from them."""
    n = spec.n
    x = xs(n)
    box = np.asarray(spec.box, dtype=float)
    axes = [np.linspace(lo, hi, spec.points) for lo, hi in box]
    pts = np.array([p for p in itertools.product(*axes) if np.any(p)])
    dphi = sp.lambdify([x], sp.Matrix([[sp.diff(b, s) for s in x] for b in basis]), "numpy")
    fg = sp.lambdify([x], [f0, g0], "numpy")
    J = np.array([np.asarray(dphi(p), dtype=float) for p in pts])  # (N, l, n)
    F = np.array([[float(v) for v in fg(p)] for p in pts])
    q = np.einsum("ni,ij,nj->n", pts, Qm, pts)
    th = theta.copy()
    for _ in range(50):
        u = -0.5 / spec.R * F[:, 1] * (J[:, :, -1] @ th)
        xdot = np.concatenate([pts[:, 1:], (F[:, 0] + F[:, 1] * u)[:, None]], axis=1)
        M = np.einsum("nlk,nk->nl", J, xdot)
        th = np.linalg.lstsq(M, -(q + spec.R * u**2), rcond=None)[0]
    gap = np.abs(th - theta).max() / np.abs(theta).max()
    return (
        f"grid least-squares policy iteration (nonlinear f0, quadratic basis) ends at "
        f"{np.array2string(th, precision=4)}: {100 * gap:.2f} % of max|Θ*| from the local CARE Θ*"
    )


def bounds(spec: Spec, out: dict, box: np.ndarray, basis: list[sp.Expr], rng) -> None:
    """Mf, Mg (20 % above sup_X |f0|, |g0|) and the observer bounds M (eq. (52)-(53))."""
    n, p = spec.n, len(spec.zero_dynamics)
    x = xs(n)
    z = list(sp.symbols(f"z1:{p + 1}", real=True)) if p else []
    w, t = sp.symbols("w t", real=True)
    f0, g0 = out["f0_sym"], out["g0_sym"]
    fg0 = sp.lambdify([x], [f0, g0], "numpy")
    pts = samples(box, 20000, rng)
    vals = np.array([[float(v) for v in fg0(q)] for q in pts])
    out["Mf"] = num(1.2 * np.abs(vals[:, 0]).max(), 3)
    out["Mg"] = num(1.2 * np.abs(vals[:, 1]).max(), 3)
    # total uncertainty x_{n+1} = (g0 Δf + Δg û0)/g under Θ* and Θ(0), |z_i| <= 2 |z(0)| + 0.5
    f = sym(spec.f, spec, {"f0": f0, "g0": g0})
    g = sym(spec.g, spec, {"f0": f0, "g0": g0})
    tt = np.linspace(0, 2 * np.pi, 400)
    wf = sp.lambdify(t, sym(spec.disturbance, spec), "numpy")
    wmax = float(np.abs(np.broadcast_to(wf(tt), tt.shape)).max()) if spec.disturbance else 0.0
    dn = sp.Matrix([sp.diff(b, x[-1]) for b in basis])
    thetas = [np.asarray(out["theta"])]
    if not isinstance(spec.theta0, str):
        thetas.append(theta_vector(spec, len(basis)))
    total = sp.lambdify([x, z, w, t], [f - f0, g - g0, g, g0, dn], "numpy")
    zb = 2 * np.abs(np.asarray(spec.z0 or [0.0])).max() + 0.5
    worst = 0.0
    for q in pts[:4000]:
        zz = rng.uniform(-zb, zb, size=p)
        ww = rng.uniform(-wmax, wmax)
        df, dg, gv, g0v, dnv = total(q, zz, ww, rng.uniform(0, 20))
        dnv = np.asarray(dnv, dtype=float).ravel()
        for th in thetas:
            u0 = -0.5 / spec.R * float(g0v) * float(dnv @ th)
            worst = max(worst, abs((float(g0v) * float(df) + float(dg) * u0) / float(gv)))
    sup_x = np.abs(box).max(axis=1)
    out["M"] = [num(1.5 * s, 3) for s in sup_x] + [num(2 * worst + 0.1, 2)]
    out["sup_x_ext"] = worst


def _list(v) -> str:
    return "[" + ", ".join(fmt(a) if not isinstance(a, str) else f'"{a}"' for a in v) + "]"


def _matrix(m) -> str:
    return "[" + ", ".join(_list(r) for r in m) + "]"


def write(spec: Spec, out: dict) -> Path:
    n, p = spec.n, len(spec.zero_dynamics)
    lines = [f"# Plant zoo: {spec.title}"]
    lines += [f"# {s}" for s in spec.comment.strip().splitlines()]
    lines.append("# Ground truth (examples/zoo/make_zoo.py, SciPy/sympy, not esorl):")
    lines += [f"#   {s}" for s in out["info"]]
    if "theta0_maxre" in out:
        adm = "admissible" if out["theta0_maxre"] < 0 else "NOT admissible"
        lines.append(
            f"# Θ(0): linearised nominal closed loop under û0(·, Θ(0)) has max Re λ = "
            f"{out['theta0_maxre']:.3g} (locally {adm});"
        )
        lines.append(f"#   the nonlinear nominal closed loop (SciPy): {out['theta0_grid']}.")
    lines.append("# Generated by examples/zoo/make_zoo.py; edit that script, not this file.")
    lines.append(f'name = "{spec.name}"')
    lines.append(f'description = "{spec.title}"')
    if spec.constants:
        lines.append("")
        lines.append("[constants]")
        lines += [f"{k} = {fmt(v)}" for k, v in spec.constants.items()]
    lines.append("")
    lines.append("[plant]")
    lines.append(f"n = {n}")
    if p:
        lines.append(f"zero_dynamics = {_list(spec.zero_dynamics)}")
    lines.append(f'f = "{spec.f}"')
    lines.append(f'g = "{spec.g}"')
    lines.append(f'disturbance = "{spec.disturbance}"')
    lines.append("")
    lines.append("[nominal]")
    lines.append(f'f0 = "{out["f0"]}"')
    lines.append(f'g0 = "{out["g0"]}"')
    lines.append(f"Mf = {fmt(out['Mf'])}                 # 1.2 sup_X |f0|: inactive on X")
    lines.append(f"Mg = {fmt(out['Mg'])}                 # 1.2 sup_X |g0|")
    lines.append("")
    lines.append("[cost]")
    if out["Q"] is None:
        lines.append(f"Q = {_matrix(spec.Q)}")
    else:
        lines.append(f'Q = "{out["Q"]}"')
    lines.append(f"R = {fmt(spec.R)}")
    lines.append("")
    lines.append("[observer]")
    lines.append(f"poles = {_list([-1.0] * (n + 1))}")
    lines.append(f"eps = {fmt(spec.eps)}")
    lines.append(
        f"# eq. (52)-(53): 1.5 sup_X |x_i|; x_{{n+1}} sampled <= {out['sup_x_ext']:.3g} (x2 + 0.1)"
    )
    lines.append(f"M = {_list(out['M'])}")
    lines.append("")
    lines.append("[learning]")
    lines.append(f"basis = {_list(spec.basis)}")
    lines.append(f"grid = {{ box = {_matrix(spec.box)}, points = {spec.points} }}")
    t0 = spec.theta0
    lines.append(
        "theta0 = "
        + (f'"{t0}"' if isinstance(t0, str) else fmt(t0) if np.isscalar(t0) else _list(t0))
    )
    lines.append("")
    lines.append("[initial]")
    lines.append(f"x = {_list(spec.x0)}")
    if p:
        lines.append(f"z = {_list(spec.z0)}")
    lines.append(f"xhat = {_list([*spec.x0, 0.0])}       # the ESO starts at the true state")
    lines.append("")
    lines.append("[simulation]")
    lines.append(f"t_final = {fmt(spec.t_final)}")
    lines.append("")
    lines.append("[reference]")
    lines.append(f"theta = {_list(out['theta'])}")
    note = {
        "care": "CARE of the linear nominal model (SciPy), in the basis",
        "local": "LOCAL: CARE of the nominal model linearised at 0 (SciPy); V* is not quadratic",
        "converse": "converse HJB: V* chosen, f0 solved from the HJB (sympy), residual < 1e-9",
    }[spec.kind]
    lines.append(f'note = "{note}"')
    path = HERE / f"{spec.name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


QUAD2 = ["x1**2", "x1*x2", "x2**2"]
QUAD3 = ["x1**2", "x2**2", "x3**2", "x1*x2", "x1*x3", "x2*x3"]
QUAD4 = [
    "x1**2", "x2**2", "x3**2", "x4**2", "x1*x2", "x1*x3", "x1*x4", "x2*x3", "x2*x4", "x3*x4",
]  # fmt: skip


def lyapunov_P(c: list[float], Q0: np.ndarray, digits: int = 2) -> np.ndarray:
    """P of A_cᵀP + PA_c = -Q0 for the companion matrix A_c (last row c), rounded (the converse
    construction then defines Q exactly from the rounded P)."""
    n = len(c)
    Ac = np.diag(np.ones(n - 1), 1)
    Ac[-1] = c
    P = scipy.linalg.solve_continuous_lyapunov(Ac.T, -Q0)
    return np.round(P, digits)


def quad_str(P: np.ndarray) -> str:
    n = P.shape[0]
    terms = []
    for i in range(n):
        for j in range(i, n):
            c = P[i, j] * (1 if i == j else 2)
            if c != 0:
                mono = f"x{i + 1}**2" if i == j else f"x{i + 1}*x{j + 1}"
                terms.append(f"{fmt(round(c, 10))}*{mono}")
    return " + ".join(terms)


def specs() -> list[Spec]:
    P3 = lyapunov_P([-6.0, -11.0, -6.0], 5 * np.eye(3))  # A_c poles -1, -2, -3
    P4 = lyapunov_P([-4.0, -12.0, -13.0, -6.0], np.eye(4))  # poles -1, -1, -2, -2
    return [
        Spec(
            name="n1_quartic",
            title="n = 1, p = 1: scalar plant, quartic V* (converse HJB), g = 1.25 g0",
            n=1,
            box=[[-1.5, 1.5]],
            points=7,
            basis=["x1**2", "x1**3", "x1**4"],
            V="x1**2 + 0.5*x1**4",
            psi="-0.25*x1 - x1**3",
            g0="1.5 + 0.5*cos(x1)",
            R=1.0,
            f="f0 + 0.3*sin(x1) + 0.5*z1 + w",
            g="1.25*g0",
            zero_dynamics=["-z1 + 0.5*x1**2"],
            z0=[0.2],
            disturbance="0.3*sin(2*t)",
            x0=[1.0],
            theta0=0.5,
            t_final=20.0,
            eps=0.02,
            kind="converse",
            comment="""
V* = x1² + 0.5 x1⁴ (the basis adds x1³, ideal weight 0), g0 = 1.5 + 0.5 cos x1, R = 1; the
nominal model is open-loop unstable (∂f0/∂x1(0) = 1.75). Uncertainty: f = f0 + 0.3 sin x1 +
0.5 z1 + ω, g = 1.25 g0, one zero-dynamics state ż1 = -z1 + 0.5 x1², ω = 0.3 sin 2t.""",
        ),
        Spec(
            name="n2_quartic_g40",
            title="n = 2, p = 1: quartic V* (converse HJB), g = 1.4 g0 (40 %)",
            n=2,
            box=[[-1.5, 1.5], [-1.5, 1.5]],
            points=5,
            basis=[*QUAD2, "x1**4", "x1**2*x2**2", "x1**3*x2"],
            V="1.5*x1**2 + 2*x1*x2 + x2**2 + 0.5*x1**4",
            psi="-x1 - 1.5*x2 - x1**3",
            g0="2 + sin(x1)",
            R=1.0,
            f="f0 + 0.5*x2*cos(x1) + z1 + w",
            g="1.4*g0",
            zero_dynamics=["-2*z1 + 0.5*x1*x2"],
            z0=[0.3],
            disturbance="0.5*sin(t)",
            x0=[1.0, -0.5],
            theta0=1.0,
            t_final=20.0,
            eps=0.02,
            kind="converse",
            comment="""
V* = 1.5 x1² + 2 x1x2 + x2² + 0.5 x1⁴ (Example 1's V* plus a quartic; the basis adds x1²x2²,
x1³x2 with ideal weight 0), g0 = 2 + sin x1, R = 1. Uncertainty: g = 1.4 g0 (40 % more control
gain), f = f0 + 0.5 x2 cos x1 + z1 + ω, ż1 = -2 z1 + 0.5 x1 x2, ω = 0.5 sin t.""",
        ),
        Spec(
            name="n2_pendulum_local",
            title="n = 2: inverted pendulum (sin terms), V* known only locally (CARE, linearised)",
            n=2,
            box=[[-0.2, 0.2], [-0.2, 0.2]],
            points=5,
            basis=QUAD2,
            constants={"grav": 9.81, "l0": 1.0, "m0": 1.0, "b0": 0.5, "l": 1.1, "m": 1.2, "b": 0.8},
            f0="grav/l0*sin(x1) - b0/(m0*l0**2)*x2",
            g0="1/(m0*l0**2)",
            Q=[[4.0, 0.0], [0.0, 1.0]],
            R=1.0,
            f="grav/l*sin(x1) - b/(m*l**2)*x2 + w/(m*l**2)",
            g="1/(m*l**2)",
            disturbance="0.1*sin(t)",
            x0=[0.1, 0.0],
            theta0=[50.0, 30.0, 8.0],
            t_final=20.0,
            eps=0.01,
            kind="local",
            comment="""
Inverted pendulum x1'' = (grav/l) sin x1 - b/(m l²) x1' + (u + ω)/(m l²); nominal m0 = l0 = 1,
b0 = 0.5, real m = 1.2, l = 1.1, b = 0.8 (g = 0.69 g0, a 31 % smaller gain), torque ω = 0.1 sin t.
V* of the nonlinear nominal problem is NOT quadratic: the reference is the CARE value of the
linearisation, valid only near 0, hence the small box |x_i| <= 0.2 (sin x1 differs from x1 by
<= 0.7 % there). Learned weights are compared with this local reference; the grid's own
optimum with the quadratic basis differs from it by the amount printed below.
Θ(0) = [50, 30, 8] is a rough guess (about 75-135 % of Θ*).""",
        ),
        Spec(
            name="n2_msd_fast",
            title="n = 2, p = 1: mass-spring-damper (CARE), hardening spring, ω = 0.5 sin 20t",
            n=2,
            box=[[-1.0, 1.0], [-1.0, 1.0]],
            points=5,
            basis=QUAD2,
            f0="-2*x1 - 0.4*x2",
            g0="1",
            Q=[[1.0, 0.0], [0.0, 1.0]],
            R=1.0,
            f="-2.4*x1 - 0.5*x1**3 - 0.3*x2 + 0.2*z1 + w",
            g="0.75",
            zero_dynamics=["-z1 + x2"],
            z0=[0.0],
            disturbance="0.5*sin(20*t)",
            x0=[0.6, 0.0],
            theta0=0.5,
            t_final=20.0,
            eps=0.01,
            kind="care",
            comment="""
Linear nominal mass-spring-damper x1'' = -2 x1 - 0.4 x1' + u; real spring 2.4 x1 + 0.5 x1³,
damping 0.3, g = 0.75 (25 % less gain), z1 a first-order lag of the velocity feeding 0.2 z1 into
the force, and a fast disturbance ω = 0.5 sin 20t.""",
        ),
        Spec(
            name="n3_quartic_zd2",
            title="n = 3, p = 2: V* = xᵀPx + 0.1 x3⁴ (converse HJB), two-dimensional zero dynamics",
            n=3,
            box=[[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]],
            points=5,
            basis=[*QUAD3, "x3**4"],
            V=quad_str(P3) + " + 0.1*x3**4",
            psi="-6*x1 - 11*x2 - 6*x3 - 0.5*x3**3",
            g0="2 + tanh(x1)",
            R=1.0,
            f="f0 + 0.3*z1 + 0.2*sin(x2) + w",
            g="0.8*g0",
            zero_dynamics=["z2", "-z1 - z2 + 0.5*x1"],
            z0=[0.2, 0.0],
            disturbance="0.2*sin(t) + 0.1*cos(3*t)",
            x0=[0.5, 0.0, 0.0],
            theta0=0.5,
            t_final=20.0,
            eps=0.02,
            kind="converse",
            comment="""
V* = xᵀPx + 0.1 x3⁴, P the Lyapunov matrix (A_cᵀP + PA_c = -5 I, rounded to 0.01) of the
companion matrix A_c with poles -1, -2, -3; ψ = -6 x1 - 11 x2 - 6 x3 - 0.5 x3³,
g0 = 2 + tanh x1, R = 1, Q from the construction. Uncertainty: g = 0.8 g0,
f = f0 + 0.3 z1 + 0.2 sin x2 + ω with a two-dimensional zero dynamics ż1 = z2,
ż2 = -z1 - z2 + 0.5 x1 (a damped oscillator driven by the output), ω = 0.2 sin t + 0.1 cos 3t.""",
        ),
        Spec(
            name="n3_unstable",
            title="n = 3, p = 1: open-loop unstable linear chain (CARE), constant + slow ω",
            n=3,
            box=[[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]],
            points=5,
            basis=QUAD3,
            f0="x1 + 0.5*x2 - 0.5*x3",
            g0="1",
            Q=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            R=1.0,
            f="f0 + 0.2*x1**2 - 0.1*x3 + z1 + w",
            g="1.3",
            zero_dynamics=["-0.5*z1 + 0.2*x2"],
            z0=[0.1],
            disturbance="0.3 + 0.2*sin(0.5*t)",
            x0=[0.4, 0.0, 0.0],
            theta0=[4.0, 6.0, 2.0, 8.0, 4.0, 6.0],
            t_final=20.0,
            eps=0.02,
            kind="care",
            comment="""
Linear nominal chain x1''' = x1 + 0.5 x1' - 0.5 x1'' + u (a real pole at +0.81: open-loop
unstable). Uncertainty: f = f0 + 0.2 x1² - 0.1 x3 + z1 + ω, g = 1.3 (30 %), ż1 = -0.5 z1 + 0.2 x2,
ω = 0.3 + 0.2 sin 0.5t (a constant load and a slow oscillation).
Θ(0) = [4, 6, 2, 8, 4, 6] is a rough guess of the magnitude of Θ*.""",
        ),
        Spec(
            name="n4_flexible_fast",
            title="n = 4, p = 1: two-mode flexible system (CARE), g = 0.7 g0, fast disturbance",
            n=4,
            box=[[-1.0, 1.0]] * 4,
            points=3,
            basis=QUAD4,
            f0="-4*x1 - 0.5*x2 - 5.01*x3 - 0.2*x4",
            g0="1",
            Q=np.eye(4).tolist(),
            R=1.0,
            f="-4.8*x1 - 0.4*x2 - 5.6*x3 - 0.15*x4 + 0.1*z1 + w",
            g="0.7",
            zero_dynamics=["-z1 + x1*x2"],
            z0=[0.0],
            disturbance="0.5*sin(20*t)",
            x0=[0.3, 0.0, 0.0, 0.0],
            theta0=0.5,
            t_final=20.0,
            eps=0.01,
            kind="care",
            comment="""
Two lightly damped modes (s² + 0.1 s + 1)(s² + 0.1 s + 4): x1'''' = -4 x1 - 0.5 x1' - 5.01 x1''
- 0.2 x1''' + u. Real plant: stiffer, less damped (-4.8, -0.4, -5.6, -0.15), g = 0.7 (30 % less
gain), ż1 = -z1 + x1 x2 feeding 0.1 z1, fast disturbance ω = 0.5 sin 20t.""",
        ),
        Spec(
            name="n4_nonlinear",
            title="n = 4: quadratic V*, nonlinear nominal model (converse HJB), state-dependent g0",
            n=4,
            box=[[-1.0, 1.0]] * 4,
            points=3,
            basis=QUAD4,
            V=quad_str(P4),
            psi="-4*x1 - 12*x2 - 13*x3 - 6*x4",
            g0="1.5 + 0.5*sin(x1 + x2)",
            R=1.0,
            f="f0 + 0.3*sin(x2) + 0.2*x1*x3 + w",
            g="g0 + 0.3*cos(x3)",
            disturbance="0.3*sin(2*t)",
            x0=[0.4, 0.0, 0.0, 0.0],
            theta0=0.5,
            t_final=20.0,
            eps=0.01,
            kind="converse",
            comment="""
V* = xᵀPx, P the Lyapunov matrix (rounded to 0.01) of the companion matrix with poles -1, -1,
-2, -2; ψ = -4 x1 - 12 x2 - 13 x3 - 6 x4, g0 = 1.5 + 0.5 sin(x1 + x2), R = 1, Q from the
construction, f0 = ψ + ¼ g0² ∂V*/∂x4: nonlinear through g0 (Example 1's construction in 4-D).
Uncertainty: f = f0 + 0.3 sin x2 + 0.2 x1 x3 + ω, g = g0 + 0.3 cos x3 (state-dependent error),
ω = 0.3 sin 2t. No zero dynamics.""",
        ),
        Spec(
            name="n1_linear_zd2_fast",
            title="n = 1, p = 2: unstable scalar plant (CARE), 2-D zero dynamics, fast disturbance",
            n=1,
            box=[[-1.0, 1.0]],
            points=5,
            basis=["x1**2"],
            f0="0.5*x1",
            g0="2",
            Q=[[1.0]],
            R=0.5,
            f="0.7*x1 + 0.3*z1 - 0.2*z2 + w",
            g="2.6",
            zero_dynamics=["-z1 + z2", "-2*z2 + x1"],
            z0=[0.2, -0.2],
            disturbance="0.5*sin(20*t)",
            x0=[0.8],
            theta0=1.0,
            t_final=10.0,
            eps=0.01,
            kind="care",
            comment="""
Scalar nominal x1' = 0.5 x1 + 2 u (unstable); real x1' = 0.7 x1 + 0.3 z1 - 0.2 z2 + ω + 2.6 u
(g = 1.3 g0), zero dynamics ż1 = -z1 + z2, ż2 = -2 z2 + x1, fast disturbance ω = 0.5 sin 20t.""",
        ),
    ]


def main() -> None:
    for spec in specs():
        out = build(spec)
        path = write(spec, out)
        print(f"{path.name}: Θ* = {np.array2string(np.asarray(out['theta']), precision=5)}")
        for s in out["info"]:
            print(f"    {s}")
        if "theta0_maxre" in out:
            print(f"    Θ(0): linearised nominal closed loop max Re λ = {out['theta0_maxre']:.3g}")
            print(f"    Θ(0): {out['theta0_grid']}")
        print(f"    Mf = {out['Mf']}, Mg = {out['Mg']}, M = {out['M']}")


if __name__ == "__main__":
    main()
