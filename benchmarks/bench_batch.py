"""Batched Example 1, x(0) ~ U([-2, 2]²): one by one vs vmapped, 1 or 2 devices, memory.

Run ``python benchmarks/bench_batch.py`` (a few minutes: one fresh process per configuration, so
that the peak memory is per configuration). Target of issue 4: 1000 members in under 15 s with
every member's Θc within 0.5 % of Θ* = [1.5, 2, 1]. Writes its table to ``benchmarks/results.md``.

Large studies (issue 15): ``python benchmarks/bench_batch.py --members 10000`` runs the members
summary-only (:func:`esorl._studies.batch.simulate_summary`: no saved series kept, the table
streamed to Parquet block by block) in a fresh process on 2 host devices, and prints the wall
time, the peak RSS, and the arithmetic floor: XLA's flop count of one right-hand side (cost
analysis) × 6 evaluations per Tsit5 step × the members' steps / the flop rate measured in the same
process on all the devices at once (three rates: independent FMAs on a 2048-vector, the machine's
peak vector rate; on a 32-vector, the size of this loop's arrays; one dependent scalar FMA
chain). ``--full 1000`` adds the full-series batch + its table on that many members for
comparison; ``--ray`` adds the same study as ``esorl sweep --backend ray`` on a 2-node cluster
started here (``ray start``, one CPU each), against the local backend, in the same script.
It also prints the process's CPU time over the study and the CPU time of building the rows
(status, columns: :func:`esorl._studies.batch._summary_rows`, on its worker thread while the next
block solves), so the solve's share shows on a shared machine too. The compile is done first on
one block of the size the study's blocks have (:func:`esorl._studies.batch.summary_block_size`).
Target: 10 000 members in <= 15 s and within 2x of the floor.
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


LARGE = r"""
import json, os, resource, sys, tempfile, time
import numpy as np
import jax, jax.numpy as jnp
import esorl
from esorl import load_experiment
from esorl._studies import batch as batch_mod
from esorl._studies.batch import (memory_estimate, simulate_batch, simulate_summary,
                                  summary_block_size)
from esorl._loops.simulate import ClosedLoop, initial_loop_state
B, devices, block, full = (int(a) for a in sys.argv[1:5])
exp = load_experiment(sys.argv[5])
n_dev = len(jax.devices())


def rss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rate(kind, iters=200_000):
    # flop rate of all the devices at once: one loop per device (shard_map), timed compiled
    from jax.sharding import Mesh, PartitionSpec as P
    # peak: independent FMAs on a 2048-vector (the loop's overhead amortised: the machine's
    # vector FMA rate); vector: a 32-vector (as small as this loop's arrays); scalar: one chain
    w = {"peak": 2048, "vector": 32, "scalar": 1}[kind]
    iters = iters // 32 if kind == "peak" else iters
    def body(i, y):
        return y * 0.999999 + 1e-7
    def per_dev(y):
        return jax.lax.fori_loop(0, iters, body, y)
    mesh = Mesh(np.asarray(jax.devices()[:devices]), ("d",))
    f = jax.jit(jax.shard_map(per_dev, mesh=mesh, in_specs=P("d"), out_specs=P("d")))
    y = jnp.ones((devices, w)) if w > 1 else jnp.ones((devices,))
    jax.block_until_ready(f(y))
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(f(y))
        best = min(best, time.perf_counter() - t0)
    return 2.0 * w * devices * iters / best


def rhs_flops():
    loop = ClosedLoop(exp.plant, exp.controller).with_grid_cache()
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ca = jax.jit(lambda y: loop.derivative(0.1, y, True)).lower(y0).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return float(ca.get("flops", float("nan")))


x0 = np.random.default_rng(0).uniform(-2.0, 2.0, size=(B, 2))
out = {"B": B, "devices": devices, "block": block, "n_jax_devices": n_dev}
r_pk0, r_vec0, r_sc0 = rate("peak"), rate("vector"), rate("scalar")
fl = rhs_flops()
# the compile, on one block of the size the study's blocks will have (summary_block_size)
size = summary_block_size(B, block, max(1, min(devices, block, B)))
t0 = time.perf_counter()
simulate_summary(exp, {"initial.x": x0[:size]}, devices=devices, block=size)
out["compile_s"] = time.perf_counter() - t0
out["rss_after_compile_mb"] = rss()
# the rows' own CPU time (status, columns; on the worker thread, beside the next block's solve)
rows_cpu = [0.0]
_rows = batch_mod._summary_rows
def timed_rows(*a, **k):
    c0 = time.thread_time()
    try:
        return _rows(*a, **k)
    finally:
        rows_cpu[0] += time.thread_time() - c0
batch_mod._summary_rows = timed_rows
with tempfile.TemporaryDirectory() as d:
    c0 = os.times()
    s = simulate_summary(exp, {"initial.x": x0}, devices=devices, block=block,
                         parquet=os.path.join(d, "members.parquet"))
    c1 = os.times()
    out["parquet_mb"] = os.path.getsize(os.path.join(d, "members.parquet")) / 2**20
