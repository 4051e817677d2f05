"""Write one benchmark's printed table into its section of ``benchmarks/results.md``."""

from __future__ import annotations

import os
import platform
import re
import subprocess
import time
from pathlib import Path

RESULTS = Path(__file__).with_name("results.md")


def machine() -> str:
    """CPU model, core count, load average and library versions (the timings depend on them)."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import diffrax
    import jax
    import numpy

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"jax {jax.__version__}, "
        f"diffrax {diffrax.__version__}, numpy {numpy.__version__}; load average {load} "
        f"(other jobs shared the cores); {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def write_section(name: str, text: str) -> None:
    """Replace (or append) the section ``name`` of results.md."""
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    body = f"{start}\n{text.rstrip()}\n{end}"
    old = (
        RESULTS.read_text()
        if RESULTS.exists()
        else "# Benchmark results\n\nWritten by the scripts in `benchmarks/`.\n"
    )
    pat = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    new = pat.sub(lambda m: body, old) if pat.search(old) else old.rstrip() + "\n\n" + body + "\n"
    RESULTS.write_text(new)


def git_rev() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=RESULTS.parent).stdout.strip()  # fmt: skip
    except OSError:
        return "?"


def solve_args(exp) -> tuple:
    """The arguments ``esorl.simulate`` gives the compiled solve (``esorl._loops.simulate.
    _solve_jit``) for one run of ``exp``: loop, initial state, save times, horizon, options and
    step budget. The benchmarks that time the solve alone (``bench_scaling``, ``bench_points``)
    lower, compile and call it on these."""
    import jax.numpy as jnp

    from esorl._loops.simulate import ClosedLoop, initial_loop_state, save_times, step_budget

    opts, T = exp.options, exp.t_final
    loop = ClosedLoop(exp.plant, exp.controller)
    y0 = initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts = jnp.asarray(save_times(T, opts.save_dt))
    return (loop, y0, ts, jnp.asarray(T), opts, step_budget(opts, T))
