"""The first ``Controller.step`` and the first ``PlantEnv.step`` in a fresh process (issue 14: the
first step <= 1 s): cold (traces and compiles), from the persistent compile cache alone (traces,
loads the executable: ``ESORL_EXPORT_CACHE=0``), and from both caches (loads the trace kept by
:mod:`esorl._base.export_cache` and the executable).

Run ``python benchmarks/bench_controller_start.py [held|discrete|held-jax|discrete-jax|gym|gym-nan
...] [--repeats K]`` (``held``, ``discrete``: the Controller's default backend, the C step where a
compiler is found, whose library the cache keeps too, esorl._loops.cstep; ``-jax``: the JAX step)
(``gym-nan``: the PlantEnv with ``EQX_ON_ERROR=nan``; in equinox's default mode, ``raise``, the
plant's diffrax solve holds a host callback, so neither cache can keep it and its first step
traces and compiles). Each repeat uses two
new cache directories, one per setting, each written by a cold process and then read by a warm
one; the settings take turns (the VM's speed drifts). Also prints the wall time of a second step
and CPU times (user + system of the process so far: less sensitive to other jobs on the VM).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, os, sys, time
t0 = time.perf_counter()
import esorl
esorl.enable_compile_cache(sys.argv[1])
if sys.argv[3] == "gym":
    from esorl.gym import PlantEnv
    env = PlantEnv.from_toml(sys.argv[2])
    env.reset(seed=0)
    step = lambda k: env.step([0.1 * k])
else:
    obs, _, backend = sys.argv[3].partition("-")
    ctrl = esorl.Controller.from_toml(sys.argv[2], observer=obs, backend=backend or "auto")
    step = lambda k: ctrl.step(1.5 - 0.01 * k, 1e-3 * (1 + k))
t1, c1 = time.perf_counter(), time.process_time()
step(0)
t2, c2 = time.perf_counter(), time.process_time()
step(1)
t3 = time.perf_counter()
print(json.dumps(dict(build=t1 - t0, first=t2 - t1, first_cpu=c2 - c1, second=t3 - t2)))
"""


def child(cache: str, what: str, export: bool) -> dict:
    env = {**os.environ, "ESORL_EXPORT_CACHE": "1" if export else "0"}
    if what == "gym-nan":  # equinox's checks as NaN: no host callback, so the step is cached
        env["EQX_ON_ERROR"], what = "nan", "gym"
    out = subprocess.run(
        [sys.executable, "-c", CHILD, cache, str(ROOT / "examples" / "example1.toml"), what],
        capture_output=True, text=True, check=True, env=env,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    repeats = int(sys.argv[sys.argv.index("--repeats") + 1]) if "--repeats" in sys.argv else 1
    if "--repeats" in sys.argv:
        args = [a for a in args if a != str(repeats)]
    whats = args or ["held", "discrete", "held-jax", "discrete-jax", "gym", "gym-nan"]
    rows: dict[tuple[str, str], list[dict]] = {}
    for _ in range(repeats):
        for what in whats:
            for export in (False, True):
                with tempfile.TemporaryDirectory() as d:
                    for label in ("cold", "warm"):
                        r = child(d, what, export)
                        kind = "compile + export cache" if export else "compile cache only"
                        name = f"{label}, {kind}"
                        rows.setdefault((what, name), []).append(r)
                        print(
                            f"{what:8s} {name:32s} first step {r['first']:.3f} s (CPU "
                            f"{r['first_cpu']:.3f} s), next {r['second']:.4f} s, import+build "
                            f"{r['build']:.2f} s",
                            flush=True,
                        )
    print("\nsummary (first step, wall [s]: runs; CPU [s] best):")
    for (what, name), rs in rows.items():
        walls = ", ".join(f"{r['first']:.2f}" for r in rs)
        print(f"{what:8s} {name:32s} {walls}; CPU {min(r['first_cpu'] for r in rs):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
