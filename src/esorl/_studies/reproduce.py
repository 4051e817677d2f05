"""Reproduce every experiment of Section IV, with the paper's settings and with the remedy.

:func:`reproduce` runs the example TOML files (``examples/``) twice each, as written (the paper's
laws) and with ``[learning] precondition = true`` (:mod:`esorl._experiments.remedy`), writes the
paper's
figures (Figs 1, 3, 4, 6-14), ``report.md`` and ``report.json``. :func:`basis7_evidence` is the
analysis of Example 1 with the 7-term basis (admissibility of the initial policy, the stall point).
"""

from __future__ import annotations

import copy
import json
import time
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._experiments.diagnostics import rates
from esorl._experiments.experiment import Experiment, load_experiment
from esorl._loops.result import SimulationResult

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

#: (row name, TOML file, horizon in s, overrides of [learning]).
CASES: list[tuple[str, str, float, dict[str, Any]]] = [
    ("example1 5x5", "example1.toml", 20.0, {}),
    ("example1 9x9", "example1_grid9.toml", 20.0, {}),
    ("example1 3x3", "example1_grid3.toml", 20.0, {}),
    ("example1 2x2", "example1_grid2.toml", 20.0, {}),
    ("example1 basis7", "example1_basis7.toml", 60.0, {}),
    (
        "example1 basis7, quadratic start",
        "example1_basis7.toml",
        60.0,
        {"theta0": [0.5, 0.0, 0.5, 0.0, 0.5, 0.0, 0.0]},
    ),
    (  # Θ* + U[-0.1, 0.1] (numpy default_rng(0)), rounded to 3 decimals
        "example1 basis7, near ideal",
        "example1_basis7.toml",
        30.0,
        {"theta0": [1.527, -0.046, 0.908, -0.097, 2.063, 0.083, 0.021]},
    ),
    ("example2", "example2.toml", 60.0, {}),
]


def _config(file: str, learning: dict[str, Any], precondition: bool) -> dict[str, Any]:
    cfg = tomllib.loads((EXAMPLES / file).read_text())
    cfg["learning"].update(copy.deepcopy(learning))
    if "theta0" in learning:
        cfg["learning"].pop("theta_c0", None)
    cfg["learning"]["precondition"] = precondition
    return cfg


def row(name: str, variant: str, exp: Experiment, res: SimulationResult) -> dict[str, Any]:
    """One line of the report."""
    s = res.summary()
    ref = res.theta_ref
    out = {
        "experiment": name,
        "variant": variant,
        "status": s["status"],
        "t_final": s["t_final"],
        "theta_c": s["theta_c"],
        "theta_ref": s["theta_ref"],
        "max_err": s["theta_err_max"],
        "rel_err": s["theta_err_rel"],
        "t_1pct": s["t_converged_1pct"],
        "converged": s["theta_err_rel"] is not None
        and s["theta_err_rel"] <= 0.01
        and s["t_converged_1pct"] is not None,
        "a4_min": s["a4_min"],
        "bellman_rms_final": s["bellman_rms_final"],
        "x_left_set_at": s["x_left_set_at"],
        "x_final": s["x_final"],
        "lambda_v2": float(exp.controller.learner.gains.lambda_v2),
        "wall_s": s["wall_s"],
    }
    if ref is not None and exp.remedy is None:
        r = rates(exp.controller.learner, ref)
        out["rate_at_ideal"] = {"slowest": r.slowest, "fastest": r.fastest}
    elif exp.remedy is not None and exp.theta_ref is not None:
        r = rates(exp.controller.learner, exp.theta_ref)
        out["rate_at_ideal"] = {"slowest": r.slowest, "fastest": r.fastest}
    return out


