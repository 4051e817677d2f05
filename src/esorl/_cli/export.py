"""``esorl export FILE --out DIR --target c``: the sampled controller as C99 code for a target."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from esorl._base import validate as V
from esorl._cli import inputs

console = Console()
TARGETS = ("c",)


def register(app: typer.Typer) -> None:
    @app.command()
    def export(
        file: Path = typer.Argument(..., help="Experiment TOML file."),
        out: Path = typer.Option(Path("export"), "--out", "-o", help="Output directory."),
        target: str = typer.Option("c", "--target", help="What to write: c (C99 + header)."),
        frozen: bool = typer.Option(
            False, "--frozen", help="Fixed weights (no learning on the target)."
        ),
        weights: Path | None = typer.Option(
            None, "--weights", help="With --frozen: Θc from a run's summary.json."
        ),
        observer: str | None = typer.Option(
            None, "--observer", help="discrete or held (default the experiment's [loop] observer)."
        ),
        build: bool = typer.Option(
            False, "--build", help="Also compile libesorl_ctrl.so in OUT with the C compiler."
        ),
    ) -> None:
        """Write the sampled controller of FILE (discrete ESO with its saturations, eq. (27), the
        policy and the learning law) as C99 source and header to OUT, with a ctypes loader.

        The code allocates nothing, needs only libm and keeps its state in one struct:
        esorl_ctrl_init(&c), then u = esorl_ctrl_step(&c, y, dt, NAN) every sample (see
        esorl_ctrl.h). Exit code 0: written; 2: bad input, or an experiment the generator
        cannot express (the message names the expression)."""
        from esorl._loops import ccode

        if target not in TARGETS:
            raise V.fail("--target", target, " or ".join(TARGETS))
        inputs.read_file(file, "FILE")
        inputs.read_file(weights, "--weights")
        inputs.out_dir(out)
        gen, paths = ccode.export(file, out, frozen=frozen, weights=weights, observer=observer)
        m = gen.meta
        console.print(
            f"{escape(m['experiment'])}: law {m['law']!r}, {m['observer']} observer, "
            f"{'frozen weights' if m['frozen'] else 'learning on the target'}; n = {m['n']}, "
            f"l = {m['l']}, {m['points']} data points"
        )
        for p in paths:
            console.print(f"  wrote {escape(str(p))}")
        if build:
            from esorl._loops.ctrl_loader import build as build_library

            try:
                lib = build_library(out)
            except (RuntimeError, OSError) as err:
                raise V.fail("--build", str(out), f"a C compiler that builds it ({err})") from None
            console.print(f"  built {escape(str(lib))}")
        else:
            console.print(
                f"build: cc -O2 -std=c99 -c {escape(str(out / 'esorl_ctrl.c'))} (libm: -lm)"
            )
