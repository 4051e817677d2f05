"""Compare esorl with the oracle, classic ADRC, RL without the observer and LQR + ESO (issue 5).

:func:`compare` runs every controller of :mod:`esorl._loops.baselines` on the same plant,
disturbance,
horizon and initial state, and on the disturbance-free variant (the plant replaced by its nominal
model: Δf = Δg = 0, ω = 0). Both variants of one controller share one compiled, ``jax.vmap``-ed
diffrax solve. Metrics (per run):

* ``J`` = ∫ Q(x) + R u² dt with the applied u;
* ``J_nom`` = ∫ Q(x) + R u0_eq² dt with the equivalent nominal control u0_eq = (f + g u - f0)/g0
  (eq. 24 on the compensated system; >= V*(x0) - V*(x(T)) for every controller, = for the oracle);
* ``ISE`` = ∫ |x|² dt; ``t_settle``: first time after which max_i |x_i| stays below ``band``;
* ``peak_u`` = max |u|; ``ultimate_bound`` = max_i |x_i| over the last 10 % of the horizon;
* ``weight_err`` = max_j |Θc_j(T) - Θ*_j| for the learners (when Θ* is known).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from esorl._base import validate as V
from esorl._loops.baselines import (
    BaselineLoop,
    BlendedPlant,
    esorl_loop,
    make_adrc,
    make_lqr_eso,
    make_oracle,
    no_observer_loop,
)
from esorl._loops.simulate import LoopState, SolverOptions, save_times, solve, step_budget

if TYPE_CHECKING:
    from esorl._experiments.experiment import Experiment

VARIANTS = {"disturbed": 1.0, "nominal": 0.0}
LABELS = {
    "oracle": "oracle (u0*, exact cancellation)",
    "esorl": "esorl (ESO + RL, eq. 27)",
    "lqr_eso": "LQR + ESO",
    "adrc": "classic linear ADRC",
    "rl_no_eso": "RL without observer",
}
OBSERVERS = ("esorl", "lqr_eso", "adrc")
REMEDY_LABEL = "esorl + remedy (precondition = true)"
COLUMNS = (
    "controller",
    "variant",
    "status",
    "J",
    "J_nom",
    "ISE",
    "t_settle",
    "peak_u",
    "ultimate_bound",
    "weight_err",
)


@eqx.filter_jit
def _solve_batch(loop, kappas, y0s, ts, t_final, opts, max_steps):
    def one(k, y0):
        lp = eqx.tree_at(lambda m: m.plant.kappa, loop, k)
        return solve(lp, y0, ts, t_final, opts, max_steps)

    return jax.vmap(one)(kappas, y0s)


@eqx.filter_jit
def _monitor_batch(loop, kappas, ts, ys):
    def one(k, y):
        lp = eqx.tree_at(lambda m: m.plant.kappa, loop, k)
        return jax.vmap(lp.monitor)(ts, y)

    return jax.vmap(one)(kappas, ys)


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

    def to_markdown(self) -> str:
        """The comparison table (and the initial-weight study) as Markdown."""
        m = self.meta
        lines = [
            f"### {self.name}: comparison on the same plant (T = {m['t_final']:g} s, "
            f"x0 = {m['x0']})",
            "",
            _md_table(self.table()),
            "",
            f"- oracle u0*: {m['oracle_source']}; ADRC: b0 = g0(0) = {m['adrc_b0']:.6g}, "
            f"ω_c = {m['omega_c']:.6g} ({m['omega_c_source']}), ω_o = 1/ε = {m['omega_o']:.6g}",
            f"- LQR gain K = {m['K']}; settling band: max_i |x_i| < {m['band']:g}",
            "- `disturbed`: the experiment's plant; `nominal`: plant replaced by the nominal model "
            "(Δf = Δg = 0, ω = 0).",
            f"- V*(x0) = {m['V0']:.6g} (floor of J_nom up to V*(x(T)))" if m["V0"] is not None
            else "- V*(x0): unknown (no Θ* and no linear nominal model)",
        ]  # fmt: skip
        if self.observer:
            lines += [
                "",
                "Observer-based controllers with the ESO started at the true extended state "
                "(x̂(0) = (x(0), x_{n+1}(0)), disturbed plant): what the initial observer "
                "error costs.",
                "",
                _md_table(
                    [{"controller": r.label, "variant": r.variant, "status": r.status, **r.metrics}
                     for r in self.observer]
                ),
            ]  # fmt: skip
        if self.study:
            lines += [
                "",
                "esorl from Θ(0) = Θ* + α (Θ0 - Θ*), disturbed plant (α = 1: the experiment's Θ0):",
                "",
                _md_table([{"alpha": r.label, **r.metrics} for r in self.study]),
            ]
        return "\n".join(lines) + "\n"

    def save(self, out: str | Path, figures: bool = True) -> Path:
        """Write comparison.md/.csv/.json, the side tables, ``series.npz`` and the PNG figures."""
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "comparison.md").write_text(self.to_markdown())
        rows = self.table()
        with open(d / "comparison.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
            w.writeheader()
            w.writerows(rows)
        if self.observer:
            with open(d / "observer_init.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
                w.writeheader()
                w.writerows([r.row() for r in self.observer])
        if self.study:
            with open(d / "initial_weights_study.csv", "w", newline="") as fh:
                srow = [{"alpha": r.label, **r.metrics} for r in self.study]
                w = csv.DictWriter(fh, fieldnames=list(srow[0]))
                w.writeheader()
                w.writerows(srow)
        blob = {"name": self.name, "meta": self.meta, "rows": rows,
                "observer_init": [r.row() for r in self.observer],
                "study": [{"alpha": r.label, **r.metrics} for r in self.study]}  # fmt: skip
        (d / "comparison.json").write_text(json.dumps(blob, indent=2, default=_json))
        arrays = {
            f"{r.controller}/{r.variant}/{k}": v for r in self.runs for k, v in r.series.items()
        }
        for r in self.observer:
            arrays.update({f"{r.controller}/xhat0_exact/{k}": v for k, v in r.series.items()})
        np.savez_compressed(d / "series.npz", **arrays)  # type: ignore[arg-type]
        if figures:
            comparison_figures(self, d)
        return d


def _json(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if math.isinf(v):
            return "never"
        return f"{v:.4g}"
    return str(v)


def _md_table(rows: list[dict[str, Any]]) -> str:
    keys = list(rows[0])
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(out)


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
    ys = raw.ys
    out = []
    for i in range(len(kappas)):
        valid = ts <= float(raw.t_end[i]) + 1e-12
        valid[0] = True
        ys_i = _take(ys, i, valid)
        mon = _monitor_batch(
            loop, k[i : i + 1], tsj, jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], ys_i)
        )
        kk = int(valid.sum())
        series = {
            "t": ts[:kk],
            "x": np.asarray(ys_i.x)[:kk],
            "xhat": np.asarray(ys_i.ctrl.xhat)[:kk],
            "theta_c": np.asarray(ys_i.ctrl.theta_c)[:kk],
            "J": np.asarray(ys_i.J)[:kk],
        }
        series.update({name: np.asarray(v[0])[:kk] for name, v in mon.items()})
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
        The oracle's u0*(x) (default: CARE for a linear nominal model, else eq. 26 with Θ*).
    controllers : tuple of str
        Subset of ``oracle, esorl, lqr_eso, adrc, rl_no_eso``.
    remedy : Experiment, optional
        The same experiment built with ``[learning] precondition = true``
        (esorl._experiments.remedy); adds
        the rows ``esorl + remedy`` (weights mapped back to the original basis).
    """
    T = float(exp.t_final if t_final is None else V.positive("t_final", t_final))
    for c in controllers:
        if c not in LABELS:
            raise V.fail("controllers", c, "one of " + ", ".join(LABELS))
    opts = replace(exp.options, **solver_overrides) if solver_overrides else exp.options
    x0 = np.asarray(exp.x0, dtype=float)
    b = float(0.02 * np.abs(x0).max() if band is None else V.positive("band", band))
    ctrl = exp.controller
    bp = BlendedPlant(exp.plant, ctrl.nominal, jnp.asarray(1.0))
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
    observer: list[Run] = []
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
        results = _run_batch(loop, np.array([j[0] for j in jobs]), [j[1] for j in jobs], ts, T, o)
        for (_, _, table, label), (status, series) in zip(jobs, results, strict=True):
            m = metrics(series, b, theta_ref, loop.learns)
            if table == "main":
                runs.append(Run(c, label, status, series, m, LABELS[c]))
            elif table == "observer":
                observer.append(Run(c, "disturbed, x̂(0) exact", status, series, m, LABELS[c]))
            else:
                study.append(Run(c, "disturbed", status, series, m, label))
    if remedy is not None:
        runs.extend(_remedy_runs(remedy, x0, ts, T, opts, b, theta_ref))
    if study:
        first = next(r for r in runs if r.controller == "esorl" and r.variant == "disturbed")
        study.insert(0, Run("esorl", "disturbed", first.status, {}, dict(first.metrics), "1"))
    meta = _meta(exp, T, b, oracle, oracle_src, adrc, lqr, omega_c, theta_ref)
    return Comparison(exp.name, runs, study, observer, meta)