def basis7_evidence(t_final: float = 30.0) -> dict[str, Any]:
    """Is the initial policy of Example 1, 7-term basis (all weights 0.5) admissible on X?

    The nominal closed loop ẋ = Ax + B(f0 + g0 û0(x, Θ)) (ESO and uncertainty removed) is solved
    from each nonzero point of the 5x5 grid, under the initial policy and under Θ*; also the grid
    Bellman error and λmin of the quadratic part of V̂ = Θᵀφ at both.
    """
    import diffrax as dfx

    exp = load_experiment(EXAMPLES / "example1_basis7.toml")
    lr = exp.controller.learner

    def final_states(theta: np.ndarray) -> np.ndarray:
        th = jnp.asarray(theta)

        def rhs(t, x, args):
            return lr.nominal.drift(x, lr.policy(x, th))

        def one(x0):
            sol = dfx.diffeqsolve(
                dfx.ODETerm(rhs),
                dfx.Tsit5(),
                0.0,
                t_final,
                0.01,
                x0,
                stepsize_controller=dfx.PIDController(rtol=1e-6, atol=1e-9),
                max_steps=20000,
                throw=False,
                event=dfx.Event(lambda t, y, args, **kw: 50.0 - jnp.max(jnp.abs(y))),
            )
            return sol.ys[-1]

        pts = lr.points[jnp.any(lr.points != 0, axis=1)]
        return np.asarray(jax.vmap(one)(pts))

    out: dict[str, Any] = {}
    ideal = np.asarray(exp.theta_ref, dtype=float)
    for label, th in (("initial (0.5)", np.asarray(exp.state0.theta_c)), ("ideal", ideal)):
        xf = final_states(th)
        escaped = int((np.abs(xf).max(axis=1) >= 49).sum())
        settled_nonzero = int(
            ((np.abs(xf).max(axis=1) < 49) & (np.abs(xf).max(axis=1) > 1e-3)).sum()
        )
        out[label] = {
            "from_grid_points": int(xf.shape[0]),
            "escaped": escaped,
            "settled_away_from_0": settled_nonzero,
            "to_origin": int(xf.shape[0] - escaped - settled_nonzero),
            "nonzero_end_states": np.unique(
                np.round(xf[np.abs(xf).max(axis=1) < 49], 2), axis=0
            ).tolist()[:6],
            "grid_bellman_rms": float(lr.grid_bellman_rms(jnp.asarray(th), jnp.asarray(th))),
        }
    return out


def stall_point(res: SimulationResult, exp: Experiment) -> dict[str, Any]:
    """Where the weights of a run end: Θ, the grid Bellman RMS, whether V̂ > 0 on the grid."""
    lr = exp.controller.learner
    th = np.asarray(res.series["theta_c"][-1])
    scale = np.asarray(exp.remedy["scale"]) if exp.remedy is not None else np.ones(th.size)
    # weights of ``res`` are in the original basis; rebuild V̂ with the original basis
    base = load_experiment(EXAMPLES / "example1_basis7.toml").controller.learner
    Phi = np.asarray(jax.vmap(base.basis.phi)(base.points))
    v = Phi @ th
    nz = np.any(np.asarray(base.points) != 0, axis=1)
    return {
        "theta_c": th.tolist(),
        "grid_bellman_rms": float(base.grid_bellman_rms(jnp.asarray(th), jnp.asarray(th))),
        "V_min_on_grid": float(v[nz].min()),
        "V_positive_on_grid": bool((v[nz] > 0).all()),
        # rate of the law that ran (normalised coordinates for the remedy), at its end point
        "slowest_rate_there": rates(lr, th * scale).slowest,
        "learner_basis_size": lr.size,
    }


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)


