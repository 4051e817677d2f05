"""Cold start of one Example-1 run: where the seconds go, and what the runtime settings save.

Each row is a fresh Python process (``python benchmarks/bench_cold.py``, about 2 minutes):

* stages: import esorl, load the TOML (sympy + building the modules), trace (JAX tracing and
  lowering of the solve), compile (XLA, or loading it from the persistent cache), the first
  monitors call of :class:`esorl.SimulationResult` (trace + compile), the steady solve, writing
  the results;
* settings: XLA's defaults (``ESORL_XLA_TUNING=0``) against esorl's XLA CPU flags
  (:mod:`esorl._runtime`), each without a persistent compile cache, then with a warm cache;
* ``esorl run examples/example1.toml --no-figures`` end to end (wall clock of the command): no
  cache, an empty cache (first run ever: compiles and writes it), a warm cache.

Ratios are against the XLA-defaults row / the no-cache command, run in the same script.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOML = ROOT / "examples/example1.toml"


def child(cache: str) -> None:
    t_start = time.perf_counter()
    import esorl

    t_imp = time.perf_counter()
    if cache != "off":
        esorl.enable_compile_cache(cache)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from esorl import _simulate as S
    from esorl._experiment import load_experiment
    from esorl._result import _monitors_batch
    from esorl._runtime import runtime_errors_as_nan

    exp = load_experiment(TOML)
    t_load = time.perf_counter()
    opts, T = exp.options, exp.t_final
    loop = S.ClosedLoop(exp.plant, exp.controller)
    y0 = S.initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts = jnp.asarray(S.save_times(T, opts.save_dt))
    args = (loop, y0, ts, jnp.asarray(T), opts, S.step_budget(opts, T))
    with runtime_errors_as_nan():
        lowered = S._solve_jit.lower(*args)
        t_trace = time.perf_counter()
        compiled = lowered.compile()
    t_comp = time.perf_counter()
    raw = jax.block_until_ready(compiled(*args))
    t_run1 = time.perf_counter()
    jax.block_until_ready(_monitors_batch(loop, ts, raw.ys))
    t_mon = time.perf_counter()
    walls = []
    for _ in range(9):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t0)
    res = exp.run()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        res.save(d)
    t_write = time.perf_counter() - t0
    print(json.dumps(dict(
        xla_flags=os.environ.get("XLA_FLAGS", ""), imp=t_imp - t_start, load=t_load - t_imp,
        trace=t_trace - t_load, compile=t_comp - t_trace, run1=t_run1 - t_comp,
        monitors=t_mon - t_run1, steady=float(np.median(walls)), write=t_write,
        steps=int(raw.num_steps),
    )))  # fmt: skip


def run_child(cache: str, tuning: bool) -> dict:
    env = {**os.environ, "ESORL_XLA_TUNING": "1" if tuning else "0"}
    out = subprocess.run([sys.executable, __file__, cache], capture_output=True, text=True,
                         check=True, env=env)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def command(cache: str | None) -> float:
    env = {**os.environ, "ESORL_CACHE_DIR": cache or "off"}
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "esorl._cli", "run", str(TOML), "--out", d,
                        "--no-figures"], check=True, capture_output=True, env=env)  # fmt: skip
        return time.perf_counter() - t0


def main() -> None:
    sys.path.insert(0, str(HERE))
    from _report import machine, write_section

    rows, stages = [], {}
    with tempfile.TemporaryDirectory() as cache:
        default, tuned = ("XLA defaults, no cache", "off", False), ("esorl XLA flags, no cache",
                                                                      "off", True)  # fmt: skip
        plan = [default, tuned, default, tuned, ("esorl XLA flags, cache written", cache, True),
                ("esorl XLA flags, warm cache", cache, True),
                ("esorl XLA flags, warm cache", cache, True)]  # fmt: skip
        for name, c, tuning in plan:
            r = run_child(c, tuning)
            total = sum(r[k] for k in ("imp", "load", "trace", "compile", "run1", "monitors",
                                       "write"))  # fmt: skip
            stages.setdefault(name, []).append((total, r))
            print(name, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()},
                  flush=True)  # fmt: skip
            rows.append(
                f"| {name} | {r['imp']:.2f} | {r['load']:.2f} | {r['trace']:.2f} | "
                f"{r['compile']:.2f} | {r['monitors']:.2f} | {r['write']:.2f} | {total:.2f} | "
                f"{r['steady'] * 1e3:.1f} | {r['steps']} |"
            )
    base_total = min(t for t, _ in stages["XLA defaults, no cache"])
    base_steady = min(r["steady"] for _, r in stages["XLA defaults, no cache"])
    tuned_total = min(t for t, _ in stages["esorl XLA flags, no cache"])
    tuned_steady = min(r["steady"] for _, r in stages["esorl XLA flags, no cache"])
    warm_total = min(t for t, _ in stages["esorl XLA flags, warm cache"])

    cmd = {}
    with tempfile.TemporaryDirectory() as cache:
        cmd["no cache (`--no-cache`)"] = [command(None), command(None)]
        cmd["empty cache (first run ever)"] = [command(cache)]
        cmd["warm cache"] = [command(cache), command(cache), command(cache)]
    cmd_rows = [f"| {k} | {', '.join(f'{v:.2f}' for v in vs)} | {min(vs):.2f} |"
                for k, vs in cmd.items()]  # fmt: skip
    no_cache = min(cmd["no cache (`--no-cache`)"])
    warm = min(cmd["warm cache"])
    text = "\n".join([
        f"Machine: {machine()}",
        "",
        "Example 1 (5x5 grid, 20 s), one fresh process per row. import = `import esorl`; load = "
        "TOML + sympy + modules; trace = JAX tracing + lowering of the solve; compile = XLA (or "
        "loading from the persistent cache); monitors = first call of the jitted monitors; "
        "write = NPZ + JSON; total = their sum; steady = median of 9 solves after the compile.",
        "",
        "| settings | import [s] | load [s] | trace [s] | compile [s] | monitors [s] | "
        "write [s] | total [s] | steady [ms] | steps |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"esorl's XLA flags against XLA's defaults (best of 2 each): total {base_total:.2f} → "
        f"{tuned_total:.2f} s ({base_total / tuned_total:.2f}x), steady {base_steady * 1e3:.1f} → "
        f"{tuned_steady * 1e3:.1f} ms ({base_steady / tuned_steady:.2f}x); warm cache total "
        f"{warm_total:.2f} s ({base_total / warm_total:.2f}x).",
        "",
        "`esorl run examples/example1.toml --no-figures`, wall clock of the command (Python "
        "start-up, CLI, summary table included):",
        "",
        "| persistent compile cache | runs [s] | best [s] |",
        "|---|---|---|",
        *cmd_rows,
        "",
        f"Warm cache against no cache: {no_cache:.2f} → {warm:.2f} s ({no_cache / warm:.2f}x). "
        "Target (issue 4): under 5 s.",
    ])  # fmt: skip
    print(text)
    write_section("bench_cold", "## Cold start of `esorl run`\n\n" + text)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        child(sys.argv[1])
    else:
        main()
