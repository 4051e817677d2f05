"""The figures of ``esorl run`` drawn by a helper process on the other core (issue 29 item 5;
``benchmarks/bench_figures.py`` measures it).

``esorl run`` starts the helper (:func:`start`) before the solve: a second Python process that
imports matplotlib, lays out a first text and makes the figures' axes and ticks
(:func:`esorl._loops.plots.frames`) while the run computes, without esorl's package (no JAX: a
placeholder package object points at this tree, so only the figure modules, NumPy and matplotlib
are imported). When the run's series are ready, :func:`begin` sends them (one JSON line and an
NPZ) and the helper draws and saves the PNG files with the same code as
:func:`esorl._loops.plots.run_figures`, each file all-or-nothing, while the parent writes its
other files; half of them in a forked copy of the helper on the core the waiting parent leaves
idle (:func:`save_on_two`), and the helper leaves at once when its answer is out. The parent
never imports matplotlib: its import (0.3-0.5 s of Python holding the GIL) no longer competes
with the run's tracing. The helper is started only where a core is free (:func:`core_free`;
``ESORL_FIGURE_HELPER=0`` or ``1`` decides instead): where every core is busy it would only add
its start to the work. Should the helper fail (not started, killed, an error, no answer within
:data:`TIMEOUT_S`), the parent draws the figures itself: the files are the same either way.
"""

from __future__ import annotations

import atexit
import io
import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

#: ``ESORL_FIGURE_HELPER=0``: never a helper (the figures drawn in the process); ``1``: a helper
#: even when no core is free; unset: a helper when a core is free.
ENV = "ESORL_FIGURE_HELPER"
#: Seconds the parent waits for the helper's answer before it draws the figures itself.
TIMEOUT_S = 120.0

#: The helper's start: a placeholder ``esorl`` package on this tree (argv[1]), then :func:`serve`.
BOOT = (
    "import sys, types\n"
    "pkg = types.ModuleType('esorl'); pkg.__path__ = [sys.argv[1]]; sys.modules['esorl'] = pkg\n"
    "from esorl._loops.figure_helper import serve\n"
    "serve()\n"
)

_HELPERS: list[subprocess.Popen[bytes]] = []


def spawn(*, only_if_idle: bool = True) -> subprocess.Popen[bytes] | None:
    """A new helper process, importing matplotlib and warming up until its job comes; None if
    it cannot start or, with ``only_if_idle``, when no core is free (:func:`core_free`).

    Needs nothing of esorl's package but this file (the ``esorl`` command loads it by path and
    calls this before it imports esorl and JAX: :func:`esorl_cli.main`), so the helper's start
    overlaps the command's own imports."""
    wanted = os.environ.get(ENV, "").strip()
    if wanted == "0" or (only_if_idle and wanted != "1" and not core_free()):
        return None
    here = str(Path(__file__).resolve().parent.parent)  # the esorl package folder of this tree
    try:
        proc = subprocess.Popen(
            [sys.executable, "-P", "-c", BOOT, here],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},  # one thread: it forks (save_on_two)
        )  # fmt: skip
    except OSError:
        return None
    atexit.register(_stop, proc)
    return proc


def start(n: int = 0, l: int = 0, *, only_if_idle: bool = True) -> subprocess.Popen[bytes] | None:
    """The helper process of this run (at most one per process): the one the ``esorl`` command
    started before it imported esorl (``esorl_cli.figure_helper``), else a new one
    (:func:`spawn`); None if there is none (the figures are then drawn in this process). With
    the run's number of states ``n`` and of weights ``l``, the helper makes the figures' axes
    and ticks before the data come (:func:`esorl._loops.plots.frames`)."""
    if _HELPERS:
        return _HELPERS[0]
    cli = sys.modules.get("esorl_cli")  # the command's entry point, when it is the caller
    proc = getattr(cli, "figure_helper", None)
    if proc is not None:
        cli.figure_helper = None  # type: ignore[union-attr]  # taken: one run, one helper
    else:
        proc = spawn(only_if_idle=only_if_idle)
    if proc is None:
        return None
    _HELPERS.append(proc)
    if n > 0 and l > 0 and proc.stdin is not None:
        try:
            proc.stdin.write(json.dumps({"frames": [int(n), int(l)]}).encode() + b"\n")
            proc.stdin.flush()
        except OSError:  # the helper died: begin() finds it so and draws here
            pass
    return proc


