"""``esorl zoo --out DIR``: every zoo plant with every learning law, one table (issue 12)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from esorl._base.errors import ConfigError
from esorl._cli import failures, inputs
from esorl._cli.tables import counted_progress

console = Console()


def register(app: typer.Typer) -> None:
    """Add the ``zoo`` command to the esorl CLI."""

    @app.command()
    def zoo(
        files: list[Path] | None = typer.Argument(
            None,
            help="Plant TOML files or directories (default: examples/zoo, "
            "examples/example1_basis7.toml and examples/example2.toml under the current "
            "directory).",
        ),
        out: Path = typer.Option(Path("zoo"), "--out", "-o", help="Output directory."),
        laws: str = typer.Option(
            "paper,pi",
            "--laws",
            help="Comma-separated learning laws (values of the TOML key learning.law).",
        ),
        t_final: float | None = typer.Option(
            None, "--t-final", help="Override every plant's t_final (s)."
        ),
        only: str | None = typer.Option(
            None, "--only", help="Comma-separated substrings: run only the plants they match."
        ),
        strict: bool = typer.Option(
            False, "--strict", help="Exit 1 unless every row of a law other than 'paper' converged."
        ),
    ) -> None:
        """Run every plant with every learning law (from the file's theta0; the paper's law
        also from theta0 = "lqr") and write zoo.md, zoo.csv and zoo.json to OUT: converged
        within 1 % of max|Θ*|, time to 1 %, when x left X, status, wall time."""
        from esorl._studies.zoo import default_files, run_zoo

        law_list = [s.strip() for s in laws.split(",") if s.strip()]
        subs = [s.strip() for s in only.split(",") if s.strip()] if only else None
        try:
            t_final = inputs.number("simulation.t_final", t_final, "--t-final")
            inputs.out_dir(out)  # before the runs: a bad --out fails now, not after them
            paths = list(files) if files else default_files(Path.cwd())

            with counted_progress(console) as prog:
                task = prog.add_task("zoo", total=None)

                def start(total: int) -> None:
                    prog.update(task, total=total)

                def progress(row: dict) -> None:
                    ok = "[green]yes[/]" if row["converged"] else "[red]no[/]"
                    prog.console.print(
                        f"{escape(row['plant'])} · {row['law']} · {escape(row['start'])}: "
                        f"converged {ok}, {escape(str(row['status']))[:100]} "
                        f"({row['wall_s']:.1f} s)"
                    )
                    prog.advance(task)

                table = run_zoo(paths, laws=law_list, t_final=t_final, only=subs,
                                on_row=progress, on_start=start)  # fmt: skip
        except ConfigError as err:
            raise failures.stop(err, console) from None
        table.save(out)
        t = Table(title=f"plant zoo ({len(table.rows)} runs, {table.meta['wall_s']:.0f} s)")
        for c in ("plant", "n", "p", "law", "start", "converged", "t 1 %", "x left X", "status"):
            t.add_column(c)
        for r in table.rows:
            rel = r["err_rel"]
            conv = ("yes" if r["converged"] else "[red]no[/]") + (
                f" ({rel:.1e})" if isinstance(rel, float) else ""
            )
            t.add_row(
                escape(r["plant"]),
                str(r["n"]),
                str(r["p"]),
                r["law"],
                escape(r["start"]),
                conv,
                "never" if r["t_1pct"] is None else f"{r['t_1pct']:.2f}",
                "—" if r["x_left_X"] is None else f"{r['x_left_X']:.2f}",
                escape(str(r["status"]))[:60],
            )
        Console(width=max(console.width, 160)).print(t)
        console.print(f"results written to [bold]{escape(str(out))}[/]")
        if strict and any(r["law"] != "paper" and not r["converged"] for r in table.rows):
            raise typer.Exit(1)
