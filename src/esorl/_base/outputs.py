"""Output files written all-or-nothing, and output folders that one process writes at a time.

Every file esorl writes into an output folder goes through :func:`replacing`: it is written under
a temporary name unique to the process (``.NAME.PID.RANDOM.tmp``, in the same folder, so the
rename cannot cross file systems), flushed and synced to disk, then renamed over ``NAME`` (atomic
on POSIX) and the folder synced. A reader sees the old file or the new one, never a part. When the
write fails (a full disk, a read-only folder, an exception of the writer) the temporary file is
removed and an :class:`~esorl.OutputError` names the file and the system's reason. Temporary files
of writers that were killed (kill -9, a power loss) are removed by the next writer of the same
name once their process is gone (:func:`remove_orphans`).

A result's files are a *bundle* (:func:`bundle`): its summary (``summary.json``, the file that says
whether the run worked) is removed first and written last, after every other file of the bundle
exists, so a folder in which a write failed holds no summary that claims a success next to files
that are missing, truncated or from another run.

Two processes writing one output folder cannot interleave: :func:`lock_folder` takes an exclusive
lock (``fcntl.flock``) on the folder's ``.esorl.lock`` file, and a second process is refused at
once with an :class:`~esorl.OutputError` naming the folder and the process that holds it (it does
not wait: a run can take hours). The lock goes with the process, however it ends; the file
itself stays (it holds the last writer's process id and claims nothing). Within one process the
lock is re-entrant.
"""

from __future__ import annotations

import contextlib
import glob
import os
import secrets
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base.errors import OutputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock (the writes are still atomic)
    fcntl = None  # type: ignore[assignment]

#: The lock file of an output folder.
LOCK_NAME = ".esorl.lock"
#: The file of a bundle that says whether the run worked: removed first, written last.
SUMMARY = "summary.json"


def temporary(path: Path) -> Path:
    """A temporary name for ``path`` in its folder, unique to this process and call."""
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"


def _sync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems do not sync folders: the rename is still atomic
        pass
    finally:
        os.close(fd)


def _failed(path: Path, err: OSError) -> OutputError:
    return OutputError(
        f"'{path}' could not be written ({err.strerror or err}); nothing was put in its place"
    )


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path`` to; on success it is synced and renamed over
    ``path``, on failure removed (an ``OSError`` is raised as :class:`~esorl.OutputError`)."""
    path = Path(path)
    tmp = temporary(path)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)  # the writer's file may be closed already: sync it here
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(err, OSError) and not isinstance(err, OutputError):
            raise _failed(path, err) from None
        raise
    _sync_folder(path.parent)
    remove_orphans(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` all-or-nothing (:func:`replacing`)."""
    path = Path(path)
    with replacing(path) as tmp, tmp.open("wb") as fh:
        fh.write(data)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` all-or-nothing."""
    return write_bytes(path, text.encode("utf-8"))


def save_npz(path: str | Path, arrays: dict[str, Any], compressed: bool = True) -> Path:
    """``numpy.savez[_compressed]`` of ``arrays`` to ``path`` all-or-nothing."""
    path = Path(path)
    save = np.savez_compressed if compressed else np.savez
    with replacing(path) as tmp, tmp.open("wb") as fh:
        save(fh, **arrays)
    return path


def copy_file(source: str | Path, path: str | Path) -> Path:
    """A copy of ``source`` at ``path``, all-or-nothing."""
    path = Path(path)
    with replacing(path) as tmp:
        shutil.copyfile(source, tmp)
    return path


def save_figure(fig: Any, path: str | Path, **kwargs: Any) -> Path:
    """``fig.savefig`` (a matplotlib figure) to ``path`` all-or-nothing; the format is that of the
    file's suffix (``.png``)."""
    path = Path(path)
    with replacing(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kwargs)
    return path


def remove_orphans(path: Path) -> None:
    """Remove the temporary files of ``path`` left by writers that were killed (kill -9, power
    loss) mid-write: their name holds the writer's process id, and that process is gone."""
    try:
        found = list(path.parent.glob(f".{glob.escape(path.name)}.*.tmp"))
    except OSError:
        return
    for tmp in found:
        pid = tmp.name[len(path.name) + 2 :].split(".", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)  # signal 0: only asks whether the process exists
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                tmp.unlink()
        except OSError:  # it exists (another user's process): leave its file alone
            pass


# ---------------------------------------------------------------------------------------------
# the lock of an output folder

_held: dict[str, list[Any]] = {}  # folder (resolved) -> [fd, count]
_held_lock = threading.Lock()


class FolderLock:
    """The lock of one output folder, held by this process until :meth:`release`."""

    def __init__(self, key: str) -> None:
        self.key, self.released = key, False

    def release(self) -> None:
        """Give the lock back (the last holder in this process unlocks the file)."""
        if self.released:
            return
        self.released = True
        with _held_lock:
            entry = _held.get(self.key)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] <= 0:
                del _held[self.key]
                os.close(entry[0])  # closing the file releases the flock

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_folder(folder: str | Path, option: str = "--out") -> FolderLock:
    """Take the exclusive lock of an output folder (created if needed).

    Raises
    ------
    OutputError
        Another process holds it (naming the folder and that process), or the lock file cannot
        be made (a read-only folder).
    """
    d = Path(folder)
    key = str(d.resolve())
    with _held_lock:
        entry = _held.get(key)
        if entry is not None:
            entry[1] += 1
            return FolderLock(key)
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd = os.open(d / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputError(
                f"{option}: got '{d}'; expected a folder esorl can write ({err.strerror or err})"
            ) from None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # held by another process
                try:
                    holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "?"
                finally:
                    os.close(fd)
                raise OutputError(
                    f"{option}: got '{d}'; another esorl process (pid {holder}) is writing "
                    "there; expected a folder no other esorl is writing: wait until it ends, or "
                    "choose another folder"
                ) from None
            except OSError:  # a file system without locks (ENOLCK): the writes stay atomic
                pass
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:  # a full disk: the lock holds all the same
            pass
        _held[key] = [fd, 1]
        return FolderLock(key)


@contextlib.contextmanager
def bundle(folder: str | Path, option: str = "--out", summary: str = SUMMARY) -> Iterator[Path]:
    """The output folder, locked, with its old ``summary`` removed: write the bundle's files
    inside the block, the summary last (:func:`write_text`). An ``OSError`` inside the block is
    raised as :class:`~esorl.OutputError` (no summary is written after it)."""
    d = Path(folder)
    with lock_folder(d, option):
        try:
            (d / summary).unlink(missing_ok=True)
        except OSError as err:
            raise _failed(d / summary, err) from None
        try:
            yield d
        except OSError as err:
            if isinstance(err, OutputError):
                raise
            where = Path(err.filename) if err.filename else d
            raise _failed(where, err) from None
