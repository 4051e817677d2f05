"""Checkpoint files: atomic, self-checking NPZ archives of a controller (or a whole sampled loop).

A checkpoint is one ``.npz`` file holding named float/int/bool arrays plus a JSON header
(``__meta__``) with the format version, the esorl version, what was saved (``kind``), the
configuration (the experiment's TOML dict when there is one), a fingerprint of the control law and a
SHA-256 digest of every array. It is written to a temporary file in the same directory, flushed to
disk and renamed over the target, so a crash never leaves a half-written checkpoint behind.
Anything that does not read back exactly — a truncated or edited file, a wrong digest, another
format, a different control law — raises :class:`~esorl.CheckpointError`.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from esorl._base.errors import CheckpointError

FORMAT = "esorl-checkpoint"
FORMAT_VERSION = 1


def esorl_version() -> str:
    """The installed esorl's version (from its metadata: written once, in pyproject.toml)."""
    try:
        return importlib.metadata.version("esorl")
    except importlib.metadata.PackageNotFoundError:  # a source tree that is not installed
        return "0+unknown"


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def law_fingerprint(law: Any) -> str:
    """SHA-256 of everything numeric in a control law (gains, ε, M, grid, R, Q̄) and its shape.

    Functions (f0, g0, φ) cannot be hashed; a checkpoint built from TOML also stores the TOML text,
    which names them.
    """
    leaves = jax.tree_util.tree_leaves(eqx.filter(law, eqx.is_array))
    h = hashlib.sha256()
    lr = law.learner
    h.update(repr((law.n, lr.size, lr.basis.names)).encode())
    for leaf in leaves:
        a = np.ascontiguousarray(np.asarray(leaf, dtype=float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write(path: str | Path, kind: str, arrays: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write a checkpoint atomically (temporary file in the same directory, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = {k: np.asarray(v) for k, v in arrays.items()}
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "esorl_version": esorl_version(),
        "kind": kind,
        "sha256": _digest(arr),
        **meta,
    }
    try:
        text = json.dumps(header, allow_nan=True)
    except TypeError as err:
        msg = f"checkpoint '{path}': metadata is not JSON-serialisable ({err})"
        raise CheckpointError(msg) from None
    arr["__meta__"] = np.frombuffer(text.encode(), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arr)  # type: ignore[arg-type]
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read(path: str | Path, kind: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read and verify a checkpoint of the given ``kind``; return ``(arrays, header)``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: got '{path}'; expected an existing checkpoint file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # zip/npy errors of a truncated or edited file
        raise CheckpointError(
            f"checkpoint '{path}': cannot be read ({type(err).__name__}: {err}); "
            "expected a file written by esorl's save()"
        ) from None
    raw = arrays.pop("__meta__", None)
    if raw is None:
        raise CheckpointError(f"checkpoint '{path}': no esorl header; not an esorl checkpoint")
    try:
        if not (isinstance(raw, np.ndarray) and raw.dtype == np.uint8):
            raise ValueError("the header is not a byte array")
        header = json.loads(raw.tobytes().decode())
        if not isinstance(header, dict):
            raise ValueError("the header is not a JSON object")
    except (ValueError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint '{path}': corrupted header ({err})") from None
    if any(not isinstance(v, np.ndarray) for v in arrays.values()):
        raise CheckpointError(f"checkpoint '{path}': holds entries that are not arrays")
    if header.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint '{path}': not an esorl checkpoint")
    if header.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint '{path}': format version {header.get('format_version')!r}; "
            f"this esorl reads version {FORMAT_VERSION}"
        )
    if header.get("kind") != kind:
        raise CheckpointError(
            f"checkpoint '{path}': holds a {header.get('kind')!r}; expected a {kind!r} checkpoint"
        )
    if _digest(arrays) != header.get("sha256"):
        raise CheckpointError(
            f"checkpoint '{path}': SHA-256 of the stored arrays does not match its header "
            "(the file was corrupted or edited)"
        )
    if header.get("esorl_version") != esorl_version():
        warnings.warn(
            f"checkpoint '{path}' was written by esorl {header.get('esorl_version')}; "
            f"this is esorl {esorl_version()}",
            stacklevel=3,
        )
    return arrays, header


def check_law(path: str | Path, header: dict[str, Any], law: Any) -> None:
    """Raise :class:`CheckpointError` unless ``law`` is the law the checkpoint was made with."""
    fp = law_fingerprint(law)
    if header.get("law_fingerprint") != fp:
        raise CheckpointError(
            f"checkpoint '{path}': was written for a different control law "
            "(gains, ε, M, grid, cost or basis differ); load it with the law it was saved from"
        )


def need(arrays: dict[str, np.ndarray], path: str | Path, name: str, shape: tuple[int, ...]):
    """Array ``name`` of the checkpoint, checked to have ``shape``."""
    if name not in arrays:
        raise CheckpointError(f"checkpoint '{path}': missing array '{name}'")
    a = arrays[name]
    if tuple(a.shape) != tuple(shape):
        raise CheckpointError(
            f"checkpoint '{path}': '{name}' has shape {tuple(a.shape)}; expected {tuple(shape)}"
        )
    return a