batch_mod._summary_rows = _rows
out["wall_s"] = s.wall_s
out["cpu_s"] = (c1.user - c0.user) + (c1.system - c0.system)
out["rows_cpu_s"] = rows_cpu[0]
out["blocks"] = s.blocks
out["block_size"] = size
out["load"] = os.getloadavg()
out["rss_mb"] = rss()
r_pk1, r_vec1, r_sc1 = rate("peak"), rate("vector"), rate("scalar")
tab = s.table()
steps = int(tab["n_steps"].sum())
out.update(steps=steps, steps_min=int(tab["n_steps"].min()), steps_max=int(tab["n_steps"].max()),
           ok=int((tab["status"] == "ok").sum()), converged=int(tab["converged"].sum()),
           rel_max=float(tab["theta_err_rel"].max()), flops_rhs=fl,
           rate_peak=(r_pk0 + r_pk1) / 2, rate_vector=(r_vec0 + r_vec1) / 2,
           rate_scalar=(r_sc0 + r_sc1) / 2,
           series_mb_full=memory_estimate(exp, B, exp.options.save_dt) / 2**20)
flops = fl * 6 * steps
out["floor_peak_s"] = flops / out["rate_peak"]
out["floor_vector_s"] = flops / out["rate_vector"]
out["floor_scalar_s"] = flops / out["rate_scalar"]
if full:
    xf = x0[:full]
    simulate_batch(exp, {"initial.x": xf}, devices=devices)
    t0 = time.perf_counter()
    b = simulate_batch(exp, {"initial.x": xf}, devices=devices)
    t1 = time.perf_counter(); b.table(); t2 = time.perf_counter()
    simulate_summary(exp, {"initial.x": xf}, devices=devices, block=block)  # (compiled above)
    t3 = time.perf_counter()
    s2 = simulate_summary(exp, {"initial.x": xf}, devices=devices, block=block)
    out.update(full_B=full, full_solve_s=t1 - t0, full_table_s=t2 - t1,
               summary_same_s=s2.wall_s)
