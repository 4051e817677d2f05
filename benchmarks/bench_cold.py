"""Cold start of one Example-1 run: where the seconds go, and what the runtime settings save.

Each row is a fresh Python process (``python benchmarks/bench_cold.py``, about 2 minutes):

* stages: import esorl, load the TOML (sympy + building the modules), trace (JAX tracing and
  lowering of the solve), compile (XLA, or loading it from the persistent cache) together with the
  monitors of :class:`esorl.SimulationResult` (trace + compile), either one after the other or, as
  :func:`esorl.simulate` does, the monitors on this thread while XLA compiles the solve on another
  (:func:`esorl._base.runtime.compile_while`), the steady solve, writing the results;
* settings: XLA's defaults (``ESORL_XLA_TUNING=0``) against esorl's XLA CPU flags
  (:mod:`esorl._base.runtime`), each without a persistent compile cache, then with a warm cache;
* ``esorl run examples/example1.toml --no-figures`` end to end (wall clock of the command): no
  cache, an empty cache (first run ever: traces, compiles and writes both caches), the compile
  cache alone (``ESORL_EXPORT_CACHE=0``: traces, loads the executables), both caches warm (loads
  the traces of :mod:`esorl._base.export_cache` and the executables); and no cache with the
  interpreter's usual teardown (``ESORL_FAST_EXIT=0``) instead of ``os._exit``. Each group of
  three is interleaved (one of each in turn, each with its own cache directory).

Ratios are against the XLA-defaults row / the no-cache command, run in the same script.

``--split``: where the seconds of the command go (issue 15 item 5), each phase's wall clock and
CPU time measured inside the command's process (:func:`split_child` wraps the functions the
command calls; its numbers are the command's own), for the first run (empty caches) and warm runs
(both caches hold the solve), ``--repeats K`` of each (default 3). ``--against SRC`` runs another
copy of esorl's source (a folder holding the package ``esorl``, e.g. the last commit's:
``git archive HEAD | tar -x -C /tmp/old``, then ``--against /tmp/old/src``) interleaved with
this one, each with its own caches: the before/after of a change on a noisy machine. Each repeat
also runs :data:`FLOOR` (a 2-state pendulum through diffrax as esorl solves, without esorl, in a
fresh process): the first-run floor of any diffrax program on this machine.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOML = ROOT / "examples/example1.toml"


def child(cache: str, overlap: bool) -> None:
    t_start = time.perf_counter()
    import esorl

    t_imp = time.perf_counter()
    if cache != "off":
        esorl.enable_compile_cache(cache)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from esorl import load_experiment
    from esorl._base.runtime import compile_while
    from esorl._loops import simulate as S
    from esorl._loops.result import compile_monitors, monitor_series

    exp = load_experiment(TOML)
    t_load = time.perf_counter()
    opts, T = exp.options, exp.t_final
    loop = S.ClosedLoop(exp.plant, exp.controller)
    y0 = S.initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
    ts_np = S.save_times(T, opts.save_dt)
    ts = jnp.asarray(ts_np)
    args = (loop, y0, ts, jnp.asarray(T), opts, S.step_budget(opts, T))
    lowered = S._solve_cached.lower(*args)  # what esorl.simulate does (export cache if on)
    t_trace = time.perf_counter()
    if overlap:  # what esorl.simulate does
        compiled = compile_while(lowered, lambda: compile_monitors(loop, ts_np, y0))
        t_comp = t_mon = time.perf_counter()
    else:
        compiled = lowered.compile()
        t_comp = time.perf_counter()
        compile_monitors(loop, ts_np, y0)
        t_mon = time.perf_counter()
    raw = jax.block_until_ready(compiled(*args))
    jax.block_until_ready(monitor_series(loop, ts, raw.ys))
    t_run1 = time.perf_counter()
    walls = []
    for _ in range(9):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t0)
    res = esorl.run(exp)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        res.save(d)
    t_write = time.perf_counter() - t0
    print(json.dumps(dict(
        xla_flags=os.environ.get("XLA_FLAGS", ""), imp=t_imp - t_start, load=t_load - t_imp,
        trace=t_trace - t_load, compile=t_comp - t_trace, monitors=t_mon - t_comp,
        compile_and_monitors=t_mon - t_trace, run1=t_run1 - t_mon,
        steady=float(np.median(walls)), write=t_write, steps=int(raw.num_steps),
    )))  # fmt: skip


def run_child(cache: str, tuning: bool, overlap: bool = True, export: bool = True) -> dict:
    env = {**os.environ, "ESORL_XLA_TUNING": "1" if tuning else "0", "EQX_ON_ERROR": "nan",
           "ESORL_EXPORT_CACHE": "1" if export else "0"}  # fmt: skip
    out = subprocess.run([sys.executable, __file__, cache, "overlap" if overlap else "seq"],
                         capture_output=True, text=True, check=True, env=env)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def command(cache: str | None, fast_exit: bool = True, export: bool = True) -> float:
    env = {**os.environ, "ESORL_CACHE_DIR": cache or "off",
           "ESORL_FAST_EXIT": "1" if fast_exit else "0",
           "ESORL_EXPORT_CACHE": "1" if export else "0"}  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "esorl_cli", "run", str(TOML), "--out", d,
                        "--no-figures"], check=True, capture_output=True, env=env)  # fmt: skip
        return time.perf_counter() - t0


#: Packages whose import time ``imports`` reports on its own row (the rest: "other").
PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "sympy", "mpmath", "equinox", "diffrax",
            "optimistix", "lineax", "jaxtyping", "typer", "click", "rich", "pydantic",
            "pydantic_core", "esorl", "esorl_cli", "matplotlib", "pandas", "ray")  # fmt: skip


def imports(repeats: int = 3) -> dict[str, float]:
    """Self time of every module imported by ``import esorl._cli.app`` (what ``esorl run`` loads
    before it reads the TOML), summed by top-level package, best of ``repeats`` fresh processes
    (``python -X importtime``)."""
    best: dict[str, float] = {}
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-X", "importtime", "-c", "import esorl._cli.app"],
                             capture_output=True, text=True, check=True)  # fmt: skip
        tot: dict[str, float] = {}
        for line in out.stderr.splitlines():
            parts = line.split("|")
            if len(parts) != 3 or not parts[0].startswith("import time:"):
                continue
            try:
                self_us = int(parts[0].split(":")[1])
            except ValueError:
                continue
            top = parts[2].strip().split(".")[0]
            key = top if top in PACKAGES else "other"
            tot[key] = tot.get(key, 0.0) + self_us / 1e6
        tot["total"] = sum(tot.values())
        if not best or tot["total"] < best["total"]:
            best = tot
    return best


def import_rows(tot: dict[str, float]) -> list[str]:
    rows = sorted(((v, k) for k, v in tot.items() if k != "total"), reverse=True)
    return [f"| {k} | {v:.2f} | {100 * v / tot['total']:.0f} % |" for v, k in rows if v >= 0.01]


def command_lines(rows: list[str], summary: str, how: str = "") -> list[str]:
    """The command table of :func:`command_table` with its heading and summary, as lines."""
    return [
        "`esorl run examples/example1.toml --no-figures`, wall clock of the command "
        f"({how}Python start-up, CLI, summary table and the process's exit included):",
        "",
        "| persistent compile cache | runs [s] | best [s] | median [s] |",
        "|---|---|---|---|",
        *rows,
        "",
        summary,
    ]


def command_table(repeats: int = 3) -> tuple[list[str], str]:
    """The command's wall clock in each cache setting, interleaved: table rows and a summary."""
    cmd: dict[str, list[float]] = {}
    no_cache, slow_exit = "no cache (`--no-cache`)", "no cache, usual interpreter teardown"
    first_c, warm_c_name = (
        "empty cache, no export cache (`ESORL_EXPORT_CACHE=0`): first run",
        "warm compile cache, no export cache (`ESORL_EXPORT_CACHE=0`)",
    )
    first, warm_name = "empty cache (first run ever)", "warm cache (compile + export)"
    for k in range(repeats):  # interleaved: the VM's speed drifts; each pair has its own directory
        cmd.setdefault(no_cache, []).append(command(None))
        if k == 0:
            cmd.setdefault(slow_exit, []).append(command(None, fast_exit=False))
        with tempfile.TemporaryDirectory() as cache:
            cmd.setdefault(first_c, []).append(command(cache, export=False))
            cmd.setdefault(warm_c_name, []).append(command(cache, export=False))
        with tempfile.TemporaryDirectory() as cache:
            cmd.setdefault(first, []).append(command(cache))
            cmd.setdefault(warm_name, []).append(command(cache))
    cmd_rows = [f"| {k} | {', '.join(f'{v:.2f}' for v in vs)} | {min(vs):.2f} | "
                f"{sorted(vs)[len(vs) // 2]:.2f} |" for k, vs in cmd.items()]  # fmt: skip
    nc, warm, slow = min(cmd[no_cache]), min(cmd[warm_name]), min(cmd[slow_exit])
    warm_c, first_t, first_ct = min(cmd[warm_c_name]), min(cmd[first]), min(cmd[first_c])
    ratios = [c / w for c, w in zip(cmd[warm_c_name], cmd[warm_name], strict=True)]
    summary = "".join([
        f"Ending with `os._exit` after the command instead of the interpreter's teardown of JAX "
        f"and XLA: {slow:.2f} → {nc:.2f} s (one run each). Warm caches against no cache: "
        f"{nc:.2f} → {warm:.2f} s ({nc / warm:.2f}x, best of 3). The export cache "
        f"(:mod:`esorl._base.export_cache`: the traces kept too) against the compile cache "
        f"alone: warm {warm_c:.2f} → {warm:.2f} s (best of 3; per interleaved pair "
        f"{', '.join(f'{r:.2f}x' for r in ratios)}), first run {first_ct:.2f} → {first_t:.2f} s. "
        "Targets (issue 15 item 5): warm <= 2.5 s, first run <= 4 s.",
    ])  # fmt: skip
    return cmd_rows, summary


