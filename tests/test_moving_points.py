"""Data points that change during a run: random points redrawn every T_d (issue 15 item 1) and a
recorded history stack instead of the grid (issue 14 item 3c, the paper's Fig. 2a).

Reference values from outside the code: the weighted sums of eq. (15)-(17) over a stack with
empty slots are the paper's sums over the stored points alone (a learner built on those points
only); the singular-value rule is checked against λmin computed with NumPy; the segmented solve
with the same points in every segment is the one-solve run of :func:`esorl.simulate`; Θ* of
Example 1 is the analytic [1.5, 2, 1].
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import esorl
from esorl import ConfigError, load_experiment
from esorl._core import points as P
from esorl._core.learning import Learner
from esorl._experiments.diagnostics import learning_checks
from esorl._loops.segmented import Stack, simulate_segmented

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "examples" / "example1.toml"
BOX = [[-2.0, 2.0], [-2.0, 2.0]]
THETA_STAR = np.array([1.5, 2.0, 1.0])  # V* = 1.5 x1² + 2 x1 x2 + x2², analytic


def _ex1(grid: dict, **learning) -> dict:
    cfg = tomllib.loads(EX1.read_text())
    cfg = copy.deepcopy(cfg)
    cfg["learning"]["grid"] = grid
    cfg["learning"].update(learning)
    return cfg


# --- random points redrawn every T_d -------------------------------------------------------


def test_redrawn_points_are_seeded_inside_the_box_and_change_between_draws():
    a = P.RandomPoints(np.asarray(BOX), 25, 7, 0.5)
    b = P.RandomPoints(np.asarray(BOX), 25, 7, 0.5)
    assert np.array_equal(a.draw(3), b.draw(3))  # the same seed gives the same numbers
    assert not np.allclose(a.draw(0), a.draw(1))  # a new draw every T_d
    assert not np.allclose(a.draw(0), P.RandomPoints(np.asarray(BOX), 25, 8, 0.5).draw(0))
    pts = np.concatenate([a.draw(k) for k in range(5)])
    assert pts.shape == (125, 2) and (np.abs(pts) <= 2.0).all()


def test_the_toml_builds_a_redrawn_set_and_esorl_check_reports_a4_of_the_first_and_worst_draw():
    exp = load_experiment(
        _ex1({"kind": "random", "box": BOX, "points": 25, "seed": 3, "redraw": 2.0})
    )
    sched = exp.points_schedule
    assert isinstance(sched, P.RandomPoints) and sched.redraw == 2.0
    np.testing.assert_array_equal(np.asarray(exp.controller.learner.points), sched.draw(0))
    rows = {c.name: c for c in esorl.check_experiment(exp)}
    worst = rows["A4 at Θc(0), Γ(0) over the redrawn points (eq. (30))"]
    assert worst.ok and "10 draws" in worst.note  # t_final = 20 s, T_d = 2 s
    first = float(rows["A4 at Θc(0), Γ(0) (eq. (30)), first draw"].value)
    lr = exp.controller.learner
    vals = [
        float(Learner.a4(_on(lr, sched.draw(k)), exp.state0.theta_c, exp.state0.Gamma))
        for k in range(10)
    ]
    assert first == pytest.approx(vals[0], rel=1e-3)
    assert f"smallest {min(vals):.4g}" in worst.value


def _on(lr: Learner, pts: np.ndarray) -> Learner:
    import equinox as eqx

    return eqx.tree_at(lambda m: m.points, lr, jnp.asarray(pts))


@pytest.mark.parametrize(
    "grid, key",
    [
        ({"kind": "random", "box": BOX, "points": 25, "redraw": 0.0}, "grid.redraw"),
        ({"kind": "random", "box": BOX, "points": 25, "redraw": -1.0}, "grid.redraw"),
        ({"kind": "random", "box": BOX, "points": 25, "redraw": 1e-4}, "grid.redraw"),  # 2e5
        ({"kind": "random", "box": BOX, "points": 25}, "redraw"),
        ({"kind": "random", "box": BOX, "points": 25, "redraw": 1, "every": 2}, "every"),
        ({"kind": "history", "box": BOX, "points": 0, "record": 0.1}, "grid.points"),
        ({"kind": "history", "box": BOX, "points": 25, "record": 0}, "grid.record"),
        ({"kind": "history", "box": BOX, "points": 25, "record": 0.1, "rule": "lru"}, "grid.rule"),
        ({"kind": "history", "box": BOX, "points": 25, "record": 0.1, "seed": 1}, "seed"),
        ({"kind": "history", "points": 25, "record": 0.1}, "box"),
    ],
)
def test_bad_moving_point_sets_are_config_errors_naming_the_key(grid, key):
    with pytest.raises(ConfigError, match=key):
        load_experiment(_ex1(grid))


def test_law_pi_on_a_history_stack_starts_from_the_largest_discount():
    """An empty stack certifies nothing: α(0) = 64, the largest discount of the law "pi"."""
    g = {"kind": "history", "box": BOX, "points": 25, "record": 0.1}
    exp = load_experiment(_ex1(g, law="pi"))
    assert np.asarray(exp.state0.alpha).tolist() == [64.0]


def test_a_sampled_run_of_moving_points_is_refused():
    exp = load_experiment(_ex1({"kind": "random", "box": BOX, "points": 9, "redraw": 1.0}))
    with pytest.raises(ConfigError, match="grid.kind"):
        esorl.run_sampled(exp, sample_time=0.01, t_final=0.1)


# --- weights: a stack with empty slots is the paper's law on the stored points ---------------


@pytest.mark.parametrize("law", ["paper", "pi"])
def test_zero_weights_drop_the_points_from_every_sum_of_the_laws(example1, law):
    lr0 = example1.controller.learner
    lr0 = Learner(lr0.nominal, lr0.cost, lr0.basis, lr0.points, lr0.gains, law=law)
    pts = np.asarray(lr0.points)
    keep = np.array([1, 3, 7, 12, 18, 22])
    w = np.zeros(len(pts))
    w[keep] = 1.0
    weighted = lr0.with_weights(w)
    alone = Learner(lr0.nominal, lr0.cost, lr0.basis, pts[keep], lr0.gains, law=law)
    xb = jnp.array([0.7, -0.4])
    tv, tc = jnp.array([1.2, 1.7, 0.8]), jnp.array([1.4, 1.9, 1.1])
    G = jnp.eye(3) * 150.0 + 10.0
    alpha = jnp.asarray(0.3)
    for a, b in zip(
        weighted.derivative(xb, tv, tc, G, True, alpha),
        alone.derivative(xb, tv, tc, G, True, alpha),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    assert float(weighted.a4(tc, G)) == pytest.approx(float(alone.a4(tc, G)), rel=1e-12)
    assert float(weighted.grid_bellman_rms(tv, tc)) == pytest.approx(
        float(alone.grid_bellman_rms(tv, tc)), rel=1e-12
    )
    if law == "pi":
        assert float(weighted.law.alpha0(weighted, xb, tc, G)) == pytest.approx(
            float(alone.law.alpha0(alone, xb, tc, G)), rel=1e-10, abs=1e-12
        )
        assert float(weighted.extra_derivative(tc, G, alpha)) == pytest.approx(
            float(alone.extra_derivative(tc, G, alpha)), rel=1e-10, abs=1e-12
        )


def test_equal_weights_are_the_papers_one_over_n(example1):
    lr = example1.controller.learner
    xb, tv, tc = jnp.array([0.3, 0.2]), jnp.full(3, 0.5), jnp.full(3, 0.5)
    G = jnp.eye(3) * 100.0
    for a, b in zip(
        lr.with_weights(np.full(25, 3.0)).derivative(xb, tv, tc, G, True),
        lr.derivative(xb, tv, tc, G, True),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)


# --- the history stack's rule ------------------------------------------------------------------


def _a4_numpy(lr: Learner, pts: np.ndarray, tc, G) -> float:
    """(1/N) λmin Σ μ_i μ_iᵀ/ρ_i with μ_i, ρ_i of eq. (15) computed here point by point."""
    rows = []
    for x in pts:
        t = lr.terms(jnp.asarray(x), jnp.zeros(3), tc, G)
        rows.append(np.asarray(t.mu) / np.sqrt(float(t.rho)))
    M = np.array(rows)
    return float(np.linalg.svd(M, compute_uv=False)[-1] ** 2 / len(pts))


def test_the_svd_rule_replaces_a_point_only_when_that_raises_lambda_min(example1):
    lr = example1.controller.learner
    tc, G = jnp.full(3, 0.5), jnp.eye(3) * 100.0
    sched = P.HistoryStack(np.asarray(BOX), 4, 0.1, "svd")
    st = Stack.empty(sched)
    start = [[1.0, 0.5], [0.5, 1.0], [1.0, -1.0], [0.9, 0.45]]
    for i, x in enumerate(start):
        st.offer(sched, lr, np.array(x), 0.1 * i, tc, G)
    assert st.filled.all() and st.replaced == 0
    before = _a4_numpy(lr, st.points, tc, G)
    st.offer(sched, lr, np.array([1e-3, 1e-3]), 1.0, tc, G)  # near the origin: μ ≈ 0
    assert st.replaced == 0 and _a4_numpy(lr, st.points, tc, G) == pytest.approx(before)
    st.offer(sched, lr, np.array([-1.5, 0.2]), 1.1, tc, G)  # a new direction
    after = _a4_numpy(lr, st.points, tc, G)
    assert st.replaced == 1 and after > before
    # the slot chosen is the best of the four possible replacements
    best = max(
        _a4_numpy(lr, np.where(np.arange(4)[:, None] == j, [-1.5, 0.2], _points(start)), tc, G)
        for j in range(4)
    )
    assert after == pytest.approx(best, rel=1e-9)


def _points(xs) -> np.ndarray:
    return np.asarray(xs, dtype=float)


def test_the_fifo_rule_replaces_the_oldest(example1):
    lr = example1.controller.learner
    sched = P.HistoryStack(np.asarray(BOX), 3, 0.1, "fifo")
    st = Stack.empty(sched)
    for i in range(5):
        st.offer(sched, lr, np.array([float(i), 0.0]), 0.1 * i, jnp.zeros(3), jnp.eye(3))
    assert sorted(st.points[:, 0].tolist()) == [2.0, 3.0, 4.0] and st.replaced == 2


# --- the segmented solve ---------------------------------------------------------------------


@dataclass(frozen=True)
class _SameGrid(P.RandomPoints):
    """A 'redraw' that returns the 5x5 grid every time: the segmented solve must then be the
    one-solve run."""

    grid: np.ndarray | None = None

    def draw(self, k: int) -> np.ndarray:
        assert self.grid is not None
        return self.grid


def test_segments_with_the_same_points_reproduce_the_one_solve_run(example1):
    """Γ freezes at ς1 within 0.03 s (eq. (16)): the freeze is carried across the 0.7 s segments."""
    T = 3.0
    one = esorl.run(example1, t_final=T)
    grid = np.asarray(example1.controller.learner.points)
    sched = _SameGrid(np.asarray(BOX), 25, 0, 0.7, grid)
    seg = simulate_segmented(
        example1.plant, example1.controller, sched, example1.x0, example1.z0, example1.state0,
        T, example1.options, theta_ref=THETA_STAR,
    )  # fmt: skip
    assert seg.status == "ok" and seg.meta["segments"] == 5
    np.testing.assert_array_equal(seg.t, one.t)
    np.testing.assert_allclose(seg.theta_c, one.theta_c, atol=1e-5)
    np.testing.assert_allclose(seg.x, one.x, atol=1e-5)
    np.testing.assert_allclose(seg.a4, one.a4, rtol=1e-4, atol=1e-9)
    assert seg.gamma_freeze_t == pytest.approx(one.gamma_freeze_t, abs=1e-9)
    np.testing.assert_allclose(seg.gamma_norm[seg.t > 0.1], 2000.0, rtol=1e-9)


def test_a_redrawn_run_is_deterministic_and_learns_theta_star(example1):
    cfg = _ex1({"kind": "random", "box": BOX, "points": 25, "seed": 0, "redraw": 1.0})
    cfg["simulation"]["t_final"] = 5.0
    a, b = esorl.run(load_experiment(cfg)), esorl.run(load_experiment(cfg))
    np.testing.assert_array_equal(a.theta_c, b.theta_c)
    assert a.meta["segments"] == 5 and a.meta["a4_min_draws"] <= a.meta["a4_first_draw"]
    assert np.abs(a.theta_c[-1] - THETA_STAR).max() < 0.01 * 2.0


# --- the compare row ---------------------------------------------------------------------------


def test_compare_adds_history_stack_rows_at_the_grids_n(example1):
    from esorl._studies.compare import compare
    from esorl._studies.peers_history import HistoryOptions

    cmp = compare(
        example1, t_final=2.0, controllers=("esorl",), alphas=(), peers=("history",),
        history_options=HistoryOptions(record=0.2),
    )  # fmt: skip
    rows = {(r.controller, r.variant): r for r in cmp.runs}
    assert {("history", "disturbed"), ("history", "nominal")} <= set(rows)
    h = cmp.meta["peers"]["history"]
    assert h["points"] == 25 and h["record"] == 0.2 and h["rule"] == "svd"
    # offered at t = 0, 0.2, ..., 1.8: ten states, none replaced (the stack holds 25)
    assert h["disturbed"]["stack_filled"] == 10 and h["disturbed"]["stack_replaced"] == 0
    run = rows[("history", "disturbed")]
    assert run.status == "ok" and np.isfinite(run.metrics["weight_err"])
    assert run.series["a4"].shape == run.series["t"].shape
    assert "grid" in h["disturbed"]
    assert "concurrent learning (history stack), N = 25" in cmp.to_markdown()


def test_compare_refuses_the_history_row_in_the_sampled_mode(example1):
    from esorl._studies.compare import compare

    with pytest.raises(ConfigError, match="peers"):
        compare(example1, t_final=1.0, controllers=(), alphas=(), peers=("history",),
                sample_time=0.01)  # fmt: skip


# --- the measured claim on Example 1 (benchmarks/bench_history.py has the 20 s table) ----------


def _t1pct(r) -> float | None:
    return r.summary()["t_converged_1pct"]


def test_on_example1_the_stack_reaches_one_percent_later_than_the_grid_and_fifo_later_still(
    example1,
):
    """N = 25 both: the 5x5 grid reaches 1 % of Θ* = [1.5, 2, 1] first; Chowdhary's stack of
    states recorded every 0.1 s later (it is full only at 2.4 s), yet by then its A4 exceeds the
    grid's; a FIFO stack fills with states near the origin, its A4 collapses and it has not
    reached 1 % within 6 s."""
    T = 6.0
    grid = esorl.run(example1, t_final=T)
    runs = {}
    for rule in ("svd", "fifo"):
        g = {"kind": "history", "box": BOX, "points": 25, "record": 0.1, "rule": rule}
        cfg = _ex1(g)
        cfg["simulation"]["t_final"] = T
        runs[rule] = esorl.run(load_experiment(cfg))
    t_grid, t_svd = _t1pct(grid), _t1pct(runs["svd"])
    assert t_grid is not None and t_svd is not None and t_grid < t_svd < T
    assert _t1pct(runs["fifo"]) is None
    at5 = {k: float(r.a4[np.argmin(np.abs(r.t - 5.0))]) for k, r in runs.items()}
    a4_grid = float(grid.a4[np.argmin(np.abs(grid.t - 5.0))])
    assert at5["svd"] > a4_grid > 1e3 * at5["fifo"]
    bound = np.abs(grid.x[grid.t >= 5.4]).max()
    for r in runs.values():  # the state settles as under the grid: the ESO's compensation
        assert r.status == "ok" and np.abs(r.x[r.t >= 5.4]).max() < 2.0 * bound


@pytest.mark.parametrize(
    "name, kind",
    [("example1_history.toml", P.HistoryStack), ("example1_random.toml", P.RandomPoints)],
)
def test_the_example_files_build_their_moving_points_and_check_says_what_a4_is(name, kind):
    exp = load_experiment(ROOT / "examples" / name)
    assert isinstance(exp.points_schedule, kind) and exp.points_schedule.points == 25
    rows = {c.name: c for c in esorl.check_experiment(exp)}
    if kind is P.HistoryStack:
        row = rows["A4 of the history stack (eq. (30))"]
        assert row.level == "info" and "full after 2.4 s" in row.note
        assert "A4 at Θc(0), Γ(0) (eq. (30))" not in rows  # the empty stack has no A4 to report
        # nor learning rates (`esorl check` adds them): 0/s for the empty stack, they would FAIL
        rates = learning_checks(exp)
        assert [c.level for c in rates] == ["info"] and "starts empty" in rates[0].note
    else:
        assert rows["A4 at Θc(0), Γ(0) over the redrawn points (eq. (30))"].ok


def test_a_batch_of_moving_points_is_refused():
    exp = load_experiment(_ex1({"kind": "random", "box": BOX, "points": 9, "redraw": 1.0}))
    with pytest.raises(ConfigError, match="grid.kind"):
        esorl.simulate_batch(exp, {"initial.x": [[1.0, 1.0], [0.5, 0.5]]}, t_final=0.1)