def core_free() -> bool:
    """Whether a core is free for the helper: the load average of the last minute below the
    cores this process may use. The command's own previous runs count in it (runs one after the
    other keep it at 1.1-1.7 on two cores), and the helper wins there: ``esorl run
    examples/example1.toml`` 2.28 s against 2.63 s without it (farm-bench, 8 pairs, load 1.1-1.5;
    the earlier rule, half a core below the cores, left it off in such runs). With one core kept
    busy by another process the two are even (2.78 against 2.88 s, pair ratio 1.03); on a machine
    whose cores are all busy (load 5.5 on two) the helper only adds its own start (about 0.6 s of
    CPU: Python, NumPy, matplotlib) to the work (11.3 against 9.4 s)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:  # no load average: assume a free core where there are two
        return cores > 1
    return load < cores


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """At exit: end a helper that was never given its job (the run stopped before its figures)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def begin(r: Any, directory: str | Path) -> Callable[[], list[str]]:
    """Start saving the figures of run ``r`` as ``<directory>/<name>.png`` and return the
    function that finishes it (returns the names): the helper draws them while the caller
    writes its other files, when one was started (:func:`start`); else, or should it fail, the
    finishing function draws them in this process."""
    from esorl._loops.plots import FIGURES, run_figures

    names = list(FIGURES)
    proc = _HELPERS.pop(0) if _HELPERS else None
    answer: list[bool] = []
    sender = None
    if proc is not None:  # the job is sent on a thread: the helper reads it after its warm-up
        job = _job(r, Path(directory), names)
        sender = threading.Thread(target=lambda: answer.append(_ask(proc, job, names)),
                                  name="esorl-figure-helper", daemon=True)  # fmt: skip
        sender.start()

    def finish() -> list[str]:
        if sender is not None:
            sender.join()
        if not (answer and answer[0]):
            run_figures(r, directory)
        return names

    return finish


def write_figures(r: Any, directory: str | Path) -> list[str]:
    """Save the figures of run ``r`` as ``<directory>/<name>.png`` (:func:`begin`, finished at
    once); returns the names."""
    return begin(r, directory)()


def _job(r: Any, directory: Path, names: list[str]) -> bytes:
    """The job of the helper: a JSON line (where, which figures, the run's fields the figures
    read), then the series as an NPZ."""
    meta = getattr(r, "meta", None) or {}
    run = {
        "name": r.name,
        "basis_names": list(r.basis_names),
        "theta_ref": None if r.theta_ref is None else [float(v) for v in r.theta_ref],
        "gamma_bound": float(r.gamma_bound),
        "meta": {k: meta[k] for k in ("sample_time",) if k in meta},
    }
    buf = io.BytesIO()
    np.savez(buf, **r.series)
    head = {"directory": str(directory.resolve()), "names": names, "run": run}
    return json.dumps(head).encode() + b"\n" + buf.getvalue()


