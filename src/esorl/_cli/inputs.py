"""The command line's options, checked before any work (issue 13).

Every numeric option goes through the schema's rule of the TOML key it stands for
(:data:`esorl._base.options.RULES`, :func:`esorl._base.options.check`), so ``--t-final 1e308``,
``--sample-time nan`` or ``--checkpoint-every -1`` are refused exactly as the same value in the
file would be, naming the option. Paths are checked for what the command will do with them: an
output directory must be a directory that can be written (it is created here, at once, not after
the run), a checkpoint file must not be a directory, a file to read must exist. Every failure is a
:class:`~esorl.ConfigError`; the commands exit 2 on it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from esorl._base import outputs
from esorl._base import validate as V
from esorl._base.options import check


def number(key: str, value: Any, option: str) -> float | None:
    """``value`` (None: not given) checked by the rule of the TOML key ``key``; errors name
    ``option`` (``--t-final``)."""
    return None if value is None else check(key, value, option)


def positive(value: Any, option: str) -> float | None:
    """A finite number > 0 (an option with no TOML key of its own: ``--omega-c``, ``--band``)."""
    if value is None:
        return None
    return V.scalar(option, value, low=0.0)


def out_dir(path: Path, option: str = "--out") -> Path:
    """The output directory, created now, probed for writing and locked for this command: a path
    naming an existing file, a place that cannot be created, a directory that cannot be written
    or one another esorl process is writing (:func:`esorl._base.outputs.lock_folder`) is refused
    before the command does any work. The lock is given back when the command ends."""
    if path.exists() and not path.is_dir():
        raise V.fail(option, str(path), "a directory (it names an existing file)")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".esorl-write-probe-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise V.fail(
            option, str(path), f"a directory esorl can create and write ({err.strerror or err})"
        ) from None
    held.append(outputs.lock_folder(path, option))  # released when the command ends
    return path


#: The output folders' locks the running command holds (:func:`out_dir`); the command group
#: (:class:`esorl._cli.app._Commands`) releases them when the command ends, however it ends.
held: list[outputs.FolderLock] = []


def release_held() -> None:
    """Release the locks of :data:`held` (the command has ended)."""
    while held:
        held.pop().release()


def write_file(path: Path | None, option: str) -> Path | None:
    """A file the command will write (``--checkpoint``): not a directory, its folder writable."""
    if path is None:
        return None
    if path.is_dir():
        raise V.fail(option, str(path), "a file path (it names a directory)")
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise V.fail(option, str(path), f"a file in a directory ({parent} is a file)")
    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise V.fail(option, str(path), f"a file in a writable directory ({parent} is not)")
    return path


def read_file(path: Path | None, option: str) -> Path | None:
    """A file the command will read (the experiment, ``--resume``): it exists and is a file."""
    if path is None:
        return None
    if not path.exists():
        raise V.fail(option, str(path), "an existing file (there is none)")
    if path.is_dir():
        raise V.fail(option, str(path), "a file (it names a directory)")
    return path


def run_options(
    file: Path, t_final: Any, sample_time: Any, checkpoint_every: Any, resume: Path | None
) -> tuple[float | None, float | None, float | None]:
    """The options `esorl run` and `esorl loop` share, checked before any work: the experiment
    file and ``--resume`` exist; ``(t_final, sample_time, checkpoint_every)`` by their rules."""
    out = (
        number("simulation.t_final", t_final, "--t-final"),
        number("loop.sample_time", sample_time, "--sample-time"),
        number("loop.checkpoint_every", checkpoint_every, "--checkpoint-every"),
    )
    read_file(file, "FILE")
    read_file(resume, "--resume")
    return out
