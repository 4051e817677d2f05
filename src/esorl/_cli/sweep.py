"""``esorl sweep``: parameter sweeps and Monte Carlo studies (see :mod:`esorl._studies.sweep`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from esorl._base import extras, outputs
from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._cli import failures, inputs
from esorl._cli.tables import counted_progress
from esorl._loops.result import dumps_strict

console = Console()


def sweep(
    file: Path = typer.Argument(..., help="Experiment TOML file (may hold a [sweep] table)."),
    vary: list[str] = typer.Option(
        [],
        "--vary",
        help="KEY=VALUES, e.g. learning.lambda_v2=1,5,10 or initial.x=uniform(-2,2) or "
        "learning.grid.points=3,5,7 (repeatable; overrides the [sweep] table's key).",
    ),
    samples: int | None = typer.Option(None, "--samples", "-k", help="Draws per combination."),
    seed: int | None = typer.Option(None, help="Seed of the random draws."),
    out: Path = typer.Option(Path("sweep_out"), "--out", "-o", help="Output directory."),
    backend: str | None = typer.Option(None, help="'local' (default) or 'ray'."),
    address: str | None = typer.Option(
        None,
        "--address",
        help="Ray cluster to join (with --backend ray; default $RAY_ADDRESS, else the cluster last "
        "started on this machine, else a new local one).",
    ),
    chunk: int | None = typer.Option(
        None,
        "--chunk",
        help="Members per task / compiled call (default: Ray about 4 chunks per cluster CPU, at "
        "most 1024; local 1024).",
    ),
    t_final: float | None = typer.Option(None, help="Horizon of every member (s)."),
    save_dt: float | None = typer.Option(None, help="Saved-series spacing (s), default 0.05."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Skip the summary plots."),
) -> None:
    """Run many closed loops (vmapped batches) and write sweep.csv/.parquet and plots to OUT."""
    from esorl._base.options import SweepSpec, check_whole, parse_values
    from esorl._base.runtime import host_devices_while
    from esorl._config.load import load_experiment
    from esorl._studies.sweep import run_sweep, summary

    try:
        extras.require("table", "esorl sweep")  # pandas: its table (sweep.csv)
        inputs.out_dir(out)  # before the runs: a bad --out fails now, not after them
        with host_devices_while():  # JAX's backend starts here: one CPU device per core
            exp = load_experiment(file)
        base = exp.sweep or SweepSpec(vary={})
        extra = {}
        for item in vary:
            if "=" not in item:
                raise ConfigError(f"--vary: got '{item}'; expected KEY=VALUES")
            key, values = item.split("=", 1)
            extra[key.strip()] = parse_values(key.strip(), values)
        given = (("samples", samples), ("seed", seed), ("backend", backend),
                 ("t_final", t_final), ("save_dt", save_dt))  # fmt: skip
        kw: dict[str, Any] = {k: v for k, v in given if v is not None}
        spec = dataclasses.replace(base, vary={**base.vary, **extra}, **kw)
        spec = spec.checked(t_final=exp.t_final)
        if chunk is not None:
            check_whole("--chunk", chunk)
        if address is not None and spec.backend != "ray":
            raise V.fail("--address", address, "--backend ray too (a Ray cluster to join)")
        if spec.backend == "ray":
            extras.require("ray", "esorl sweep --backend ray")
    except ConfigError as err:
        raise failures.stop(err, console) from None

    bar = counted_progress(console, bar_width=40)  # rich's default width
    with outputs.bundle(out, "--out"), bar as prog:
        task = prog.add_task(f"sweep '{escape(exp.name)}' ({spec.backend})", total=None)

        def progress(chunks: int, done: int, total: int) -> None:
            prog.update(task, completed=done, total=total, description=f"{chunks} chunk(s) done")

        try:
            result = run_sweep(exp.config, spec, out, progress=progress, plots=not no_plots,
                               address=address, chunk_members=chunk)  # fmt: skip
        except ConfigError as err:
            raise failures.stop(err, console) from None
        s = summary(result)
        outputs.write_text(out / outputs.SUMMARY, dumps_strict(s, indent=2))  # last
    console.print_json(dumps_strict(s))
    console.print(f"{len(result)} members written to [bold]{out}/sweep.csv[/]")


def register(app: typer.Typer) -> None:
    """Add ``sweep`` to the esorl CLI."""
    app.command("sweep")(sweep)