#: A 2-state pendulum through diffrax the way esorl solves (Tsit5, PID step control, saving at
#: 401 times and at t1, an event with a bisection root finder), with none of esorl: the floor of
#: any diffrax program's first run on this machine. Prints its phases as JSON.
FLOOR = r"""
import json, sys, time
t0 = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import diffrax as dfx
import optimistix as optx
t1 = time.perf_counter()
import sympy
t2 = time.perf_counter()
def f(t, y, args):
    return jnp.stack([y[1], -jnp.sin(y[0]) - 0.1 * y[1]])
ts = jnp.linspace(0.0, 20.0, 401)
def solve(y0):
    return dfx.diffeqsolve(
        dfx.ODETerm(f), dfx.Tsit5(), 0.0, 20.0, 1e-3, y0,
        saveat=dfx.SaveAt(subs=[dfx.SubSaveAt(ts=ts), dfx.SubSaveAt(t1=True)]),
        stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-10),
        event=dfx.Event(lambda t, y, args, **kw: 10.0 - jnp.max(jnp.abs(y)),
                        root_finder=optx.Bisection(rtol=1e-12, atol=1e-12)),
        max_steps=100000, throw=False,
    )
y0 = jnp.array([1.0, 0.0])
low = jax.jit(solve).lower(y0)
t3 = time.perf_counter()
c = low.compile()
t4 = time.perf_counter()
jax.block_until_ready(c(y0))
t5 = time.perf_counter()
print(json.dumps(dict(imp=t1 - t0, sympy=t2 - t1, lower=t3 - t2, compile=t4 - t3, run=t5 - t4)))
"""


