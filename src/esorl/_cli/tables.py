"""The console layout of the commands: the report of ``esorl check`` laid out for the console's
width (issue 29 item 9), and the counted progress bar of the long commands (issue 28).

A wide console (at least :data:`WIDE` columns) gets one table, a column per field; a narrower one,
an 80-column terminal or a pipe (Rich then uses ``$COLUMNS`` or 80), gets one block per check: the
verdict, the check's name, its value and requirement on the first lines and the note below, each
wrapped to the whole width, so that no note is cut or folded to a few words a line.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rich.console import Console, Group, RenderableType
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

#: The narrowest console that gets the table of five columns (a note column of 50 or more).
WIDE = 140
#: The verdicts as the console shows them.
SHOWN = {
    "pass": "[green]pass[/]",
    "fail": "[red]FAIL[/]",
    "warn": "[yellow]warn[/]",
    "info": "[blue]info[/]",
}


def counted_progress(
    console: Console | None = None,
    label: str = "{task.description}",
    bar_width: int | None = 24,
) -> Progress:
    """The progress bar of a command that counts its runs: ``label``, a bar, done of total, the
    time elapsed and the estimate of the time left (``esorl reproduce``, ``sweep``, ``zoo``)."""
    return Progress(
        TextColumn(label), BarColumn(bar_width=bar_width), MofNCompleteColumn(),
        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=console,
    )  # fmt: skip


def check_report(title: str, report: Sequence[Any], width: int) -> RenderableType:
    """The checks of ``report`` (:class:`esorl._experiments.report.Check` rows) for a console
    ``width`` columns wide: a table (``width >= WIDE``) or one block per check."""
    if width >= WIDE:
        return _table(title, report)
    return _blocks(title, report)


def _table(title: str, report: Sequence[Any]) -> Table:
    t = Table(title=title)
    for col, ratio in (("check", 3), ("value", 3), ("requirement", 3), ("result", None),
                       ("note", 6)):  # fmt: skip
        t.add_column(col, ratio=ratio, overflow="fold", no_wrap=col == "result")
    for c in report:
        t.add_row(
            escape(c.name), escape(c.value), escape(c.requirement), SHOWN[str(c.level)],
            escape(c.note),
        )  # fmt: skip
    return t


def _blocks(title: str, report: Sequence[Any]) -> Group:
    """One block per check: ``verdict  name`` / ``value (requirement)`` / the note, indented."""
    grid = Table.grid(padding=(0, 1))
    grid.add_column(width=4, no_wrap=True)
    grid.add_column(overflow="fold")
    for k, c in enumerate(report):
        if k:
            grid.add_row("", "")  # a blank line between checks
        body = Text.from_markup(f"[bold]{escape(c.name)}[/]: {escape(c.value)}")
        if c.requirement:
            body.append_text(Text.from_markup(f" [dim](requirement: {escape(c.requirement)})[/]"))
        if c.note:
            body.append("\n" + c.note)
        grid.add_row(Text.from_markup(SHOWN[str(c.level)]), body)
    return Group(Text.from_markup(f"[italic]{escape(title)}[/]"), grid)
