"""Batched closed loops (``esorl._studies.batch``): one compiled solve, one result per member.

Reference: Example 1's ideal weights Θ* = [1.5, 2, 1] (V* = 1.5x1² + 2x1x2 + x2², Section IV-A);
the learning law drives Θc to them from any x(0) in X = [-2, 2]², up to the small λc2 bias.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from esorl import ConfigError, simulate_batch

THETA_STAR = np.array([1.5, 2.0, 1.0])


X_MEMBERS = {
    "initial.x": [[1.5, 1.5], [-2.0, 2.0], [2.0, -2.0], [-2.0, -2.0], [30.0, 30.0]],
    "learning.lambda_v2": [5.0, 10.0, 5.0, 10.0, 5.0],
    "observer.eps": [0.02, 0.01, 0.02, 0.02, 0.02],
}


@pytest.fixture(scope="module")
def x_batch(example1):
    """Members: the TOML's settings, three corners of X with other gains and ESO ε, and one far
    outside X that diverges (one compiled batch, the members one after another)."""
    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    return simulate_batch(example1, X_MEMBERS, options=opts, save_dt=0.05)


def test_members_from_the_set_learn_the_ideal_weights(x_batch):
    tab = x_batch.table()
    ok = tab.iloc[:4]
    assert list(ok["status"]) == ["ok"] * 4
    rel = np.abs(x_batch.theta_c()[:4] - THETA_STAR) / THETA_STAR
    assert rel.max() < 5e-3  # within 0.5 % of Θ*
    assert (ok["x_end_norm"] < 0.01).all()


def test_member_equals_the_single_run(x_batch, example1_run):
    """Member 0 is the experiment itself: the batch gives the same Θc(20 s) and J (the other
    members' gains and ε are array leaves of the same compiled loop)."""
    assert np.allclose(x_batch.theta_c()[0], example1_run.series["theta_c"][-1], rtol=1e-8)
    assert np.isclose(x_batch.table()["J"][0], example1_run.series["J"][-1], rtol=1e-7)
    res = x_batch.result(0)
    assert res.ok
    assert np.allclose(res.series["theta_c"][-1], example1_run.series["theta_c"][-1], rtol=1e-8)


def test_diverging_member_is_flagged_and_does_not_poison_the_others(x_batch):
    tab = x_batch.table()
    assert tab["status"][4].startswith("diverged at t = ")  # the status of a single run
    assert tab["t_end"][4] < 20.0
    others = tab.drop(index=4)
    assert np.isfinite(others[["theta_c[0]", "theta_c[1]", "theta_c[2]", "J"]].to_numpy()).all()
    assert "diverged" in x_batch.result(4).status


@pytest.mark.parametrize("chunk", [2, 5])
def test_vmapped_chunks_give_the_members_one_by_one_results(x_batch, example1, chunk):
    """chunk 2: lax.map over vmapped pairs (and a last single member); chunk 5: one vmap of all."""
    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    b = simulate_batch(example1, X_MEMBERS, options=opts, save_dt=0.05, chunk=chunk)
    assert b.status == x_batch.status
    assert np.allclose(b.theta_c()[:4], x_batch.theta_c()[:4], rtol=1e-8)
    # J integrates u0² through the ESO's peaking (ε = 0.01 for member 1): vmapped, the products
    # are dots, rounded differently, so the adaptive steps differ and J agrees to about 1e-4
    assert np.allclose(b.table()["J"][:4], x_batch.table()["J"][:4], rtol=1e-3)


@pytest.mark.parametrize("chunk", [0, 1.5, True])
def test_a_bad_chunk_is_a_config_error(example1, chunk):
    with pytest.raises(ConfigError, match=f"chunk: got {chunk!r}; expected an integer >= 1"):
        simulate_batch(example1, {"initial.x": [[0.0, 0.0]]}, chunk=chunk)


@pytest.mark.parametrize(
    "members",
    [
        {"initial.y": [[0.0, 0.0]]},
        {"initial.x": [0.0, 0.0]},
        {"initial.x": [[0.0, 0.0, 0.0]]},
        {"learning.lambda_v2": [-1.0]},
        {"observer.L": [[1.0, -3.0, 1.0]]},
        {"initial.x": [[0.0, 0.0], [1.0, 1.0]], "learning.beta": [1.0]},
        {},
    ],
)
def test_bad_members_are_config_errors(example1, members):
    with pytest.raises(ConfigError):
        simulate_batch(example1, members)


@pytest.mark.parametrize(
    ("members", "message"),
    [
        (
            {"learning.lambda_c1": [[5.0]]},
            r"^learning\.lambda_c1: got 'an array of shape \(1, 1\)'; expected one number per "
            r"member \(learning\.lambda_c1 is a number\)",
        ),
        (
            {"initial.x": [[0.0, 0.0, 0.0]]},
            r"^initial\.x: got 'an array of shape \(1, 3\)'; expected an array of shape "
            r"\(members, 2\)",
        ),
        (
            {"initial.x": [[0.0, 0.0], [1.0, np.inf]]},
            r"^initial\.x: got '\[1\.0, inf\] for member 1'; expected finite numbers",
        ),
    ],
)
def test_a_bad_member_value_is_named_with_its_shape_or_its_member(example1, members, message):
    with pytest.raises(ConfigError, match=message):
        simulate_batch(example1, members)


def test_summary_only_gives_the_full_batch_table(example1, x_batch, tmp_path):
    """simulate_summary reduces the series on the device, block by block (here 2 members per
    block, the last block padded), and streams the table to Parquet: with ``specialise=False``
    (the full batch's compiled program) the very table of the full batch, value for value."""
    import pandas as pd

    from esorl._studies.batch import simulate_summary

    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    seen = []
    s = simulate_summary(example1, X_MEMBERS, options=opts, save_dt=0.05, block=2,
                         parquet=tmp_path / "m.parquet", specialise=False,
                         progress=lambda d, t: seen.append((d, t)))  # fmt: skip
    full, summ = x_batch.table(), s.table()
    assert s.blocks == 3 and seen == [(2, 5), (4, 5), (5, 5)]
    pd.testing.assert_frame_equal(summ, full, check_exact=True)
    assert summ["status"][4].startswith("diverged at t = ")
    assert "x left X and came back" in summ["warnings"][3]  # the corner members leave X briefly
    assert np.allclose(s.theta_c(), x_batch.theta_c(), rtol=1e-9)
    streamed = pd.read_parquet(tmp_path / "m.parquet")
    assert list(streamed["member"]) == [0, 1, 2, 3, 4]
    assert list(streamed["status"]) == list(full["status"])


def test_a_specialised_summary_agrees_with_the_full_batch_to_rounding(example1, x_batch):
    """The default summary compiles the solve with the study's shared values as constants (XLA
    folds the data grid's terms): the same statuses and warnings as the full batch, Θc of the
    members that stayed in X to 1e-12, and J, max |u|, the step counts, which go through the
    ESO's peaking, to rounding amplified by it (1e-4, a few steps in a thousand); the member that
    diverges, diverges at the same time to 1e-4."""
    from esorl._studies.batch import simulate_summary

    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    summ = simulate_summary(example1, X_MEMBERS, options=opts, save_dt=0.05, block=2).table()
    full = x_batch.table()
    assert list(summ.columns) == list(full.columns)
    for col in ("status", "warnings", "converged"):
        assert list(summ[col].astype(str)) == list(full[col].astype(str)), col
    tc = [f"theta_c[{i}]" for i in range(3)]
    assert np.allclose(summ[tc][:4], full[tc][:4], rtol=1e-12, atol=0)
    for col in ("J", "J_u0", "u_absmax", "t_end", "gamma_freeze_t"):
        assert np.allclose(summ[col], full[col], rtol=1e-4, atol=0), col
    steps_s, steps_f = summ["n_steps"].to_numpy(), full["n_steps"].to_numpy()
    assert (np.abs(steps_s - steps_f) <= 0.02 * steps_f).all()


def test_summary_bad_block_is_a_config_error(example1):
    from esorl._studies.batch import simulate_summary

    with pytest.raises(ConfigError, match="block"):
        simulate_summary(example1, {"initial.x": [[0.5, 0.5]]}, block=0)


def test_a_summary_judges_each_member_with_its_own_bounds_along_its_trajectory(example1):
    """A member whose M_g = 2.5 is below sup_X |g0| = 3 (Example 1's g0 = cos 2x1 + 2) gets the
    full batch's warning "g0 beyond its bound inside X" although g0 is within 2.5 at its first
    sample: the summary judges it with its own M_g and on every saved state in X, as the full
    batch does; the member with the TOML's M_g = 3 gets none."""
    from esorl._studies.batch import simulate_summary

    members = {"nominal.Mg": [3.0, 2.5], "initial.x": [[1.5, 1.5], [1.5, 1.5]]}
    full = simulate_batch(example1, members, save_dt=0.05, t_final=5.0).table()
    assert full["warnings"][0] == ""
    assert full["warnings"][1].startswith("g0 beyond its bound inside X: |g0| = 3 at t = ")
    assert "> M_g = 2.5" in full["warnings"][1]
    for specialise in (True, False):
        s = simulate_summary(example1, members, save_dt=0.05, t_final=5.0, specialise=specialise)
        summ = s.table()
        assert list(summ["status"]) == list(full["status"])
        assert list(summ["warnings"]) == list(full["warnings"])


def test_a_summary_gives_the_peaking_warning_of_a_member_without_output_bounds(example1):
    """A corner member with no ESO output bound (observer.M = inf) leaves X through the ESO's
    peaking: the summary words it as the full batch does ("the ESO's peaking reaches the
    plant"), and the member with the TOML's M = 2 gets only the excursion."""
    from esorl._studies.batch import simulate_summary

    inf = float("inf")
    members = {"observer.M": [[2.0, 2.0, 2.0], [inf, inf, inf]],
               "initial.x": [[-2.0, 2.0], [-2.0, 2.0]]}  # fmt: skip
    full = simulate_batch(example1, members, save_dt=0.05, t_final=5.0).table()
    assert "peaking" not in full["warnings"][0]
    assert "the ESO's peaking reaches the plant" in full["warnings"][1]
    for specialise in (True, False):
        s = simulate_summary(example1, members, save_dt=0.05, t_final=5.0, specialise=specialise)
        assert list(s.table()["warnings"]) == list(full["warnings"])


def test_a_second_summary_of_the_same_study_reuses_its_compiled_program(example1, monkeypatch):
    """The specialised program is found again by the study's fingerprint: a second call with the
    same study (a fresh but equal loop, grid cache and options) traces nothing."""
    from esorl._studies import batch

    traced = []
    real = batch._summary_impl

    def counting(*a, **k):
        traced.append(1)
        return real(*a, **k)

    opts = dataclasses.replace(example1.options, divergence_bound=50.0)
    kw = dict(options=opts, save_dt=0.05, block=2)
    first = batch.simulate_summary(example1, X_MEMBERS, **kw).table()
    monkeypatch.setattr(batch, "_summary_impl", counting)
    again = batch.simulate_summary(example1, X_MEMBERS, **kw).table()
    assert traced == []
    assert list(again["J"]) == list(first["J"])
