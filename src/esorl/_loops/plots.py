"""Figures of a run, in the style of the paper's Figs. 3, 4 and 6, plus the learning monitors."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

if TYPE_CHECKING:
    from esorl._loops.result import SimulationResult


def states_figure(r: SimulationResult) -> Any:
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
    fig.suptitle(f"{r.name}: states and ESO output (cf. Fig. 3)", fontsize=10)
    fig.tight_layout()
    return fig


def control_figure(r: SimulationResult) -> Any:
    """Fig. 4: the control u of eq. (27) and its learned nominal part û0."""
    s = r.series
    fig, ax = plt.subplots(figsize=(6.5, 2.8))
    ax.plot(s["t"], s["u"], "k-", lw=1.2, label="$u$ (eq. 27)")
    ax.plot(s["t"], s["u0"], "b:", lw=1.0, label=r"$\hat u_0(\bar x, \hat\Theta_c)$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{r.name}: control (cf. Fig. 4)", fontsize=10)
    fig.tight_layout()
    return fig


def weights_figure(r: SimulationResult, others: list[SimulationResult] | None = None) -> Any:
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
            label=rf"$\hat\Theta_{{c,{j + 1}}}$ ({name})",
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
    ax.set_title(f"{r.name}: actor weights (cf. Fig. 6; dashed: ideal)", fontsize=10)
    fig.tight_layout()
    return fig


def _positive_log(ax: Any, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    yy = np.where(y > 0, y, np.nan)
    ax.semilogy(t, yy, **kw)


def a4_figure(r: SimulationResult) -> Any:
    """Fig. 8: the A4 quantity (1/N) λmin(Σ μ_i μ_iᵀ/ρ_i) of eq. (30) along the run."""
    s = r.series
    fig, ax = plt.subplots(figsize=(6.5, 2.8))
    _positive_log(ax, s["t"], s["a4"], color="k", lw=1.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\frac{1}{N}\lambda_{\min}\sum \mu_i\mu_i^T/\rho_i$")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(f"{r.name}: A4 monitor (cf. Fig. 8); min = {s['a4'].min():.3g}", fontsize=10)
    fig.tight_layout()
    return fig


def learning_figure(r: SimulationResult) -> Any:
    """RMS of the grid Bellman errors δ_i (the loss curve) and ‖Γ‖."""
    s = r.series
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 4.2), sharex=True)
    _positive_log(axes[0], s["t"], s["bellman_rms"], color="k", lw=1.2)
    axes[0].set_ylabel(r"RMS$_i\,\delta_i$")
    axes[0].grid(alpha=0.3, which="both")
    axes[0].set_title(f"{r.name}: grid Bellman error (eq. 49) and ‖Γ‖ (eq. 16)", fontsize=10)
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


def run_figures(r: SimulationResult, directory: str | Path | None = None) -> dict[str, Any]:
    """All figures of a run; with ``directory``, each is saved as ``<name>.png`` and closed."""
    figs = {name: make(r) for name, make in FIGURES.items()}
    if directory is not None:
        save_figures(figs, directory)
    return figs


def save_figures(figs: dict[str, Any], directory: str | Path) -> None:
    """Save each figure as ``<directory>/<name>.png`` (directory created) and close it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, fig in figs.items():
        fig.savefig(d / f"{name}.png", dpi=120)
        plt.close(fig)
