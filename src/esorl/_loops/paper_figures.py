"""The paper's figures of Section IV (Figs. 1, 3, 4, 6-14) from the runs of ``esorl reproduce``.

:func:`write_figures` draws every figure that the available runs allow, from the runs keyed by
``(case, variant)`` (the case names of :data:`esorl._studies.reproduce.CASES`, variants
``paper``, ``remedy`` and ``pi``; the 7-term basis and Example 2 are drawn for all three). Like
:mod:`esorl._loops.plots` (whose protocol :class:`~esorl._loops.plots.RunLike` describes a run),
this module imports no esorl module above the loops.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esorl._base import outputs  # noqa: E402
from esorl._core.basis import grid  # noqa: E402
from esorl._loops.labels import math_label  # noqa: E402
from esorl._loops.plots import RunLike  # noqa: E402


def fig1_block_diagram(path: Path) -> None:
    """Fig. 1: ESO + simulation-of-experience actor-critic + compensating control (eq. (27))."""
    fig, ax = plt.subplots(figsize=(8, 3.4))
    ax.set_axis_off()
    boxes = {
        "plant": (0.72, 0.55, "Uncertain plant (eq. (1))\nf, g, z-dynamics, ω"),
        "eso": (0.42, 0.12, "ESO (eq. (eso)) + saturation\nx̄ = M s(x̂/M) (eq. (28))"),
        "rl": (0.12, 0.55, "Actor-critic (eq. (15)-(17))\nBE at grid x^i (eq. (49))\nf0, g0 known"),
        "ctrl": (0.42, 0.55, "Control (eq. (27))\nu = û0(x̄, Θc) - x̄_{n+1}/g0"),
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
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


def fig11_grid(path: Path, res: RunLike | None) -> None:
    """Fig. 11: the 5x5 data grid over X = [-2, 2]² (with the trajectory of Example 1)."""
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
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


def _states(path: Path, res: RunLike, title: str) -> None:
    """Figs. 3, 9, 12: each x_i with the ESO output x̄_i, and x_{n+1} (eq. (8)) with x̄_{n+1}."""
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
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


def _control(path: Path, res: RunLike, title: str) -> None:
    """Figs. 4, 13: the control u of eq. (27)."""
    fig, ax = plt.subplots(figsize=(6, 2.5))
    ax.plot(res.series["t"], res.series["u"], "k-")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.set_title(title)
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


def _weights(path: Path, runs: Mapping[str, RunLike], title: str) -> None:
    """Figs. 6, 7, 10, 14: Θc of several runs (one line style each), one panel per weight, Θ*
    dotted."""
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
        ax.set_ylabel(f"Θc{j + 1} ({math_label(first.basis_names[j])})", fontsize=7)
    axs[0][0].legend(fontsize=6)
    axs[0][0].set_title(title, fontsize=9)
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


def _a4(path: Path, runs: Mapping[str, RunLike]) -> None:
    """Fig. 8: the A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) of eq. (30), one panel per run."""
    fig, axs = plt.subplots(len(runs), 1, figsize=(6, 2.2 * len(runs)))
    for ax, (label, res) in zip(np.atleast_1d(axs), runs.items(), strict=True):
        ax.plot(res.series["t"], res.series["a4"], "k-")
        ax.set_ylabel("(1/N) λmin Σ μμᵀ/ρ")
        ax.set_title(f"Fig. 8: A4, {label} (min {res.series['a4'].min():.3g})", fontsize=9)
    np.atleast_1d(axs)[-1].set_xlabel("t (s)")
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)


#: The variants of ``esorl reproduce`` drawn beside each other for the 7-term basis and Example 2.
ALL_VARIANTS = ("paper", "remedy", "pi")


def write_figures(out: Path, results: Mapping[tuple[str, str], RunLike]) -> list[str]:
    """Every figure of the paper that the available runs allow.

    Parameters
    ----------
    out : Path
        Directory (existing) of the PNG files.
    results : mapping
        ``(case, variant) -> run``, cases as in :data:`esorl._studies.reproduce.CASES`
        (``"example1 5x5"``, ..., ``"example2"``), variants ``"paper"``, ``"remedy"`` and ``"pi"``.

    Returns
    -------
    list of str
        The file names written, in order.
    """
    made: list[str] = []

    def name(f: str) -> Path:
        made.append(f)
        return out / f

    fig1_block_diagram(name("fig01_block_diagram.png"))
    fig11_grid(name("fig11_grid.png"), results.get(("example1 5x5", "paper")))

    def pick(case: str, variants: tuple[str, ...] = ("paper", "remedy")) -> dict[str, RunLike]:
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
        a4: dict[str, RunLike] = {k: grids[k] for k in ("3x3", "2x2") if k in grids}
        if a4:
            _a4(name(f"fig08_a4_{v}.png"), a4)
    for case, fig9, fig10 in (
        ("example1 basis7", "fig09_states_basis7", "fig10_weights_basis7"),
        ("example1 basis7, quadratic start", "fig09b_states_basis7_q", "fig10b_weights_basis7_q"),
    ):
        runs = pick(case, ALL_VARIANTS)
        for v, r in runs.items():
            _states(name(f"{fig9}_{v}.png"), r, f"Fig. 9: x, 7-term basis ({case}, {v})")
        if runs:
            _weights(name(f"{fig10}.png"), runs, f"Fig. 10: Θc, 7-term basis ({case})")
    runs = pick("example2", ALL_VARIANTS)
    for v, r in runs.items():
        _states(name(f"fig12_states_ex2_{v}.png"), r, f"Fig. 12: x and x̄ (Ex. 2, {v})")
        _control(name(f"fig13_control_ex2_{v}.png"), r, f"Fig. 13: u (Ex. 2, {v})")
    if runs:
        _weights(name("fig14_weights_ex2.png"), runs, "Fig. 14: Θc (Ex. 2)")
    return made