def write_report(out: Path, rows: list[dict[str, Any]], extra: dict[str, Any]) -> None:
    """``report.json`` (everything) and ``report.md`` (the table and the findings)."""
    (out / "report.json").write_text(json.dumps({"rows": rows, **extra}, indent=2, default=float))
    cols = [
        ("experiment", "experiment"),
        ("variant", "variant"),
        ("status", "status"),
        ("final Θc", "theta_c"),
        ("Θ*", "theta_ref"),
        ("max|Θc-Θ*|", "max_err"),
        ("t(<1 %) s", "t_1pct"),
        ("min A4", "a4_min"),
        ("grid BE RMS", "bellman_rms_final"),
        ("x left X at", "x_left_set_at"),
    ]
    lines = [
        "# esorl reproduce: Section IV of the paper",
        "",
        "Each experiment with the paper's settings (`paper`) and with `[learning] precondition ="
        " true` (`remedy`, see docs/reproduction.md). Weights in the original basis; "
        "t(<1 %) is the time after which max|Θc-Θ*| <= 1 % of max|Θ*| for the rest of the run "
        "(— = never). min A4 is in the basis the law uses (normalised for `remedy`).",
        "",
        "| " + " | ".join(c for c, _ in cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k)) for _, k in cols) + " |")
    lines += ["", "## Findings", ""]
    lines += [f"- {f}" for f in extra.get("findings", [])]
    lines += ["", "```json", json.dumps(extra.get("evidence", {}), indent=1, default=float), "```"]
    lines += ["", f"Runtime: {extra.get('runtime_s', 0):.0f} s.", ""]
    (out / "report.md").write_text("\n".join(lines))


def findings(rows: list[dict[str, Any]]) -> list[str]:
    """Plain statements derived from the rows."""
    by = {(r["experiment"], r["variant"]): r for r in rows}
    out = []
    for (name, variant), r in by.items():
        verdict = (
            f"converges (1 % after {r['t_1pct']:.3g} s, final error {r['max_err']:.3g})"
            if r["converged"]
            else f"does NOT converge (final max error {_fmt(r['max_err'])}, grid BE RMS "
            f"{_fmt(r['bellman_rms_final'])})"
        )
        left = "" if r["x_left_set_at"] is None else f"; x leaves X at {r['x_left_set_at']:.3g} s"
        out.append(f"{name} [{variant}]: {verdict}; min A4 = {_fmt(r['a4_min'])}{left}.")
    return out


