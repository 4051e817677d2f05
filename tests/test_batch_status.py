"""The status of a summary batch's members decided for a whole block at once
(``esorl._loops.status.clean_verdicts``) is the per-member ``assess`` verdict, bit for bit.

Reference: :func:`esorl._loops.status.assess`, the one rule of a run's status (module docstring of
``esorl._loops.status``), called per member as ``simulate_summary`` calls it. The members below
cover every check of that rule: the solver stopped, x(0) outside X or not finite, non-finite
weights, the plant's g of the other sign or g0 = 0 (no control authority), f0 or g0 beyond M_f,
M_g (warning), V̂ not positive on the data points (warning), a linearised nominal loop that is not
Hurwitz, A4 = 0 (a singular Σ μ_i μ_iᵀ), a zero or non-finite rms Q, non-finite terms.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import EXAMPLES

from esorl import load_experiment
from esorl._loops.simulate import ClosedLoop
from esorl._loops.status import (
    PolicyChecks,
    assess,
    clean_verdicts,
    policy_from_terms,
)


def _block(loop, box, B, rng):
    """B members' inputs with each failure of the rule in some of them."""
    n, l = loop.plant.n, loop.controller.learner.size
    pts = np.asarray(loop.controller.learner.points)
    N = pts.shape[0]
    lo, hi = (box[:, 0], box[:, 1]) if box is not None else (-np.ones(n), np.ones(n))
    x0 = rng.uniform(lo, hi, size=(B, n))
    x0[1::17] = hi + 0.1  # outside X
    x0[2::23, 0] = np.nan
    x0[3::29] = hi  # on the boundary: inside
    tv, tc = rng.uniform(0.5, 2.0, size=(B, l)), rng.uniform(0.5, 2.0, size=(B, l))
    tv[4::31, 0] = np.nan
    tc[5::37, -1] = np.inf
    v = rng.uniform(0.1, 5.0, size=(B, N))
    v[:, np.linalg.norm(pts, axis=1) == 0] = 0.0  # V̂(0) = 0 is not judged
    v[6::19, 1] = -0.3
    v[7::41, 2] = np.nan
    a_cl = -np.eye(n) * rng.uniform(0.5, 3.0, size=(B, 1, 1)) + 0.3 * rng.normal(size=(B, n, n))
    a_cl[8::13] += 4.0 * np.eye(n)  # not Hurwitz
    a_cl[9::43, 0, 0] = np.nan
    rms, q = rng.uniform(1e-4, 1.0, size=B), rng.uniform(0.5, 2.0, size=B)
    q[10::47] = 0.0
    rms[11::53] = np.nan
    w, f = rng.normal(size=B), rng.normal(size=B)
    g0 = rng.uniform(1.0, 2.5, size=B)
    g = g0 * rng.uniform(0.5, 1.5, size=B)
    g[12::11] *= -1.0  # of the other sign
    g[13::59] = 0.0
    g0[14::61] = 0.0
    g0[15::67] = 50.0  # beyond M_g
    f0 = rng.uniform(-1.0, 1.0, size=B)
    f0[16::71] = 1e3  # beyond M_f
    f0[17::73] = np.inf
    eig = np.sort(rng.uniform(0.1, 10.0, size=(B, l)), axis=1)
    eig[18::27, 0] = 0.0  # A4 = 0
    eig[19::79, :] = 1e-14 * eig[19::79, -1:] * np.arange(l) ** 20  # λmin <= 1e-12 λmax
    eig[20::83, 1] = np.nan
    ok = np.ones(B, bool)
    ok[21::15] = False
    left = np.zeros(B, bool)
    left[22::33] = True
    return ok, x0, tv, tc, (v, a_cl, rms, q), (w, f, g, f0, g0), eig, left


def _per_member(loop, ok, box, x0, tv, tc, policy, terms, eig, i):
    """assess for member i, as simulate_summary calls it for a member that stayed in X."""
    pts = np.asarray(loop.controller.learner.points)
    solver = "ok" if ok[i] else "solver stopped at t = 1 s before t_final = 20 s: test"
    if np.isfinite(tv[i]).all() and np.isfinite(tc[i]).all():
        pc = policy_from_terms(pts, *(a[i] for a in policy))
    else:
        pc = PolicyChecks(None, None, None, None)
    return assess(
        loop, solver, np.zeros(1), x0[i : i + 1], box, tv[i], tc[i], policy=pc,
        terms=tuple(a[i : i + 1] for a in terms), a4_eig=eig[i],
    )  # fmt: skip


