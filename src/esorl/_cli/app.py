"""Command-line interface: esorl run, check, reproduce, compare, sweep, loop, zoo.

Exit codes (one meaning each, :data:`EXIT_CODES`): 0 ok; 1 the run failed (its status says why:
diverged, left X, the solver stopped, no control authority, ...) or ``esorl check`` found a
check that FAILs; 2 bad input (a :class:`~esorl.ConfigError`: the file, an option, a path, a
checkpoint); 3 an internal error (a bug): one line on the console and the traceback in a log file
(:func:`internal_error_log`).
"""

from __future__ import annotations

import atexit
import datetime
import json
import logging
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer.core import TyperGroup

from esorl._base.errors import ConfigError
from esorl._cli import compare as cli_compare
from esorl._cli import export as cli_export
from esorl._cli import failures, inputs
from esorl._cli import loop as cli_loop
from esorl._cli import reproduce as cli_reproduce
from esorl._cli import sweep as cli_sweep
from esorl._cli import zoo as cli_zoo

#: The exit codes of every command.
EXIT_CODES = {
    0: "ok (esorl check: no check FAILs)",
    1: "the run failed: its status says why (diverged, left X, the solver stopped, the observer "
    "lost track, no control authority, A4 = 0, policy not stabilising); everything it computed is "
    "written all the same. "
    "esorl check: a check FAILs",
    2: "bad input: the experiment file, an option or a path (a configuration error, the message "
    "names the parameter, the value and what was expected; a file that is not UTF-8 names the "
    "byte); or the machine cannot serve it: an output that cannot be written (a full disk, a "
    "read-only folder, another esorl writing the same --out: an output error naming the path, "
    "nothing left that claims success) or an optional part that is not installed (its pip "
    "install line)",
    3: "internal error (a bug in esorl): one line here, the traceback in the log file it names",
}

_HELP = (
    "ESO-based reinforcement-learning disturbance-rejection control (esorl).\n\n"
    "Exit codes: 0 ok; 1 the run failed (diverged, left X, the solver stopped, no control "
    "authority, ...: the status says why; esorl check: a check FAILs); 2 bad input (the file, an "
    "option or a path: a configuration error naming it), an output that cannot be written (full "
    "disk, read-only folder, --out in use by another esorl) or an optional part not installed "
    "(the pip install line); 3 an internal error (a one-line "
    "message and the log file holding the traceback, in $ESORL_LOG_DIR or <temp dir>/esorl-logs)."
    ' Details in the README, section "Command line".'
)


def internal_error_log(err: BaseException, argv: list[str] | None = None) -> Path:
    """Write the traceback of an internal error to a log file and return its path.

    The folder is ``$ESORL_LOG_DIR`` if set, else ``<temp dir>/esorl-logs``; the file is named
    after the time and the process id, and holds the command line and the traceback.
    """
    folder = Path(os.environ.get("ESORL_LOG_DIR") or Path(tempfile.gettempdir()) / "esorl-logs")
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"esorl-{stamp}-{os.getpid()}.log"
        with path.open("a", encoding="utf-8") as fh:
            fh.write(f"esorl {' '.join(argv if argv is not None else sys.argv[1:])}\n")
            fh.write("".join(traceback.format_exception(err)))
    except OSError:  # no writable log folder: a file in the temp dir
        fd, name = tempfile.mkstemp(prefix="esorl-", suffix=".log")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write("".join(traceback.format_exception(err)))
        path = Path(name)
    return path


def _plain_help(cmd: Any, ctx: Any) -> None:
    """Make a command's help print every word and its flags show as flags (once per command).

    Typer renders help texts as Rich markup, which swallows bracketed words (``[sweep]``,
    ``esorl[mpc]``, ``[loop] sample_time``): the texts are escaped here. Typer also shows a type
    after a flag (``--no-cache <bool>``) as if it took a value: a flag's metavar is set empty.
    """
    if getattr(cmd, "_esorl_plain", False):
        return
    cmd._esorl_plain = True  # type: ignore[attr-defined]
    for attr in ("help", "short_help", "epilog"):
        text = getattr(cmd, attr, None)
        if isinstance(text, str):
            setattr(cmd, attr, escape(text))
    for param in cmd.get_params(ctx):  # the help option too
        text = getattr(param, "help", None)
        if isinstance(text, str):
            param.help = escape(text)  # type: ignore[attr-defined]
        if getattr(param, "is_flag", False) and getattr(param, "metavar", "") is None:
            param.metavar = ""  # (typer's options are not click.Option subclasses)


