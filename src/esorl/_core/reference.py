"""Independent reference values: the LQR/CARE value function of a linear nominal model, in a basis.

Used for the ideal weights Θ* of experiments whose nominal model is linear (Example 2) and by
oracle baselines. Nothing here depends on the learning laws.
"""

from __future__ import annotations

import jax
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._core.basis import Basis
from esorl._core.plant import Cost, NominalModel

# Each a compiled program whose trace the export cache keeps (eagerly, every operation of a
# Jacobian is traced on its own: a second of a fresh ``esorl check``).


@cached_jit  # filter_jit, its trace kept by the export cache
def _at_origin(nominal: NominalModel, x0: Array) -> tuple[Array, Array]:
    return jax.jacfwd(nominal.f0_raw)(x0), nominal.g0_raw(x0)


@cached_jit  # filter_jit, its trace kept by the export cache
def _cost_hessian(cost: Cost, x0: Array) -> Array:
    return jax.hessian(cost.Q)(x0)


@cached_jit  # filter_jit, its trace kept by the export cache
def _phi_at(basis: Basis, X: Array) -> Array:
    return jax.vmap(basis.phi)(X)


def linearize(nominal: NominalModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``ẋ = Ax + B(f0(x) + g0(x)u)`` linearised at the origin (uses the raw f0, g0)."""
    n = nominal.n
    jac, g0 = _at_origin(nominal, np.zeros(n))
    A = np.diag(np.ones(n - 1), 1)
    A[-1, :] = np.asarray(jac)
    B = np.zeros((n, 1))
    B[-1, 0] = float(g0)
    return A, B


def state_cost_matrix(cost: Cost, n: int) -> np.ndarray:
    """Q̄ with Q(x) ≈ xᵀQ̄x near 0 (the matrix itself, or half the Hessian of Q at 0)."""
    if cost.Q_matrix is not None:
        return np.asarray(cost.Q_matrix)
    return 0.5 * np.asarray(_cost_hessian(cost, np.zeros(n)))


def care(nominal: NominalModel, cost: Cost) -> tuple[np.ndarray, np.ndarray]:
    """Solve the CARE of the linearised nominal problem with SciPy.

    Returns
    -------
    P : (n, n) array
        V*(x) = xᵀPx.
    K : (1, n) array
        Optimal gain, u0* = -K x = -R⁻¹BᵀP x.
    """
    A, B = linearize(nominal)
    Q = state_cost_matrix(cost, nominal.n)
    R = np.array([[float(cost.R)]])
    import scipy.linalg  # imported here: `import esorl` stays 0.2 s shorter

    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return P, K


def weights_in_basis(
    value: np.ndarray, basis: Basis, points: np.ndarray, *, rtol: float = 1e-8
) -> np.ndarray:
    """Weights Θ with Θᵀφ(x) = xᵀPx at ``points`` (least squares); error if φ cannot represent it.

    Parameters
    ----------
    value : (n, n) array
        P of the quadratic value function.
    basis : Basis
        φ.
    points : (N, n) array
        Points where the two are matched (N >= l, spread over the set).
    """
    Phi = np.asarray(_phi_at(basis, np.asarray(points, dtype=float)))
    target = np.einsum("ni,ij,nj->n", points, value, points)
    finite = np.isfinite(Phi).all(axis=1) & np.isfinite(target)
    if not finite.all():  # LAPACK's least squares would fail on them (and print to stdout)
        i = int(np.argmin(finite))
        raise V.fail(
            "reference",
            f"φ(x) = {Phi[i].tolist()}, xᵀPx = {target[i]} at x = {points[i].tolist()}",
            "finite values at the points where Θ* is fitted (a grid over learning.grid.box)",
        )
    theta, *_ = np.linalg.lstsq(Phi, target, rcond=None)
    resid = np.abs(Phi @ theta - target).max()
    if resid > rtol * max(1.0, np.abs(target).max()):
        raise V.fail(
            "reference", f"residual {resid:.3g}", "a basis that contains the quadratic V* = xᵀPx"
        )
    return theta


def lqr_weights(
    nominal: NominalModel, cost: Cost, basis: Basis, points: np.ndarray
) -> tuple[np.ndarray, float]:
    """The LQR start ``theta0 = "lqr"``: the CARE value xᵀPx of the nominal model linearised at
    the origin, projected onto the basis by least squares over ``points``.

    Returns
    -------
    (theta, residual)
        The weights and the fit residual max_i |Θᵀφ(x^i) - x^iᵀPx^i| / max_i x^iᵀPx^i (0 where
        the basis contains every quadratic form; then the initial policy is the LQR policy).
    """
    P, _ = care(nominal, cost)
    X = np.asarray(points, dtype=float)
    Phi = np.asarray(_phi_at(basis, X))
    target = np.einsum("ni,ij,nj->n", X, P, X)
    theta, *_ = np.linalg.lstsq(Phi, target, rcond=None)
    scale = max(float(np.abs(target).max()), 1e-300)
    return theta, float(np.abs(Phi @ theta - target).max() / scale)
