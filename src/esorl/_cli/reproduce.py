"""``esorl reproduce --out DIR``: every experiment of Section IV (paper, remedy, law pi)."""

from __future__ import annotations

from pathlib import Path

import typer

from esorl._base.errors import ConfigError
from esorl._cli import failures, inputs
from esorl._cli.tables import counted_progress


def register(app: typer.Typer) -> None:
    """Add the ``reproduce`` command to the esorl CLI."""

    @app.command()
    def reproduce(
        out: Path = typer.Option(Path("reproduction"), "--out", help="output directory"),
    ) -> None:
        """Run all experiments of the paper (the paper's settings, the remedy and law pi, side by
        side), write
        Figs 1, 3, 4, 6-14, report.md and report.json into OUT.

        Exit code 0: done; 2: OUT is not a writable directory (checked before the work); 3: an
        internal error (the traceback in the log file it names)."""
        from esorl._studies.reproduce import reproduce as run_all

        try:
            inputs.out_dir(out, "--out")  # before the work: a bad --out fails now
        except ConfigError as err:
            raise failures.stop(err) from None
        with counted_progress(label="reproducing Section IV") as prog:
            task = prog.add_task("runs", total=None)

            def progress(done: int, total: int) -> None:
                prog.update(task, completed=done, total=total)

            res = run_all(out, progress=progress)
        typer.echo(
            f"wrote {out}/report.md, report.json and {len(res['figures'])} figures "
            f"in {res['runtime_s']:.0f} s"
        )
