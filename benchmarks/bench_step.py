"""One ``Controller.step`` (issue 27): esorl's step against a plain NumPy transcription of the same
full step (``numpy_step.py``: ESO, learning laws, RK4 sub-steps, the eq. (16) switch) and against
the exported C step called through its ctypes loader (``esorl export``), in one process.

Run ``python benchmarks/bench_step.py [--steps K] [--rounds R]``. Cases: Example 1 (paper's law
and law "pi", discrete and held observer) and the 4th-order zoo plant n4_nonlinear (both laws,
discrete), at dt = 1 ms with the default sub-steps. Each implementation steps the same y sequence
(a decaying oscillation from the experiment's x1(0)); the implementations take turns in R rounds of
K steps (the VM's speed drifts), and every single step is timed. Printed per case: median and p99
(µs) of each, the ratio of the NumPy transcription's median to esorl's (how many times faster
esorl is), and the largest |Δu| of each against esorl's JAX step (``backend="jax"``, today's step),
which is timed too.
"""

from __future__ import annotations

import copy
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import esorl
from esorl._config.load import read_config
from esorl._loops import ccode
from esorl._loops.ctrl_loader import EsorlController, build

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_step import NumpyController  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASES = [
    ("example1", "paper", "discrete"),
    ("example1", "pi", "discrete"),
    ("example1", "paper", "held"),
    ("example1", "pi", "held"),
    ("zoo/n4_nonlinear", "paper", "discrete"),
    ("zoo/n4_nonlinear", "pi", "discrete"),
]
DT = 1e-3


def _arg(name: str, default: int) -> int:
    return int(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else default


def case(file: str, law: str, observer: str, steps: int, rounds: int) -> dict:
    cfg = read_config(ROOT / "examples" / f"{file}.toml")[0]
    cfg = copy.deepcopy(cfg)
    cfg["learning"]["law"] = law
    exp = esorl.load_experiment(cfg)
    ctrl = esorl.Controller.from_toml(cfg, observer=observer)
    jax_ctrl = esorl.Controller.from_toml(cfg, observer=observer, backend="jax")
    jax_ctrl.warmup()
    npc = NumpyController(exp, observer)
    d = Path(tempfile.mkdtemp(prefix="esorl-bench-"))
    ccode.write(ccode.generate(exp.controller, exp.state0, cfg, observer=observer), d)
    cc = EsorlController(build(d))
    y0 = float(exp.x0[0])
    n = steps * rounds
    ys = [y0 * math.exp(-0.5 * k * DT) * math.cos(2.0 * k * DT) for k in range(n)]
    impls = {"esorl": ctrl.step, "jax": jax_ctrl.step, "numpy": npc.step, "c": cc.step}
    times = {k: [] for k in impls}
    us = {k: [] for k in impls}
    clock = time.perf_counter
    for r in range(rounds):
        for name, fn in impls.items():
            tt, uu = times[name], us[name]
            for y in ys[r * steps : (r + 1) * steps]:
                t0 = clock()
                u = fn(y, DT)
                tt.append(clock() - t0)
                uu.append(u)
    ref = np.asarray(us["jax"])
    out = {"case": f"{file} {law} {observer}", "backend": ctrl.backend}
    for name in impls:
        t = np.asarray(times[name]) * 1e6
        out[name] = (float(np.median(t)), float(np.percentile(t, 99)))
        out[f"du_{name}"] = float(np.abs(np.asarray(us[name]) - ref).max())
    out["ratio"] = out["numpy"][0] / out["esorl"][0]
    return out


def main() -> int:
    steps, rounds = _arg("--steps", 500), _arg("--rounds", 4)
    print(f"dt = {DT:g} s, {steps * rounds} steps per implementation ({rounds} rounds)")
    print(
        "| case | esorl step median / p99 (µs) | NumPy transcription | exported C (ctypes) | "
        "JAX step (backend='jax') | NumPy / esorl | max |Δu| vs JAX: esorl, NumPy, C |"
    )
    print("|---|---|---|---|---|---|---|")
    for file, law, observer in CASES:
        r = case(file, law, observer, steps, rounds)

        def f(k: str, r: dict = r) -> str:
            return f"{r[k][0]:.1f} / {r[k][1]:.1f}"

        print(
            f"| {r['case']} ({r['backend']}) | {f('esorl')} | {f('numpy')} | {f('c')} | "
            f"{f('jax')} | {r['ratio']:.0f}x | {r['du_esorl']:.1e}, {r['du_numpy']:.1e}, "
            f"{r['du_c']:.1e} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
