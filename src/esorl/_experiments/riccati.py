"""The other equilibria of the learning: every real symmetric solution of the Riccati equation.

With a linear nominal model ẋ = Ax + Bu and a basis of homogeneous quadratics, a critic and actor
at Θv = Θc = Θ_P, where Θ_Pᵀφ(x) = xᵀPx, make every grid Bellman error of eq. (49)

    δ_i = x_iᵀ (AᵀP + PA - P B R⁻¹ Bᵀ P + Q) x_i

vanish when P solves the algebraic Riccati equation AᵀP + PA - PBR⁻¹BᵀP + Q = 0. That equation has
up to C(2n, n) solutions; only one (SciPy's ``solve_continuous_are``) is stabilising, the others
are equilibria of the learning as well, with V̂ indefinite and a policy that does not stabilise.

They are found from the Hamiltonian H = [[A, -BR⁻¹Bᵀ], [-Q, -Aᵀ]]: each choice of n of its 2n
eigenvalues that is closed under conjugation spans an invariant subspace [X; Y] (its
eigenvectors), and P = Y X⁻¹ when X is invertible; the real symmetric ones are kept. With
repeated eigenvalues the solutions may form a continuum, and the list is only a sample of it.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_jit
from esorl._core.basis import Basis

#: Above this state dimension the C(2n, n) choices are not enumerated (C(20, 10) = 184756).
MAX_N = 8


def riccati_solutions(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *, rtol: float = 1e-8
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """All real symmetric solutions P of AᵀP + PA - PBR⁻¹BᵀP + Q = 0 (see the module docstring).

    Returns
    -------
    (list of (n, n) arrays, dict)
        The solutions, the CARE one first when found, and ``{"eigenvalues": ..., "repeated":
        bool, "choices": how many conjugate-closed choices were tried}``.
    """
    n = A.shape[0]
    if n > MAX_N:
        raise ValueError(f"riccati_solutions: n = {n}; expected n <= {MAX_N}")
    S = B @ np.linalg.solve(np.atleast_2d(R), B.T)
    H = np.block([[A, -S], [-Q, -A.T]])
    w, V = np.linalg.eig(H)
    scale = 1.0 + np.abs(w).max()
    gaps = np.abs(w[:, None] - w[None, :]) + np.eye(2 * n) * scale
    repeated = bool(gaps.min() < 1e-8 * scale)
    sols: list[np.ndarray] = []
    tried = 0
    for sel in itertools.combinations(range(2 * n), n):
        ws = w[list(sel)]
        if any(np.abs(ws - np.conj(v)).min() > 1e-8 * scale for v in ws):
            continue
        tried += 1
        X, Y = V[:n, list(sel)], V[n:, list(sel)]
        if np.linalg.cond(X) > 1e10:
            continue
        P = Y @ np.linalg.inv(X)
        size = 1.0 + np.abs(P).max()
        if np.abs(P.imag).max() > rtol * size * 1e2:
            continue
        P = P.real
        if np.abs(P - P.T).max() > rtol * size * 1e2:
            continue
        P = 0.5 * (P + P.T)
        res = A.T @ P + P @ A - P @ S @ P + Q
        if np.abs(res).max() > 1e-6 * size**2:
            continue
        if any(np.abs(P - p).max() < 1e-8 * size for p in sols):
            continue
        sols.append(P)
    import scipy.linalg  # imported here: `import esorl` stays short

    Pc = scipy.linalg.solve_continuous_are(A, B, Q, np.atleast_2d(R))
    sols.sort(key=lambda p: np.abs(p - Pc).max())
    return sols, {"eigenvalues": w, "repeated": repeated, "choices": tried, "care": Pc}


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def _basis_samples(basis: Basis, X: Array) -> tuple[Array, Array, Array, Array]:
    """φ(x), φ(2x) and the Hessians of φ at the rows of X, and φ(0)."""
    phi = jax.vmap(basis.phi)
    return phi(X), phi(2.0 * X), jax.vmap(jax.hessian(basis.phi))(X), basis.phi(jnp.zeros(basis.n))


def is_quadratic_basis(basis: Basis, box: np.ndarray, samples: int = 16, seed: int = 0) -> bool:
    """True when every φ_k is a homogeneous quadratic: φ(2x) = 4φ(x) and a constant Hessian on
    random points of the box (numerically, to 1e-9 relative)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(box[:, 0], box[:, 1], size=(samples, basis.n))
    phi, phi2, hess, at0 = (np.asarray(a) for a in _basis_samples(basis, X))
    scale = 1.0 + np.abs(phi2).max()
    return bool(
        np.abs(phi2 - 4 * phi).max() <= 1e-9 * scale
        and np.abs(hess - hess[:1]).max() <= 1e-9 * (1.0 + np.abs(hess).max())
        and np.abs(at0).max() <= 1e-12 * scale
    )
