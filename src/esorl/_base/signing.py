"""Caches are data: esorl's cache entries carry an HMAC with a per-user key kept outside them, and
a cache folder that others can write to is not used.

What a cache folder holds can run: an entry of the expression cache is Python source that
:func:`esorl._base.expressions.rebuild` compiles, one of the export cache a pickled pytree
structure and a serialised program (:mod:`esorl._base.export_cache`), JAX's persistent compile
cache XLA executables. A checksum stored next to an entry proves nothing (whoever can write the
entry can recompute it), so:

* **esorl's own entries are signed** (:func:`sign`, :func:`verify`): HMAC-SHA256 with a key of 32
  random bytes in ``$ESORL_CACHE_KEY`` (a file path) or ``$XDG_CONFIG_HOME/esorl/cache-key``
  (``~/.config/esorl/cache-key``), outside every cache folder, created on first use with mode
  0600 in a folder of mode 0700. An entry whose HMAC does not verify (damaged, edited, written
  with another key, copied from another machine) is ignored with one warning per process and
  rewritten; it is never compiled or unpickled. A key file that others can read or write, or
  that is not the user's, is not used (the caches are then off, with one warning).
* **A cache folder others can write to is refused** (:func:`folder_problem`): the folder must be
  the user's (or root's), not writable by group or others, and no folder above it writable by
  others unless it has the sticky bit (``/tmp``: others cannot rename what is not theirs). This is
  what protects JAX's own entries (XLA executables, written and read by JAX, which offers no
  public way to sign them): only the user's own processes can have written them.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import hmac
import os
import secrets
import stat
import warnings
from pathlib import Path

#: The environment variable naming the key file (default :func:`key_path`).
KEY_ENV = "ESORL_CACHE_KEY"
#: Bytes of the key.
KEY_BYTES = 32

_warned: set[str] = set()


def warn_once(kind: str, message: str) -> None:
    """One warning per ``kind`` and process."""
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, stacklevel=3)


def key_path() -> Path:
    """``$ESORL_CACHE_KEY``, else ``$XDG_CONFIG_HOME/esorl/cache-key`` or
    ``~/.config/esorl/cache-key``."""
    env = os.environ.get(KEY_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "esorl" / "cache-key"


def _owned(st: os.stat_result) -> bool:
    return st.st_uid in (os.geteuid(), 0) if hasattr(os, "geteuid") else True


def _key_problem(path: Path, st: os.stat_result) -> str | None:
    if not stat.S_ISREG(st.st_mode):
        return "it is not a regular file"
    if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
        return f"it belongs to user {st.st_uid}, not to this user ({os.geteuid()})"
    if st.st_mode & 0o077:
        return f"others can read or write it (mode {stat.S_IMODE(st.st_mode):04o}; expected 0600)"
    return None


@functools.lru_cache(maxsize=4)
def _load_key(path_text: str) -> bytes | None:
    path = Path(path_text)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return _create_key(path)
    except OSError as err:
        warn_once("key", f"esorl's caches are off: the key {path} cannot be read ({err})")
        return None
    try:
        problem = _key_problem(path, os.fstat(fd))
        data = os.read(fd, KEY_BYTES + 1)
    finally:
        os.close(fd)
    if problem is None and len(data) != KEY_BYTES:
        problem = f"it holds {len(data)} bytes, not {KEY_BYTES}"
    if problem is not None:
        warn_once(
            "key",
            f"esorl's caches are off: the cache key {path} is not used ({problem}); remove it "
            "and esorl makes a new one",
        )
        return None
    return data


def _create_key(path: Path) -> bytes | None:
    """A new key at ``path``, written whole under a temporary name and linked into place (so a
    process racing this one reads a complete key or makes its own link fail and reads ours)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, secrets.token_bytes(KEY_BYTES))
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process made it first: use theirs
        finally:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    except OSError as err:
        warn_once("key", f"esorl's caches are off: no cache key could be made at {path} ({err})")
        return None
    _load_key.cache_clear()
    return _load_key(str(path))


def key() -> bytes | None:
    """This user's key (made on first use), ``None`` when it cannot be used (warned once)."""
    return _load_key(str(key_path()))


def sign(*parts: bytes) -> str | None:
    """HMAC-SHA256 (hex) of ``parts`` (each length-prefixed) with :func:`key`; ``None``: no key."""
    k = key()
    if k is None:
        return None
    mac = hmac.new(k, digestmod=hashlib.sha256)
    for p in parts:
        mac.update(len(p).to_bytes(8, "big"))
        mac.update(p)
    return mac.hexdigest()


def verify(tag: object, *parts: bytes) -> bool:
    """Whether ``tag`` is :func:`sign` of ``parts`` (constant time)."""
    want = sign(*parts)
    return want is not None and isinstance(tag, str) and hmac.compare_digest(tag, want)


def _private_group(gid: int) -> bool:
    """Whether group ``gid`` is this user's own (a user-private group: named after the user, no
    other member), so that its write permission gives no one else access."""
    try:
        import grp
        import pwd

        me = pwd.getpwuid(os.geteuid()).pw_name
        g = grp.getgrgid(gid)
    except (ImportError, KeyError, OSError):
        return False
    return g.gr_name == me and set(g.gr_mem) <= {me}


def _others_write(st: os.stat_result) -> bool:
    return bool(st.st_mode & 0o002 or (st.st_mode & 0o020 and not _private_group(st.st_gid)))


def folder_problem(folder: Path) -> str | None:
    """Why ``folder`` (an existing cache folder) must not be used, ``None`` when it may be.

    Refused: a folder that is not a directory, is not the user's (or root's), or that others can
    write (group write counts unless the group is the user's private one); a folder above it that
    others can write and that has no sticky bit (they could replace the cache folder)."""
    try:
        st = os.stat(folder)
    except OSError as err:
        return f"it cannot be read ({err.strerror or err})"
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a folder"
    if not _owned(st):
        return f"it belongs to user {st.st_uid}, not to this user"
    if _others_write(st):
        return (
            f"others can write to it (mode {stat.S_IMODE(st.st_mode):04o}; expected no write "
            "permission for group and others, e.g. 0700)"
        )
    for parent in Path(os.path.abspath(folder)).parents:
        try:
            ps = os.stat(parent)
        except OSError:
            continue
        if _others_write(ps) and not ps.st_mode & stat.S_ISVTX:
            return (
                f"others can write to the folder above it, {parent} (mode "
                f"{stat.S_IMODE(ps.st_mode):04o}, no sticky bit), and so replace it"
            )
    return None


def usable_folder(folder: Path, what: str) -> bool:
    """:func:`folder_problem` is ``None``; else one warning naming the folder and why (the cache
    is then not used)."""
    problem = folder_problem(folder)
    if problem is None:
        return True
    warn_once(
        f"folder:{folder}",
        f"esorl: the {what} {folder} is not used: {problem}; its entries could have been written "
        "by someone else (run without it, or give esorl a folder only you can write: "
        "--cache-dir, $ESORL_CACHE_DIR)",
    )
    return False
