"""Drawing cheaply with matplotlib: figures on the Agg canvas, fixed margins, few ticks, long
series thinned for drawing (issue 29; ``benchmarks/bench_figures.py`` measures it).

Figures are :class:`matplotlib.figure.Figure` objects on their own Agg canvas (no pyplot state),
laid out with fixed margins in inches (no ``tight_layout``, which draws every figure once more),
with titles at a fixed height (matplotlib otherwise measures the ticks to place them), ticks only
inside the view, plain-text log ticks, and a line of more than :data:`MAX_DRAWN` points drawn
from its minimum and maximum per run of samples (:func:`thin`: the picture is the same, the
saved series are untouched). ``esorl run`` draws them in a helper process
(:mod:`esorl._loops.figure_helper`).
matplotlib is imported inside the functions, so that importing this module costs nothing.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from esorl._base import outputs

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Resolution of the saved PNG files (dots per inch).
DPI = 120
#: A line with more points than this is drawn from its min/max envelope (:func:`thin`).
MAX_DRAWN = 1600
#: zlib level of the PNG files: 1 writes them 3-4x faster than PIL's 6, about 20 % larger.
PNG_LEVEL = 1
#: The window of the observer's start drawn beside each state (s): ESO peaking lasts a few ε.
START_WINDOW = 0.2
#: The window of the start drawn beside u in ``compare_u`` (s).
U_WINDOW = 0.5
#: The tick steps (times a power of ten): 0, 5, 10, 15, 20 s rather than 0, 6, 12, 18.
STEPS = (1.0, 2.0, 2.5, 5.0, 10.0)
#: Colours of the controllers / weights (matplotlib's default cycle, so they match its legends).
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf")  # fmt: skip


def _canvas() -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return FigureCanvasAgg


def _warm() -> None:
    """The import, and the first text layout (font list, the font file, glyph caches): what the
    first figure of a process pays once (the figure helper does it while the run computes)."""
    fig = new_figure(1.0, 1.0)
    fig.text(0.5, 0.5, "x₁ 0.5", fontsize=10)
    fig.canvas.draw()


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` x ``height`` inches on its own Agg canvas (no pyplot, no GUI)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    _canvas()(fig)
    return fig


def place(
    fig: Figure, *, left: float = 0.75, right: float = 0.15, top: float = 0.45,
    bottom: float = 0.5, hspace: float = 0.3, wspace: float = 0.25,
) -> None:  # fmt: skip
    """Fixed margins in inches (the figure's own subplot parameters, no layout engine), and few
    ticks on every axes (:func:`few_ticks`)."""
    few_ticks(*fig.axes)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h,
                        bottom=bottom / h, hspace=hspace, wspace=wspace)  # fmt: skip


#: The top of an x-axis label below its axes (inches): below the ticks (3.5 pt), their pad
#: (3.5 pt) and a line of 10 pt tick labels.
XLABEL_DROP = 0.3


def fixed_labels(fig: Figure) -> None:
    """Every x-axis label :data:`XLABEL_DROP` inches below its axes, and the y-axis label of an
    axes without one at a fixed place: matplotlib otherwise measures the tick labels of the
    axes and of its neighbours at each draw to place them (about 8 % of a run's figures). A y
    label that is shown keeps matplotlib's placement: tick labels differ in width. Called on a
    finished figure (:func:`save_figures`): a y label set afterwards would be misplaced."""
    from matplotlib.transforms import ScaledTranslation

    drop = ScaledTranslation(0.0, -XLABEL_DROP, fig.dpi_scale_trans)
    for ax in fig.axes:
        ax.xaxis.set_label_coords(0.5, 0.0, transform=ax.transAxes + drop)
        if not ax.get_ylabel():
            ax.yaxis.set_label_coords(0.0, 0.5)


@contextlib.contextmanager
def no_gc() -> Iterator[None]:
    """Python's cyclic garbage collector paused while figures are built and drawn: matplotlib
    makes tens of thousands of objects, and each collection they trigger walks the whole heap
    (after a run: JAX's and esorl's 200-300 thousand objects). Restored afterwards."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def save_figures(figs: dict[str, Any], directory: str | Path) -> None:
    """Save each figure as ``<directory>/<name>.png`` (directory created), each file
    all-or-nothing (:func:`esorl._base.outputs.save_figure`), the axis labels at fixed places
    (:func:`fixed_labels`) and the garbage collector paused (:func:`no_gc`)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with no_gc():
        for name, fig in figs.items():
            fixed_labels(fig)
            outputs.save_figure(
                fig, d / f"{name}.png", dpi=DPI, pil_kwargs={"compress_level": PNG_LEVEL}
            )


def thin(t: np.ndarray, y: np.ndarray, max_points: int = MAX_DRAWN) -> tuple[np.ndarray, ...]:
    """``(t, y)`` with at most about ``max_points`` points for drawing: beyond that, each of
    ``max_points // 2`` equal runs of samples is drawn by its minimum and maximum, in time order,
    so a peak or a fast oscillation keeps its envelope (by max |y| over the columns of a
    (T, k) ``y``)."""
    T = t.shape[0]
    if T <= max_points:
        return t, y
    buckets = max_points // 2
    size = -(-T // buckets)
    v = y if y.ndim == 1 else np.abs(y).max(axis=1)
    runs = np.concatenate([v, np.full(size * buckets - T, v[-1])]).reshape(buckets, size)
    start = np.arange(buckets) * size
    keep = np.concatenate([start + runs.argmin(axis=1), start + runs.argmax(axis=1), [0, T - 1]])
    keep = np.unique(np.minimum(keep, T - 1))
    return t[keep], y[keep]


def line(ax: Axes, t: np.ndarray, y: np.ndarray, *args: Any, steps: bool = False,
          **kw: Any) -> None:  # fmt: skip
    tt, yy = thin(t, y)
    if steps:
        kw["drawstyle"] = "steps-post"
    ax.plot(tt, yy, *args, **kw)


def log_line(ax: Axes, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    """``y`` on a log axis, its non-positive values left out (a gap, not a clipped 1e-300); the
    tick labels as plain text (``1e-05``: no math text to typeset for each)."""
    from matplotlib.ticker import LogFormatter, LogLocator, NullLocator

    tt, yy = thin(t, y)
    ax.plot(tt, np.where(yy > 0, yy, np.nan), **kw)
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(numticks=6))
    ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
    ax.yaxis.set_minor_locator(NullLocator())  # the decades only: no 8 minor ticks each


def few_ticks(*axes: Axes, nx: int = 6, ny: int = 3) -> None:
    """At most about ``nx`` x-ticks and ``ny`` linear y-ticks per axes, all inside the view: each
    tick is five artists to build and draw (matplotlib builds one for every location its locator
    gives, in view or not), and a figure of a run reads as well with fewer."""
    locator = _in_view_locator()
    for ax in axes:
        ax.xaxis.set_major_locator(locator(nbins=nx, steps=STEPS))
        if ax.get_yscale() == "linear":
            ax.yaxis.set_major_locator(locator(nbins=ny, steps=STEPS))


_LOCATOR: list[type] = []


def _in_view_locator() -> type:
    """matplotlib's ``MaxNLocator`` keeping only the locations inside the view interval."""
    if not _LOCATOR:
        from matplotlib.ticker import MaxNLocator

        class InView(MaxNLocator):
            def __call__(self) -> Any:
                assert self.axis is not None
                lo, hi = sorted(self.axis.get_view_interval())
                tol = 1e-9 * (hi - lo)
                return [v for v in super().__call__() if lo - tol <= v <= hi + tol]

        _LOCATOR.append(InView)
    return _LOCATOR[0]