class _Commands(TyperGroup):
    """The command group: a :class:`~esorl.ConfigError` that a command lets through (an
    :class:`~esorl.OutputError`, a :class:`~esorl.MissingExtraError` too) and an ``OSError`` of
    the machine (:data:`esorl._cli.failures.MACHINE_ERRNOS`) exit 2 with one line; any other
    exception exits 3 with one line and a log file (:data:`EXIT_CODES`)."""

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is not None:
            _plain_help(cmd, ctx)
        return cmd

    def format_help(self, ctx: Any, formatter: Any) -> None:
        _plain_help(self, ctx)
        for name in self.list_commands(ctx):
            self.get_command(ctx, name)
        super().format_help(ctx, formatter)

    def invoke(self, ctx: typer.Context) -> Any:  # type: ignore[override]
        try:
            return super().invoke(ctx)  # type: ignore[arg-type]
        except (typer.Exit, typer.Abort, typer.TyperException, SystemExit):
            raise  # exit codes, and usage errors (exit 2) that typer reports itself
        except ConfigError as err:
            raise failures.stop(err, console) from None
        except Exception as err:  # an internal error: never a traceback on the console
            machine = failures.machine_error(err)  # no space, read-only, ...: not a bug
            if machine is not None:
                raise failures.stop(machine, console) from None
            log = internal_error_log(err)
            first = (str(err).splitlines() or [""])[0][:200]
            console.print(
                f"[bold red]internal error[/] ({type(err).__name__}: {escape(first)}); this is a "
                f"bug in esorl, the traceback is in {escape(str(log))}"
            )
            raise typer.Exit(3) from None
        finally:
            inputs.release_held()  # the command's output folders: another esorl may write them


app = typer.Typer(
    cls=_Commands,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help=_HELP,
)
console = Console()


@app.callback()
def _options(
    cache_dir: Path | None = typer.Option(
        None,
        "--cache-dir",
        help="Persistent compile cache (default $ESORL_CACHE_DIR or ~/.cache/esorl/jax).",
    ),
    no_cache: bool = typer.Option(
        False, "--no-cache", help="Compile afresh: no persistent compile cache."
    ),
) -> None:
    """Options of every command: the persistent compile cache (a later run loads the compiled
    solve from disk instead of compiling it)."""
    from esorl._base.runtime import enable_compile_cache

    if not no_cache:
        enable_compile_cache(cache_dir)


def _load(path: Path):
    from esorl._config.load import load_experiment

    try:
        return load_experiment(path)
    except ConfigError as err:
        raise failures.stop(err, console) from None


def _load_quietly(path: Path):
    from esorl._config.load import load_experiment

    inputs.read_file(path, "FILE")
    return load_experiment(path)


def _report(exp: Any, basis_scan: bool = False) -> list[Any]:
    """The lines of ``esorl check``: the hypotheses, the learning's diagnostics, then whether the
    basis fits V* (with ``basis_scan``, for each polynomial family too)."""
    from esorl._experiments.checks import check_experiment
    from esorl._experiments.diagnostics import learning_checks
    from esorl._experiments.fit import fit_checks

    return check_experiment(exp) + learning_checks(exp) + fit_checks(exp, basis_scan)


def _progress() -> Progress:
    return Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