def floor_run() -> dict[str, float]:
    """One fresh process of :data:`FLOOR` with esorl's XLA CPU flags in ``XLA_FLAGS`` (what the
    command's compile uses): its phases and its wall clock (interpreter start and exit included)."""
    sys.path.insert(0, str(ROOT / "src"))
    from esorl._base.runtime import tune_xla

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    tune_xla(env)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", FLOOR], capture_output=True, text=True,
                         check=True, env=env)  # fmt: skip
    got = json.loads(out.stdout.strip().splitlines()[-1])
    got["wall"] = time.perf_counter() - t0
    return got


def floor_lines(runs: list[dict[str, float]]) -> list[str]:
    """The table of :func:`floor_run`'s runs (ranges) and what it says about the first run."""

    def rng(key: str) -> str:
        vals = [r[key] for r in runs]
        return f"{min(vals):.2f}-{max(vals):.2f}"

    return [
        "The floor of any diffrax program's first run here: a 2-state pendulum solved as esorl "
        "solves (Tsit5, PID control, saving at 401 times and t1, an event with a bisection root "
        "finder), with esorl's XLA flags and without esorl, in a fresh process "
        f"(`FLOOR` in `benchmarks/bench_cold.py`, {len(runs)} runs interleaved with the ones "
        "above; sympy imported too, as parsing a TOML needs it):",
        "",
        "| phase | wall [s] |",
        "|---|---|",
        f"| import jax, diffrax, optimistix | {rng('imp')} |",
        f"| import sympy | {rng('sympy')} |",
        f"| trace and lower the solve | {rng('lower')} |",
        f"| compile | {rng('compile')} |",
        f"| run | {rng('run')} |",
        f"| **process (wall, start and exit included)** | **{rng('wall')}** |",
    ]


