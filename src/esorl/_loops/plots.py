"""Figures of a run, in the style of the paper's Figs. 3, 4 and 6, and the learning monitors.

This module imports no other esorl module above the loops' drawing helpers (it is imported lazily,
by :meth:`esorl.SimulationResult.plot`): the objects it draws are described by the protocol
:class:`RunLike`. How the figures stay cheap: :mod:`esorl._loops.drawing`; the overlays of
``esorl compare``: :mod:`esorl._loops.compare_plots`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from esorl._loops.drawing import (
    COLORS,
    START_WINDOW,
    few_ticks,
    line,
    log_line,
    new_figure,
    no_gc,
    place,
    save_figures,
)
from esorl._loops.labels import math_label, safe_text, x_label

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class RunLike(Protocol):
    """What the figures of a run read (:class:`esorl.SimulationResult` is one)."""

    @property
    def series(self) -> dict[str, np.ndarray]: ...
    @property
    def name(self) -> str: ...
    @property
    def basis_names(self) -> tuple[str, ...]: ...
    @property
    def theta_ref(self) -> np.ndarray | None: ...
    @property
    def gamma_bound(self) -> float: ...


def _sampled(r: Any) -> bool:
    """A sampled run (its u is held over each sample): drawn as steps."""
    return "sample_time" in (getattr(r, "meta", None) or {})


#: A figure and its axes made before the data are known (:data:`FRAMES`).
Frame = tuple["Figure", np.ndarray]


def states_frame(n: int) -> Frame:
    """The figure of :func:`states_figure` for n states, its axes without data: (n + 1, 2)."""
    fig = new_figure(8.0, 1.55 * (n + 1) + 0.9)
    gs = fig.add_gridspec(n + 1, 2, width_ratios=(3.2, 1.0))
    axes = np.empty((n + 1, 2), dtype=object)
    for i in range(n + 1):
        axes[i] = (fig.add_subplot(gs[i, 0], sharex=axes[0, 0] if i else None),
                   fig.add_subplot(gs[i, 1], sharex=axes[0, 1] if i else None))  # fmt: skip
    return fig, axes


def states_figure(r: RunLike, *, frame: Frame | None = None) -> Figure:
    """Fig. 3: each x_i with its ESO output x̄_i, and the total uncertainty x_{n+1} with x̄_{n+1};
    beside each, the first :data:`START_WINDOW` s (the observer's start, a few ε long)."""
    s = r.series
    t = s["t"]
    n = s["x"].shape[1]
    fig, axes = frame if frame is not None else states_frame(n)
    start = t <= t[0] + START_WINDOW
    for i in range(n + 1):
        true = s["x"][:, i] if i < n else s["x_ext"]
        est = s["xbar"][:, i]
        full, near = axes[i]
        line(full, t, true, "k-", lw=1.1, label="plant")
        line(full, t, est, "r--", lw=0.9, label="ESO output x̄ (eq. (28))")
        line(near, t[start], true[start], "k-", lw=1.1)
        line(near, t[start], est[start], "r--", marker=".", ms=2.5, lw=0.9)
        full.set_ylabel(x_label(i) + (" (total unc.)" if i == n else ""))
        if i == 0:
            full.legend(loc="upper right", fontsize=7, ncol=2)
        for ax in (full, near):
            ax.grid(alpha=0.3)
            if i < n:
                ax.tick_params(labelbottom=False)
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    axes[0, 1].set_title(y=1.0, label=f"first {START_WINDOW:g} s (ESO start)", fontsize=9)
    axes[0, 0].set_title(
        y=1.0, label=f"{safe_text(r.name)}: states and ESO output (cf. Fig. 3)", fontsize=10
    )
    place(fig, left=0.8, right=0.12, top=0.35, bottom=0.5, hspace=0.18, wspace=0.22)
    few_ticks(*axes[:, 1], nx=3)
    return fig


def single_frame() -> Frame:
    """The figure of :func:`control_figure` and :func:`a4_figure`: one axes, no data."""
    fig = new_figure(6.5, 2.8)
    return fig, np.array([fig.add_subplot()], dtype=object)


def control_figure(r: RunLike, *, frame: Frame | None = None) -> Figure:
    """Fig. 4: the control u of eq. (27) and its learned nominal part û0 (steps when sampled)."""
    s = r.series
    fig, (ax,) = frame if frame is not None else single_frame()
    held = _sampled(r)
    line(ax, s["t"], s["u"], "k-", lw=1.1, label="u (eq. (27))", steps=held)
    line(ax, s["t"], s["u0"], "b:", lw=1.0, label="û₀(x̄, Θc) (eq. (26))", steps=held)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)  # a fixed place: "best" scans the data
    held_note = ", held over each sample" if held else ""
    ax.set_title(y=1.0, label=f"{safe_text(r.name)}: control (cf. Fig. 4{held_note})", fontsize=10)
    place(fig, top=0.35)
    return fig


