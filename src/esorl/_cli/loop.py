"""``esorl loop``: run an experiment as a sampled-data loop, with checkpoints and resume."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from esorl._base.errors import ConfigError
from esorl._cli import failures, inputs

console = Console()


def run_loop(
    file: Path,
    out: Path,
    *,
    sample_time: float | None = None,
    t_final: float | None = None,
    checkpoint_every: float | None = None,
    checkpoint: Path | None = None,
    resume: Path | None = None,
    figures: bool = True,
):
    """Load ``file``, run :func:`esorl.run_sampled`, write the result to ``out``.

    With ``checkpoint_every`` the loop state is checkpointed to ``checkpoint`` (default
    ``out/checkpoint.npz``); ``resume`` continues from such a file bit-for-bit. Every option and
    path is checked before the run (:mod:`esorl._cli.inputs`): a bad one raises
    :class:`~esorl.ConfigError` before any work.
    """
    from esorl._config.load import load_experiment
    from esorl._experiments.run import check_run, run_sampled

    t_start = time.perf_counter()
    t_final, sample_time, checkpoint_every = inputs.run_options(
        file, t_final, sample_time, checkpoint_every, resume
    )
    inputs.write_file(checkpoint, "--checkpoint")
    exp = load_experiment(file)
    h = sample_time if sample_time is not None else exp.loop.sample_time
    if h is None:
        raise ConfigError("--sample-time: missing; expected a sample time (s) here or in [loop]")
    check_run(
        exp, t_final=t_final, sample_time=h,
        names=("--t-final", "--sample-time" if sample_time is not None else "sample_time"),
    )  # fmt: skip
    inputs.out_dir(out)
    ck_path = checkpoint or (out / "checkpoint.npz" if checkpoint_every is not None else None)
    inputs.write_file(ck_path, "--checkpoint")
    result = run_sampled(
        exp,
        t_final=t_final,
        sample_time=sample_time,
        checkpoint_every=checkpoint_every,
        checkpoint_path=ck_path,
        resume=resume,
    )
    result.meta["wall_total_s"] = time.perf_counter() - t_start
    result.save(out, source=exp.source, figures=figures)  # all-or-nothing, summary.json last
    return result


def register(app: typer.Typer) -> None:
    @app.command()
    def loop(
        file: Path = typer.Argument(..., help="Experiment TOML file."),
        out: Path = typer.Option(Path("out"), "--out", "-o", help="Output directory."),
        sample_time: float | None = typer.Option(
            None, "--sample-time", help="Sample time h (s); overrides [loop] sample_time."
        ),
        t_final: float | None = typer.Option(None, help="Override [simulation] t_final (s)."),
        checkpoint_every: float | None = typer.Option(
            None, "--checkpoint-every", help="Write a checkpoint every T seconds of loop time."
        ),
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Checkpoint file (default OUT/checkpoint.npz)."
        ),
        resume: Path | None = typer.Option(None, "--resume", help="Continue from a checkpoint."),
        no_figures: bool = typer.Option(False, "--no-figures", help="Skip the PNG figures."),
    ) -> None:
        """Run FILE as a sampled-data loop (controller at h, plant continuous) and write OUT.

        Exit code 0: status "ok"; 1: the run failed (its status says why), everything written;
        2: bad input (the file, an option, a path, a checkpoint), checked before the run; 3: an
        internal error (the traceback in the log file it names)."""
        try:
            with Progress(SpinnerColumn(), TextColumn("{task.description}"),
                          TimeElapsedColumn(), console=console) as prog:  # fmt: skip
                prog.add_task(f"sampled loop of {escape(str(file))}", total=None)
                result = run_loop(
                    file,
                    out,
                    sample_time=sample_time,
                    t_final=t_final,
                    checkpoint_every=checkpoint_every,
                    checkpoint=checkpoint,
                    resume=resume,
                    figures=not no_figures,
                )
        except ConfigError as err:  # includes CheckpointError
            raise failures.stop(err, console) from None
        s = result.summary
        console.print(
            f"{escape(s['name'])}: {escape(s['status'])}; h = {s.get('sample_time')} s; "
            f"Θc = {[round(v, 6) for v in s['theta_c']]}; "
            f"max|x| last 10% = {[round(v, 6) for v in s['x_absmax_last_10pct']]}; "
            f"converged = {s['converged']}; policy stabilising = {s['policy_stabilising']}; "
            f"left X at = {s['x_left_set_at']}"
        )
        for w in s["warnings"]:
            console.print(f"[yellow]warning[/]: {escape(w)}")
        console.print(f"results written to [bold]{out}[/]")
        if not result.ok:  # 1: the run failed (its status says why), all it computed written
            raise typer.Exit(1)