#: The phases of ``--split``: (label, the mark that ends it); each starts where the previous ends.
PHASES = (
    ("interpreter start", "start"),
    ("import the CLI (jax, equinox, typer, rich, esorl)", "import cli"),
    ("import esorl.run (loops; before: diffrax, sympy)", "import run"),
    ("CLI: options, cache settings, progress", "before load"),
    ("load the TOML (expressions, modules)", "load"),
    ("initial state, save times", "before lower"),
    ("lower the solve (export cache: read the trace)", "lower"),
    ("compile (executables from the cache) + monitors, checks", "compile"),
    ("solve", "solve"),
    ("series, monitors, status", "result"),
    ("write series.npz, summary.json", "save"),
    ("summary table", "print"),
    ("exit", "end"),
)


def split_child(out_json: str, argv: list[str]) -> None:
    """Run ``esorl`` with ``argv`` in this process, marking the time (wall, CPU) at which each
    phase of :data:`PHASES` ends; write the marks to ``out_json`` at exit (before the command's
    own ``os._exit``)."""
    t_wall0 = time.time()
    p0, c0 = time.perf_counter(), time.process_time()
    marks: dict[str, list[float]] = {}

    def mark(name: str) -> None:
        marks.setdefault(name, [time.perf_counter() - p0, time.process_time() - c0])

    os.environ.setdefault("EQX_ON_ERROR", "nan")
    import esorl._cli.app as app

    mark("import cli")
    import importlib

    import esorl._config.load as load
    import esorl._loops.simulate as sim

    importlib.import_module("esorl._experiments.run")  # what the command imports next

    mark("import run")

    def wrap(mod: Any, name: str, before: str | None, after: str) -> None:
        fn = getattr(mod, name)

        def wrapped(*a: Any, **k: Any) -> Any:
            if before:
                mark(before)
            try:
                return fn(*a, **k)
            finally:
                mark(after)

        setattr(mod, name, wrapped)

    wrap(load, "load_experiment", "before load", "load")
    wrap(sim, "compile_while", None, "compile")
    solve = sim._solve_cached

    class Lower:
        def lower(self, *a: Any) -> Any:
            mark("before lower")
            try:
                return solve.lower(*a)
            finally:
                mark("lower")

    sim._solve_cached = Lower()
    from_raw = sim.SimulationResult.from_raw.__func__  # type: ignore[attr-defined]

    def result(cls: Any, *a: Any, **k: Any) -> Any:
        mark("solve")
        try:
            return from_raw(cls, *a, **k)
        finally:
            mark("result")

    sim.SimulationResult.from_raw = classmethod(result)  # type: ignore[method-assign,assignment]
    wrap(sim.SimulationResult, "save", None, "save")
    wrap(app, "_print_summary", None, "print")

    def report() -> None:
        mark("end")
        Path(out_json).write_text(json.dumps({
            "t0": t_wall0, "marks": marks, "esorl": str(Path(app.__file__).parents[1]),
            "modules": sorted({m.split(".")[0] for m in sys.modules}),
        }))  # fmt: skip

    import atexit

    atexit.register(report)  # registered after the command's exit handler: runs before it
    sys.argv = ["esorl", *argv]
    app.main()


def split_run(src: str | None, cache: str) -> dict[str, Any]:
    """One ``esorl run examples/example1.toml --no-figures`` under :func:`split_child` (esorl from
    ``src``, else from this benchmark's tree): phase -> (wall, CPU) seconds, and the totals."""
    env = {**os.environ, "ESORL_CACHE_DIR": cache, "PYTHONPATH": src or str(ROOT / "src")}
    env.pop("ESORL_EXPORT_CACHE", None)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "marks.json"
        cmd = [sys.executable, __file__, "--split-child", str(out), "run", str(TOML), "--out",
               str(Path(d) / "out"), "--no-figures"]  # fmt: skip
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.time()
        subprocess.run(cmd, check=True, capture_output=True, env=env)
        wall = time.time() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        got = json.loads(out.read_text())
    marks = got["marks"]
    phases: dict[str, tuple[float, float]] = {"interpreter start": (got["t0"] - t0, float("nan"))}
    prev = (0.0, 0.0)
    for label, key in PHASES[1:-1]:
        now = marks.get(key, prev)
        phases[label] = (now[0] - prev[0], now[1] - prev[1])
        prev = now
    end = marks["end"]
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    phases["exit"] = (wall - (got["t0"] - t0) - end[0], float("nan"))
    return {"phases": phases, "wall": wall, "cpu": cpu, "esorl": got["esorl"],
            "sympy": "sympy" in got["modules"], "diffrax": "diffrax" in got["modules"]}  # fmt: skip