def _ask(proc: subprocess.Popen[bytes], job: bytes, names: list[str]) -> bool:
    """Send the job to the helper and wait for it: True if it saved every figure."""
    try:
        out, _ = proc.communicate(job, timeout=TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        proc.kill()
        proc.communicate()
        return False
    try:
        answer = json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        return False
    return proc.returncode == 0 and answer.get("written") == names


def serve() -> None:
    """The helper's side: import matplotlib, lay out a first text; read from stdin the run's
    size, ``{"frames": [n, l]}``, if it comes first, and make the figures' frames for n states
    and l weights; then read one job, draw and save its figures (in the frames that fit), and
    print ``{"written": [...]}`` (or ``{"error": ...}``)."""
    from esorl._loops import drawing, plots

    drawing._warm()
    stdin = sys.stdin.buffer
    line = stdin.readline()
    ready: dict[str, Any] = {}
    first = json.loads(line) if line else {}
    if "frames" in first:
        n, l = first["frames"]
        ready = plots.frames(n, l) if n > 0 and l > 0 else {}
        line = stdin.readline()
    if not line:  # the parent went away (or drew nothing): nothing to do
        return
    head = json.loads(line)
    with np.load(io.BytesIO(stdin.read())) as data:
        series = {k: data[k] for k in data.files}
    run = head["run"]
    ref = run["theta_ref"]
    r = SimpleNamespace(
        series=series, name=run["name"], basis_names=tuple(run["basis_names"]),
        theta_ref=None if ref is None else np.asarray(ref, dtype=float),
        gamma_bound=run["gamma_bound"], meta=run["meta"],
    )  # fmt: skip
    try:
        figs = {}
        for name in head["names"]:
            frame = ready.get(name)
            fits = frame is not None and plots.fits(frame, name, r)
            figs[name] = plots.FIGURES[name](r, frame=frame if fits else None)
        save_on_two(figs, head["directory"])
    except Exception as err:  # the parent draws them itself and raises what it meets
        print(json.dumps({"error": f"{type(err).__name__}: {err}"}), flush=True)
        os._exit(1)
    print(json.dumps({"written": list(figs)}), flush=True)
    os._exit(0)  # the files are closed: no interpreter shutdown (matplotlib's ~0.1 s) to wait for


def halves(figs: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The figures' names in two groups of about equal drawing cost, the larger first: a
    figure's cost taken as 2 + its number of axes (Example 1's five PNGs: 90, 36, 55, 32 and
    50 ms for 6, 1, 3, 1 and 2 axes), given out largest first to the cheaper group."""
    cost = {name: 2 + len(fig.axes) for name, fig in figs.items()}
    groups: tuple[list[str], list[str]] = ([], [])
    sums = [0, 0]
    for name in sorted(cost, key=lambda k: -cost[k]):
        i = 0 if sums[0] <= sums[1] else 1
        groups[i].append(name)
        sums[i] += cost[name]
    return groups


def save_on_two(figs: dict[str, Any], directory: str | Path) -> None:
    """Save ``figs`` (:func:`esorl._loops.drawing.save_figures`), half of them in a forked copy
    of this process on the other core, which the waiting parent leaves idle (the PNGs' drawing
    is most of the figures' cost: Example 1's 0.31 s on one core, 0.16 s on two). The helper is
    single-threaded, so a fork is safe; used on Linux with two or more cores, else all are
    saved here. Should the copy fail, its figures are saved here (and raise what they meet)."""
    from esorl._loops import drawing

    first, second = halves(figs)
    if not second or not sys.platform.startswith("linux") or len(os.sched_getaffinity(0)) < 2:
        drawing.save_figures(figs, directory)
        return
    helper = os.getpid()
    pid = os.fork()
    if pid == 0:  # the copy: its half, then out without the parent's exit handlers
        code = 1
        try:
            _die_with(helper)
            drawing.save_figures({k: figs[k] for k in second}, directory)
            code = 0
        finally:
            os._exit(code)
    drawing.save_figures({k: figs[k] for k in first}, directory)
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        drawing.save_figures({k: figs[k] for k in second}, directory)


def _die_with(parent: int) -> None:
    """In the forked copy: be killed when the helper is (Linux's ``PR_SET_PDEATHSIG``), so that
    a helper stopped by the run (its time out, the run interrupted) writes nothing more."""
    import ctypes
    import signal

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the helper died before the call
        os._exit(1)