def _loops():
    ex1 = load_experiment(EXAMPLES / "example1.toml")
    chain = load_experiment(EXAMPLES / "chain4.toml")
    lp1 = ClosedLoop(ex1.plant, ex1.controller)
    tight = eqx.tree_at(
        lambda lp: (lp.controller.learner.nominal.Mf, lp.controller.learner.nominal.Mg),
        lp1,
        (jnp.asarray(0.8), jnp.asarray(2.0)),
    )
    lp_chain = ClosedLoop(chain.plant, chain.controller)
    box1 = np.asarray(ex1.set_box)
    return {
        "example1 (p = 1)": (lp1, box1),
        "example1, M_f = 0.8, M_g = 2": (tight, box1),
        "example1 without X": (lp1, None),
        "chain n = 4 (p = 0)": (lp_chain, np.asarray(chain.set_box)),
    }


@pytest.mark.parametrize("case", list(_loops()))
def test_block_verdicts_are_the_per_member_verdicts(case):
    loop, box = _loops()[case]
    B = 600
    ok, x0, tv, tc, policy, terms, eig, left = _block(loop, box, B, np.random.default_rng(3))
    fast = clean_verdicts(loop, ok, box, x0, tv, tc, policy, terms, eig, left_set=left)
    assert len(fast) == B
    decided = 0
    for i in range(B):
        if left[i]:  # judged on its whole trajectory by the caller
            assert fast[i] is None
            continue
        want = _per_member(loop, ok, box, x0, tv, tc, policy, terms, eig, i)
        if fast[i] is not None:
            decided += 1
            assert fast[i] == want, i
            assert repr(fast[i]) == repr(want), i  # the same Python types (bool, float, None)
            continue
        # not decided at once: assess finds a failure or a warning, or a term it cannot judge
        clean = want.status == "ok" and not want.warnings
        unjudged = not (
            np.isfinite(policy[0][i]).all() and np.isfinite(policy[1][i]).all()
            and np.isfinite(eig[i]).all() and np.isfinite(tv[i]).all()
            and np.isfinite(tc[i]).all()
        )  # fmt: skip
        assert not clean or unjudged, (i, want)
    assert decided > B // 4  # most members pass every check and are decided at once


def test_summary_rows_block_and_one_by_one_give_the_same_table(example1, monkeypatch):
    """The members of test_batch's summary (corners of X that leave it and come back, one that
    diverges): simulate_summary's table with the block verdicts equals the one-by-one table."""
    import pandas as pd

    from esorl._studies import batch

    members = {
        "initial.x": [[1.5, 1.5], [-2.0, 2.0], [2.0, -2.0], [-2.0, -2.0], [30.0, 30.0]],
        "learning.lambda_v2": [5.0, 10.0, 5.0, 10.0, 5.0],
        "observer.eps": [0.02, 0.01, 0.02, 0.02, 0.02],
    }
    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    kw = dict(options=opts, save_dt=0.05, block=2)
    calls = []
    real = batch._summary_verdict

    def spy(*a, **k):
        calls.append(a[1])
        return real(*a, **k)

    monkeypatch.setattr(batch, "_summary_verdict", spy)
    fast = batch.simulate_summary(example1, members, **kw).table()
    n_fast = len(calls)
    slow_rows = batch._summary_rows

    def one_by_one(*a, **k):
        return slow_rows(*a, **{**k, "vectorised": False})

    monkeypatch.setattr(batch, "_summary_rows", one_by_one)
    slow = batch.simulate_summary(example1, members, **kw).table()
    assert len(calls) - n_fast == 5  # one by one: every member through assess
    assert n_fast < 5  # at once: member 0 (inside X throughout, ok) not through assess
    pd.testing.assert_frame_equal(fast, slow, check_exact=True)
    assert fast["status"][0] == "ok" and fast["status"][4].startswith("diverged")
