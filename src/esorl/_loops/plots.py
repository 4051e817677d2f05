"""Figures of a run, in the style of the paper's Figs. 3, 4 and 6, the learning monitors, and the
overlays of ``esorl compare``.

This module imports no other esorl module (it is imported lazily, by
:meth:`esorl.SimulationResult.plot` and :meth:`esorl.Comparison.plot`): the objects it draws are
described by the protocols :class:`RunLike` and :class:`ComparisonLike`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esorl._base import outputs  # noqa: E402
from esorl._base import validate as V  # noqa: E402


def _safe(text: str) -> str:
    """User text (an experiment's name, a basis name) as matplotlib draws it: as given when it is
    plain text or valid math text, with every ``$`` escaped otherwise (no figure is lost to a
    mathtext error)."""
    return text if V.text_problem(text) is None else text.replace("$", r"\$")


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


def states_figure(r: RunLike) -> Any:
    """Fig. 3: each x_i with its ESO output x̄_i, and the total uncertainty x_{n+1} with x̄_{n+1}."""
    s = r.series
    n = s["x"].shape[1]
    fig, axes = plt.subplots(n + 1, 1, figsize=(6.5, 1.9 * (n + 1)), sharex=True)
    for i in range(n + 1):
        ax = axes[i]
        true = s["x"][:, i] if i < n else s["x_ext"]
        ax.plot(s["t"], true, "k-", lw=1.2, label=f"$x_{i + 1}$")
        ax.plot(s["t"], s["xbar"][:, i], "r--", lw=1.0, label=rf"$\bar x_{i + 1}$ (ESO)")
        ax.set_ylabel(f"$x_{i + 1}$" + (" (total unc.)" if i == n else ""))
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{_safe(r.name)}: states and ESO output (cf. Fig. 3)", fontsize=10)
    fig.tight_layout()
    return fig


def control_figure(r: RunLike) -> Any:
    """Fig. 4: the control u of eq. (27) and its learned nominal part û0."""
    s = r.series
    fig, ax = plt.subplots(figsize=(6.5, 2.8))
    ax.plot(s["t"], s["u"], "k-", lw=1.2, label="$u$ (eq. 27)")
    ax.plot(s["t"], s["u0"], "b:", lw=1.0, label=r"$\hat u_0(\bar x, \hat\Theta_c)$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{_safe(r.name)}: control (cf. Fig. 4)", fontsize=10)
    fig.tight_layout()
    return fig


def weights_figure(r: RunLike, others: Sequence[RunLike] | None = None) -> Any:
    """Fig. 6: actor weights Θc(t), with the ideal Θ* dashed when known."""
    s = r.series
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, name in enumerate(r.basis_names):
        c = colors[j % len(colors)]
        ax.plot(
            s["t"],
            s["theta_c"][:, j],
            color=c,
            lw=1.2,
            label=rf"$\hat\Theta_{{c,{j + 1}}}$ ({_safe(name)})",
        )
        if r.theta_ref is not None:
            ax.axhline(r.theta_ref[j], color=c, ls="--", lw=0.8)
    for o in others or []:
        for j in range(o.series["theta_c"].shape[1]):
            ax.plot(
                o.series["t"],
                o.series["theta_c"][:, j],
                color=colors[j % len(colors)],
                lw=0.9,
                ls=":",
            )
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\hat\Theta_c$")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"{_safe(r.name)}: actor weights (cf. Fig. 6; dashed: ideal)", fontsize=10)
    fig.tight_layout()
    return fig


def _positive_log(ax: Any, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    yy = np.where(y > 0, y, np.nan)
    ax.semilogy(t, yy, **kw)


def a4_figure(r: RunLike) -> Any:
    """Fig. 8: the A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) of eq. (30) along the run."""
    s = r.series
    fig, ax = plt.subplots(figsize=(6.5, 2.8))
    _positive_log(ax, s["t"], s["a4"], color="k", lw=1.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\frac{1}{N}\lambda_{\min}\sum \mu_i\mu_i^T/\rho_i$")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(
        f"{_safe(r.name)}: A4 monitor (cf. Fig. 8); min = {s['a4'].min():.3g}", fontsize=10
    )
    fig.tight_layout()
    return fig


def learning_figure(r: RunLike) -> Any:
    """RMS of the grid Bellman errors δ_i (the loss curve) and ‖Γ‖."""
    s = r.series
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 4.2), sharex=True)
    _positive_log(axes[0], s["t"], s["bellman_rms"], color="k", lw=1.2)
    axes[0].set_ylabel(r"RMS$_i\,\delta_i$")
    axes[0].grid(alpha=0.3, which="both")
    axes[0].set_title(f"{_safe(r.name)}: grid Bellman error (eq. 49) and ‖Γ‖ (eq. 16)", fontsize=10)
    axes[1].plot(s["t"], s["gamma_norm"], "k-", lw=1.2)
    axes[1].axhline(r.gamma_bound, color="r", ls="--", lw=0.8, label=r"$\varsigma_1$")
    axes[1].set_ylabel(r"$\|\Gamma\|$")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=8)
    axes[1].grid(alpha=0.3)
    fig.tight_layout()
    return fig


FIGURES = {
    "states": states_figure,
    "control": control_figure,
    "weights": weights_figure,
    "a4": a4_figure,
    "learning": learning_figure,
}


def run_figures(r: RunLike, directory: str | Path | None = None) -> dict[str, Any]:
    """All figures of a run; with ``directory``, each is saved as ``<name>.png`` and closed."""
    figs = {name: make(r) for name, make in FIGURES.items()}
    if directory is not None:
        save_figures(figs, directory)
    return figs


def save_figures(figs: dict[str, Any], directory: str | Path) -> None:
    """Save each figure as ``<directory>/<name>.png`` (directory created) and close it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    try:
        for name, fig in figs.items():
            outputs.save_figure(fig, d / f"{name}.png", dpi=120)  # all-or-nothing
    finally:
        for fig in figs.values():
            plt.close(fig)


