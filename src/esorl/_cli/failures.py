"""How a command reports a failure that is not a bug: one line, then exit 2.

Bad input (:class:`~esorl.ConfigError`), an output that cannot be written
(:class:`~esorl.OutputError`: a full disk, a read-only folder, another esorl writing the same
``--out``) and an optional part that is not installed (:class:`~esorl.MissingExtraError`, with
its ``pip install`` line) each print one line naming the file, the path or the extra, and exit 2.
An ``OSError`` of the machine (:data:`MACHINE_ERRNOS`: no space, read-only file system, no
permission, an I/O error) that reached the command without being named is reported the same
way; any other exception is a bug in esorl (exit 3, :func:`esorl._cli.app.internal_error_log`).
"""

from __future__ import annotations

import errno
import json
import sys
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from esorl._base.errors import ConfigError, MissingExtraError, OutputError

#: The errno values that mean the machine, not esorl: reported as output errors (exit 2).
MACHINE_ERRNOS = frozenset(
    getattr(errno, name)
    for name in ("ENOSPC", "EDQUOT", "EROFS", "EACCES", "EPERM", "EIO", "EFBIG", "ENAMETOOLONG")
    if hasattr(errno, name)
)

#: The first words of the line, by the kind of failure.
LABELS: tuple[tuple[type[BaseException], str], ...] = (
    (MissingExtraError, "missing optional part"),
    (OutputError, "output error"),
    (ConfigError, "configuration error"),
)


def machine_error(err: BaseException) -> OutputError | None:
    """An :class:`~esorl.OutputError` for an ``OSError`` of the machine, else ``None``."""
    if isinstance(err, OSError) and not isinstance(err, ConfigError):
        if err.errno in MACHINE_ERRNOS:
            where = err.filename if err.filename is not None else "an output"
            return OutputError(f"'{where}': {err.strerror or err}")
    return None


def label(err: BaseException) -> str:
    """``configuration error``, ``output error`` or ``missing optional part``."""
    return next(text for kind, text in LABELS if isinstance(err, kind))


def message(err: ConfigError) -> str:
    """The one line of ``err`` (its label and message, line breaks folded)."""
    return f"{label(err)}: {' '.join(str(err).split())}"


def stop(
    err: ConfigError, console: Console | None = None, *, to_stderr: bool = False
) -> typer.Exit:
    """Print :func:`message` as one line (never wrapped) and return ``typer.Exit(2)`` to raise."""
    text = f"[bold red]{label(err)}[/]: {escape(' '.join(str(err).split()))}"
    if to_stderr:
        Console(file=sys.stderr).print(text, soft_wrap=True)
    else:
        (console or Console()).print(text, soft_wrap=True)
    return typer.Exit(2)


def json_failure(
    file: Path, err: BaseException, internal_log: Callable[[BaseException], Path]
) -> typer.Exit:
    """A failure of a command run with ``--json``: one JSON object on stdout (``file``,
    ``outcome``, ``exit_code``, ``message``; ``log``: the traceback's file of an internal error),
    the message also on stderr; returns the ``typer.Exit`` (2, or 3 for a bug) to raise."""
    known = err if isinstance(err, ConfigError) else machine_error(err)
    doc: dict[str, object] = {"file": str(file)}
    if known is not None:
        doc.update(outcome=label(known), exit_code=2, message=" ".join(str(known).split()))
    else:
        log = internal_log(err)
        first = (str(err).splitlines() or [""])[0][:200]
        doc.update(
            outcome="internal error", exit_code=3, log=str(log),
            message=f"{type(err).__name__}: {first}; this is a bug in esorl, the traceback is in "
            f"{log}",
        )  # fmt: skip
    sys.stdout.write(json.dumps(doc, ensure_ascii=False) + "\n")
    sys.stdout.flush()
    sys.stderr.write(f"{doc['outcome']}: {doc['message']}\n")
    return typer.Exit(int(doc["exit_code"]))  # type: ignore[call-overload]
