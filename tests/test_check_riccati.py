"""With a linear nominal model and a quadratic basis, the learning has one equilibrium per real
symmetric Riccati solution, and esorl check lists them.

Ground truth from outside the code: SciPy's ``solve_continuous_are``, the Riccati residual by
hand, and the count of Lagrangian invariant subspaces of the Hamiltonian (one of each ±λ pair of
real eigenvalues, one of each conjugate pair of a complex quadruple ±λ, ±λ̄).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from esorl import load_experiment
from esorl._core.basis import grid
from esorl._core.reference import weights_in_basis
from esorl._experiments.equilibria import equilibrium_checks
from esorl._experiments.riccati import is_quadratic_basis, riccati_solutions

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# the chain of issue 12: x'''' = -(x1 + 3x2 + 3x3 + 2x4) + 2u, Q = I, R = 1
A = np.diag(np.ones(3), 1)
A[-1] = [-1.0, -3.0, -3.0, -2.0]
B = np.array([[0.0], [0.0], [0.0], [2.0]])
Q, R = np.eye(4), np.array([[1.0]])


@pytest.fixture(scope="module")
def chain4():
    return load_experiment(EXAMPLES / "chain4.toml")


@pytest.fixture(scope="module")
def chain_rows(chain4):
    return equilibrium_checks(chain4)


def test_the_chains_riccati_equation_has_8_real_symmetric_solutions_only_the_care_one_stabilises():
    sols, info = riccati_solutions(A, B, Q, R)
    H = np.block([[A, -B @ B.T], [-Q, -A.T]])
    ev = np.linalg.eigvals(H)
    real_pairs = int(np.sum(np.abs(ev.imag) < 1e-9)) // 2
    quadruples = int(np.sum(np.abs(ev.imag) >= 1e-9)) // 4
    assert len(sols) == 2 ** (real_pairs + quadruples) == 8
    care = scipy.linalg.solve_continuous_are(A, B, Q, R)
    assert np.abs(sols[0] - care).max() < 1e-9
    stabilising = 0
    for P in sols:
        assert np.abs(P - P.T).max() == 0
        assert np.abs(A.T @ P + P @ A - P @ B @ B.T @ P + Q).max() < 1e-9
        K = B.T @ P
        stabilising += np.linalg.eigvals(A - B @ K).real.max() < 0
        if P is not sols[0]:
            assert np.linalg.eigvalsh(P)[0] < 0  # the 7 others: V = xᵀPx indefinite
    assert stabilising == 1


def test_all_8_chain_equilibria_attract_the_learning(chain4, chain_rows):
    summary, *each = chain_rows
    assert summary.value == "8 real symmetric, 1 stabilising, 8 attracting"
    assert not summary.ok and summary.level == "warn"
    assert len(each) == 8 and each[0].name == "Riccati solution #0 (CARE)"
    slowest = [float(r.value.split()[1]) for r in each]
    # measured independently (issue 12): slowest rates 1.3e-3 to 2.8e-2 /s, all > 0
    assert min(slowest) == pytest.approx(1.3e-3, rel=0.05)
    assert max(slowest) == pytest.approx(2.8e-2, rel=0.05)
    assert all(r.ok for r in each)
    assert "P > 0, stabilising" in each[0].note
    assert all("P indefinite, NOT stabilising" in r.note for r in each[1:])


def test_every_grid_bellman_error_vanishes_at_each_riccati_solution(chain4):
    lr = chain4.controller.learner
    for P in riccati_solutions(A, B, Q, R)[0]:
        th = weights_in_basis(P, lr.basis, grid(chain4.set_box, 4))
        assert float(lr.grid_bellman_rms(th, th)) < 1e-9 * (1 + np.abs(th).max() ** 2)


def test_example2_care_weights_are_the_first_equilibrium():
    exp = load_experiment(EXAMPLES / "example2.toml")
    summary, first, *_ = equilibrium_checks(exp)
    assert first.name == "Riccati solution #0 (CARE)"
    # Θ* of docs/paper-notes (SciPy's CARE in the basis [x1², x2², x3², x1x2, x1x3, x2x3])
    theta = [float(v) for v in first.note.split("Θ_P = [")[1].split("]")[0].split(",")]
    ref = [2.26694, 2.35801, 0.04695, 3.13904, 0.20000, 0.25339]
    assert np.allclose(theta, ref, atol=6e-3)  # the note rounds to 3 significant digits


def test_quadratic_basis_detection(example1):
    box = np.array([[-2.0, 2.0], [-2.0, 2.0]])
    assert is_quadratic_basis(example1.controller.learner.basis, box)
    b7 = load_experiment(EXAMPLES / "example1_basis7.toml")
    assert not is_quadratic_basis(b7.controller.learner.basis, box)


def test_a_nonlinear_nominal_model_gets_no_riccati_list(example1):
    (row,) = equilibrium_checks(example1)
    assert row.level == "info" and row.value == "not listed"
    assert "not linear" in row.note
