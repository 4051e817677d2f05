"""Sampled-data study of Example 1 (docs/sampled.md): sampled_study.json and sampled_loop.png.

Run from the repository root: ``python docs/figures/sampled_study.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import esorl  # noqa: E402
from esorl import Actuator, LoopOptions, Noise, load_experiment, simulate_sampled  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent
exp = load_experiment(ROOT / "examples" / "example1.toml")
TH = np.asarray(exp.theta_ref)
T = 20.0


def with_eps(law, eps):
    """The same law with ε changed (ESO gains l_i/ε^i and the saturation width, as in the TOML)."""
    e = jnp.asarray(eps)
    law = eqx.tree_at(lambda c: c.eso.eps, law, e)
    law = eqx.tree_at(lambda c: c.eso.sat_eps, law, e)
    return eqx.tree_at(lambda c: c.learner.nominal.sat_eps, law, e)


def metrics(r, ref=None):
    s = r.series
    t = s["t"]
    last = t >= 18.0 - 1e-9
    out = {
        "status": r.status,
        "ultimate_bound": float(np.abs(s["x"][last]).max()) if last.any() else None,
        "theta_err": float(np.abs(s["theta_c"][-1] - TH).max()),
        "theta_c": s["theta_c"][-1].tolist(),
        "u_absmax": float(np.abs(s["u"]).max()),
        "J": float(s["J"][-1]),
    }
    if ref is not None and r.ok and ref.ok:
        idx = np.rint(t / (ref.series["t"][1] - ref.series["t"][0])).astype(int)  # common times
        out["x_diff_max"] = float(np.abs(s["x"] - ref.series["x"][idx]).max())
        out["theta_c_diff"] = float(np.abs(s["theta_c"][-1] - ref.series["theta_c"][-1]).max())
        out["u_diff_max"] = float(np.abs(s["u"] - ref.series["u"][idx]).max())
    return out


def cont(law):
    return esorl.simulate(
        exp.plant,
        law,
        exp.x0,
        exp.z0,
        exp.state0,
        T,
        esorl.SolverOptions(rtol=1e-10, atol=1e-12),
        theta_ref=TH,
    )


def samp(law, h, noise=Noise(), actuator=Actuator()):
    return simulate_sampled(
        exp.plant, law, exp.x0, exp.z0, h, T, state0=exp.state0, theta_ref=TH,
        loop=LoopOptions(noise=noise, actuator=actuator),
    )  # fmt: skip


res: dict = {"h_scan": {}, "eps_scan": {}, "noise": {}, "actuator": {}}
law = exp.controller
ref = cont(law)
res["continuous"] = metrics(ref)
print("continuous", res["continuous"])
runs = {}
for h in (1e-3, 2e-3, 5e-3, 1e-2, 2e-2):
    r = samp(law, h)
    runs[h] = r
    res["h_scan"][f"{h:g}"] = metrics(r, ref)
    print("h", h, res["h_scan"][f"{h:g}"])
for h in (2e-3, 5e-3):
    for eps in (0.05, 0.02, 0.01, 0.005, 0.0025):
        lw = with_eps(law, eps)
        c = cont(lw)
        r = samp(lw, h)
        key = f"h={h:g},eps={eps:g}"
        res["eps_scan"][key] = {"sampled": metrics(r, c), "continuous": metrics(c)}
        print(key, res["eps_scan"][key])
for eps in (0.05, 0.02, 0.01, 0.005):
    lw = with_eps(law, eps)
    r = samp(lw, 1e-3, noise=Noise(0.01, 1))
    key = f"h=0.001,eps={eps:g},white_std=0.01"
    res["noise"][key] = metrics(r)
    print(key, res["noise"][key])
noisy = {}
for name, nz in {
    "white_std=0.001": Noise(0.001, 1),
    "white_std=0.01": Noise(0.01, 1),
    "bandlimited_std=0.01_bw=20": Noise(0.01, 1, 20.0),
}.items():
    r = samp(law, 1e-3, noise=nz)
    noisy[name] = r
    res["noise"][f"h=0.001,eps=0.02,{name}"] = metrics(r)
    print(name, metrics(r))
lim = {}
for name, act in {
    "u_max=3": Actuator(3.0),
    "u_max=2": Actuator(2.0),
    "u_max=2,du_max=10": Actuator(2.0, 10.0),
}.items():
    r = samp(law, 1e-3, actuator=act)
    lim[name] = r
    res["actuator"][name] = metrics(r)
    print(name, metrics(r))
(OUT / "sampled_study.json").write_text(json.dumps(res, indent=2))

fig, ax = plt.subplots(2, 3, figsize=(14, 7.5))
t = ref.series["t"]
ax[0, 0].semilogy(
    [float(k) for k in res["h_scan"] if "x_diff_max" in res["h_scan"][k]],
    [v["x_diff_max"] for v in res["h_scan"].values() if "x_diff_max" in v],
    "o-",
)
ax[0, 0].set(xlabel="sample time h (s)", ylabel="max |x_h - x_cont|", title="sampled vs continuous")
ax[0, 0].set_xscale("log")
ax[0, 0].grid(True, which="both", alpha=0.3)
for key, lbl in ((1e-3, "h = 1 ms"), (1e-2, "h = 10 ms")):
    ax[0, 1].plot(runs[key].series["t"], runs[key].series["x"][:, 0], label=f"x1, {lbl}")
ax[0, 1].plot(t, ref.series["x"][:, 0], "k--", lw=1, label="x1, continuous")
ax[0, 1].set(xlabel="t (s)", title="state x1", xlim=(0, 10))
ax[0, 1].legend()
for key in ("2e-3", "5e-3"):
    h = float(key)
    eps = [0.05, 0.02, 0.01, 0.005, 0.0025]
    ub = [res["eps_scan"][f"h={h:g},eps={e:g}"]["sampled"]["ultimate_bound"] or np.nan for e in eps]
    ok = [res["eps_scan"][f"h={h:g},eps={e:g}"]["sampled"]["status"] == "ok" for e in eps]
    ub = [u if o else np.nan for u, o in zip(ub, ok, strict=True)]
    ax[0, 2].loglog(eps, ub, "o-", label=f"sampled h = {h * 1e3:g} ms")
ax[0, 2].loglog(
    [0.05, 0.02, 0.01, 0.005, 0.0025],
    [
        res["eps_scan"][f"h=0.005,eps={e:g}"]["continuous"]["ultimate_bound"]
        for e in (0.05, 0.02, 0.01, 0.005, 0.0025)
    ],
    "k--",
    label="continuous",
)
ax[0, 2].set(xlabel="ε", ylabel="max |x| on [18, 20] s", title="ultimate bound vs ε (Remark 8)")
ax[0, 2].set_xticks([0.0025, 0.005, 0.01, 0.02, 0.05])
ax[0, 2].set_xticklabels(["0.0025", "0.005", "0.01", "0.02", "0.05"])
ax[0, 2].minorticks_off()
ax[0, 2].legend()
ax[0, 2].grid(True, which="both", alpha=0.3)
for name, r in noisy.items():
    ax[1, 0].plot(r.series["t"], r.series["x"][:, 0], lw=0.8, label=name)
ax[1, 0].set(xlabel="t (s)", title="x1 with measurement noise (h = 1 ms)", xlim=(0, 20))
ax[1, 0].legend(fontsize=8)
ax[1, 1].plot(t, ref.series["u"], "k--", lw=1, label="unlimited (continuous)")
for name, r in lim.items():
    ax[1, 1].plot(r.series["t"], r.series["u"], lw=0.9, label=name)
ax[1, 1].set(xlabel="t (s)", title="applied u with actuator limits", xlim=(0, 4))
ax[1, 1].legend(fontsize=8)
for name, r in {
    "h = 10 ms": runs[1e-2],
    "white_std=0.01": noisy["white_std=0.01"],
    "bandlimited_std=0.01_bw=20": noisy["bandlimited_std=0.01_bw=20"],
    "u_max=2,du_max=10": lim["u_max=2,du_max=10"],
}.items():
    ax[1, 2].plot(r.series["t"], np.abs(r.series["theta_c"] - TH).max(axis=1), lw=0.9, label=name)
ax[1, 2].plot(t, np.abs(ref.series["theta_c"] - TH).max(axis=1), "k--", lw=1, label="continuous")
ax[1, 2].set(
    xlabel="t (s)",
    ylabel="max |Θc - Θ*|",
    yscale="log",
    title="weight error (h = 1 ms unless labelled)",
)
ax[1, 2].legend(fontsize=7)
fig.suptitle("Example 1 as a sampled-data loop: sampling, ε, noise and actuator limits")
fig.tight_layout()
fig.savefig(OUT / "sampled_loop.png", dpi=110)
print("written", OUT / "sampled_loop.png")
