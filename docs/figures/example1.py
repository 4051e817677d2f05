"""The figure of the README and the site's home page: Example 1 of the paper run by esorl.

Run from the repository root: ``python docs/figures/example1.py`` (writes example1.png here).
Three panels from one ``esorl.run`` of ``examples/example1.toml`` (the paper's settings): the
state and the ESO's estimate of it, the total uncertainty of eq. (8) and its estimate, and the
actor's weights Θc against the ideal weights Θ* of the analytic V* (the file's ``[reference]``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import esorl  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent / "example1.png"


def main() -> None:
    exp = esorl.load_experiment(ROOT / "examples" / "example1.toml")
    res = esorl.run(exp)
    s = res.series
    t = np.asarray(s["t"])
    x, xbar = np.asarray(s["x"]), np.asarray(s["xbar"])
    ext = np.asarray(s["x_ext"])  # the true total uncertainty x3 = Δf + Δg u (eq. (8))
    theta = np.asarray(s["theta_c"])
    ref = np.asarray(exp.theta_ref)
    names = ["$x_1^2$", "$x_1 x_2$", "$x_2^2$"]

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    for i, c in enumerate(("C0", "C1")):
        ax[0].plot(t, x[:, i], color=c, label=f"$x_{i + 1}$")
        ax[0].plot(t, xbar[:, i], color=c, ls="--", lw=1, label=rf"$\bar x_{i + 1}$ (ESO)")
    ax[0].set(xlabel="t (s)", ylabel="state", title="state and its estimate", xlim=(0, 10))
    ax[0].legend(fontsize=8)
    ax[1].plot(t, ext, color="C2", label="$x_3$ (total uncertainty)")
    ax[1].plot(t, xbar[:, 2], color="k", ls="--", lw=1, label=r"$\bar x_3$ (ESO)")
    ax[1].set(xlabel="t (s)", title="total uncertainty, eq. (8)", xlim=(0, 10))
    ax[1].legend(fontsize=8)
    for i in range(theta.shape[1]):
        ax[2].plot(t, theta[:, i], color=f"C{i}", label=rf"$\hat\Theta_c$ of {names[i]}")
        ax[2].axhline(ref[i], color=f"C{i}", ls=":", lw=1)
    ax[2].set(xlabel="t (s)", title=r"actor weights $\to \Theta^*$ (dotted)", xlim=(0, 20))
    ax[2].legend(fontsize=8)
    fig.suptitle(f"Example 1 of the paper, esorl run: status {res.status}", fontsize=11)
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}; status {res.status}, Θc(20 s) = {np.round(theta[-1], 5)}")


if __name__ == "__main__":
    main()
