"""Figures of a run, in the style of the paper's Figs. 3, 4 and 6, the learning monitors, and the
overlays of ``esorl compare``.

This module imports no other esorl module above the base (it is imported lazily, by
:meth:`esorl.SimulationResult.plot` and :meth:`esorl.Comparison.plot`): the objects it draws are
described by the protocols :class:`RunLike` and :class:`ComparisonLike`.

Drawing is kept cheap (issue 29; ``benchmarks/bench_figures.py`` measures it): figures are
:class:`matplotlib.figure.Figure` objects on the Agg canvas (no pyplot state), laid out with fixed
margins in inches (no ``tight_layout``, which draws every figure once more), and a line of more
than :data:`MAX_DRAWN` points is drawn from its minimum and maximum per pixel column
(:func:`thin`: the picture is the same, the saved series are untouched). :func:`preload` imports
matplotlib on a thread while a run computes.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from esorl._base import validate as V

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
#: Colours of the controllers / weights (matplotlib's default cycle, so they match its legends).
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf")  # fmt: skip


def preload() -> threading.Thread:
    """Import matplotlib's figure and Agg canvas and lay out a first text (:func:`_warm`) on a
    daemon thread, and return it.

    ``esorl run`` calls this before the solve: the import (0.3-0.5 s) then overlaps the compile
    and the solve, which release the GIL, instead of adding to the figures' time.
    """
    th = threading.Thread(target=_warm, name="esorl-preload-matplotlib", daemon=True)
    th.start()
    return th


def _canvas() -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return FigureCanvasAgg


def _warm() -> None:
    """The import, and the first text layout (font list, the font file, glyph caches): what the
    first figure of a process pays once."""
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
    ticks on every axes (:func:`_few_ticks`)."""
    _few_ticks(*fig.axes)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h,
                        bottom=bottom / h, hspace=hspace, wspace=wspace)  # fmt: skip


