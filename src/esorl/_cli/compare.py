"""``esorl compare FILE.toml --out DIR``: esorl vs the oracle, ADRC, RL w/o observer, LQR + ESO."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    Progress,
    SpinnerColumn,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from esorl._base import extras
from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._cli import failures, inputs

console = Console()


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command to the esorl CLI."""

    @app.command()
    def compare(
        file: Path = typer.Argument(..., help="Experiment TOML file."),
        out: Path = typer.Option(Path("compare"), "--out", "-o", help="Output directory."),
        t_final: float | None = typer.Option(None, help="Override the experiment's t_final (s)."),
        omega_c: float | None = typer.Option(
            None, help="Classic ADRC controller bandwidth (default: |poles| of the LQR)."
        ),
        band: float | None = typer.Option(
            None, help="Settling band on max_i |x_i| (default 2 % of max_i |x_i(0)|)."
        ),
        no_study: bool = typer.Option(
            False, "--no-study", help="Skip esorl's initial-weight study (Θ(0) towards Θ*)."
        ),
        no_remedy: bool = typer.Option(
            False, "--no-remedy", help="Skip the esorl + remedy rows (precondition = true)."
        ),
        no_figures: bool = typer.Option(False, "--no-figures", help="Skip the PNG figures."),
        peers: list[str] = typer.Option(
            [],
            "--peers",
            help="Add rows of other libraries: 'mpc' (do-mpc NMPC, esorl[mpc]); "
            "'history' (concurrent learning with a recorded history stack instead of the grid); "
            "'rl' (model-free deep RL: rejax's TD3 trained on the plant, esorl[rl]).",
        ),
        rl_samples: int | None = typer.Option(
            None,
            help="Deep-RL peer: training budget in plant transitions (default 10000: about "
            "2-2.5 min on 2 cores with the compile; 60000, about 8 min, gave its best J: "
            "docs/comparison.md).",
        ),
        rl_seed: int = typer.Option(0, help="Deep-RL peer: seed of the training."),
        rl_sample_time: float = typer.Option(0.02, help="Deep-RL peer: control period h (s)."),
        history_record: float = typer.Option(
            0.1, help="History-stack peer: record a state every T_r seconds."
        ),
        history_rule: str = typer.Option(
            "svd", help="History-stack peer: stack rule, 'svd' (Chowdhary) or 'fifo'."
        ),
        mpc_horizon: float = typer.Option(1.0, help="NMPC prediction horizon (s)."),
        mpc_sample_time: float = typer.Option(0.05, help="NMPC sample time h (s)."),
        sample_time: float | None = typer.Option(
            None,
            "--sample-time",
            help="Sampled mode: every controller row steps at this h (s) against the same "
            "continuous plant (default: continuous loops).",
        ),
        observer: str | None = typer.Option(
            None,
            "--observer",
            help="Observer scheme of the sampled mode's ESO rows: 'held' or 'discrete' "
            "(default the experiment's [loop] observer).",
        ),
    ) -> None:
        """Run esorl, the oracle, classic ADRC, RL without the observer and LQR + ESO on the
        same plant (and on the disturbance-free nominal plant); write comparison.md/.csv/.json,
        series.npz and overlaid plots of x, u and the cumulative cost to OUT.

        Exit code 0: esorl's runs are "ok"; 1: one of esorl's runs failed (its status says why);
        2: bad input (the file, an option, OUT: checked before the runs); 3: an internal error."""
        from esorl._config.load import load_experiment
        from esorl._experiments.run import check_run
        from esorl._studies.compare import compare as run_compare
        from esorl._studies.compare_report import SAME_START
        from esorl._studies.peers_history import HistoryOptions
        from esorl._studies.peers_mpc import MpcOptions
        from esorl._studies.peers_rl import RlOptions

        try:
            t_final = inputs.number("simulation.t_final", t_final, "--t-final")
            omega_c = inputs.positive(omega_c, "--omega-c")
            band = inputs.positive(band, "--band")
            inputs.positive(mpc_horizon, "--mpc-horizon")
            inputs.positive(mpc_sample_time, "--mpc-sample-time")
            # every peer's options checked, given or not in --peers: a bad value typed is an error
            mpc_options = MpcOptions(sample_time=mpc_sample_time, horizon=mpc_horizon)
            history_options = HistoryOptions(record=history_record, rule=history_rule)
            rl_options = RlOptions(seed=rl_seed, sample_time=rl_sample_time)
            if rl_samples is not None:
                rl_options = dataclasses.replace(rl_options, samples=rl_samples)
            inputs.read_file(file, "FILE")
            exp = load_experiment(file)
            sample_time = inputs.number("loop.sample_time", sample_time, "--sample-time")
            if observer is not None and sample_time is None:
                raise V.fail("--observer", observer, "--sample-time too (the sampled mode)")
            check_run(
                exp, t_final=t_final, sample_time=sample_time, names=("--t-final", "--sample-time")
            )
            run_time = exp.t_final if t_final is None else t_final
            if "mpc" in peers:
                mpc_options.check_run(run_time)
                extras.require("mpc", "--peers mpc")  # before the runs, not after them
            if "rl" in peers:
                rl_options.check_run(run_time)
                extras.require("rl", "--peers rl")
            inputs.out_dir(out)  # before the work: a bad --out fails now, not after the runs
            remedy = None
            if not no_remedy and exp.remedy is None:
                cfg = copy.deepcopy(exp.config)
                cfg.setdefault("learning", {})["precondition"] = True
                remedy = load_experiment(cfg)
            with _progress() as prog:
                prog.add_task(f"simulating the controllers on '{escape(exp.name)}'")
                rl_task: list[Any] = []  # [task id, transitions done] once the training starts

                def rl_progress(done: int, total: int) -> None:
                    if not rl_task:
                        rl_task[:] = [prog.add_task("deep-RL peer: training", total=total), 0]
                    rl_task[1] = max(rl_task[1], done)  # (the reports may arrive out of order)
                    prog.update(rl_task[0], completed=rl_task[1])

                cmp = run_compare(
                    exp,
                    t_final=t_final,
                    omega_c=omega_c,
                    band=band,
                    alphas=() if no_study else (0.5, 0.2, 0.1, 0.0),
                    remedy=remedy,
                    peers=tuple(peers),
                    mpc_options=mpc_options if "mpc" in peers else None,
                    history_options=history_options if "history" in peers else None,
                    rl_options=rl_options if "rl" in peers else None,
                    sample_time=sample_time,
                    observer=observer,
                    rl_progress=rl_progress,
                )
        except ConfigError as err:
            raise failures.stop(err, console) from None
        cmp.save(out, figures=not no_figures, source=exp.source)  # comparison.json last
        mode = (
            f", sampled at h = {cmp.meta['sample_time']:g} s, {cmp.meta['observer']} ESO"
            if cmp.meta.get("mode") == "sampled"
            else ""
        )
        t = Table(title=f"{exp.name}: comparison (T = {cmp.meta['t_final']:g} s{mode})")
        cols = ("J", "J_nom", "ISE", "t_settle", "peak_u", "ultimate_bound", "weight_err")
        for c in ("controller", "variant", "status", *cols):
            t.add_column(c)
        for r in cmp.runs:
            status = escape(r.status) if r.status == "ok" else "[red]" + escape(r.status) + "[/]"
            t.add_row(r.controller, r.variant, status, *(_cell(r.metrics[c]) for c in cols))
        Console(width=max(console.width, 150)).print(t)
        for w in cmp.meta.get("warnings") or []:
            console.print(f"[yellow]warning[/]: {escape(w)}")
        gap = cmp.meta.get("study_start_gap")
        if gap is not None and gap <= SAME_START:
            console.print(
                "note: the experiment starts at Θ* (Θ(0) = Θ*), so every row of the initial-weight "
                "study is the same run (comparison.md)"
            )
        console.print(f"results written to [bold]{out}[/]")
        if any(r.status != "ok" for r in cmp.runs if r.controller == "esorl"):
            raise typer.Exit(1)


def _progress() -> Progress:
    """A spinner with the elapsed time for each stage; a stage with a known size (the deep-RL
    peer's training) also shows a bar, the count and the time left."""
    return Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        BarColumn(bar_width=24),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
    )


def _cell(v: object) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return "never" if v == float("inf") else f"{v:.4g}"
    return str(v)
