"""Batched Example 1, x(0) ~ U([-2, 2]²): one by one vs vmapped, 1 or 2 devices, memory.

Run ``python benchmarks/bench_batch.py`` (a few minutes: one fresh process per configuration, so
that the peak memory is per configuration). Target of issue 4: 1000 members in under 15 s with
every member's Θc within 0.5 % of Θ* = [1.5, 2, 1]. Writes its table to ``benchmarks/results.md``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

CHILD = r"""
import json, resource, sys, time
import numpy as np
import esorl, jax
from esorl import load_experiment
from esorl._studies.batch import simulate_batch, memory_estimate
B, devices, save_dt = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
exp, chunk = load_experiment(sys.argv[4]), int(sys.argv[5])
x0 = np.random.default_rng(0).uniform(-2.0, 2.0, size=(B, 2))
t0 = time.perf_counter()
b = simulate_batch(exp, {"initial.x": x0}, save_dt=save_dt, devices=devices, chunk=chunk)
first = time.perf_counter() - t0
b2 = simulate_batch(exp, {"initial.x": x0}, save_dt=save_dt, devices=devices, chunk=chunk)
rel = np.abs(b2.theta_c() - np.array([1.5, 2.0, 1.0])) / np.array([1.5, 2.0, 1.0])
st = b2.status
steps = b2.raw.num_steps
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(dict(B=B, devices=devices, chunk=chunk, n_jax_devices=len(jax.devices()),
    first=first, run=b2.wall_s, rel_max=float(rel.max()), ok=st.count("ok"),
    steps_max=int(steps.max()), steps_min=int(steps.min()), rss_mb=rss,
    series_mb=memory_estimate(exp, B, save_dt) / 2**20)))
"""


def run(B: int, devices: int, chunk: int, save_dt: float = 0.05) -> dict:
    env = dict(os.environ)
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(B), str(devices), str(save_dt),
         str(ROOT / "examples/example1.toml"), str(chunk)],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from _report import machine, write_section

    # (members, devices, chunk): chunk 1 = members one after another (the default), chunk >=
    # members per device = one vmap of them all (the baseline)
    configs = [(1, 1, 1), (16, 1, 1), (256, 1, 1), (1000, 1, 1), (1000, 2, 1), (1000, 1, 1000),
               (1000, 2, 500)]  # fmt: skip
    if len(sys.argv) > 1:
        configs = [tuple(int(v) for v in a.split("x")) for a in sys.argv[1:]]  # e.g. 1000x2x1
    rows, runs = [], {}
    for B, dev, chunk in configs:
        r = run(B, dev, chunk)
        runs[B, dev, chunk] = r
        print(json.dumps(r), flush=True)
        how = "one by one" if chunk == 1 else ("vmap" if chunk * dev >= B else f"chunks of {chunk}")
        rows.append(
            f"| {B} | {dev} | {how} | {r['first']:.1f} | {r['run']:.2f} | "
            f"{r['run'] / B * 1e3:.1f} | {r['steps_min']}-{r['steps_max']} | {r['ok']}/{B} | "
            f"{100 * r['rel_max']:.3f} % | {r['rss_mb']:.0f} | {r['series_mb']:.0f} |"
        )
    ratios = []
    for dev, v in ((1, 1000), (2, 500)):
        if (1000, dev, v) in runs and (1000, dev, 1) in runs:
            vm, one = runs[1000, dev, v]["run"], runs[1000, dev, 1]["run"]
            ratios.append(
                f"{dev} device(s): vmap {vm:.2f} s → one by one {one:.2f} s ({vm / one:.2f}x)"
            )
    text = "\n".join(
        [
            f"Machine: {machine()}",
            "",
            "Example 1 (5x5 grid, 20 s, Tsit5 rtol 1e-6 atol 1e-8, Γ event), x(0) ~ U([-2,2]²) "
            "(seed 0), save_dt = 0.05 s. first = compile + run; run = a second call (cached). "
            "devices = 2: `XLA_FLAGS=--xla_force_host_platform_device_count=2`, batch split by "
            "`shard_map`. one by one = `jax.lax.map` over each device's members (the default, "
            "`chunk=1`); vmap = one vmapped solve of them all (`chunk` >= members per device).",
            "",
            "| members | devices | members solved | first [s] | run [s] | per member [ms] | steps "
            "| ok | max rel. Θc error | peak RSS [MB] | saved series [MB] |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            "1000 members, run: " + "; ".join(ratios) + ".",
        ]
    )
    print(text)
    write_section("bench_batch", "## Batches (Monte Carlo over x(0))\n\n" + text)


if __name__ == "__main__":
    main()