def save_figures(figs: dict[str, Any], directory: str | Path) -> None:
    """Save each figure as ``<directory>/<name>.png`` (directory created)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, fig in figs.items():
        fig.savefig(d / f"{name}.png", dpi=DPI, pil_kwargs={"compress_level": PNG_LEVEL})


# --- text --------------------------------------------------------------------------------------


def _safe(text: str) -> str:
    """User text (an experiment's name, a basis name) as matplotlib draws it: as given when it is
    plain text or valid math text, with every ``$`` escaped otherwise (no figure is lost to a
    mathtext error)."""
    return text if V.text_problem(text) is None else text.replace("$", r"\$")


_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?)|([A-Za-z_]\w*)|(\*\*|[-+*/(),^]))")
_INDEXED = re.compile(r"([A-Za-z]+?)_?(\d+)$")
_GREEK = {"alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "theta": "θ", "mu": "μ",
          "rho": "ρ", "phi": "φ", "psi": "ψ", "omega": "ω"}  # fmt: skip
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_TEX_FUNCTIONS = {"sin", "cos", "tan", "exp", "log", "sinh", "cosh", "tanh"}

Node = tuple[Any, ...]


def math_label(name: str) -> str:
    """A basis function's name as a reader writes it: ``"x1**2*x2"`` -> ``"x₁²x₂"``.

    A name written as an expression (the TOML's default ``basis_names``) in x1..xn, numbers,
    ``+ - * / ** ( )`` and functions is typeset with Unicode sub- and superscripts (no math text
    to lay out: figures stay cheap), or as matplotlib math text where Unicode cannot write it (a
    power that is not a whole number: ``"x1**(1/2)"`` -> ``"$x_{1}^{(1/2)}$"``). A name with its
    own ``$``, or any other text, is drawn as given (:func:`_safe`).
    """
    if "$" in name:
        return _safe(name)
    tokens = _tokens(name)
    try:
        if tokens is None:
            raise ValueError(name)
        tree, rest = _expr(tokens)
        if rest:
            raise ValueError(rest[0])
    except (IndexError, ValueError):
        return _safe(name)
    try:
        return _unicode(tree)
    except ValueError:  # a power Unicode cannot write
        return f"${_tex(tree)}$"


def _tokens(text: str) -> list[str] | None:
    out, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            return None
        out.append(m.group(m.lastindex or 0))
        pos = m.end()
    return out or None


def _expr(tok: list[str]) -> tuple[Node, list[str]]:
    """``("seq", [operand, op, operand, ...])`` down to a closing parenthesis, a comma or the
    end; operands alternate with operators (a leading sign is allowed)."""
    parts: list[Any] = []
    operand = False  # the last part was an operand: the next must be an operator
    while tok and tok[0] not in (")", ","):
        t = tok.pop(0)
        if t in ("+", "-"):
            parts.append(t)
            operand = False
        elif t in ("*", "/") and operand:
            parts.append(t)
            operand = False
        elif t not in ("*", "/", "**", "^") and not operand:
            tok.insert(0, t)
            parts.append(_power(tok))
            operand = True
        else:
            raise ValueError(t)  # two operands or two operators in a row: not an expression
    if not operand:
        raise ValueError("empty or unfinished")
    return ("seq", parts), tok


def _power(tok: list[str]) -> Node:
    base = _atom(tok)
    if tok and tok[0] in ("**", "^"):
        tok.pop(0)
        sign = tok.pop(0) if tok and tok[0] == "-" else ""
        return ("pow", base, sign, _atom(tok))
    return base


def _atom(tok: list[str]) -> Node:
    t = tok.pop(0)
    if t == "(":
        inner, _ = _expr(tok)
        if tok.pop(0) != ")":
            raise ValueError("unbalanced")
        return ("paren", inner)
    if t[0].isdigit():
        return ("num", t)
    if not (t[0].isalpha() or t[0] == "_"):
        raise ValueError(t)
    if tok and tok[0] == "(":  # a function call
        tok.pop(0)
        args = [_expr(tok)[0]]
        while tok[0] == ",":
            tok.pop(0)
            args.append(_expr(tok)[0])
        if tok.pop(0) != ")":
            raise ValueError("unbalanced")
        return ("call", t, args)
    m = _INDEXED.match(t)
    return ("var", m.group(1), m.group(2)) if m else ("var", t, "")


def _unicode(node: Node) -> str:
    kind = node[0]
    if kind == "seq":
        out, times = "", False
        for p in node[1]:
            if p in ("+", "-"):
                sign = "−" if p == "-" else "+"
                out += f" {sign} " if out else sign.replace("+", "")
            elif p == "/":
                out += "/"
            elif p == "*":
                times = True
                continue
            else:
                text = _unicode(p)
                digits = times and out[-1:] in "0123456789" and text[:1] in "0123456789"
                out += ("·" if digits else "") + text  # factors side by side: x₁x₂, 2x₁
            times = False
        return out
    if kind == "num":
        return node[1]
    if kind == "var":
        head = _GREEK.get(node[1], node[1])
        return head + node[2].translate(_SUB)
    if kind == "paren":
        return f"({_unicode(node[1])})"
    if kind == "call":
        return f"{node[1]}({', '.join(_unicode(a) for a in node[2])})"
    _, base, sign, exp = node  # pow
    if exp[0] != "num" or not exp[1].isdigit():
        raise ValueError("not a whole power")
    return _unicode(base) + (sign + exp[1]).translate(_SUP)


def _tex(node: Node) -> str:
    kind = node[0]
    if kind == "seq":
        ops = {"+": " + ", "-": " - ", "*": r"\,", "/": "/"}
        return "".join(ops[p] if isinstance(p, str) else _tex(p) for p in node[1]).lstrip()
    if kind == "num":
        return node[1]
    if kind == "var":
        head = f"\\{node[1]}" if node[1] in _GREEK else node[1]
        head = head if len(node[1]) == 1 or node[1] in _GREEK else rf"\mathrm{{{head}}}"
        return f"{head}_{{{node[2]}}}" if node[2] else head
    if kind == "paren":
        return f"({_tex(node[1])})"
    if kind == "call":
        head = f"\\{node[1]}" if node[1] in _TEX_FUNCTIONS else rf"\mathrm{{{node[1]}}}"
        return f"{head}({', '.join(_tex(a) for a in node[2])})"
    _, base, sign, exp = node  # pow
    b = _tex(base)
    return f"{{{b}}}^{{{sign}{_tex(exp)}}}" if "^" in b else f"{b}^{{{sign}{_tex(exp)}}}"


def _x(i: int) -> str:
    """``x`` with the subscript i + 1 (Unicode: no math text to lay out)."""
    return "x" + str(i + 1).translate(_SUB)


# --- series ------------------------------------------------------------------------------------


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


def _line(ax: Axes, t: np.ndarray, y: np.ndarray, *args: Any, steps: bool = False,
          **kw: Any) -> None:  # fmt: skip
    tt, yy = thin(t, y)
    if steps:
        kw["drawstyle"] = "steps-post"
    ax.plot(tt, yy, *args, **kw)


def _log_line(ax: Axes, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    """``y`` on a log axis, its non-positive values left out (a gap, not a clipped 1e-300); the
    tick labels as plain text (``1e-05``: no math text to typeset for each)."""
    from matplotlib.ticker import LogFormatter, LogLocator, NullLocator

    tt, yy = thin(t, y)
    ax.plot(tt, np.where(yy > 0, yy, np.nan), **kw)
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(numticks=6))
    ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
    ax.yaxis.set_minor_locator(NullLocator())  # the decades only: no 8 minor ticks each


def _few_ticks(*axes: Axes, nx: int = 6, ny: int = 4) -> None:
    """At most about ``nx`` x-ticks and ``ny`` linear y-ticks per axes, all inside the view: each
    tick is five artists to build and draw (matplotlib builds one for every location its locator
    gives, in view or not), and a figure of a run reads as well with fewer."""
    locator = _in_view_locator()
    for ax in axes:
        ax.xaxis.set_major_locator(locator(nbins=nx))
        if ax.get_yscale() == "linear":
            ax.yaxis.set_major_locator(locator(nbins=ny))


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


# --- the figures of a run ------------------------------------------------------------------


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


def states_figure(r: RunLike) -> Figure:
    """Fig. 3: each x_i with its ESO output x̄_i, and the total uncertainty x_{n+1} with x̄_{n+1};
    beside each, the first :data:`START_WINDOW` s (the observer's start, a few ε long)."""
    s = r.series
    t = s["t"]
    n = s["x"].shape[1]
    fig = new_figure(8.0, 1.55 * (n + 1) + 0.9)
    gs = fig.add_gridspec(n + 1, 2, width_ratios=(3.2, 1.0))
    start = t <= t[0] + START_WINDOW
    axes = np.empty((n + 1, 2), dtype=object)
    for i in range(n + 1):
        true = s["x"][:, i] if i < n else s["x_ext"]
        est = s["xbar"][:, i]
        full = fig.add_subplot(gs[i, 0], sharex=axes[0, 0] if i else None)
        near = fig.add_subplot(gs[i, 1], sharex=axes[0, 1] if i else None)
        axes[i] = full, near
        _line(full, t, true, "k-", lw=1.1, label="plant")
        _line(full, t, est, "r--", lw=0.9, label="ESO output x̄ (eq. 28)")
        near.plot(t[start], true[start], "k-", lw=1.1)
        near.plot(t[start], est[start], "r--", marker=".", ms=2.5, lw=0.9)
        full.set_ylabel(_x(i) + (" (total unc.)" if i == n else ""))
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
        y=1.0, label=f"{_safe(r.name)}: states and ESO output (cf. Fig. 3)", fontsize=10
    )
    place(fig, left=0.8, right=0.12, top=0.35, bottom=0.5, hspace=0.18, wspace=0.22)
    _few_ticks(*axes[:, 1], nx=3)
    return fig


def control_figure(r: RunLike) -> Figure:
    """Fig. 4: the control u of eq. (27) and its learned nominal part û0 (steps when sampled)."""
    s = r.series
    fig = new_figure(6.5, 2.8)
    ax = fig.add_subplot()
    held = _sampled(r)
    _line(ax, s["t"], s["u"], "k-", lw=1.1, label="u (eq. 27)", steps=held)
    _line(ax, s["t"], s["u0"], "b:", lw=1.0, label="û₀(x̄, Θc) (eq. 26)", steps=held)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)  # a fixed place: "best" scans the data
    held_note = ", held over each sample" if held else ""
    ax.set_title(y=1.0, label=f"{_safe(r.name)}: control (cf. Fig. 4{held_note})", fontsize=10)
    place(fig, top=0.35)
    return fig


def weights_figure(r: RunLike, others: Sequence[RunLike] | None = None) -> Figure:
    """Fig. 6: the actor weights Θc,j(t), one panel (and y-axis) per weight, so weights of any
    size can be read; the ideal Θ*_j dashed when known, ``others`` dotted."""
    s = r.series
    t = s["t"]
    l = s["theta_c"].shape[1]
    cols = 1 if l <= 3 else 2 if l <= 8 else 3
    rows = -(-l // cols)
    fig = new_figure(3.6 * cols + 0.9 * (cols == 1) * 2.5, 1.35 * rows + 0.9)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for j in range(rows * cols):
        ax = axes[j // cols, j % cols]
        if j >= l:
            ax.set_visible(False)
            continue
        c = COLORS[j % len(COLORS)]
        _line(ax, t, s["theta_c"][:, j], color=c, lw=1.2)
        for o in others or []:
            _line(ax, o.series["t"], o.series["theta_c"][:, j], color=c, lw=0.9, ls=":")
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
    fig.suptitle(f"{_safe(r.name)}: actor weights (cf. Fig. 6{ideal})", fontsize=10)
    place(fig, left=0.6, right=0.15, top=0.55, bottom=0.45, hspace=0.55, wspace=0.25)
    return fig


def a4_figure(r: RunLike) -> Figure:
    """Fig. 8: the A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) of eq. (30) along the run."""
    s = r.series
    fig = new_figure(6.5, 2.8)
    ax = fig.add_subplot()
    _log_line(ax, s["t"], s["a4"], color="k", lw=1.1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("λmin(Σ μᵢμᵢᵀ/ρᵢ) / N")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(
        y=1.0,
        label=f"{_safe(r.name)}: A4 monitor (cf. Fig. 8); min = {s['a4'].min():.3g}",
        fontsize=10,
    )
    place(fig, left=0.85, top=0.35)
    return fig


def learning_figure(r: RunLike) -> Figure:
    """RMS of the grid Bellman errors δ_i (the loss curve) and ‖Γ‖."""
    s = r.series
    fig = new_figure(6.5, 4.2)
    axes = fig.subplots(2, 1, sharex=True)
    _log_line(axes[0], s["t"], s["bellman_rms"], color="k", lw=1.1)
    axes[0].set_ylabel("RMSᵢ δᵢ")
    axes[0].grid(alpha=0.3, which="both")
    axes[0].set_title(
        y=1.0, label=f"{_safe(r.name)}: grid Bellman error (eq. 49) and ‖Γ‖ (eq. 16)", fontsize=10
    )
    _line(axes[1], s["t"], s["gamma_norm"], "k-", lw=1.1)
    axes[1].axhline(r.gamma_bound, color="r", ls="--", lw=0.8, label="ς₁ (eq. 16)")
    axes[1].set_ylabel("‖Γ‖")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(loc="lower right", fontsize=8)
    axes[1].grid(alpha=0.3)
    place(fig, left=0.85, top=0.35, hspace=0.15)
    return fig


FIGURES: dict[str, Callable[[RunLike], Figure]] = {
    "states": states_figure,
    "control": control_figure,
    "weights": weights_figure,
    "a4": a4_figure,
    "learning": learning_figure,
}


def run_figures(r: RunLike, directory: str | Path | None = None) -> dict[str, Figure]:
    """All figures of a run; with ``directory``, each is saved as ``<name>.png``."""
    figs = {name: make(r) for name, make in FIGURES.items()}
    if directory is not None:
        save_figures(figs, directory)
    return figs


# --- the overlays of esorl compare ---------------------------------------------------------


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
    title = _safe(cmp.name)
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
            _few_ticks(*axes[:, -1], nx=3)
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
                    _line(axes[i, j], s["t"], s["x"][:, i], color=colors[c], lw=1.0,
                          label=_short(labels[c]))  # fmt: skip
        for ax in axes[:, j]:
            _cap_outliers(ax, by="peak", factor=4.0)
    for i in range(n):
        axes[i, 0].set_ylabel(_x(i))
    legend(fig)
    figs["compare_x"] = fig

    fig, axes = grid(len(ctrls), 1.05, 0, zoom=True)
    for k, c in enumerate(ctrls):
        peak = 0.0
        if (c, variants[0]) in runs:  # the start, where observer peaking and the samples show
            s = runs[(c, variants[0])].series
            near = s["t"] <= s["t"][0] + U_WINDOW
            _line(axes[k, -1], s["t"][near], s["u"][near], color=colors[c], lw=1.0, steps=held)
        for j, var in enumerate(variants):
            if (c, var) not in runs:
                axes[k, j].set_visible(False)
                continue
            s = runs[(c, var)].series
            _line(axes[k, j], s["t"], s["u"], color=colors[c], lw=1.0, steps=held)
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
                _log_line(axes[0, j], s["t"], v, color=colors[c], lw=1.0)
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
            _line(axes[0, j], s["t"], J, color=colors[c], lw=1.0, label=_short(labels[c]))
            if oracle and ref is not None and c != "oracle":
                Jo = ref.series["J"][:, 0] if ref.series["J"].ndim == 2 else ref.series["J"]
                gap = J - np.interp(s["t"], ref.series["t"], Jo)
                _line(axes[1, j], s["t"], gap, color=colors[c], lw=1.0, label=_short(labels[c]))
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
    return _safe(head if len(head) <= 24 else head[:22] + "…")