@app.command()
def run(
    file: Path = typer.Argument(..., help="Experiment TOML file."),
    out: Path = typer.Option(Path("out"), "--out", "-o", help="Output directory."),
    t_final: float | None = typer.Option(None, help="Override [simulation] t_final (s)."),
    sample_time: float | None = typer.Option(
        None,
        help="Run the controller sampled at this period (s); overrides [loop] sample_time.",
    ),
    checkpoint_every: float | None = typer.Option(
        None, help="Checkpoint the sampled loop every T seconds (to OUT/checkpoint.npz)."
    ),
    resume: Path | None = typer.Option(None, help="Continue a sampled loop from a checkpoint."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the PNG figures."),
) -> None:
    """Simulate an experiment and write figures, series.npz and summary.json to OUT.

    Continuous time by default; a sampled-data loop (plant solved between samples, controller
    stepped every h) when a sample time is given here or in the [loop] table of the file.

    Exit code 0: status "ok"; 1: the run failed (diverged, the solver stopped, the state left X
    and did not come back, the observer lost track, the loop rings, no control authority, A4 = 0,
    the learned policy does not stabilise the nominal model), everything it computed written all
    the same;
    2: bad input (the configuration, an option, the output path: checked before the run); 3: an
    internal error.
    """
    from esorl._experiments.run import check_run, run_sampled
    from esorl._experiments.run import run as run_experiment

    t_start = time.perf_counter()
    try:
        t_final, sample_time, checkpoint_every = inputs.run_options(
            file, t_final, sample_time, checkpoint_every, resume
        )
    except ConfigError as err:
        raise failures.stop(err, console) from None
    with _progress() as prog:
        task = prog.add_task(f"loading {escape(str(file))}", total=None)
        exp = _load(file)
        try:
            h = sample_time if sample_time is not None else exp.loop.sample_time
            if h is None and (checkpoint_every is not None or resume is not None):
                raise ConfigError(
                    "--checkpoint-every/--resume: checkpoints are for the sampled loop; expected "
                    "--sample-time or [loop] sample_time"
                )
            check_run(
                exp, t_final=t_final, sample_time=h,
                names=("--t-final", "--sample-time" if sample_time is not None else "sample_time"),
            )  # fmt: skip
            inputs.out_dir(out)
            ck_path = out / "checkpoint.npz" if checkpoint_every else None
            inputs.write_file(ck_path, "--out")
            prog.update(task, description=f"compiling and simulating '{escape(exp.name)}'")
            if not no_figures:  # a helper process imports matplotlib while the run computes
                from esorl._loops.figure_helper import start

                start(exp.plant.n, exp.controller.learner.size)
            if h is None:
                result = run_experiment(exp, **({} if t_final is None else {"t_final": t_final}))
            else:
                result = run_sampled(
                    exp, t_final=t_final, sample_time=h, checkpoint_every=checkpoint_every,
                    checkpoint_path=ck_path, resume=resume,
                )  # fmt: skip
        except ConfigError as err:
            raise failures.stop(err, console) from None
        prog.update(task, description="writing results" + ("" if no_figures else " and figures"))
        result.meta["wall_total_s"] = time.perf_counter() - t_start
        result.save(out, source=exp.source, figures=not no_figures)  # summary.json last
        prog.update(task, description="done")
    _print_summary(result.summary, out)
    if not result.ok:
        raise typer.Exit(1)


def _print_summary(s: dict, out: Path) -> None:
    """The summary as a table: the status and its checks first (red when they fail), then the
    learned weights and the run's numbers; the warnings below it."""
    ok = s["status"] == "ok"
    n_warn = len(s.get("warnings") or [])
    colour = ("yellow" if n_warn else "green") if ok else "red"
    verdict = (
        (f"ok, {n_warn} warning{'s' if n_warn > 1 else ''}" if n_warn else "ok")
        if ok
        else ("failed (see status)")
    )
    t = Table(title=f"{escape(s['name'])}: [{colour}]{verdict}[/]", show_header=False)
    t.add_row("status", f"[{colour}]{escape(s['status'])}[/]")
    for key in ("converged", "weights_converged", "policy_stabilising", "v_positive_on_grid",
                "x_returned_to_set"):  # fmt: skip
        v = s.get(key)
        t.add_row(key, str(v) if v is not False else f"[red]{v}[/]")
    for key in (
        "x_left_set_at",
        "x_left_set_final_at",
        "policy_max_real_eig",
        "v_min_on_grid",
        "theta_c",
        "theta_ref",
        "theta_err_max",
        "t_converged_1pct",
        "x_final",
        "x_absmax_last_10pct",
        "a4_min",
        "bellman_rms_final",
        "gamma_freeze_t",
        "J",
        "n_steps",
        "wall_s",
    ):
        v = s.get(key)
        if isinstance(v, list):
            v = "[" + ", ".join("None" if a is None else f"{a:.6g}" for a in v) + "]"
        elif isinstance(v, float):
            v = f"{v:.6g}"
        t.add_row(key, str(v))
    warnings = s.get("warnings") or []
    t.add_row("warnings", str(len(warnings)) if warnings else "none")
    console.print(t)
    for w in warnings:
        console.print(f"[yellow]warning[/]: {escape(w)}")
    console.print(f"results written to [bold]{out}[/]")


@app.command()
def check(
    file: Path = typer.Argument(..., help="Experiment TOML file."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    basis_scan: bool = typer.Option(
        False,
        "--basis-scan",
        help="Also fit the polynomial families of degrees [2], [2, 4], [2, 4, 6].",
    ),
) -> None:
    """Report, before the run, whether the learning can work: A3 (eq. (29)), A4 (eq. (30)), the ESO
    bounds, the gain conditions of eq. (47), the initial policy's admissibility, the learning rates
    and (linear nominal model, quadratic basis) the other equilibria of the learning, and whether
    the basis fits V* (the HJB residual policy iteration reaches on validation points; with
    --basis-scan, for each polynomial family too).

    Exit code 0: no line FAILs (pass, warn and info lines only); 1: at least one FAILs (a
    hypothesis of Theorem 1 that can be checked is violated: the run cannot be trusted), with
    ``--json`` too; 2: the file is not valid; 3: an internal error. With ``--json`` stdout holds
    strict JSON whatever the outcome: the list of checks, or one object naming the file, the
    outcome, the exit code and the message (also on stderr).
    """
    if as_json:
        try:
            report = _report(_load_quietly(file), basis_scan)
            text = json.dumps([c.as_dict() for c in report], allow_nan=False, indent=2)
        except Exception as err:  # every outcome is JSON: the bad file, the machine, a bug
            raise failures.json_failure(file, err, internal_error_log) from None
        sys.stdout.write(text + "\n")
        if any(c.level == "fail" for c in report):
            raise typer.Exit(1)
        return
    exp = _load(file)
    report = _report(exp, basis_scan)
    failed = [c for c in report if c.level == "fail"]
    from esorl._cli.tables import SHOWN, check_report

    counts = {k: sum(c.level == k for c in report) for k in SHOWN}
    if failed:
        names = ", ".join(c.name for c in failed)
        console.print(
            f"[bold red]{escape(str(file))} loads, but {len(failed)} check"
            f"{'s' if len(failed) > 1 else ''} FAIL[/]: {escape(names)}"
        )
    else:
        console.print(f"[green]{escape(str(file))} is valid[/]")
    console.print(check_report(f"{exp.name}: checks before the run", report, console.width))
    console.print(
        ", ".join(f"{v} {k}" for k, v in counts.items())
        + " (warn: a sufficient condition or a diagnostic that does not hold; it does not predict"
        " a failure by itself)"
    )
    if failed:
        raise typer.Exit(1)


for _commands in (cli_reproduce, cli_sweep, cli_compare, cli_loop, cli_zoo, cli_export):
    _commands.register(app)  # each module of esorl._cli defines register(app)


#: The command's exit code, set by :func:`main` for :func:`_end_process` (empty: exit as usual).
_exit_code: list[int] = []


def _end_process() -> None:
    """Exit handler: end the process with the command's exit code, skipping the teardown.

    Tearing down JAX and XLA (the compiled executables, the compiler, their thread pools) takes
    0.5-0.8 s after a run, 10-15 % of a cold ``esorl run``; the command's output is complete by
    then. This handler is registered when this module is imported, and exit handlers run in the
    reverse order of registration, so it runs after those registered later: Ray's shutdown (Ray
    is imported by the command), the finalizers of temporary directories, a caller's own. It
    skips those registered before, when esorl was imported: JAX's and equinox's (they wait for
    pending effects, which ``jax.effects_barrier()`` here does, and tear the backends down),
    filelock's (the OS releases the locks), logging's (``logging.shutdown()`` here). It flushes
    the standard streams and ends the process with ``os._exit``. Inert unless :func:`main` set
    the code; ``ESORL_FAST_EXIT=0`` exits the usual way.
    """
    if not _exit_code:
        return
    jax = sys.modules.get("jax")
    if jax is not None:
        jax.effects_barrier()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or broken pipe: nothing left to write
            pass
    os._exit(_exit_code[-1])


atexit.register(_end_process)


def main() -> None:
    """The ``esorl`` command. Ends without the interpreter's teardown (see :func:`_end_process`).

    The console entry point: its ``SystemExit`` ends the process with the command's exit code,
    after the exit handlers registered since this module was imported.
    """
    try:
        try:
            app()
        except Exception as err:  # outside a command (parsing, the group): an internal error too
            log = internal_error_log(err)
            console.print(
                f"[bold red]internal error[/] ({type(err).__name__}); this is a bug in esorl, "
                f"the traceback is in {escape(str(log))}"
            )
            raise SystemExit(3) from None
    except SystemExit as stop:
        fast = os.environ.get("ESORL_FAST_EXIT", "1") != "0"
        if fast and (stop.code is None or isinstance(stop.code, int)):
            _exit_code[:] = [stop.code or 0]
        raise


if __name__ == "__main__":
    main()