def _weight_grid(l: int) -> tuple[int, int]:
    cols = 1 if l <= 3 else 2 if l <= 8 else 3
    return -(-l // cols), cols


def weights_frame(l: int) -> Frame:
    """The figure of :func:`weights_figure` for l weights, its panels without data."""
    rows, cols = _weight_grid(l)
    fig = new_figure(3.6 * cols + 0.9 * (cols == 1) * 2.5, 1.35 * rows + 0.9)
    return fig, fig.subplots(rows, cols, sharex=True, squeeze=False)


def weights_figure(
    r: RunLike, others: Sequence[RunLike] | None = None, *, frame: Frame | None = None
) -> Figure:
    """Fig. 6: the actor weights Θc,j(t), one panel (and y-axis) per weight, so weights of any
    size can be read; the ideal Θ*_j dashed when known, ``others`` dotted."""
    s = r.series
    t = s["t"]
    l = s["theta_c"].shape[1]
    rows, cols = _weight_grid(l)
    fig, axes = frame if frame is not None else weights_frame(l)
    for j in range(rows * cols):
        ax = axes[j // cols, j % cols]
        if j >= l:
            ax.set_visible(False)
            continue
        c = COLORS[j % len(COLORS)]
        line(ax, t, s["theta_c"][:, j], color=c, lw=1.2)
        for o in others or []:
            line(ax, o.series["t"], o.series["theta_c"][:, j], color=c, lw=0.9, ls=":")
        head = f"Θc,{j + 1}: {math_label(r.basis_names[j])}"
        if r.theta_ref is not None:
            ref = float(r.theta_ref[j])
            ax.plot(t[[0, -1]], [ref, ref], color="k", ls="--", lw=0.8)  # in the y-range
            head += f"  (ideal {ref:.4g}, final {float(s['theta_c'][-1, j]):.4g})"
        ax.set_title(y=1.0, label=head, fontsize=8, loc="left")
        ax.grid(alpha=0.3)
    for j in range(max(0, l - cols), l):  # the lowest panel of each column: its time axis
        ax = axes[j // cols, j % cols]
        ax.tick_params(labelbottom=True)
        ax.set_xlabel("t (s)")
    ideal = "; dashed: ideal" if r.theta_ref is not None else ""
    fig.suptitle(f"{safe_text(r.name)}: actor weights (cf. Fig. 6{ideal})", fontsize=10)
    place(fig, left=0.6, right=0.15, top=0.55, bottom=0.45, hspace=0.55, wspace=0.25)
    return fig


def a4_figure(r: RunLike, *, frame: Frame | None = None) -> Figure:
    """Fig. 8: the A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) of eq. (30) along the run."""
    s = r.series
    fig, (ax,) = frame if frame is not None else single_frame()
    log_line(ax, s["t"], s["a4"], color="k", lw=1.1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("λmin(Σ μᵢμᵢᵀ/ρᵢ) / N")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(
        y=1.0,
        label=f"{safe_text(r.name)}: A4 monitor (cf. Fig. 8); min = {s['a4'].min():.3g}",
        fontsize=10,
    )
    place(fig, left=0.85, top=0.35)
    return fig


def learning_frame() -> Frame:
    """The figure of :func:`learning_figure`: two axes, no data."""
    fig = new_figure(6.5, 4.2)
    return fig, fig.subplots(2, 1, sharex=True)


def learning_figure(r: RunLike, *, frame: Frame | None = None) -> Figure:
    """RMS of the grid Bellman errors δ_i (the loss curve) and ‖Γ‖."""
    s = r.series
    fig, axes = frame if frame is not None else learning_frame()
    log_line(axes[0], s["t"], s["bellman_rms"], color="k", lw=1.1)
    axes[0].set_ylabel("RMSᵢ δᵢ")
    axes[0].grid(alpha=0.3, which="both")
    axes[0].set_title(
        y=1.0,
        label=f"{safe_text(r.name)}: grid Bellman error (eq. (49)) and ‖Γ‖ (eq. (16))",
        fontsize=10,
    )
    line(axes[1], s["t"], s["gamma_norm"], "k-", lw=1.1)
    axes[1].axhline(r.gamma_bound, color="r", ls="--", lw=0.8, label="ς₁ (eq. (16))")
    axes[1].set_ylabel("‖Γ‖")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(loc="lower right", fontsize=8)
    axes[1].grid(alpha=0.3)
    place(fig, left=0.85, top=0.35, hspace=0.15)
    return fig


#: The figures of a run by name: each takes the run and, by keyword, its ``frame`` made ahead.
FIGURES: dict[str, Callable[..., Figure]] = {
    "states": states_figure,
    "control": control_figure,
    "weights": weights_figure,
    "a4": a4_figure,
    "learning": learning_figure,
}


def frames(n: int, l: int) -> dict[str, Frame]:
    """The figures of :data:`FIGURES` for n states and l weights, made before the data are known
    (the figure helper makes them while the run computes), with the ticks they will draw made
    too (each tick is five artists: a fifth of a figure's cost)."""
    made = {"states": states_frame(n), "control": single_frame(), "weights": weights_frame(l),
            "a4": single_frame(), "learning": learning_frame()}  # fmt: skip
    for fig, _ in made.values():
        for ax in fig.axes:
            ax.xaxis.get_major_ticks(8)
            ax.yaxis.get_major_ticks(6)
    return made


def fits(frame: Frame, name: str, r: RunLike) -> bool:
    """Whether a frame of :func:`frames` is the one run ``r`` needs for figure ``name``."""
    s = r.series
    if name == "states":
        return frame[1].shape[0] == s["x"].shape[1] + 1
    if name == "weights":
        return frame[1].size == int(np.prod(_weight_grid(s["theta_c"].shape[1])))
    return True


def run_figures(r: RunLike, directory: str | Path | None = None) -> dict[str, Figure]:
    """All figures of a run; with ``directory``, each is saved as ``<name>.png``."""
    with no_gc():
        figs = {name: make(r) for name, make in FIGURES.items()}
        if directory is not None:
            save_figures(figs, directory)
    return figs