def comparison_figures(cmp: ComparisonLike, out: str | Path | None = None) -> dict[str, Any]:
    """Overlays of ``esorl compare``: x_i, u, max_i |x_i| (log) and the cumulative cost J(t).

    One column per plant variant (``disturbed``, ``nominal``), one colour per controller.

    Parameters
    ----------
    cmp : ComparisonLike
        The comparison (:func:`esorl.compare`); ``cmp.meta["band"]`` is the settling band.
    out : path, optional
        Save each figure as ``<out>/compare_{x,u,norm,cost}.png`` and close it.

    Returns
    -------
    dict
        ``name -> matplotlib Figure`` (closed when saved).
    """
    variants = list(dict.fromkeys(r.variant for r in cmp.runs))
    ctrls = list(dict.fromkeys(r.controller for r in cmp.runs))
    colors = dict(zip(ctrls, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    n = cmp.runs[0].series["x"].shape[1]
    figs: dict[str, Any] = {}
    Draw = Callable[[Any, ComparedRun, int, str], None]

    def panel(
        key: str, rows: int, draw: Draw, ylabel: Callable[[int], str], height: float = 1.9
    ) -> None:
        fig, axes = plt.subplots(rows, len(variants), figsize=(11, height * rows + 0.6),
                                 sharex=True, squeeze=False)  # fmt: skip
        for j, var in enumerate(variants):
            for c in ctrls:
                r = cmp.get(c, var)
                for i in range(rows):
                    draw(axes[i, j], r, i, colors[c])
            axes[0, j].set_title(f"{_safe(cmp.name)}: {var}", fontsize=10)
            axes[-1, j].set_xlabel("t (s)")
            for i in range(rows):
                axes[i, j].grid(alpha=0.3)
                axes[i, j].set_ylabel(ylabel(i))
        axes[0, 0].legend(fontsize=7, loc="best")
        fig.tight_layout()
        figs[key] = fig

    def x_draw(ax: Any, r: ComparedRun, i: int, col: str) -> None:
        ax.plot(r.series["t"], r.series["x"][:, i], color=col, lw=1.1, label=r.label)

    def u_draw(ax: Any, r: ComparedRun, i: int, col: str) -> None:
        ax.plot(r.series["t"], r.series["u"], color=col, lw=1.0, label=r.label)

    def norm_draw(ax: Any, r: ComparedRun, i: int, col: str) -> None:
        v = np.maximum(np.abs(r.series["x"]).max(axis=1), 1e-12)
        ax.semilogy(r.series["t"], v, color=col, lw=1.0, label=r.label)
        ax.axhline(cmp.meta["band"], color="k", ls=":", lw=0.8)

    def j_draw(ax: Any, r: ComparedRun, i: int, col: str) -> None:
        ax.semilogy(r.series["t"], np.maximum(r.series["J"][:, 0], 1e-12), color=col, lw=1.1,
                    label=r.label)  # fmt: skip

    panel("compare_x", n, x_draw, lambda i: f"$x_{i + 1}$")
    panel("compare_u", 1, u_draw, lambda i: "u", height=2.8)
    umax = max(float(np.percentile(np.abs(r.series["u"]), 99)) for r in cmp.runs)
    for ax in figs["compare_u"].axes:
        ax.set_ylim(-1.3 * umax, 1.3 * umax)
    figs["compare_u"].axes[0].set_title(
        f"{_safe(cmp.name)}: disturbed (|u| clipped at 1.3 x the 99th percentile; see peak_u)",
        fontsize=9,
    )
    panel("compare_norm", 1, norm_draw, lambda i: r"$\max_i |x_i|$ (band dotted)", height=2.8)
    panel("compare_cost", 1, j_draw, lambda i: r"$\int_0^t Q(x) + R u^2$", height=2.8)
    if out is not None:
        save_figures(figs, out)
    return figs