def reproduce(out: str | Path, cases: list[tuple[str, str, float, dict[str, Any]]] | None = None):
    """Run every case (paper and remedy), write the figures and the reports into ``out``.

    Returns
    -------
    dict
        ``{"rows": [...], "runtime_s": ..., "evidence": {...}}``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    results: dict[tuple[str, str], SimulationResult] = {}
    exps: dict[tuple[str, str], Experiment] = {}
    for name, file, horizon, learning in cases or CASES:
        for variant, pre in (("paper", False), ("remedy", True)):
            exp = load_experiment(_config(file, learning, pre))
            res = exp.run(t_final=horizon)
            results[(name, variant)] = res
            exps[(name, variant)] = exp
            rows.append(row(name, variant, exp, res))
            print(f"{name:36s} {variant:7s} {res.status[:30]:30s} err {_fmt(rows[-1]['max_err'])}")
    evidence: dict[str, Any] = {}
    if ("example1 basis7", "paper") in results:
        evidence["basis7_initial_policy"] = basis7_evidence()
        for v in ("paper", "remedy"):
            key = ("example1 basis7", v)
            evidence[f"basis7_stall_{v}"] = stall_point(results[key], exps[key])
    figs = write_figures(out, results)
    extra = {
        "findings": findings(rows),
        "evidence": evidence,
        "figures": figs,
        "runtime_s": time.perf_counter() - t0,
    }
    write_report(out, rows, extra)
    return {"rows": rows, **extra}


# --- figures ------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig1_block_diagram(path: Path) -> None:
    """Fig. 1: ESO + simulation-of-experience actor-critic + compensating control (eq. 27)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    ax.set_axis_off()
    boxes = {
        "plant": (0.72, 0.55, "Uncertain plant (eq. 1)\nf, g, z-dynamics, ω"),
        "eso": (0.42, 0.12, "ESO (eq. eso) + saturation\nx̄ = M s(x̂/M) (eq. 28)"),
        "rl": (0.12, 0.55, "Actor-critic (eq. 15-17)\nBE at grid x^i (eq. 49)\nf0, g0 known"),
        "ctrl": (0.42, 0.55, "Control (eq. 27)\nu = û0(x̄, Θc) - x̄_{n+1}/g0"),
    }
    for x, y, text in boxes.values():
        ax.text(
            x,
            y,
            text,
            ha="center",
            va="center",
            fontsize=9,
            bbox=dict(boxstyle="round", fc="#eef", ec="k"),
            transform=ax.transAxes,
        )

    def arrow(a, b, label, dy=0.0):
        ax.annotate(
            "", xy=b, xytext=a, xycoords="axes fraction", arrowprops=dict(arrowstyle="->", lw=1.2)
        )
        ax.text(
            (a[0] + b[0]) / 2,
            (a[1] + b[1]) / 2 + 0.05 + dy,
            label,
            fontsize=8,
            ha="center",
            transform=ax.transAxes,
        )

    arrow((0.55, 0.55), (0.6, 0.55), "u")
    arrow((0.84, 0.5), (0.84, 0.12), "")
    arrow((0.84, 0.12), (0.58, 0.12), "y = x1")
    arrow((0.42, 0.22), (0.42, 0.43), "x̄_{n+1}", dy=-0.05)
    arrow((0.3, 0.15), (0.12, 0.42), "x̄")
    arrow((0.24, 0.55), (0.29, 0.55), "Θc")
    ax.text(
        0.5,
        0.95,
        "Fig. 1: ESO-based RL and disturbance rejection",
        ha="center",
        transform=ax.transAxes,
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig11_grid(path: Path, res: SimulationResult | None) -> None:
    """Fig. 11: the 5x5 data grid over X = [-2, 2]² (with the trajectory of Example 1)."""
    from esorl._core.basis import grid

    plt = _plt()
    pts = grid([[-2, 2], [-2, 2]], 5)
    fig, ax = plt.subplots(figsize=(4, 4))
    if res is not None:
        ax.plot(res.series["x"][:, 0], res.series["x"][:, 1], "g-", label="trajectory x(t)")
    ax.plot(pts[:, 0], pts[:, 1], "ro", label="data points x^i")
    ax.add_patch(plt.Rectangle((-2, -2), 4, 4, fill=False, ls="--"))
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_title("Fig. 11: 5x5 data grid")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _states(path: Path, res: SimulationResult, title: str) -> None:
    plt = _plt()
    s = res.series
    n = s["x"].shape[1]
    fig, axs = plt.subplots(n + 1, 1, figsize=(6, 1.8 * (n + 1)), sharex=True)
    for i in range(n):
        axs[i].plot(s["t"], s["x"][:, i], "k-", label=f"x{i + 1}")
        axs[i].plot(s["t"], s["xbar"][:, i], "r--", label=f"x̄{i + 1}")
        axs[i].legend(fontsize=7)
    axs[n].plot(s["t"], s["x_ext"], "k-", label=f"x{n + 1} (total uncertainty)")
    axs[n].plot(s["t"], s["xbar"][:, n], "r--", label=f"x̄{n + 1}")
    axs[n].legend(fontsize=7)
    axs[n].set_xlabel("t (s)")
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _control(path: Path, res: SimulationResult, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 2.5))
    ax.plot(res.series["t"], res.series["u"], "k-")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _weights(path: Path, runs: dict[str, SimulationResult], title: str) -> None:
    """Θc of several runs (one line style per run), one panel per weight, Θ* dotted."""
    plt = _plt()
    first = next(iter(runs.values()))
    l = first.series["theta_c"].shape[1]
    cols = 2 if l > 3 else 1
    rows_ = int(np.ceil(l / cols))
    fig, axs = plt.subplots(rows_, cols, figsize=(6 * cols / 1.3, 1.7 * rows_), squeeze=False)
    styles = ["k-", "r--", "b:", "y-.", "g-"]
    for j in range(l):
        ax = axs[j // cols][j % cols]
        for (label, res), st in zip(runs.items(), styles, strict=False):
            ax.plot(res.series["t"], res.series["theta_c"][:, j], st, label=label, lw=1)
        if first.theta_ref is not None:
            ax.axhline(first.theta_ref[j], color="0.5", ls=":", lw=1)
        ax.set_ylabel(f"Θc{j + 1} ({first.basis_names[j]})", fontsize=7)
    axs[0][0].legend(fontsize=6)
    axs[0][0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _a4(path: Path, runs: dict[str, SimulationResult]) -> None:  # Fig. 8
    plt = _plt()
    fig, axs = plt.subplots(len(runs), 1, figsize=(6, 2.2 * len(runs)))
    for ax, (label, res) in zip(np.atleast_1d(axs), runs.items(), strict=True):
        ax.plot(res.series["t"], res.series["a4"], "k-")
        ax.set_ylabel("(1/N) λmin Σ μμᵀ/ρ")
        ax.set_title(f"Fig. 8: A4, {label} (min {res.series['a4'].min():.3g})", fontsize=9)
    np.atleast_1d(axs)[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_figures(out: Path, results: dict[tuple[str, str], SimulationResult]) -> list[str]:
    """Every figure of the paper that the available runs allow; returns the file names."""
    made: list[str] = []

    def name(f: str) -> Path:
        made.append(f)
        return out / f

    fig1_block_diagram(name("fig01_block_diagram.png"))
    fig11_grid(name("fig11_grid.png"), results.get(("example1 5x5", "paper")))

    def pick(
        case: str, variants: tuple[str, ...] = ("paper", "remedy")
    ) -> dict[str, SimulationResult]:
        return {v: results[(case, v)] for v in variants if (case, v) in results}

    ex1 = pick("example1 5x5")
    if "paper" in ex1:
        _states(name("fig03_states.png"), ex1["paper"], "Fig. 3: x and x̄ (Ex. 1)")
        _control(name("fig04_control.png"), ex1["paper"], "Fig. 4: u (Ex. 1)")
    if ex1:
        _weights(name("fig06_weights.png"), ex1, "Fig. 6: Θc (Ex. 1, known basis)")
    for v in ("paper", "remedy"):
        grids = {
            k: results[(f"example1 {k}", v)]
            for k in ("9x9", "5x5", "3x3", "2x2")
            if (f"example1 {k}", v) in results
        }
        if grids:
            _weights(name(f"fig07_grids_{v}.png"), grids, f"Fig. 7: Θc per data grid ({v})")
        a4: dict[str, SimulationResult] = {k: grids[k] for k in ("3x3", "2x2") if k in grids}
        if a4:
            _a4(name(f"fig08_a4_{v}.png"), a4)
    for case, fig9, fig10 in (
        ("example1 basis7", "fig09_states_basis7", "fig10_weights_basis7"),
        ("example1 basis7, quadratic start", "fig09b_states_basis7_q", "fig10b_weights_basis7_q"),
    ):
        runs = pick(case)
        for v, r in runs.items():
            _states(name(f"{fig9}_{v}.png"), r, f"Fig. 9: x, 7-term basis ({case}, {v})")
        if runs:
            _weights(name(f"{fig10}.png"), runs, f"Fig. 10: Θc, 7-term basis ({case})")
    runs = pick("example2")
    for v, r in runs.items():
        _states(name(f"fig12_states_ex2_{v}.png"), r, f"Fig. 12: x and x̄ (Ex. 2, {v})")
        _control(name(f"fig13_control_ex2_{v}.png"), r, f"Fig. 13: u (Ex. 2, {v})")
    if runs:
        _weights(name("fig14_weights_ex2.png"), runs, "Fig. 14: Θc (Ex. 2)")
    return made
