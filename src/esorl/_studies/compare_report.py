"""The files of ``esorl compare``: the comparison table as Markdown, CSV and JSON, and the series.

Everything here takes plain rows (one ``dict`` per run, keys :data:`COLUMNS`) and the comparison's
``meta`` dict, so this module depends on no other esorl module: :mod:`esorl._studies.compare`
runs the controllers, computes the metrics and calls down into these writers. The figures are
:func:`esorl._loops.compare_plots.comparison_figures`.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import outputs
from esorl._loops.result import dumps_strict
from esorl._studies import peers_history

#: Columns of the comparison table (``comparison.csv``, ``observer_init.csv``).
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

Row = dict[str, Any]

#: What the columns mean, written under the table of comparison.md.
COLUMN_NOTES = (
    "- `J` = ∫ Q(x) + R u² dt with the applied u (as `esorl run`'s `J`); `J_nom` the same with "
    "the equivalent nominal control (f + g u - f0)/g0; `ISE` = ∫ |x|² dt; `t_settle`: first time "
    "after which max_i |x_i| stays in the band; `peak_u` = max |u|; `ultimate_bound` = max_i |x_i| "
    "over the last 10 % of T.",
    "- `weight_err` = max_j |Θc_j(T) - Θ*_j| of the learners at the end of the row's run: the "
    "quantity `esorl run` reports as `theta_err_max` (summary.json). This command solves on its "
    "own save grid (1 ms over the first second) in one batch with the nominal variant, so the two "
    "agree to the solver's tolerance, not bit for bit.",
)
#: A relative start gap max |Θ(0) - Θ*| at most this: the initial-weight study's rows coincide.
SAME_START = 1e-6


def to_markdown(
    name: str, meta: dict[str, Any], rows: list[Row], observer: list[Row], study: list[Row]
) -> str:
    """The comparison table, the observer-start table and the initial-weight study as Markdown.

    Parameters
    ----------
    name : str
        The experiment's name (the heading).
    meta : dict
        The comparison's settings: ``t_final``, ``x0``, ``oracle_source``, ``adrc_b0``,
        ``omega_c``, ``omega_c_source``, ``omega_o``, ``K``, ``band``, ``V0`` (V*(x0) or None),
        and optionally ``peers`` (name -> settings and wall time per step of a peer's rows) and
        ``mode`` (``"continuous"``, or ``"sampled"`` with ``sample_time``, ``observer``,
        ``substeps``, ``actuator``, ``noise_std`` and ``warnings``).
    rows, observer : list of dict
        Rows with the keys :data:`COLUMNS` (the main table; esorl, LQR + ESO and ADRC with
        x̂(0) = (x(0), x_{n+1}(0))); ``observer`` may be empty.
    study : list of dict
        ``{"alpha": ..., **metrics}`` rows of Θ(0) = Θ* + α (Θ0 - Θ*); may be empty.
    """
    m = meta
    lines = [
        f"### {name}: comparison on the same plant (T = {m['t_final']:g} s, x0 = {m['x0']}"
        f"{_mode_title(m)})",
        "",
        _md_table(rows),
        "",
        *_mode_lines(m),
        f"- oracle u0*: {m['oracle_source']}; ADRC: b0 = g0(0) = {m['adrc_b0']:.6g}, "
        f"ω_c = {m['omega_c']:.6g} ({m['omega_c_source']}), ω_o = 1/ε = {m['omega_o']:.6g}",
        f"- LQR gain K = {m['K']}; settling band: max_i |x_i| < {m['band']:g}",
        "- `disturbed`: the experiment's plant; `nominal`: plant replaced by the nominal model "
        "(Δf = Δg = 0, ω = 0).",
        f"- V*(x0) = {m['V0']:.6g} (floor of J_nom up to V*(x(T)))" if m["V0"] is not None
        else "- V*(x0): unknown (no Θ* and no linear nominal model)",
        *COLUMN_NOTES,
    ]  # fmt: skip
    for pname, peer in (m.get("peers") or {}).items():
        if pname == "history":  # concurrent learning with a history stack (peers_history)
            lines.append(peers_history.markdown_line(peer))
            continue
        if pname == "rl":  # model-free deep RL trained on the plant (peers_rl)
            lines.append(
                f"- {peer['label']}: trained on {peer['samples']} plant samples in "
                f"{_fmt(peer['train_s'])} s (+ {_fmt(peer['compile_s'])} s compile), observes "
                f"{peer['observe']}, |u| <= {_fmt(peer['u_max'])}, seed {peer['seed']}"
            )
            continue
        lines.append(
            f"- {peer['label']}: N = {peer['steps']} steps, terminal cost "
            f"{'x_NᵀPx_N (CARE)' if peer['terminal'] == 'care' else 'none'}, "
            f"wall time per MPC step {_fmt(peer['ms_per_step_median'])} ms (median), "
            f"{_fmt(peer['ms_per_step_max'])} ms (max), IPOPT failures {peer['solver_failures']}"
        )
    if observer:
        lines += [
            "",
            "Observer-based controllers with the ESO started at the true extended state "
            "(x̂(0) = (x(0), x_{n+1}(0)), disturbed plant): what the initial observer error costs.",
            "",
            _md_table(observer),
        ]
    if study:
        lines += [
            "",
            "esorl from Θ(0) = Θ* + α (Θ0 - Θ*), disturbed plant (α = 1: the experiment's Θ0):",
            "",
            _md_table(study),
        ]
        gap = m.get("study_start_gap")
        if gap is not None and gap <= SAME_START:
            lines += [
                "",
                f"- The experiment starts at Θ* (max |Θ(0) - Θ*| = {gap:.2g}, relative; e.g. "
                '`theta0 = "lqr"`, the CARE weights, with a linear nominal model and a '
                "quadratic basis): every α gives the same Θ(0), so the rows are the same run "
                "and say nothing about the start. Set `theta0` elsewhere to study it.",
            ]
    return "\n".join(lines) + "\n"


def write(
    out: str | Path,
    name: str,
    meta: dict[str, Any],
    rows: list[Row],
    observer: list[Row],
    study: list[Row],
    arrays: dict[str, np.ndarray],
    also: Callable[[Path], object] | None = None,
) -> Path:
    """Write comparison.md/.csv/.json, observer_init.csv, initial_weights_study.csv, series.npz.

    The arguments are those of :func:`to_markdown`, plus ``arrays`` (``"<controller>/<variant>/
    <series>"`` -> array) for ``series.npz`` and ``also`` (called with the folder: the figures,
    the experiment's copy). The side tables are written only when not empty. All-or-nothing
    (:func:`esorl._base.outputs.bundle`): ``comparison.json``, which holds every run's status, is
    removed first and written last. Returns the directory (created).
    """
    with outputs.bundle(out, "directory", summary="comparison.json") as d:
        outputs.write_text(d / "comparison.md", to_markdown(name, meta, rows, observer, study))
        _csv(d / "comparison.csv", rows, list(COLUMNS))
        if observer:
            _csv(d / "observer_init.csv", observer, list(COLUMNS))
        if study:
            _csv(d / "initial_weights_study.csv", study, list(study[0]))
        outputs.save_npz(d / "series.npz", arrays)
        if also is not None:
            also(d)
        blob = {"name": name, "meta": meta, "rows": rows, "observer_init": observer, "study": study}
        outputs.write_text(d / "comparison.json", dumps_strict(blob, indent=2, default=_json))
    return d


def _mode_title(m: dict[str, Any]) -> str:
    if m.get("mode") != "sampled":
        return ", continuous"
    return f", sampled at h = {m['sample_time'] * 1e3:g} ms, {m['observer']} ESO"


def _mode_lines(m: dict[str, Any]) -> list[str]:
    """The mode line(s) under the table."""
    if m.get("mode") != "sampled":
        return ["- mode: continuous (every controller integrated with the plant as one ODE)"]
    u_max, du_max = m["actuator"]
    lines = [
        f"- mode: sampled, h = {m['sample_time']:g} s: every row's controller steps at t_k = k h "
        f"(u held over each sample, {m['substeps']} RK4 sub-steps for its state) against the "
        f"same continuous plant (diffrax Tsit5 over each sample); observer scheme "
        f"'{m['observer']}' for the rows with an ESO; actuator u_max = {u_max:g}, du_max = "
        f"{du_max:g}; measurement noise std {m['noise_std']:g}",
    ]
    lines += [f"- warning: {w}" for w in m.get("warnings") or []]
    return lines


def _csv(path: Path, rows: list[Row], fields: list[str]) -> None:
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    outputs.write_text(path, text.getvalue())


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


def _md_table(rows: list[Row]) -> str:
    keys = list(rows[0])
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(out)
