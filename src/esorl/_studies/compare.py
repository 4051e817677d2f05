"""Compare esorl with the oracle, classic ADRC, RL without the observer and LQR + ESO (issue 5).

:func:`compare` runs every controller of :mod:`esorl._loops.baselines` on the same plant,
disturbance, horizon and initial state, and on the disturbance-free variant (the plant replaced by
its nominal model: Δf = Δg = 0, ω = 0). Both variants of one controller share one compiled,
``jax.vmap``-ed diffrax solve. Metrics (per run):

* ``J`` = ∫ Q(x) + R u² dt with the applied u;
* ``J_nom`` = ∫ Q(x) + R u0_eq² dt with the equivalent nominal control u0_eq = (f + g u - f0)/g0
  (eq. (24) on the compensated system; >= V*(x0) - V*(x(T)) for every controller, = for the oracle);
* ``ISE`` = ∫ |x|² dt; ``t_settle``: first time after which max_i |x_i| stays below ``band``;
* ``peak_u`` = max |u|; ``ultimate_bound`` = max_i |x_i| over the last 10 % of the horizon;
* ``weight_err`` = max_j |Θc_j(T) - Θ*_j| for the learners (when Θ* is known): the quantity
  ``esorl run`` reports as ``theta_err_max`` (:attr:`esorl.SimulationResult.summary`), from this
  command's own solve (another save grid, one batch with the nominal variant), so the two agree
  to the solver's tolerance, not bit for bit.

``J`` is the cost of the applied u everywhere in esorl (``summary.json``, sweeps, sampled runs);
the paper loop's ``J_u0`` (∫ Q + R û0² with the nominal part û0 of eq. (26)) is not a column here:
``J_nom`` is its counterpart defined for every controller.

Peers (``peers=("mpc",)``, ``esorl compare --peers mpc``): nonlinear MPC on the nominal model with
do-mpc (:mod:`esorl._studies.peers_mpc`), sampled at its own h, with the same metrics and its wall
time per step in ``meta["peers"]``; ``"rl"`` (``--peers rl``): model-free deep RL, rejax's TD3
trained on the plant compiled (:mod:`esorl._studies.peers_rl`), with its samples and training time.

This module runs and measures; the files are written by :mod:`esorl._studies.compare_report`
(Markdown, CSV, JSON, ``series.npz``) and the figures drawn by
:func:`esorl._loops.compare_plots.comparison_figures`, both called from :class:`Comparison`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from esorl._base import outputs
from esorl._base import validate as V
from esorl._config.experiment import Experiment
from esorl._core.reference import care
from esorl._loops.baselines import (
    BaselineLoop,
    esorl_loop,
    make_adrc,
    make_lqr_eso,
    make_oracle,
    no_observer_loop,
)
from esorl._loops.plants import PlantVariant
from esorl._loops.result import WEIGHT_SERIES, loop_series
from esorl._loops.sampled_baselines import (
    check_sampled,
    compare_loop,
    sampled_runs,
    sampled_warnings,
)
from esorl._loops.simulate import SolverOptions, save_times, solve, step_budget
from esorl._loops.status import set_excursions
from esorl._loops.types import LoopState
from esorl._loops.verdicts import PLANT_STOPS, kind_of_text
from esorl._studies import compare_report, peers_history
from esorl._studies.peers_history import LABEL as HISTORY_LABEL
from esorl._studies.peers_history import HistoryOptions
from esorl._studies.peers_mpc import LABEL as MPC_LABEL
from esorl._studies.peers_mpc import MpcOptions
from esorl._studies.peers_rl import LABEL as RL_LABEL
from esorl._studies.peers_rl import RlOptions

VARIANTS = {"disturbed": 1.0, "nominal": 0.0}
LABELS = {
    "oracle": "oracle (u0*, exact cancellation)",
    "esorl": "esorl (ESO + RL, eq. (27))",
    "lqr_eso": "LQR + ESO",
    "adrc": "classic linear ADRC",
    "rl_no_eso": "RL without observer",
}
OBSERVERS = ("esorl", "lqr_eso", "adrc")
#: Optional peers (rows of libraries other than esorl): name -> label.
PEERS = {"mpc": MPC_LABEL, "history": HISTORY_LABEL, "rl": RL_LABEL}
REMEDY_LABEL = "esorl + remedy (precondition = true)"


@eqx.filter_jit
def _solve_batch(loop, kappas, y0s, ts, t_final, opts, max_steps):
    def one(k, y0):
        lp = eqx.tree_at(lambda m: m.plant.kappa, loop, k)
        return solve(lp, y0, ts, t_final, opts, max_steps)

    return jax.vmap(one)(kappas, y0s)


@dataclass
class Run:
    """One closed-loop run of one controller on one variant of the plant."""

    controller: str
    variant: str
    status: str
    series: dict[str, np.ndarray]
    metrics: dict[str, Any]
    label: str = ""

    def row(self) -> dict[str, Any]:
        return {"controller": self.label or self.controller, "variant": self.variant,
                "status": self.status, **self.metrics}  # fmt: skip


@dataclass
class Comparison:
    """All runs of :func:`compare`, with the table, plots and files."""

    name: str
    runs: list[Run]
    study: list[Run] = field(default_factory=list)
    observer: list[Run] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def get(self, controller: str, variant: str = "disturbed") -> Run:
        for r in self.runs:
            if r.controller == controller and r.variant == variant:
                return r
        raise KeyError((controller, variant))

    def table(self) -> list[dict[str, Any]]:
        """Rows of the comparison table (one per controller and variant)."""
        return [r.row() for r in self.runs]

    def observer_table(self) -> list[dict[str, Any]]:
        """Rows of the observer-start table (x̂(0) = (x(0), x_{n+1}(0)))."""
        return [r.row() for r in self.observer]

    def study_table(self) -> list[dict[str, Any]]:
        """Rows of the initial-weight study, Θ(0) = Θ* + α (Θ0 - Θ*)."""
        return [{"alpha": r.label, **r.metrics} for r in self.study]

    def arrays(self) -> dict[str, np.ndarray]:
        """Every series as ``<controller>/<variant>/<name>`` (observer runs: ``xhat0_exact``)."""
        out = {f"{r.controller}/{r.variant}/{k}": v for r in self.runs for k, v in r.series.items()}
        for r in self.observer:
            out.update({f"{r.controller}/xhat0_exact/{k}": v for k, v in r.series.items()})
        return out

    def to_markdown(self) -> str:
        """The comparison table (and the initial-weight study) as Markdown."""
        return compare_report.to_markdown(
            self.name, self.meta, self.table(), self.observer_table(), self.study_table()
        )

    def plot(self, out: str | Path | None = None) -> dict[str, Any]:
        """The figures of :func:`esorl._loops.compare_plots.comparison_figures` (to ``out``)."""
        from esorl._loops.compare_plots import comparison_figures  # matplotlib: only to plot

        return comparison_figures(self, out)

    def save(self, out: str | Path, figures: bool = True, source: str | Path | None = None) -> Path:
        """Write comparison.md/.csv/.json, the side tables, ``series.npz``, the PNG figures and a
        copy of the experiment file ``source`` (``experiment.toml``); all-or-nothing, with
        ``comparison.json`` last (:func:`esorl._studies.compare_report.write`)."""

        def also(d: Path) -> None:
            if source is not None:
                outputs.copy_file(source, d / "experiment.toml")
            if figures:
                self.plot(d)

        return compare_report.write(
            out, self.name, self.meta, self.table(), self.observer_table(), self.study_table(),
            self.arrays(), also=also,
        )  # fmt: skip


# --- metrics ---------------------------------------------------------------------------------


def metrics(
    series: dict[str, np.ndarray], band: float, theta_ref: np.ndarray | None, learner: bool
) -> dict[str, Any]:
    """The table's metrics from one run's series (see the module docstring)."""
    t, x, J = series["t"], series["x"], series["J"]
    xinf = np.abs(x).max(axis=1)
    above = np.nonzero(xinf >= band)[0]
    if above.size == 0:
        t_settle = 0.0
    elif above[-1] == t.size - 1:
        t_settle = math.inf
    else:
        t_settle = float(t[above[-1] + 1])
    last = t >= t[0] + 0.9 * (t[-1] - t[0])
    err = None
    if learner and theta_ref is not None:
        err = float(np.abs(series["theta_c"][-1] - theta_ref).max())
    return {
        "J": float(J[-1, 0]),
        "J_nom": float(J[-1, 1]),
        "ISE": float(J[-1, 2]),
        "t_settle": t_settle,
        "peak_u": float(np.abs(series["u"]).max()),
        "ultimate_bound": float(xinf[last].max()),
        "weight_err": err,
    }


def _status(raw: Any, i: int, t_final: float) -> str:
    if bool(raw.diverged[i]):
        return f"diverged at t = {float(raw.t_end[i]):.4g} s"
    if not bool(raw.result_ok[i]):
        return f"solver stopped at t = {float(raw.t_end[i]):.4g} s"
    return "ok"


def _run_batch(
    loop: BaselineLoop,
    kappas: np.ndarray,
    y0s: list[LoopState],
    ts: np.ndarray,
    t_final: float,
    opts: SolverOptions,
) -> list[tuple[str, dict[str, np.ndarray]]]:
    y0 = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *y0s)
    k = jnp.asarray(kappas, dtype=float)
    tsj = jnp.asarray(ts)
    raw = _solve_batch(loop, k, y0, tsj, jnp.asarray(t_final), opts, step_budget(opts, t_final))
    out = []
    for i in range(len(kappas)):
        valid = ts <= float(raw.t_end[i]) + 1e-12
        valid[0] = True
        lp = eqx.tree_at(lambda m: m.plant.kappa, loop, k[i])
        series = loop_series(lp, ts, _take(raw.ys, i, valid), int(valid.sum()))
        out.append((_status(raw, i, t_final), series))
    return out


def _take(ys: LoopState, i: int, valid: np.ndarray) -> LoopState:
    """Trajectory i of a batch, zeroed after the stop time (the saved values there are inf)."""

    def one(a: Any) -> np.ndarray:
        return np.where(valid.reshape((-1,) + (1,) * (a.ndim - 2)), np.asarray(a[i]), 0.0)

    return jax.tree_util.tree_map(one, ys)


def comparison_times(t_final: float, save_dt: float) -> np.ndarray:
    """The save grid plus a 1 ms grid over the first second (observer peaking shows in peak_u)."""
    dense = np.linspace(0.0, min(1.0, t_final), 1001)
    return np.unique(np.concatenate([dense, save_times(t_final, save_dt)]))


# --- the comparison --------------------------------------------------------------------------


def compare(
    exp: Experiment,
    *,
    t_final: float | None = None,
    omega_c: float | None = None,
    band: float | None = None,
    alphas: tuple[float, ...] = (0.5, 0.2, 0.1, 0.0),
    u0_star: Any = None,
    controllers: tuple[str, ...] = tuple(LABELS),
    remedy: Experiment | None = None,
    peers: tuple[str, ...] = (),
    mpc_options: MpcOptions | None = None,
    history_options: HistoryOptions | None = None,
    rl_options: RlOptions | None = None,
    sample_time: float | None = None,
    observer: str | None = None,
    rl_progress: Callable[[int, int], None] | None = None,
    **solver_overrides: Any,
) -> Comparison:
    """Run every controller on the experiment's plant and on its disturbance-free variant.

    Parameters
    ----------
    exp : Experiment
        From :func:`esorl.load_experiment` (plant, nominal model, cost, ESO, learning, x0, z0).
    t_final : float, optional
        Horizon (default the experiment's).
    omega_c : float, optional
        Controller bandwidth of classic ADRC; default the geometric-mean pole magnitude of the LQR
        design of the linearised nominal model (:func:`esorl._loops.baselines.lqr_bandwidth`).
    band : float, optional
        Settling band on max_i |x_i|; default 2 % of max_i |x_i(0)|.
    alphas : tuple of float
        Initial-weight study of esorl: Θ(0) = Θ* + α (Θ0 - Θ*) (needs Θ*; ``()`` to skip).
    u0_star : callable, optional
        The oracle's u0*(x) (default: CARE for a linear nominal model, else eq. (26) with Θ*).
    controllers : tuple of str
        Subset of ``oracle, esorl, lqr_eso, adrc, rl_no_eso``.
    remedy : Experiment, optional
        The same experiment built with ``[learning] precondition = true``
        (:mod:`esorl._config.remedy`); adds the rows ``esorl + remedy`` (Θv and Θc mapped back
        to the original basis).
    peers : tuple of str
        Optional rows of other libraries: ``"mpc"`` (nonlinear MPC on the nominal model with
        do-mpc, extra ``esorl[mpc]``; :func:`esorl._studies.peers_mpc.run_mpc`).
    mpc_options : MpcOptions, optional
        The NMPC's settings (default: h = 50 ms, 1 s horizon, CARE terminal cost).
    history_options : HistoryOptions, optional
        The history-stack peer's settings (``peers=("history",)``, concurrent learning with N
        recorded states instead of the grid, :mod:`esorl._studies.peers_history`; default: N of
        the grid, T_r = 0.1 s, Chowdhary's rule). Continuous loops only.
    rl_options : RlOptions, optional
        The deep-RL peer's settings (``peers=("rl",)``: rejax's TD3 trained on the plant,
        extra ``esorl[rl]``, :mod:`esorl._studies.peers_rl`; default 10^4 samples, h = 20 ms).
    sample_time : float, optional
        The sampled mode: every controller row (esorl, the baselines, the remedy) runs sampled at
        this h (s) against the same continuous plant (:func:`esorl._loops.sampled_baselines.
        sampled_runs`: u held over each sample, the experiment's ``[loop]`` actuator and noise),
        with the same columns; ``None`` (default): the continuous loops. ``t_final`` must be a
        whole multiple of h.
    observer : {"held", "discrete"}, optional
        The observer scheme of the sampled mode's ESO rows (default the experiment's ``[loop]
        observer``); only with ``sample_time``.
    rl_progress : callable, optional
        ``rl_progress(done, total)``: the deep-RL peer's training reports the plant transitions
        done (:func:`esorl._studies.peers_rl.train`), for a progress bar.
    """
    T = float(exp.t_final if t_final is None else V.positive("t_final", t_final))
    for c in controllers:
        if c not in LABELS:
            raise V.fail("controllers", c, "one of " + ", ".join(LABELS))
    for pname in peers:
        if pname not in PEERS:
            raise V.fail("peers", pname, "one of " + ", ".join(PEERS))
    opts = replace(exp.options, **solver_overrides) if solver_overrides else exp.options
    h = None if sample_time is None else V.positive("sample_time", sample_time)
    if observer is not None and h is None:
        raise V.fail("observer", observer, "no observer scheme without sample_time (continuous)")
    lo = exp.loop if observer is None else replace(exp.loop, observer=observer)  # checked there
    if h is not None:
        check_sampled(T, h)  # t_final a whole multiple of h, before any work
    x0 = np.asarray(exp.x0, dtype=float)
    b = float(0.02 * np.abs(x0).max() if band is None else V.positive("band", band))
    ctrl = exp.controller
    bp = PlantVariant.blended(exp.plant, ctrl.nominal, 1.0)
    oracle, oracle_src = make_oracle(
        bp, ctrl, theta_ref=exp.theta_ref, box=exp.set_box, u0_star=u0_star
    )
    adrc = make_adrc(bp, ctrl, omega_c)
    lqr = make_lqr_eso(bp, ctrl)
    loops: dict[str, BaselineLoop] = {
        "oracle": oracle,
        "esorl": esorl_loop(bp, ctrl),
        "lqr_eso": lqr,
        "adrc": adrc,
        "rl_no_eso": no_observer_loop(bp, ctrl),
    }
    ts = comparison_times(T, opts.save_dt)
    y0 = LoopState(jnp.asarray(x0), jnp.asarray(exp.z0, dtype=float), exp.state0, jnp.zeros(3))
    theta_ref = None if exp.theta_ref is None else np.asarray(exp.theta_ref, dtype=float)
    runs: list[Run] = []
    study: list[Run] = []
    observer_runs: list[Run] = []
    for c in controllers:
        loop = loops[c]
        # (kappa, initial state, table, label)
        jobs: list[tuple[float, LoopState, str, str]] = [
            (kappa, y0, "main", variant) for variant, kappa in VARIANTS.items()
        ]
        if c in OBSERVERS:
            jobs.append((1.0, loop.exact_observer_init(y0), "observer", "disturbed"))
        if c == "esorl" and theta_ref is not None and alphas:
            for a in alphas:
                jobs.append((1.0, _shift_weights(y0, theta_ref, a), "study", f"{a:g}"))
            ys = _shift_weights(y0, theta_ref, 0.0)
            jobs.append((1.0, loop.exact_observer_init(ys), "study", "0, x̂(0) exact"))
        o = opts if loop.learns else replace(opts, gamma_switch="indicator")  # Γ is constant
        kap = np.array([j[0] for j in jobs])
        if h is None:
            results = _run_batch(loop, kap, [j[1] for j in jobs], ts, T, o)
        else:
            sl = compare_loop(loop, "esorl" if c == "esorl" else c, h, lo, o)
            results = sampled_runs(sl, kap, [j[1] for j in jobs], T)
        for (_, _, table, label), (status, series) in zip(jobs, results, strict=True):
            m = metrics(series, b, theta_ref, loop.learns)
            if table == "main":
                runs.append(Run(c, label, status, series, m, LABELS[c]))
            elif table == "observer":
                observer_runs.append(Run(c, "disturbed, x̂(0) exact", status, series, m, LABELS[c]))
            else:
                study.append(Run(c, "disturbed", status, series, m, label))
    if remedy is not None:
        runs.extend(_remedy_runs(remedy, x0, ts, T, opts, b, theta_ref, h, lo))
    if study:
        first = next(r for r in runs if r.controller == "esorl" and r.variant == "disturbed")
        study.insert(0, Run("esorl", "disturbed", first.status, {}, dict(first.metrics), "1"))
    meta = _meta(exp, T, b, oracle, oracle_src, adrc, lqr, omega_c, theta_ref)
    if study and theta_ref is not None:
        meta["study_start_gap"] = start_gap(exp.state0, theta_ref)
    meta.update(_mode(loops, controllers, h, lo))
    if "mpc" in peers:
        mpc_runs, meta_mpc = _mpc_runs(exp, mpc_options or MpcOptions(), T, b)
        runs.extend(mpc_runs)
        meta.setdefault("peers", {})["mpc"] = meta_mpc
    if "history" in peers:
        if h is not None:
            raise V.fail("peers", "history", "the continuous mode (no sample_time)")
        ho = history_options or HistoryOptions()
        hist_runs, meta_hist = _history_runs(exp, ho, T, b, ts, opts, theta_ref, runs)
        runs.extend(hist_runs)
        meta.setdefault("peers", {})["history"] = meta_hist
    if "rl" in peers:
        rl_runs, meta_rl = _rl_runs(exp, rl_options or RlOptions(), T, b, rl_progress)
        runs.extend(rl_runs)
        meta.setdefault("peers", {})["rl"] = meta_rl
    for r in (*runs, *study, *observer_runs):
        r.status = judged_on_set(r.status, r.series, exp.set_box)
    return Comparison(exp.name, runs, study, observer_runs, meta)


def judged_on_set(status: str, series: dict[str, np.ndarray], box: Any) -> str:
    """A row's status with the set X judged too: an ``"ok"`` run whose state left X and did not
    come back (:func:`esorl._loops.status.set_excursions`: outside X at the end or during the last
    10 % of the run) gets the cause, time and value instead, as ``esorl run`` reports it (``"left
    X at t = 4.1 s: x1 = -3.2 (still outside at t = 10 s: x1 = -2.2e4)"``). Runs that stopped
    (diverged, solver) keep their status, but a sampled run whose plant solver stopped after the
    state left X is named as having left X first (``"left X at t = 0.45 s: … (still outside at
    t = 3.1 s: x2 = 481); plant solver stopped …"``: the state ran away, and the step budget ran
    out because of it); a run without a saved x, or no X, is left alone."""
    plant_stop = kind_of_text(status.split("; ")[0]) in PLANT_STOPS
    if (status != "ok" and not plant_stop) or box is None or "x" not in series or "t" not in series:
        return status
    b = np.asarray(box, dtype=float)
    fail = set_excursions(series["t"], series["x"], b).failure(b)
    if fail is None:
        return status
    return f"{fail}; {status}" if plant_stop else fail


def _history_runs(
    exp: Experiment, o: HistoryOptions, T: float, band: float, ts: np.ndarray,
    opts: SolverOptions, theta_ref: np.ndarray | None, runs: list[Run],
) -> tuple[list[Run], dict[str, Any]]:  # fmt: skip
    """The history-stack peer on both variants, and its time to 1 % of Θ* and A4 next to the
    grid's (esorl's rows in ``runs``)."""
    sched = o.stack(exp)
    label = f"{HISTORY_LABEL}, N = {sched.points}, T_r = {sched.record:g} s, rule {sched.rule}"
    out: list[Run] = []
    meta: dict[str, Any] = {"label": label, **sched.describe()}
    t_full = peers_history.fill_time(sched)
    for variant, kappa in VARIANTS.items():
        r = peers_history.run_history(exp, o, t_final=T, ts=ts, opts=opts, kappa=kappa)
        s = r.series
        out.append(Run("history", variant, r.status, s, metrics(s, band, theta_ref, True), label))
        stats = peers_history.summary(s["t"], s["theta_c"], s["a4"], theta_ref, t_full)
        meta[variant] = {**stats, **{k: v for k, v in r.meta.items() if k.startswith("stack")}}
        grid = [g for g in runs if g.controller == "esorl" and g.variant == variant]
        if grid:
            g = grid[0].series
            meta[variant]["grid"] = peers_history.summary(g["t"], g["theta_c"], None, theta_ref)
    return out, meta


def _mpc_runs(
    exp: Experiment, o: MpcOptions, T: float, band: float
) -> tuple[list[Run], dict[str, Any]]:
    """The NMPC peer on both variants (one do-mpc controller, reset between the runs)."""
    from esorl._studies import peers_mpc

    mpc = peers_mpc.make_mpc(exp, o)
    runs, walls, fails = [], [], 0
    label = f"{MPC_LABEL}, h = {o.sample_time * 1e3:g} ms, horizon {o.horizon:g} s"
    for variant, kappa in VARIANTS.items():
        r = peers_mpc.run_mpc(exp, o, t_final=T, kappa=kappa, mpc=mpc)
        runs.append(Run("nmpc", variant, r.status, r.series, metrics(r.series, band, None, False),
                        label))  # fmt: skip
        walls.append(r.step_wall_s)
        fails += r.solver_failures
    w = np.concatenate(walls) * 1e3
    meta = {
        "label": label,
        "sample_time": o.sample_time,
        "horizon": o.horizon,
        "steps": o.steps,
        "terminal": o.terminal,
        "u_max": o.u_max,
        "ms_per_step_median": float(np.median(w)) if w.size else None,
        "ms_per_step_max": float(w.max()) if w.size else None,
        "solver_failures": fails,
    }
    return runs, meta


def _rl_runs(
    exp: Experiment,
    o: RlOptions,
    T: float,
    band: float,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Run], dict[str, Any]]:
    """The deep-RL peer: one agent trained on the plant, its policy run on both variants."""
    from esorl._studies import peers_rl

    agent = peers_rl.train(exp, o, progress=progress)
    h_ms = o.sample_time * 1e3
    label = f"{RL_LABEL}: {o.algorithm.upper()}, {agent.samples} samples, h = {h_ms:g} ms"
    runs = []
    for variant, kappa in VARIANTS.items():
        r = peers_rl.run_policy(exp, agent, t_final=T, kappa=kappa)
        runs.append(Run("rl", variant, r.status, r.series, metrics(r.series, band, None, False),
                        label))  # fmt: skip
    meta = {
        "label": label,
        "algorithm": o.algorithm,
        "samples": agent.samples,
        "train_s": agent.train_s,
        "compile_s": agent.compile_s,
        "sample_time": o.sample_time,
        "observe": o.observe,
        "x0": o.x0,
        "seed": o.seed,
        "u_max": float(agent.params.u_max),
    }
    return runs, meta


def _remedy_runs(
    remedy: Experiment, x0: np.ndarray, ts: np.ndarray, T: float, opts: SolverOptions,
    band: float, theta_ref: np.ndarray | None, h: float | None = None, lo: Any = None,
) -> list[Run]:  # fmt: skip
    """esorl with the remedy on both variants, mapped back to the original basis.

    The remedy runs in the normalised basis φ̃_j = φ_j / s_j; every weight series (Θv and Θc) is
    mapped back, Θ_j = Θ̃_j / s_j, as :meth:`esorl.SimulationResult.to_original_basis` does
    (:data:`esorl._loops.result.WEIGHT_SERIES`), before the metrics compare Θc with Θ*.
    """
    rc = remedy.controller
    loop = esorl_loop(PlantVariant.blended(remedy.plant, rc.nominal, 1.0), rc)
    y0 = LoopState(jnp.asarray(x0), jnp.asarray(remedy.z0, dtype=float), remedy.state0,
                   jnp.zeros(3))  # fmt: skip
    scale = np.asarray(remedy.remedy["scale"]) if remedy.remedy else np.ones(rc.learner.size)
    kappas = np.array(list(VARIANTS.values()), dtype=float)
    if h is None:
        results = _run_batch(loop, kappas, [y0] * len(kappas), ts, T, opts)
    else:  # the sampled mode: the remedy's law under the same sampled loop as esorl's
        results = sampled_runs(compare_loop(loop, "esorl", h, lo, opts), kappas,
                               [y0] * len(kappas), T)  # fmt: skip
    runs = []
    for variant, (status, series) in zip(VARIANTS, results, strict=True):
        for key in WEIGHT_SERIES:
            series[key] = series[key] / scale
        m = metrics(series, band, theta_ref, True)
        runs.append(Run("esorl_remedy", variant, status, series, m, REMEDY_LABEL))
    return runs


def start_gap(state0: Any, theta_ref: np.ndarray) -> float:
    """max |Θ(0) - Θ*| over Θv(0) and Θc(0), relative to max(1, max|Θ*|): 0 (to rounding) when
    the experiment starts at Θ* (``theta0 = "lqr"`` with a linear nominal model and a quadratic
    basis), where every row of the initial-weight study starts from the same weights."""
    ref = np.asarray(theta_ref, dtype=float)
    gap = max(float(np.abs(np.asarray(w) - ref).max()) for w in (state0.theta_v, state0.theta_c))
    return gap / max(1.0, float(np.abs(ref).max()))


def _shift_weights(y0: LoopState, theta_ref: np.ndarray, alpha: float) -> LoopState:
    c = y0.ctrl
    tv = theta_ref + alpha * (np.asarray(c.theta_v) - theta_ref)
    tc = theta_ref + alpha * (np.asarray(c.theta_c) - theta_ref)
    return y0._replace(ctrl=c._replace(theta_v=jnp.asarray(tv), theta_c=jnp.asarray(tc)))


def _mode(loops: dict[str, BaselineLoop], controllers: tuple[str, ...], h: float | None,
          lo: Any) -> dict[str, Any]:  # fmt: skip
    """The comparison's mode: continuous, or sampled at h with its observer scheme, sub-steps,
    actuator and the sample-time warnings of the rows with an ESO."""
    if h is None:
        return {"mode": "continuous"}
    warn = {c: sampled_warnings(loops[c], h, lo.observer) for c in controllers}
    return {
        "mode": "sampled",
        "sample_time": h,
        "observer": lo.observer,
        "substeps": int(lo.substeps_for(float(next(iter(loops.values())).controller.eso.eps), h)),
        "actuator": [lo.actuator.u_max, lo.actuator.du_max],
        "noise_std": float(lo.noise.std),
        "warnings": [f"{c}: {w}" for c, w in warn.items() if w is not None],
    }


def _meta(exp, T, band, oracle, oracle_src, adrc, lqr, omega_c, theta_ref) -> dict[str, Any]:
    V0 = None
    if oracle.mode == "linear" and not oracle_src.startswith("CARE of the lin"):
        P, _ = care(exp.controller.nominal, exp.controller.learner.cost)
        V0 = float(exp.x0 @ P @ exp.x0)
    elif oracle.mode == "theta" and theta_ref is not None:
        V0 = float(np.asarray(exp.controller.learner.basis(jnp.asarray(exp.x0))) @ theta_ref)
    return {
        "t_final": T,
        "x0": [float(v) for v in exp.x0],
        "band": band,
        "oracle_source": oracle_src,
        "adrc_b0": float(adrc.b0),
        "omega_c": float(adrc.omega_c),
        "omega_c_source": "given" if omega_c is not None else "geometric-mean |pole| of the LQR",
        "omega_o": float(1.0 / exp.controller.eso.eps),
        "K": [round(float(v), 6) for v in np.asarray(lqr.K)],
        "V0": V0,
        "theta_ref": None if theta_ref is None else theta_ref.tolist(),
    }


def run_loop(loop: BaselineLoop, y0: LoopState, t_final: float, opts: SolverOptions | None = None,
             kappa: float = 1.0) -> tuple[str, dict[str, np.ndarray]]:  # fmt: skip
    """Solve one baseline loop (pure core of :func:`compare`); returns ``(status, series)``."""
    o = opts or SolverOptions()
    ts = comparison_times(float(t_final), o.save_dt)
    return _run_batch(loop, np.array([kappa]), [y0], ts, float(t_final), o)[0]