def _remedy_runs(
    remedy: Experiment, x0: np.ndarray, ts: np.ndarray, T: float, opts: SolverOptions,
    band: float, theta_ref: np.ndarray | None,
) -> list[Run]:  # fmt: skip
    """esorl with the remedy on both variants, its weights mapped back (Θ_j = Θ̃_j / s_j)."""
    rc = remedy.controller
    loop = esorl_loop(BlendedPlant(remedy.plant, rc.nominal, jnp.asarray(1.0)), rc)
    y0 = LoopState(jnp.asarray(x0), jnp.asarray(remedy.z0, dtype=float), remedy.state0,
                   jnp.zeros(3))  # fmt: skip
    scale = np.asarray(remedy.remedy["scale"]) if remedy.remedy else np.ones(rc.learner.size)
    kappas = np.array(list(VARIANTS.values()), dtype=float)
    results = _run_batch(loop, kappas, [y0] * len(kappas), ts, T, opts)
    runs = []
    for variant, (status, series) in zip(VARIANTS, results, strict=True):
        series["theta_c"] = series["theta_c"] / scale
        m = metrics(series, band, theta_ref, True)
        runs.append(Run("esorl_remedy", variant, status, series, m, REMEDY_LABEL))
    return runs


def _shift_weights(y0: LoopState, theta_ref: np.ndarray, alpha: float) -> LoopState:
    c = y0.ctrl
    tv = theta_ref + alpha * (np.asarray(c.theta_v) - theta_ref)
    tc = theta_ref + alpha * (np.asarray(c.theta_c) - theta_ref)
    return y0._replace(ctrl=c._replace(theta_v=jnp.asarray(tv), theta_c=jnp.asarray(tc)))