def split_table(repeats: int = 3, against: str | None = None) -> str:
    """``--split``: the phases of the first and the warm runs, this source (and ``against``)
    interleaved, as a Markdown table of ranges (wall; CPU in brackets), and the floor of
    :func:`floor_run` (one per repeat)."""
    trees = [("this tree", None)] + ([(f"`{against}`", against)] if against else [])
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    floors: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as base:
        for k in range(repeats):  # each repeat: a fresh cache per tree; first runs, then warm
            caches = [str(Path(base) / f"{k}-{i}") for i in range(len(trees))]
            for kind in ("first run", "warm"):
                for (name, src), cache in zip(trees, caches, strict=True):
                    runs.setdefault((name, kind), []).append(split_run(src, cache))
            floors.append(floor_run())
    cols = [(name, kind) for kind in ("warm", "first run") for name, _ in trees]

    def rng(vals: list[float]) -> str:
        vals = [v for v in vals if v == v]
        if not vals:
            return "—"
        lo, hi = min(vals), max(vals)
        return f"{lo:.2f}" if abs(hi - lo) < 0.005 else f"{lo:.2f}-{hi:.2f}"

    head = "| phase | " + " | ".join(f"{n}, {k} [s]" for n, k in cols) + " |"
    rows = [head, "|" + "---|" * (len(cols) + 1)]
    for label, _ in PHASES:
        cells = []
        for c in cols:
            w = [r["phases"][label][0] for r in runs[c]]
            u = [r["phases"][label][1] for r in runs[c]]
            cells.append(rng(w) + (f" ({rng(u)})" if any(v == v for v in u) else ""))
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    rows.append("| **command (wall; CPU of the process)** | " + " | ".join(
        f"**{rng([r['wall'] for r in runs[c]])}** ({rng([r['cpu'] for r in runs[c]])})"
        for c in cols) + " |")  # fmt: skip

    def used(c: tuple[str, str], package: str) -> str:
        return "yes" if any(r[package] for r in runs[c]) else "no"

    packages = " | ".join(f"{used(c, 'sympy')} / {used(c, 'diffrax')}" for c in cols)
    rows.append(f"| imports sympy / diffrax | {packages} |")
    return "\n".join([*rows, "", *floor_lines(floors)])


