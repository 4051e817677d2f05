"""The switch of eq. (16) as an event: ‖Γ‖ freezes at exactly ς1 whatever the step size.

Paper, Section IV-A: Γ(0) = 100 I, β = 100, ς1 = 2000. While the μμᵀ term of eq. (16) is small,
dΓ/dt ≈ βΓ, so Γ(t) ≈ 100 e^{100 t} I reaches ‖Γ‖ = 2000 at t = ln(20)/100 ≈ 0.02996 s and then
stays frozen (the indicator 1{‖Γ‖ <= ς1} switches the law off).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import esorl
from esorl import SolverOptions

SIGMA1 = 2000.0  # ς1 of the paper
T_FREEZE = math.log(2000.0 / 100.0) / 100.0  # Γ(t) = 100 e^{100 t} I reaches ς1
FIXED = SolverOptions(solver="tsit5", dt=1e-3, save_dt=1e-3)


def _frozen_norm(res) -> np.ndarray:
    """‖Γ‖ at the saved times after the freeze."""
    return res.series["gamma_norm"][res.series["t"] >= 0.05]


@pytest.fixture(scope="module")
def fixed_event(example1):
    return esorl.run(example1, t_final=0.1, **vars(FIXED))


@pytest.fixture(scope="module")
def fixed_indicator(example1):
    opts = dict(vars(FIXED), gamma_switch="indicator")
    return esorl.run(example1, t_final=0.1, **opts)


def test_adaptive_solve_freezes_gamma_at_sigma1(example1_run):
    g = _frozen_norm(example1_run)
    assert example1_run.ok
    assert np.max(np.abs(g / SIGMA1 - 1.0)) < 1e-9
    # and it stays there for the rest of the 20 s
    assert float(np.ptp(g)) <= 1e-9 * SIGMA1


def test_fixed_step_with_event_freezes_gamma_at_sigma1(fixed_event):
    assert fixed_event.ok
    g = _frozen_norm(fixed_event)
    assert np.max(np.abs(g / SIGMA1 - 1.0)) < 1e-9


def test_literal_indicator_with_fixed_step_overshoots(fixed_indicator, fixed_event):
    """Evaluated literally at every stage, the switch lets Γ grow for up to one more step."""
    assert fixed_indicator.ok
    g = _frozen_norm(fixed_indicator)
    # one step of dΓ/dt ≈ βΓ from just below ς1: an overshoot of up to about β·dt = 10 %
    assert g.min() > SIGMA1 * (1.0 + 1e-4)
    assert g.max() < SIGMA1 * math.exp(100.0 * 1e-3) * 1.01
    assert _frozen_norm(fixed_event).max() < g.min()


@pytest.mark.parametrize("which", ["adaptive", "fixed"])
def test_freeze_time_matches_exponential_growth(which, example1_run, fixed_event):
    res = example1_run if which == "adaptive" else fixed_event
    assert res.gamma_freeze_t is not None
    # the μμᵀ term slows the growth slightly, so the freeze comes a little later (loose check)
    assert T_FREEZE * 0.98 <= res.gamma_freeze_t <= T_FREEZE * 1.10