def _meta(exp, T, band, oracle, oracle_src, adrc, lqr, omega_c, theta_ref) -> dict[str, Any]:
    V0 = None
    if oracle.mode == "linear" and not oracle_src.startswith("CARE of the lin"):
        from esorl._core.reference import care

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


# --- figures ---------------------------------------------------------------------------------


def comparison_figures(cmp: Comparison, out: str | Path | None = None) -> dict[str, Any]:
    """Overlaid x_i, u, max_i |x_i| (log) and cumulative cost J(t), one column per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(VARIANTS)
    ctrls = list(dict.fromkeys(r.controller for r in cmp.runs))
    colors = dict(zip(ctrls, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    n = cmp.runs[0].series["x"].shape[1]
    figs: dict[str, Any] = {}

    def panel(key: str, rows: int, draw, ylabel, height=1.9) -> None:
        fig, axes = plt.subplots(rows, len(variants), figsize=(11, height * rows + 0.6),
                                 sharex=True, squeeze=False)  # fmt: skip
        for j, var in enumerate(variants):
            for c in ctrls:
                r = cmp.get(c, var)
                for i in range(rows):
                    draw(axes[i, j], r, i, colors[c])
            axes[0, j].set_title(f"{cmp.name}: {var}", fontsize=10)
            axes[-1, j].set_xlabel("t (s)")
            for i in range(rows):
                axes[i, j].grid(alpha=0.3)
                axes[i, j].set_ylabel(ylabel(i))
        axes[0, 0].legend(fontsize=7, loc="best")
        fig.tight_layout()
        figs[key] = fig

    def x_draw(ax, r, i, col):
        ax.plot(r.series["t"], r.series["x"][:, i], color=col, lw=1.1, label=r.label)

    def u_draw(ax, r, i, col):
        ax.plot(r.series["t"], r.series["u"], color=col, lw=1.0, label=r.label)

    def norm_draw(ax, r, i, col):
        v = np.maximum(np.abs(r.series["x"]).max(axis=1), 1e-12)
        ax.semilogy(r.series["t"], v, color=col, lw=1.0, label=r.label)
        ax.axhline(cmp.meta["band"], color="k", ls=":", lw=0.8)

    def j_draw(ax, r, i, col):
        ax.semilogy(r.series["t"], np.maximum(r.series["J"][:, 0], 1e-12), color=col, lw=1.1,
                    label=r.label)  # fmt: skip

    panel("compare_x", n, x_draw, lambda i: f"$x_{i + 1}$")
    panel("compare_u", 1, u_draw, lambda i: "u", height=2.8)
    umax = max(float(np.percentile(np.abs(r.series["u"]), 99)) for r in cmp.runs)
    for ax in figs["compare_u"].axes:
        ax.set_ylim(-1.3 * umax, 1.3 * umax)
    figs["compare_u"].axes[0].set_title(
        f"{cmp.name}: disturbed (|u| clipped at 1.3 x the 99th percentile; see peak_u)",
        fontsize=9,
    )
    panel("compare_norm", 1, norm_draw, lambda i: r"$\max_i |x_i|$ (band dotted)", height=2.8)
    panel("compare_cost", 1, j_draw, lambda i: r"$\int_0^t Q(x) + R u^2$", height=2.8)
    if out is not None:
        from esorl._loops.plots import save_figures

        save_figures(figs, out)
    return figs