def main() -> None:
    sys.path.insert(0, str(HERE))
    from _report import machine, write_section

    if "--split" in sys.argv:  # the phases of the command, this tree (and --against SRC)
        argv = sys.argv
        repeats = int(argv[argv.index("--repeats") + 1]) if "--repeats" in argv else 3
        against = argv[argv.index("--against") + 1] if "--against" in argv else None
        table = split_table(repeats, against)
        text = "\n".join([
            f"Machine: {machine()}",
            "",
            "`esorl run examples/example1.toml --no-figures`, phase by phase (`python "
            "benchmarks/bench_cold.py --split"
            + (f" --against {against}`" if against else "`")
            + f", {repeats} of each, interleaved): range of the wall clock [s], in brackets the "
            "CPU time of the process over the phase; 'first run' with empty caches, 'warm' the "
            "next run with the same caches. Interpreter start and exit: wall clock only.",
            "",
            table,
        ])  # fmt: skip
        print(text)
        write_section("bench_cold_split", "## Phases of `esorl run` (issue 15 item 5)\n\n" + text)
        return

    if "--commands" in sys.argv:  # only the command's wall clock (interleaved, 3 of each)
        cmd_rows, cmd_summary = command_table()
        text = "\n".join([
            f"Machine: {machine()}",
            "",
            *command_lines(cmd_rows, cmd_summary, "`python benchmarks/bench_cold.py --commands`; "),
        ])  # fmt: skip
        print(text)
        write_section("bench_cold_commands", "## Start of `esorl run` (issue 15 item 5)\n\n" + text)
        return

    if "--imports" in sys.argv:  # only the import breakdown (seconds)
        tot = imports()
        print("\n".join(import_rows(tot)) + f"\ntotal {tot['total']:.2f} s")
        return

    rows, stages = [], {}
    default = ("XLA defaults, no cache", "off", False, True)
    tuned_seq = ("esorl XLA flags, no cache, monitors after the compile", "off", True, False)
    tuned = ("esorl XLA flags, no cache, monitors during the compile", "off", True, True)
    with tempfile.TemporaryDirectory() as cache:
        plan = [default, tuned_seq, tuned, default, tuned_seq, tuned,
                ("esorl XLA flags, cache written", cache, True, True, True),
                ("esorl XLA flags, warm compile cache only", cache, True, True, False),
                ("esorl XLA flags, warm cache", cache, True, True, True),
                ("esorl XLA flags, warm compile cache only", cache, True, True, False),
                ("esorl XLA flags, warm cache", cache, True, True, True)]  # fmt: skip
        for name, c, tuning, overlap, *export in plan:
            r = run_child(c, tuning, overlap, export=bool(export and export[0]))
            total = sum(r[k] for k in ("imp", "load", "trace", "compile_and_monitors", "run1",
                                       "write"))  # fmt: skip
            stages.setdefault(name, []).append((total, r))
            print(name, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()},
                  flush=True)  # fmt: skip
            split = (f"{r['compile']:.2f} + {r['monitors']:.2f}" if not overlap
                     else f"{r['compile_and_monitors']:.2f}")  # fmt: skip
            rows.append(
                f"| {name} | {r['imp']:.2f} | {r['load']:.2f} | {r['trace']:.2f} | {split} | "
                f"{r['write']:.2f} | {total:.2f} | {r['steady'] * 1e3:.1f} | {r['steps']} |"
            )

    def best(name: str, key: str | None = None) -> float:
        return min(t if key is None else r[key] for t, r in stages[name])

    base_total, tuned_total = best(default[0]), best(tuned[0])
    seq_total, warm_total = best(tuned_seq[0]), best("esorl XLA flags, warm cache")
    base_steady, tuned_steady = best(default[0], "steady"), best(tuned[0], "steady")
    seq_cm, par_cm = (
        best(tuned_seq[0], "compile_and_monitors"),
        best(tuned[0], "compile_and_monitors"),
    )

    cmd_rows, cmd_summary = command_table()
    text = "\n".join([
        f"Machine: {machine()}",
        "",
        "Example 1 (5x5 grid, 20 s), one fresh process per row. import = `import esorl`; load = "
        "TOML + sympy + modules; trace = JAX tracing + lowering of the solve; compile + monitors "
        "= XLA's compile of the solve (or loading it from the persistent cache) and the trace + "
        "compile of the result's monitors, one after the other (a + b) or the monitors on this "
        "thread while XLA compiles the solve on another (what `esorl.simulate` does); write = "
        "NPZ + JSON; total = their sum with the first solve; steady = median of 9 solves after "
        "the compile.",
        "",
        "| settings | import [s] | load [s] | trace [s] | compile + monitors [s] | write [s] | "
        "total [s] | steady [ms] | steps |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"esorl's XLA flags against XLA's defaults (best of 2 each): total {base_total:.2f} → "
        f"{tuned_total:.2f} s ({base_total / tuned_total:.2f}x), steady {base_steady * 1e3:.1f} → "
        f"{tuned_steady * 1e3:.1f} ms ({base_steady / tuned_steady:.2f}x). Monitors during the "
        f"compile instead of after it: compile + monitors {seq_cm:.2f} → {par_cm:.2f} s, total "
        f"{seq_total:.2f} → {tuned_total:.2f} s. Warm cache total {warm_total:.2f} s "
        f"({base_total / warm_total:.2f}x against XLA's defaults without a cache).",
        "",
        *command_lines(cmd_rows, cmd_summary),
    ])  # fmt: skip
    tot = imports()
    text += "\n".join([
        "",
        "",
        f"Where `import esorl._cli.app` (what the command imports before it reads the TOML) spends "
        f"its {tot['total']:.2f} s (`python -X importtime`, self time of each module summed by "
        "package, best of 3 fresh processes; `python benchmarks/bench_cold.py --imports`):",
        "",
        "| package | import [s] | share |",
        "|---|---|---|",
        *import_rows(tot),
    ])  # fmt: skip
    print(text)
    write_section("bench_cold", "## Cold start of `esorl run`\n\n" + text)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--split-child":
        split_child(sys.argv[2], sys.argv[3:])
    elif len(sys.argv) > 1 and not sys.argv[1].startswith("--"):
        child(sys.argv[1], overlap=sys.argv[2] == "overlap")
    else:
        main()
