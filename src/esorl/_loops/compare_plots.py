"""The figures of ``esorl compare``: x_i, u, max_i |x_i| and the cumulative cost of every
controller, one column per plant variant (:func:`comparison_figures`).

Imported lazily by :meth:`esorl.Comparison.plot`; the objects it draws are described by the
protocols :class:`ComparedRun` and :class:`ComparisonLike`. Drawn as cheaply as the run's figures
(:mod:`esorl._loops.drawing`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from esorl._loops.drawing import (
    COLORS,
    U_WINDOW,
    few_ticks,
    line,
    log_line,
    new_figure,
    place,
    save_figures,
)
from esorl._loops.labels import safe_text, x_label

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


class ComparedRun(Protocol):
    """One run of a comparison (:class:`esorl._studies.compare.Run` is one)."""

    @property
    def controller(self) -> str: ...
    @property
    def variant(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def series(self) -> dict[str, np.ndarray]: ...


class ComparisonLike(Protocol):
    """What :func:`comparison_figures` reads (:class:`esorl.Comparison` is one)."""

    @property
    def name(self) -> str: ...
    @property
    def runs(self) -> Sequence[ComparedRun]: ...
    @property
    def meta(self) -> dict[str, Any]: ...
    def get(self, controller: str, variant: str = ...) -> ComparedRun: ...


def comparison_figures(cmp: ComparisonLike, out: str | Path | None = None) -> dict[str, Figure]:
    """The figures of ``esorl compare``, one column per plant variant (``disturbed``,
    ``nominal``) and one colour per controller.

    * ``compare_x``: each x_i of every controller;
    * ``compare_u``: u, one row (and y-axis) per controller, so that a controller with a large
      peak (classic ADRC's observer peaking) does not flatten the others; sampled rows as steps;
    * ``compare_norm``: max_i |x_i| on a log axis, with the settling band;
    * ``compare_cost``: the cumulative cost J(t) = ∫ Q(x) + R u² on a linear axis and, with an
      oracle row, the gap J(t) - J_oracle(t) to it (where the table's J differences show).

    Parameters
    ----------
    cmp : ComparisonLike
        The comparison (:func:`esorl.compare`); ``cmp.meta["band"]`` is the settling band,
        ``cmp.meta["mode"] == "sampled"`` draws u as steps.
    out : path, optional
        Save each figure as ``<out>/compare_{x,u,norm,cost}.png``.

    Returns
    -------
    dict
        ``name -> matplotlib Figure``.
    """
    variants = list(dict.fromkeys(r.variant for r in cmp.runs))
    ctrls = list(dict.fromkeys(r.controller for r in cmp.runs))
    colors = {c: COLORS[k % len(COLORS)] for k, c in enumerate(ctrls)}
    labels = {r.controller: r.label or r.controller for r in cmp.runs}
    runs = {(r.controller, r.variant): r for r in cmp.runs}
    n = cmp.runs[0].series["x"].shape[1]
    held = cmp.meta.get("mode") == "sampled"
    mode = f"sampled, h = {cmp.meta['sample_time'] * 1e3:g} ms" if held else "continuous"
    title = safe_text(cmp.name)
    width = 5.2 * len(variants) + 1.0
    figs: dict[str, Figure] = {}

    def grid(rows: int, row_h: float, legend_rows: int, zoom: bool = False) -> tuple[Figure, Any]:
        cols = len(variants) + zoom  # zoom: one more column, the first variant's start
        fig = new_figure(width + 2.6 * zoom, row_h * rows + 0.75 + 0.2 * legend_rows)
        ratios = [1.0] * len(variants) + [0.45] * zoom
        axes = fig.subplots(rows, cols, sharex="col", squeeze=False,
                            gridspec_kw={"width_ratios": ratios})  # fmt: skip
        if zoom:
            axes[0, -1].set_title(y=1.0, label=f"{variants[0]}: first {U_WINDOW:g} s",
                                  fontsize=9)  # fmt: skip
            axes[-1, -1].set_xlabel("t (s)")
        for j, var in enumerate(variants):
            axes[0, j].set_title(y=1.0, label=f"{title}: {var} ({mode})", fontsize=9)
            axes[-1, j].set_xlabel("t (s)")
            for ax in axes[:, j]:
                ax.grid(alpha=0.3)
        place(fig, left=0.85, right=0.15, top=0.35, bottom=0.45 + 0.2 * legend_rows,
              hspace=0.25, wspace=0.18)  # fmt: skip
        if zoom:
            few_ticks(*axes[:, -1], nx=3)
            for ax in axes[:, -1]:
                ax.grid(alpha=0.3)
        return fig, axes

    def legend(fig: Figure) -> None:
        handles = [_handle(colors[c]) for c in ctrls]
        fig.legend(handles, [labels[c] for c in ctrls], loc="lower center", ncol=3, fontsize=7,
                   frameon=False)  # fmt: skip

    legend_rows = -(-len(ctrls) // 3)
    fig, axes = grid(n, 1.7, legend_rows)
    for j, var in enumerate(variants):
        for c in ctrls:
            if (c, var) in runs:
                s = runs[(c, var)].series
                for i in range(n):
                    line(axes[i, j], s["t"], s["x"][:, i], color=colors[c], lw=1.0,
                          label=_short(labels[c]))  # fmt: skip
        for ax in axes[:, j]:
            _cap_outliers(ax, by="peak", factor=4.0)
    for i in range(n):
        axes[i, 0].set_ylabel(x_label(i))
    legend(fig)
    figs["compare_x"] = fig

    fig, axes = grid(len(ctrls), 1.05, 0, zoom=True)
    for k, c in enumerate(ctrls):
        peak = 0.0
        if (c, variants[0]) in runs:  # the start, where observer peaking and the samples show
            s = runs[(c, variants[0])].series
            near = s["t"] <= s["t"][0] + U_WINDOW
            line(axes[k, -1], s["t"][near], s["u"][near], color=colors[c], lw=1.0, steps=held)
        for j, var in enumerate(variants):
            if (c, var) not in runs:
                axes[k, j].set_visible(False)
                continue
            s = runs[(c, var)].series
            line(axes[k, j], s["t"], s["u"], color=colors[c], lw=1.0, steps=held)
            p = float(np.abs(s["u"]).max()) if s["u"].size else 0.0
            peak = max(peak, p)
            axes[k, j].text(0.99, 0.92, f"peak |u| = {p:.3g}", transform=axes[k, j].transAxes,
                            ha="right", va="top", fontsize=7)  # fmt: skip
        axes[k, 0].set_ylabel(_short(labels[c]), fontsize=7)
        for j in range(len(variants) + 1):  # one y-range per controller, over both variants
            if peak > 0:
                axes[k, j].set_ylim(-1.08 * peak, 1.08 * peak)
    figs["compare_u"] = fig

    fig, axes = grid(1, 2.6, legend_rows)
    for j, var in enumerate(variants):
        for c in ctrls:
            if (c, var) in runs:
                s = runs[(c, var)].series
                v = np.abs(s["x"]).max(axis=1)
                log_line(axes[0, j], s["t"], v, color=colors[c], lw=1.0)
        axes[0, j].axhline(cmp.meta["band"], color="k", ls=":", lw=0.8)
    axes[0, 0].set_ylabel("maxᵢ |xᵢ| (band dotted)")
    legend(fig)
    figs["compare_norm"] = fig

    oracle = "oracle" in ctrls
    fig, axes = grid(2 if oracle else 1, 2.2, legend_rows)
    for j, var in enumerate(variants):
        ref = runs.get(("oracle", var))
        for c in ctrls:
            if (c, var) not in runs:
                continue
            s = runs[(c, var)].series
            J = s["J"][:, 0] if s["J"].ndim == 2 else s["J"]
            line(axes[0, j], s["t"], J, color=colors[c], lw=1.0, label=_short(labels[c]))
            if oracle and ref is not None and c != "oracle":
                Jo = ref.series["J"][:, 0] if ref.series["J"].ndim == 2 else ref.series["J"]
                gap = J - np.interp(s["t"], ref.series["t"], Jo)
                line(axes[1, j], s["t"], gap, color=colors[c], lw=1.0, label=_short(labels[c]))
        for ax in axes[:, j]:
            _cap_outliers(ax)
    axes[0, 0].set_ylabel("J(t) = ∫₀ᵗ Q(x) + Ru² dt", fontsize=8)
    if oracle:
        axes[1, 0].set_ylabel("J(t) − J(t) of the oracle", fontsize=8)
    legend(fig)
    figs["compare_cost"] = fig
    if out is not None:
        save_figures(figs, out)
    return figs


def _cap_outliers(ax: Axes, by: str = "final", factor: float = 20.0) -> None:
    """Limit a linear axis to the lines that are not far above the others, and write on the
    axes the label and value of each line it cuts (classic ADRC's J of 2.9e3 beside J ≈ 15).

    ``by="final"``: a line whose largest |value| is more than ``factor`` times the median of the
    lines' final |values| (cumulative costs); ``by="peak"``: more than ``factor`` times the median
    of the lines' largest |values| (states that all go to 0).
    """
    lines = [ln for ln in ax.get_lines() if np.size(ln.get_ydata()) > 2]
    if len(lines) < 3:
        return
    ys = [np.asarray(ln.get_ydata(), dtype=float) for ln in lines]
    big = [float(np.nanmax(np.abs(y))) for y in ys]
    ref = [abs(y[-1]) for y in ys] if by == "final" else big
    cap = factor * float(np.median(ref))
    if cap <= 0 or max(big) <= cap:
        return
    kept = [y for y, m in zip(ys, big, strict=True) if m <= cap]
    top = max(float(np.nanmax(y)) for y in kept)
    low = min(float(np.nanmin(y)) for y in kept)
    pad = 0.08 * (top - low or 1.0)
    ax.set_ylim(low - pad, top + pad)
    cut = []
    for ln, y, m in zip(lines, ys, big, strict=True):
        if m > cap:
            extreme = float(y[np.nanargmax(np.abs(y))])
            cut.append(f"{ln.get_label()}: {y[-1]:.3g} at the end" if by == "final"
                       else f"{ln.get_label()}: reaches {extreme:.3g}")  # fmt: skip
    ax.text(0.99, 0.04, "off the axis: " + "; ".join(cut), transform=ax.transAxes, fontsize=7,
            ha="right", va="bottom", bbox={"fc": "white", "ec": "0.7", "alpha": 0.9})  # fmt: skip


def _handle(color: str) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], color=color, lw=1.5)


def _short(label: str) -> str:
    """A controller's label cut at its first comma or parenthesis (a row label of compare_u)."""
    head = re.split(r"[,(]", label, maxsplit=1)[0].strip()
    return safe_text(head if len(head) <= 24 else head[:22] + "…")