print(json.dumps(out))
"""


def large(B: int, devices: int, block: int, full: int) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    res = subprocess.run(
        [sys.executable, "-c", LARGE, str(B), str(devices), str(block), str(full),
         str(ROOT / "examples/example1.toml")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    if res.returncode:
        sys.exit(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def ray_compare(B: int, devices: int) -> dict:
    """The same Monte Carlo as ``esorl sweep``: local backend (``devices`` host devices) and Ray
    (a 2-node cluster on this machine, one CPU and one device per node), one after the other."""
    import signal
    import socket
    import tempfile
    import time

    import ray

    import esorl  # noqa: F401
    from esorl import SweepSpec, load_experiment, run_sweep
    from esorl._base.options import Dist

    exp = load_experiment(ROOT / "examples/example1.toml")
    spec = SweepSpec(vary={"initial.x": Dist("uniform", -2.0, 2.0)}, samples=B).checked()
    t0 = time.perf_counter()
    run_sweep(exp.config, spec, plots=False)
    local_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_sweep(exp.config, spec, plots=False)  # compiled now, as the Ray workers' second sweep
    local = time.perf_counter() - t0
    tmp = tempfile.mkdtemp(prefix="/tmp/esb")
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    ip = ray.util.get_node_ip_address()
    exe = str(Path(sys.executable).with_name("ray"))
    env = {**os.environ, "EQX_ON_ERROR": "nan", "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("XLA_FLAGS", None)
    procs = [subprocess.Popen([exe, "start", "--head", f"--port={port}", "--num-cpus=1", "--block",
                               "--include-dashboard=false", f"--temp-dir={tmp}"], env=env,
                              start_new_session=True, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]  # fmt: skip
    try:
        for _ in range(180):
            try:
                socket.create_connection((ip, port), timeout=1).close()
                break
            except OSError:
                time.sleep(1)
        node2 = [exe, "start", f"--address={ip}:{port}", "--num-cpus=1", "--block"]
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        procs.append(subprocess.Popen(node2, env=env, start_new_session=True, **quiet))
        ray.init(address=f"{ip}:{port}", include_dashboard=False, log_to_driver=False)
        while sum(n["Alive"] for n in ray.nodes()) < 2:
            time.sleep(1)
        spec.backend = "ray"
        t0 = time.perf_counter()
        tab = run_sweep(exp.config, spec, plots=False)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(exp.config, spec, plots=False)  # the workers hold the compiled solve now
        second = time.perf_counter() - t0
        nodes = int(tab["node"].nunique())
    finally:
        ray.shutdown()
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=30)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
    return {
        "B": B,
        "local_first_s": local_first,
        "local_s": local,
        "ray_first_s": first,
        "ray_s": second,
        "nodes": nodes,
    }


def main_large(argv: list[str]) -> None:
    import argparse

    from _report import machine, write_section

    ap = argparse.ArgumentParser(description="summary-only Monte Carlo of Example 1")
    ap.add_argument("--members", type=int, default=10000)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--full", type=int, default=0, help="also the full-series batch of N members")
    ap.add_argument("--ray", type=int, default=0, help="also Ray vs local on N members")
    ap.add_argument("--no-write", action="store_true", help="do not touch results.md")
    a = ap.parse_args(argv)
    # the local backend of --ray runs in this process: its devices, before jax is imported
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={a.devices}")
    lines = [f"Machine: {machine()}", ""]
    if a.members > 0:  # --members 0: only the Ray comparison
        lines += large_lines(a)
    if a.ray:
        rr = ray_compare(a.ray, a.devices)
        print(json.dumps(rr), flush=True)
        lines.append(
            f"- `esorl sweep` over {rr['B']} members: local backend ({a.devices} devices) "
            f"{rr['local_first_s']:.2f} s first (compile included), {rr['local_s']:.2f} s again; "
            f"Ray, 2 nodes × 1 CPU on this machine ({rr['nodes']} nodes ran chunks): "
            f"{rr['ray_first_s']:.2f} s first (workers start and compile), {rr['ray_s']:.2f} s "
            f"again → local/Ray {rr['local_first_s'] / rr['ray_first_s']:.2f}x first, "
            f"{rr['local_s'] / rr['ray_s']:.2f}x again."
        )
    text = "\n".join(lines)
    print(text)
    if not a.no_write:
        write_section("bench_batch_large", "## 10⁴-member studies (summary only)\n\n" + text)


def large_lines(a) -> list[str]:
    r = large(a.members, a.devices, a.block, a.full)
    print(json.dumps(r), flush=True)
    lines = [
        f"Example 1 (5x5 grid, 20 s, Tsit5 rtol 1e-6 atol 1e-8, Γ event), {r['B']} members, x(0) ~ "
        f"U([-2,2]²) (seed 0), {r['devices']} host devices, summary only "
        f"(`simulate_summary`, blocks of at most {r['block']}: {r['blocks']} of {r['block_size']}, "
        "table streamed to Parquet), fresh process:",
        "",
        f"- wall {r['wall_s']:.2f} s ({r['wall_s'] / r['B'] * 1e3:.2f} ms per member; the compile, "
        f"{r['compile_s']:.1f} s, done before on one block); {r['ok']}/{r['B']} ok, "
        f"{r['converged']} converged, max rel. Θc error {100 * r['rel_max']:.3f} %; steps "
        f"{r['steps_min']}-{r['steps_max']}, {r['steps']} in all;",
        f"- CPU {r['cpu_s']:.2f} s ({r['cpu_s'] / r['wall_s']:.2f} cores busy on average; load "
        f"average at the end {r['load'][0]:.1f}): {r['blocks']} blocks; the rows (status, columns) "
        f"{r['rows_cpu_s']:.2f} s of their thread's CPU ({r['rows_cpu_s'] / r['B'] * 1e3:.3f} ms "
        f"per member, beside the next block's solve), the rest "
        f"{r['cpu_s'] - r['rows_cpu_s']:.2f} s "
        f"({(r['cpu_s'] - r['rows_cpu_s']) / r['steps'] * 1e6:.2f} µs of CPU per step) the solve, "
        f"the Parquet file and the dispatch;",
        f"- arithmetic floor: {r['flops_rhs']:.0f} flops per RHS (XLA) × 6 × {r['steps']} steps = "
        f"{r['flops_rhs'] * 6 * r['steps'] / 1e9:.1f} Gflop; at the machine's peak vector FMA "
        f"rate {r['rate_peak'] / 1e9:.2f} Gflop/s (2048-vectors) {r['floor_peak_s']:.2f} s → "
        f"wall/floor {r['wall_s'] / r['floor_peak_s']:.2f}; at the measured 32-vector rate "
        f"{r['rate_vector'] / 1e9:.2f} Gflop/s ({r['devices']} devices together) "
        f"{r['floor_vector_s']:.2f} s → wall/floor {r['wall_s'] / r['floor_vector_s']:.2f}; at "
        f"the scalar-chain rate {r['rate_scalar'] / 1e9:.2f} Gflop/s {r['floor_scalar_s']:.2f} s → "
        f"wall/floor {r['wall_s'] / r['floor_scalar_s']:.2f};",
        f"- peak RSS {r['rss_mb']:.0f} MB ({r['rss_after_compile_mb']:.0f} MB after the compile; "
        f"the full series of these members would take {r['series_mb_full']:.0f} MB); Parquet "
        f"{r['parquet_mb']:.1f} MB.",
    ]
    if a.full:
        lines.append(
            f"- {r['full_B']} members with full series (`simulate_batch` + `.table()`): solve "
            f"{r['full_solve_s']:.2f} s + table {r['full_table_s']:.2f} s; summary only "
            f"{r['summary_same_s']:.2f} s "
            f"({(r['full_solve_s'] + r['full_table_s']) / r['summary_same_s']:.2f}x)."
        )
    return lines


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1].startswith("--"):
        return main_large(sys.argv[1:])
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
